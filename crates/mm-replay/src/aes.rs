//! Adaptive Experience Selection (paper section 4.1, equation 6): per
//! transition priorities from three signals, and the windows of an episode
//! that a world model should train on.
//!
//! `P_total^i = w1 max(0, LOF_i - 1) + w2 P_tc [IK failure at i] + w3 P_per^i`.
//! Each signal can be switched off for the paper's ablations (Table 4), and
//! AES as a whole can be off (uniform windows).

use crate::lof::LofSettings;
use crate::{Error, Result};

/// Weights and switches of AES.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AesWeights {
    /// `w1`, weight of the informative-experience term.
    pub w1: f64,
    /// `w2`, weight of the task-criticality term.
    pub w2: f64,
    /// `w3`, weight of the prediction-error term.
    pub w3: f64,
    /// `P_tc`, the priority of a transition with an IK failure.
    pub p_tc: f64,
    /// Use the informative-experience term (off: "w/o P_ies").
    pub informative: bool,
    /// Use the task-criticality term (off: "w/o P_tc").
    pub criticality: bool,
    /// Use the prediction-error term (off: "w/o P_per").
    pub prediction_error: bool,
}

/// Adaptive Experience Selection as the store runs it: how transitions are
/// scored (equation 6 and its LOF), how many windows of an episode are kept,
/// and how the kept windows are sampled (prioritized replay of windows).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AesConfig {
    /// Weights and ablation switches of equation 6.
    pub weights: AesWeights,
    /// The LOF of the informative-experience term (`lambda` of equation 3,
    /// `k`, and the two settings beyond scikit-learn's LOF; `k` is clamped
    /// to the episode's observations - 1).
    pub lof: LofSettings,
    /// Kept windows per episode: `max(1, round(keep_fraction * len /
    /// length))`, picked greedily by summed `P_total` without overlap.
    pub keep_fraction: f64,
    /// Exponent of a kept window's sampling priority
    /// `(mean P_total over the window + eps)^alpha` (0: uniform over kept
    /// windows).
    pub alpha: f64,
    /// Exponent of the importance weights `(N P(i))^-beta`, normalised by
    /// the batch's largest (0: no correction, 1: full correction).
    pub beta: f64,
    /// Added to a window's mean priority so that every kept window can be
    /// drawn; must be positive.
    pub eps: f64,
    /// The prediction error that new transitions start at before any
    /// world-model loss has been reported (after that, the largest reported).
    pub initial_error: f64,
    /// Equation 6's three terms on one scale: each raw term divided by its
    /// running mean over the transitions scored so far ([`TermScales`]),
    /// so that with unit weights each contributes equally on average and
    /// none swamps the others (the world model's summed loss is in the
    /// hundreds, `max(0, LOF - 1)` of order 1, `P_tc` 5 on a few steps).
    /// Off: the paper's raw sum.
    pub normalise: bool,
    /// Equal window scores are ordered by a hash of the episode and the
    /// window's start instead of toward the episode's start (where
    /// otherwise the navigation at the start of every episode wins every
    /// tie, as when no term marks a stretch).
    pub spread_ties: bool,
    /// Share of every window batch drawn uniformly over every window
    /// position of every held episode (as without AES, importance weight
    /// 1), the rest from the kept windows by priority: `round(share *
    /// batch)` rows, the last of the batch. The paper's "balance between
    /// common navigation and critical failure experience" (section 4.1)
    /// made explicit; 0 (the default) is the paper's AES, where every row
    /// is a kept window, and 1 draws as without AES while AES still scores.
    pub uniform_share: f64,
    /// A kept window's sampling mass is its priority times the transitions
    /// of its episode it stands for (the episode's length over its kept
    /// windows), and its importance weight corrects toward sampling every
    /// held transition equally ([`crate::Store::sample_windows`]). Off (the
    /// paper's reading, the default), every kept window weighs only its
    /// priority: with episodes shorter than about `4 * length` transitions
    /// each keeps one window, so sampling is per episode and a 5-step
    /// episode is drawn as often as a 40-step one.
    pub transition_mass: bool,
    /// Every episode of at least `length` transitions also keeps its last
    /// window (the one holding its end: the terminal transition and the
    /// last rewards), beside its best ones, which are then chosen among the
    /// windows before it. Off (the paper's reading, the default), the kept
    /// windows are the best only: with one kept window per episode shorter
    /// than about `4 * length`, an episode's end is seen only when it is
    /// the best.
    pub keep_last: bool,
    /// Every window position of every episode is kept, each drawn in
    /// proportion to its own priority (prioritized replay's reading: no
    /// window is discarded, the priorities alone decide what is seen);
    /// an error report then updates every position overlapping the
    /// reported transitions. Supersedes `keep_fraction` and `keep_last`.
    /// Off (the paper's reading, the default): only an episode's best
    /// windows ("the sliding windows with the highest total
    /// prioritization", section 4.1) enter the tree.
    pub every_position: bool,
}

