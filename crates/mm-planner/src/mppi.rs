//! Model predictive path integral planning as TD-MPC2 does it (Hansen et
//! al. 2024; nicklashansen/tdmpc2 `tdmpc2/tdmpc2.py`, `_plan`), beside the
//! paper's CEM: for each environment, every step,
//! 1. `policy_samples` sequences from the policy prior rolled through the
//!    model are fixed candidates of every iteration;
//! 2. the Gaussian over `H`-step sequences starts at the previous step's
//!    final mean shifted by one step (zero for the last step and at an
//!    episode's first step) with spread `max_std`;
//! 3. `samples - policy_samples` sequences are drawn from it (clipped to
//!    `[-1, 1]`), every candidate scored by the model ([`SequenceValue`]);
//! 4. the `elites` best are weighted by `exp(temperature (v - max v))` and
//!    the mean and spread refitted to them (spread clamped to `[min_std,
//!    max_std]`); steps 3-4 repeat for `iterations`;
//! 5. one elite is drawn in proportion to its weight and its first action
//!    executed, with the final spread's noise added in training.
//!
//! A non-finite value counts as 0 (the reference's `nan_to_num(0)`), and a
//! non-finite final mean or action is reported ([`MppiOutcome::NotFinite`]),
//! leaving the action to the caller.

use rand::{Rng, RngExt as _};
use rand_distr::{Distribution as _, StandardNormal};
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// What MPPI asks of a model: values of action sequences from the state
/// the plan starts at, and sequences proposed by a policy.
pub trait SequenceValue {
    /// Writes the value of each of `count` sequences `actions` (`[horizon,
    /// count, action_dim]`, time first) into `out` (`count` values): the
    /// discounted predicted rewards plus the discounted value at the
    /// horizon.
    fn values(
        &mut self,
        actions: &[f32],
        horizon: usize,
        count: usize,
        out: &mut [f32],
    ) -> mm_core::Result<()>;

    /// Writes `count` sequences of the policy rolled through the model
    /// (`[horizon, count, action_dim]`) into `out`.
    fn policy_sequences(
        &mut self,
        horizon: usize,
        count: usize,
        out: &mut [f32],
    ) -> mm_core::Result<()>;
}

/// MPPI settings (defaults: the reference's `config.yaml`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MppiConfig {
    /// Planning horizon (reference 3).
    pub horizon: usize,
    /// Refits per step (6).
    pub iterations: usize,
    /// Candidates per iteration, the policy's included (512).
    pub samples: usize,
    /// Elites per refit (64).
    pub elites: usize,
    /// Candidates from the policy prior (24).
    pub policy_samples: usize,
    /// Inverse temperature of the elites' weights (0.5).
    pub temperature: f32,
    /// Bounds of the spread (0.05 and 2).
    pub min_std: f32,
    /// See `min_std`.
    pub max_std: f32,
}

impl Default for MppiConfig {
    fn default() -> Self {
        Self {
            horizon: 3,
            iterations: 6,
            samples: 512,
            elites: 64,
            policy_samples: 24,
            temperature: 0.5,
            min_std: 0.05,
            max_std: 2.0,
        }
    }
}

impl MppiConfig {
    /// Checks every setting, naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        if self.horizon == 0 || self.iterations == 0 {
            return bad("mppi: horizon and iterations must be at least 1".into());
        }
        if self.samples <= self.policy_samples {
            return bad(format!(
                "mppi: samples ({}) must exceed policy_samples ({})",
                self.samples, self.policy_samples
            ));
        }
        if self.elites == 0 || self.elites > self.samples {
            return bad(format!(
                "mppi: elites ({}) must lie in [1, samples = {}]",
                self.elites, self.samples
            ));
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return bad("mppi: temperature must be positive".into());
        }
        if !(self.min_std.is_finite() && self.min_std > 0.0 && self.max_std >= self.min_std) {
            return bad("mppi: need 0 < min_std <= max_std".into());
        }
        Ok(())
    }
}

/// How a plan ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MppiOutcome {
    /// The action is the plan's.
    Planned,
    /// The final mean or the action was not finite; the caller acts.
    NotFinite,
}

/// The planner's buffers (reused across calls).
#[derive(Debug, Clone)]
pub struct Mppi {
    config: MppiConfig,
    action_dim: usize,
    actions: Vec<f32>,
    values: Vec<f32>,
    mean: Vec<f32>,
    std: Vec<f32>,
    elite_idx: Vec<usize>,
    weights: Vec<f32>,
}