/// Running means of equation 6's raw terms (`max(0, LOF - 1)`,
/// `P_tc [IK failure]`, the prediction error) over the transitions scored so
/// far: the divisors of [`AesConfig::normalise`].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TermScales {
    /// Sum of each raw term.
    pub sums: [f64; 3],
    /// Transitions each sum is over.
    pub counts: [f64; 3],
}

impl TermScales {
    /// Adds raw values of term `term` (0: informative, 1: criticality, 2:
    /// prediction error).
    pub fn observe(&mut self, term: usize, values: impl IntoIterator<Item = f64>) {
        for v in values {
            self.sums[term] += v;
            self.counts[term] += 1.0;
        }
    }

    /// Each term's running mean, or 1 where it is still zero or unseen (a
    /// term that has been zero everywhere contributes nothing either way).
    pub fn divisors(&self) -> [f64; 3] {
        std::array::from_fn(|t| {
            let m = if self.counts[t] > 0.0 {
                self.sums[t] / self.counts[t]
            } else {
                0.0
            };
            if m.is_finite() && m > 1e-12 { m } else { 1.0 }
        })
    }

    /// Adds an episode's informative and criticality terms.
    pub fn observe_episode(&mut self, weights: &AesWeights, lof: &[f32], ik_failures: &[bool]) {
        if weights.informative {
            self.observe(0, lof.iter().map(|&l| (f64::from(l) - 1.0).max(0.0)));
        }
        if weights.criticality {
            self.observe(
                1,
                ik_failures
                    .iter()
                    .map(|&f| if f { weights.p_tc } else { 0.0 }),
            );
        }
    }
}

impl Default for AesConfig {
    /// The settings of the experiment configs (the paper gives none of
    /// these values; `docs/PAPER-READINGS.md` has the readings and
    /// `tests/aes_phases.rs` the grid they were chosen on): all three terms
    /// with unit weights, `P_tc = 5`; the LOF with `lambda = 200` (a map
    /// differs from its neighbours in tens of cells, `1 - cos` is at most
    /// 2), `k = 20` (scikit-learn's default), reachability floored at one
    /// cell and a 16-step exclusion zone; a quarter of each episode kept;
    /// prioritized replay's `alpha = 0.6`, `beta = 0.4`; new errors at 1.
    fn default() -> Self {
        Self {
            weights: AesWeights {
                w1: 1.0,
                w2: 1.0,
                w3: 1.0,
                p_tc: 5.0,
                informative: true,
                criticality: true,
                prediction_error: true,
            },
            lof: LofSettings {
                lambda: 200.0,
                neighbours: 20,
                min_reach: 1.0,
                exclusion: 16,
            },
            keep_fraction: 0.25,
            alpha: 0.6,
            beta: 0.4,
            eps: 0.01,
            initial_error: 1.0,
            normalise: false,
            spread_ties: false,
            uniform_share: 0.0,
            transition_mass: false,
            keep_last: false,
            every_position: false,
        }
    }
}

impl AesConfig {
    /// The checks [`crate::Store::new`] makes, as an error naming the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str, v: f64| Err(Error::BadConfig(format!("aes.{what} = {v}")));
        let w = &self.weights;
        for (what, v) in [("w1", w.w1), ("w2", w.w2), ("w3", w.w3), ("p_tc", w.p_tc)] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(what, v);
            }
        }
        let lof = &self.lof;
        if !(lof.lambda.is_finite() && lof.lambda >= 0.0) {
            return bad("lof.lambda", f64::from(lof.lambda));
        }
        if !(lof.min_reach.is_finite() && lof.min_reach >= 0.0) {
            return bad("lof.min_reach", f64::from(lof.min_reach));
        }
        if lof.neighbours == 0 {
            return bad("lof.neighbours", 0.0);
        }
        if !(self.keep_fraction > 0.0 && self.keep_fraction <= 1.0) {
            return bad("keep_fraction (must be in (0, 1])", self.keep_fraction);
        }
        if !(self.alpha.is_finite() && self.alpha >= 0.0) {
            return bad("alpha", self.alpha);
        }
        if !(0.0..=1.0).contains(&self.beta) {
            return bad("beta (must be in [0, 1])", self.beta);
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return bad("eps (must be positive)", self.eps);
        }
        if !(self.initial_error.is_finite() && self.initial_error >= 0.0) {
            return bad("initial_error", self.initial_error);
        }
        if !(0.0..=1.0).contains(&self.uniform_share) {
            return bad("uniform_share (must be in [0, 1])", self.uniform_share);
        }
        Ok(())
    }

    /// Windows kept of an episode of `len` transitions with windows of
    /// `length`.
    pub fn kept_windows(&self, len: usize, length: usize) -> usize {
        ((self.keep_fraction * len as f64 / length.max(1) as f64).round() as usize).max(1)
    }

    /// The sampling priority of a kept window from its summed `P_total`
    /// over `len` transitions.
    pub fn window_priority(&self, score: f64, len: usize) -> f64 {
        (score / len.max(1) as f64 + self.eps).powf(self.alpha)
    }

    /// The sampling mass of each of the `kept` windows of an episode of
    /// `len` transitions ([`AesConfig::transition_mass`]; 1 when off).
    pub fn window_mass(&self, len: usize, kept: usize) -> f64 {
        if self.transition_mass {
            len as f64 / kept.max(1) as f64
        } else {
            1.0
        }
    }

    /// Rows of a batch of `batch` windows drawn uniformly
    /// ([`AesConfig::uniform_share`]); the others are kept windows.
    pub fn uniform_rows(&self, batch: usize) -> usize {
        ((self.uniform_share * batch as f64).round() as usize).min(batch)
    }
}

/// `P_total` of every transition of an episode from its LOF values, IK
/// failures and latest prediction errors (all of the episode's length).
/// Errors: lengths that differ, a non-finite input or weight.
pub fn total_priorities(
    weights: &AesWeights,
    lof: &[f32],
    ik_failures: &[bool],
    prediction_errors: &[f64],
) -> Result<Vec<f64>> {
    total_priorities_scaled(weights, lof, ik_failures, prediction_errors, [1.0; 3])
}

/// [`total_priorities`] with each raw term divided by `divisors` (the
/// informative, criticality and prediction-error terms' scales,
/// [`TermScales::divisors`]).
pub fn total_priorities_scaled(
    weights: &AesWeights,
    lof: &[f32],
    ik_failures: &[bool],
    prediction_errors: &[f64],
    divisors: [f64; 3],
) -> Result<Vec<f64>> {
    let n = lof.len();
    for (what, got) in [
        ("IK failure flags", ik_failures.len()),
        ("prediction errors", prediction_errors.len()),
    ] {
        if got != n {
            return Err(Error::Shape {
                what,
                expected: n,
                got,
            });
        }
    }
    let w = weights;
    for (index, value) in [w.w1, w.w2, w.w3, w.p_tc].into_iter().enumerate() {
        if !value.is_finite() || value < 0.0 {
            return Err(Error::BadPriority { index, value });
        }
    }
    (0..n)
        .map(|i| {
            let ies = if w.informative {
                w.w1 * (f64::from(lof[i]) - 1.0).max(0.0) / divisors[0]
            } else {
                0.0
            };
            let tc = if w.criticality && ik_failures[i] {
                w.w2 * w.p_tc / divisors[1]
            } else {
                0.0
            };
            let per = if w.prediction_error {
                w.w3 * prediction_errors[i] / divisors[2]
            } else {
                0.0
            };
            let p = ies + tc + per;
            if p.is_finite() && p >= 0.0 {
                Ok(p)
            } else {
                Err(Error::BadPriority { index: i, value: p })
            }
        })
        .collect()
}

/// The start of up to `count` windows of `length` consecutive transitions
/// with the highest summed priority, chosen greedily without overlap, best
/// first, with their summed priorities. An episode shorter than `length`
/// gives no window; ties go to the earlier window.
pub fn best_windows(priorities: &[f64], length: usize, count: usize) -> Vec<(usize, f64)> {
    best_windows_with_ties(priorities, length, count, None)
}