impl Mppi {
    /// A planner for actions of `action_dim` values.
    pub fn new(config: MppiConfig, action_dim: usize) -> Result<Self> {
        config.validate()?;
        if action_dim == 0 {
            return Err(Error::Config("mppi: action_dim must be positive".into()));
        }
        Ok(Self {
            config,
            action_dim,
            actions: Vec::new(),
            values: Vec::new(),
            mean: Vec::new(),
            std: Vec::new(),
            elite_idx: Vec::new(),
            weights: Vec::new(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &MppiConfig {
        &self.config
    }

    /// Plans one step. `warm` holds the previous step's final mean
    /// (`[horizon, action_dim]`; ignored when `first`, the episode's first
    /// step) and receives this step's; `out` receives the action. With
    /// `explore`, the final spread's noise is added to the action (clipped
    /// to `[-1, 1]`).
    pub fn plan<S: SequenceValue + ?Sized>(
        &mut self,
        model: &mut S,
        warm: &mut [f32],
        first: bool,
        explore: bool,
        rng: &mut impl Rng,
        out: &mut [f32],
    ) -> Result<MppiOutcome> {
        let c = self.config;
        let (h, n, ad, np) = (c.horizon, c.samples, self.action_dim, c.policy_samples);
        let shape = |what, expected, got: usize| {
            if expected == got {
                Ok(())
            } else {
                Err(Error::Shape {
                    what,
                    expected,
                    got,
                })
            }
        };
        shape("warm-start mean", h * ad, warm.len())?;
        shape("action", ad, out.len())?;
        self.actions.resize(h * n * ad, 0.0);
        self.values.resize(n, 0.0);
        if np > 0 {
            let mut pi = vec![0.0; h * np * ad];
            model.policy_sequences(h, np, &mut pi)?;
            for t in 0..h {
                let dst = (t * n) * ad;
                self.actions[dst..dst + np * ad]
                    .copy_from_slice(&pi[t * np * ad..(t + 1) * np * ad]);
            }
        }
        self.mean.clear();
        self.mean.resize(h * ad, 0.0);
        if !first {
            self.mean[..(h - 1) * ad].copy_from_slice(&warm[ad..]);
        }
        self.std.clear();
        self.std.resize(h * ad, c.max_std);
        let ne = c.elites;
        for _ in 0..c.iterations {
            for t in 0..h {
                for k in np..n {
                    for d in 0..ad {
                        let z: f32 = StandardNormal.sample(rng);
                        let (m, s) = (self.mean[t * ad + d], self.std[t * ad + d]);
                        self.actions[(t * n + k) * ad + d] = (m + s * z).clamp(-1.0, 1.0);
                    }
                }
            }
            model.values(&self.actions, h, n, &mut self.values)?;
            for v in &mut self.values {
                if !v.is_finite() {
                    *v = 0.0;
                }
            }
            crate::top_k(&self.values, ne, &mut self.elite_idx);
            let max = self
                .elite_idx
                .iter()
                .map(|&i| self.values[i])
                .fold(f32::NEG_INFINITY, f32::max);
            self.weights.clear();
            self.weights.extend(
                self.elite_idx
                    .iter()
                    .map(|&i| (c.temperature * (self.values[i] - max)).exp()),
            );
            let total: f32 = self.weights.iter().sum();
            for w in &mut self.weights {
                *w /= total;
            }
            for t in 0..h {
                for d in 0..ad {
                    let j = t * ad + d;
                    let at = |i: usize| self.actions[(t * n + i) * ad + d];
                    let m: f32 = self
                        .elite_idx
                        .iter()
                        .zip(&self.weights)
                        .map(|(&i, &w)| w * at(i))
                        .sum::<f32>();
                    let var: f32 = self
                        .elite_idx
                        .iter()
                        .zip(&self.weights)
                        .map(|(&i, &w)| w * (at(i) - m) * (at(i) - m))
                        .sum::<f32>();
                    self.mean[j] = m;
                    self.std[j] = var.sqrt().clamp(c.min_std, c.max_std);
                }
            }
        }
        // One elite in proportion to its weight (the reference's Gumbel-max
        // draw from the last iteration's scores).
        let u: f32 = rng.random();
        let mut acc = 0.0;
        let mut pick = self.elite_idx.last().copied().unwrap_or(0);
        for (&i, &w) in self.elite_idx.iter().zip(&self.weights) {
            acc += w;
            if u < acc {
                pick = i;
                break;
            }
        }
        for (d, o) in out.iter_mut().enumerate() {
            let mut a = self.actions[pick * ad + d];
            if explore {
                let z: f32 = StandardNormal.sample(rng);
                a += self.std[d] * z;
            }
            *o = a.clamp(-1.0, 1.0);
        }
        warm.copy_from_slice(&self.mean);
        let finite = self.mean.iter().all(|v| v.is_finite()) && out.iter().all(|v| v.is_finite());
        Ok(if finite {
            MppiOutcome::Planned
        } else {
            MppiOutcome::NotFinite
        })
    }
}

#[cfg(test)]
#[expect(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;
    use rand::SeedableRng as _;
    use rand_chacha::ChaCha8Rng;

    /// Values peaking at a known sequence: `-sum (a_t - target_t)^2`.
    struct Quadratic {
        target: Vec<f32>,
        ad: usize,
        policy: f32,
    }

    impl SequenceValue for Quadratic {
        fn values(
            &mut self,
            actions: &[f32],
            horizon: usize,
            count: usize,
            out: &mut [f32],
        ) -> mm_core::Result<()> {
            for (k, o) in out.iter_mut().enumerate().take(count) {
                let mut v = 0.0;
                for t in 0..horizon {
                    for d in 0..self.ad {
                        let a = actions[(t * count + k) * self.ad + d];
                        v -= (a - self.target[t * self.ad + d]).powi(2);
                    }
                }
                *o = v;
            }
            Ok(())
        }

        fn policy_sequences(
            &mut self,
            _horizon: usize,
            _count: usize,
            out: &mut [f32],
        ) -> mm_core::Result<()> {
            out.fill(self.policy);
            Ok(())
        }
    }

    #[test]
    fn finds_the_best_sequence_and_warm_starts_the_next_step() {
        let target = vec![0.5, -0.3, 0.2, 0.7, -0.6, 0.1];
        let mut model = Quadratic {
            target: target.clone(),
            ad: 2,
            policy: 0.0,
        };
        let mut mppi = Mppi::new(MppiConfig::default(), 2).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let (mut warm, mut a) = (vec![0.0; 6], [0.0f32; 2]);
        let o = mppi
            .plan(&mut model, &mut warm, true, false, &mut rng, &mut a)
            .unwrap();
        assert_eq!(o, MppiOutcome::Planned);
        for (m, t) in warm.iter().zip(&target) {
            assert!((m - t).abs() < 0.1, "{warm:?}");
        }
        assert!(
            (a[0] - 0.5).abs() < 0.15 && (a[1] + 0.3).abs() < 0.15,
            "{a:?}"
        );
        // Same seed, same plan.
        let mut rng2 = ChaCha8Rng::seed_from_u64(0);
        let (mut warm2, mut b) = (vec![0.0; 6], [0.0f32; 2]);
        mppi.plan(&mut model, &mut warm2, true, false, &mut rng2, &mut b)
            .unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn policy_sequences_are_candidates_and_bad_input_is_refused() {
        // The policy proposes the optimum exactly: it wins at once.
        let mut model = Quadratic {
            target: vec![0.25; 3],
            ad: 1,
            policy: 0.25,
        };
        let config = MppiConfig {
            iterations: 1,
            samples: 30,
            elites: 1,
            policy_samples: 2,
            ..MppiConfig::default()
        };
        let mut mppi = Mppi::new(config, 1).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (mut warm, mut a) = (vec![0.0; 3], [0.0f32]);
        mppi.plan(&mut model, &mut warm, true, false, &mut rng, &mut a)
            .unwrap();
        assert_eq!(a[0], 0.25);
        assert!(
            mppi.plan(&mut model, &mut [0.0; 2], true, false, &mut rng, &mut a)
                .is_err()
        );
        for bad in [
            MppiConfig {
                samples: 24,
                ..MppiConfig::default()
            },
            MppiConfig {
                elites: 0,
                ..MppiConfig::default()
            },
            MppiConfig {
                min_std: 3.0,
                ..MppiConfig::default()
            },
        ] {
            assert!(Mppi::new(bad, 1).is_err(), "{bad:?}");
        }
    }
}