/// [`best_windows`], equal scores ordered by `derive_seed(tie_seed,
/// [start])` when `tie_seed` is given (a deterministic shuffle: the same
/// episode always keeps the same windows) instead of by start.
pub fn best_windows_with_ties(
    priorities: &[f64],
    length: usize,
    count: usize,
    tie_seed: Option<u64>,
) -> Vec<(usize, f64)> {
    let n = priorities.len();
    if length == 0 || n < length || count == 0 {
        return Vec::new();
    }
    let mut prefix = Vec::with_capacity(n + 1);
    prefix.push(0.0);
    for p in priorities {
        prefix.push(prefix[prefix.len() - 1] + p);
    }
    let mut candidates: Vec<(usize, f64)> = (0..=n - length)
        .map(|s| (s, prefix[s + length] - prefix[s]))
        .collect();
    let tie =
        |start: usize| tie_seed.map_or(start as u64, |t| mm_core::derive_seed(t, &[start as u64]));
    candidates.sort_by(|a, b| {
        b.1.total_cmp(&a.1)
            .then(tie(a.0).cmp(&tie(b.0)))
            .then(a.0.cmp(&b.0))
    });
    let mut taken = vec![false; n];
    let mut out = Vec::with_capacity(count);
    for (s, score) in candidates {
        if taken[s..s + length].iter().any(|&t| t) {
            continue;
        }
        taken[s..s + length].fill(true);
        out.push((s, score));
        if out.len() == count {
            break;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn weights() -> AesWeights {
        AesWeights {
            w1: 1.0,
            w2: 2.0,
            w3: 0.5,
            p_tc: 3.0,
            informative: true,
            criticality: true,
            prediction_error: true,
        }
    }

    #[test]
    fn equation_6_term_by_term_and_its_switches() {
        let lof = [0.8, 1.5, 1.0, 3.0];
        let ik = [false, false, true, false];
        let per = [0.0, 0.2, 0.0, 1.0];
        let p = total_priorities(&weights(), &lof, &ik, &per).unwrap_or_else(|e| panic!("{e}"));
        let expected = [0.0, 0.5 + 0.1, 6.0, 2.0 + 0.5];
        for (a, b) in p.iter().zip(expected) {
            assert!((a - b).abs() < 1e-6, "{p:?}");
        }
        let no_tc = AesWeights {
            criticality: false,
            ..weights()
        };
        assert_eq!(
            total_priorities(&no_tc, &lof, &ik, &per).unwrap_or_default()[2],
            0.0
        );
        let no_ies = AesWeights {
            informative: false,
            ..weights()
        };
        assert!(
            (total_priorities(&no_ies, &lof, &ik, &per).unwrap_or_default()[3] - 0.5).abs() < 1e-9
        );
        let no_per = AesWeights {
            prediction_error: false,
            ..weights()
        };
        assert!(
            (total_priorities(&no_per, &lof, &ik, &per).unwrap_or_default()[1] - 0.5).abs() < 1e-6
        );
    }

    #[test]
    fn bad_inputs_are_errors() {
        let w = weights();
        assert!(matches!(
            total_priorities(&w, &[1.0], &[], &[0.0]),
            Err(Error::Shape { .. })
        ));
        assert!(matches!(
            total_priorities(&w, &[1.0], &[false], &[f64::NAN]),
            Err(Error::BadPriority { .. })
        ));
        let negative = AesWeights { w2: -1.0, ..w };
        assert!(matches!(
            total_priorities(&negative, &[1.0], &[false], &[0.0]),
            Err(Error::BadPriority { .. })
        ));
    }

    #[test]
    fn windows_are_the_best_without_overlap() {
        //            0    1    2    3    4    5    6    7    8    9
        let p = [0.0, 5.0, 5.0, 0.0, 0.0, 1.0, 0.0, 0.0, 4.0, 4.0];
        let w = best_windows(&p, 3, 3);
        // Best: [0..3) or [1..4) score 10 -> earlier start wins at a tie.
        assert_eq!(w[0], (0, 10.0));
        // Next best not overlapping [0, 3): [7..10) = 8, then [3..6) or [4..7) = 1.
        assert_eq!(w[1], (7, 8.0));
        assert_eq!(w[2], (3, 1.0));
        assert!(best_windows(&p, 11, 1).is_empty());
        // Greedy: the best 5-window [1, 6) leaves no room for another.
        assert_eq!(best_windows(&p, 5, 10), vec![(1, 11.0)]);
    }
}
