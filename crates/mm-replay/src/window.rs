//! World-model windows: batches of fixed-length stretches of episodes, drawn
//! from the kept AES windows in proportion to their priority (or uniformly
//! from every position when AES is off), and the prediction-error feedback
//! that updates those priorities.

use rand::{Rng, RngExt as _};

use crate::aes::total_priorities_scaled;
use crate::store::{Store, WindowConfig};
use crate::{Error, Result};

/// Which stretch of which episode a batch row holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WindowRef {
    /// The episode's id (as returned by [`Store::add`]).
    pub episode: u64,
    /// Its first transition.
    pub start: usize,
    /// Its transitions (the window length, or fewer for a short episode).
    pub len: usize,
    /// Its slot in the AES tree (`None` for a uniform window).
    pub(crate) slot: Option<usize>,
}

/// A batch of `batch` windows of `length` transitions, row-major with the
/// batch first and time second. A window of `len < length` transitions (a
/// short episode) is padded with zeros and masked by `valid`.
///
/// - `maps` `[batch, length + 1, words]` bit-packed and `states` `[batch,
///   length + 1, state_dim]`: observations `o_start ..= o_start+length`;
/// - `actions` `[batch, length, action_dim]`, `rewards`, `terminals` (1.0
///   where the transition ended its episode in a terminal state) and
///   `valid` (1.0 for a real transition) `[batch, length]`;
/// - `first` `[batch]`: 1.0 where the window starts at its episode's start;
/// - `weights` `[batch]`: importance weights of prioritized sampling
///   (`(N P(i))^-beta / max`, all 1.0 for uniform windows).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WindowBatch {
    /// Windows in the batch.
    pub batch: usize,
    /// Transitions per window.
    pub length: usize,
    /// Words per packed map.
    pub words: usize,
    /// Cells per map.
    pub map_cells: usize,
    /// Observation maps, packed.
    pub maps: Vec<u64>,
    /// Observation states.
    pub states: Vec<f32>,
    /// Actions.
    pub actions: Vec<f32>,
    /// Rewards.
    pub rewards: Vec<f32>,
    /// 1.0 for a terminal transition.
    pub terminals: Vec<f32>,
    /// 1.0 for a real (not padded) transition.
    pub valid: Vec<f32>,
    /// 1.0 where the window starts its episode.
    pub first: Vec<f32>,
    /// Importance weights.
    pub weights: Vec<f32>,
    /// Where each row comes from.
    pub windows: Vec<WindowRef>,
}

impl WindowBatch {
    /// Writes the packed maps as `[batch, length + 1, map_cells]` 0.0 / 1.0
    /// values into `out` (resized).
    pub fn unpack_maps(&self, out: &mut Vec<f32>) {
        crate::store::unpack_maps(&self.maps, self.words, self.map_cells, out);
    }
}

impl Store {
    /// Fills `out` with `batch` windows: with AES, kept windows drawn in
    /// proportion to their priority (stratified: one draw in each of `batch`
    /// equal slices of the total mass, as in prioritized replay), with
    /// importance weights; without, uniformly (with replacement) over every
    /// window position of every held episode. With AES and a
    /// [`crate::AesConfig::transition_mass`], each kept window's mass is
    /// its priority times the transitions it stands for and its weight
    /// `(P_target / P)^beta` with `P_target` its share of the held
    /// transitions. With a
    /// [`crate::AesConfig::uniform_share`], that share of the rows (the
    /// batch's last) is drawn uniformly, weight 1, and the others by
    /// priority, stratified over their own count and weighted against
    /// their own largest. Errors: windows not configured, an empty store.
    pub fn sample_windows(
        &self,
        batch: usize,
        rng: &mut impl Rng,
        out: &mut WindowBatch,
    ) -> Result<()> {
        let Some(WindowConfig { length, aes }) = self.config.windows else {
            return Err(Error::BadConfig(
                "windows are not configured for this store".into(),
            ));
        };
        if self.is_empty() {
            return Err(Error::Empty);
        }
        out.windows.clear();
        out.weights.clear();
        let uniform_rows = aes.map_or(batch, |a| a.uniform_rows(batch));
        if let Some(aes) = aes {
            let prioritized = batch - uniform_rows;
            if prioritized > 0 {
                let total = self.tree.total();
                let last = total.next_down();
                let mut largest = 0.0f64;
                for b in 0..prioritized {
                    let u: f64 = rng.random();
                    let mass = ((b as f64 + u) * total / prioritized as f64).min(last);
                    let slot = self.tree.find(mass)?;
                    let Some((episode, start, len)) = self.slots[slot] else {
                        // A free slot has priority 0 and cannot be found.
                        return Err(Error::Empty);
                    };
                    let value = self.tree.get(slot);
                    let w = if aes.transition_mass {
                        // Toward every held transition equally: the
                        // target draws this window with probability
                        // mass / transitions, AES with value / total, and
                        // value / mass is the window's priority.
                        let ep = self.episode(episode).ok_or(Error::Empty)?;
                        let mass = aes.window_mass(ep.len, ep.kept_count());
                        (total * mass / (self.transitions as f64 * value)).powf(aes.beta)
                    } else {
                        (self.kept as f64 * (value / total)).powf(-aes.beta)
                    };
                    largest = largest.max(w);
                    out.weights.push(w as f32);
                    out.windows.push(WindowRef {
                        episode,
                        start,
                        len,
                        slot: Some(slot),
                    });
                }
                for w in &mut out.weights {
                    *w = (f64::from(*w) / largest) as f32;
                }
            }
        }
        for _ in 0..uniform_rows {
            let g = rng.random_range(0..self.window_positions);
            let e = self.window_starts.partition_point(|&s| s <= g) - 1;
            let ep = &self.episodes[e];
            out.windows.push(WindowRef {
                episode: ep.id,
                start: g - self.window_starts[e],
                len: ep.len.min(length),
                slot: None,
            });
            out.weights.push(1.0);
        }
        self.gather(length, out)
    }

    /// Copies the windows named in `out.windows` into the batch arrays.
    fn gather(&self, length: usize, out: &mut WindowBatch) -> Result<()> {
        let c = &self.config;
        let (w, sd, ad) = (self.words, c.state_dim, c.action_dim);
        let batch = out.windows.len();
        let steps = length + 1;
        out.batch = batch;
        out.length = length;
        out.words = w;
        out.map_cells = c.map_cells;
        // Every array is overwritten below (padding included).
        out.maps.resize(batch * steps * w, 0);
        out.states.resize(batch * steps * sd, 0.0);
        out.actions.resize(batch * length * ad, 0.0);
        out.rewards.resize(batch * length, 0.0);
        out.terminals.resize(batch * length, 0.0);
        out.valid.resize(batch * length, 0.0);
        out.first.resize(batch, 0.0);
        for (b, win) in out.windows.iter().enumerate() {
            let ep = self.episode(win.episode).ok_or(Error::Empty)?;
            let (s, l) = (win.start, win.len);
            let (o, t) = (b * steps, b * length);
            out.maps[o * w..(o + l + 1) * w].copy_from_slice(&ep.maps[s * w..(s + l + 1) * w]);
            out.maps[(o + l + 1) * w..(o + steps) * w].fill(0);
            out.states[o * sd..(o + l + 1) * sd]
                .copy_from_slice(&ep.states[s * sd..(s + l + 1) * sd]);
            out.states[(o + l + 1) * sd..(o + steps) * sd].fill(0.0);
            out.actions[t * ad..(t + l) * ad].copy_from_slice(&ep.actions[s * ad..(s + l) * ad]);
            out.actions[(t + l) * ad..(t + length) * ad].fill(0.0);
            out.rewards[t..t + l].copy_from_slice(&ep.rewards[s..s + l]);
            out.rewards[t + l..t + length].fill(0.0);
            out.valid[t..t + l].fill(1.0);
            out.valid[t + l..t + length].fill(0.0);
            out.terminals[t..t + length].fill(0.0);
            if ep.terminated && s + l == ep.len {
                out.terminals[t + l - 1] = 1.0;
            }
            out.first[b] = f32::from(u8::from(s == 0));
        }
        Ok(())
    }

    /// Reports the world model's latest loss on every transition of a
    /// sampled window batch (`errors` `[batch, length]`, padded steps
    /// ignored): each transition's `P_per` becomes its loss, new transitions
    /// later start at the largest loss reported, and each window's sampling
    /// priority is recomputed from equation 6. Windows evicted since the
    /// batch was drawn are skipped; without AES nothing changes. Refused,
    /// with nothing changed: a wrong number of values, a NaN, infinite or
    /// negative loss on a real transition.
    pub fn update_prediction_errors(&mut self, batch: &WindowBatch, errors: &[f32]) -> Result<()> {
        let expected = batch.windows.len() * batch.length;
        if errors.len() != expected {
            return Err(Error::BadErrors(format!(
                "{} values for a batch of {} windows of {} transitions",
                errors.len(),
                batch.windows.len(),
                batch.length
            )));
        }
        for (b, win) in batch.windows.iter().enumerate() {
            let row = &errors[b * batch.length..b * batch.length + win.len];
            if let Some((t, e)) = row
                .iter()
                .enumerate()
                .find(|(_, e)| !(e.is_finite() && **e >= 0.0))
            {
                return Err(Error::BadErrors(format!(
                    "window {b}, transition {t}: loss {e} is not a finite non-negative number"
                )));
            }
        }
        let Some(WindowConfig {
            aes: Some(aes),
            length,
        }) = self.config.windows
        else {
            return Ok(());
        };
        if batch.length != length {
            return Err(Error::BadErrors(format!(
                "the batch has windows of {} transitions, the store {length}",
                batch.length
            )));
        }
        let mut updates = Vec::new();
        for (b, win) in batch.windows.iter().enumerate() {
            let Some(slot) = win.slot else { continue };
            if self.slots.get(slot).copied().flatten() != Some((win.episode, win.start, win.len)) {
                continue; // evicted since the batch was drawn
            }
            let row = &errors[b * length..b * length + win.len];
            let mut max_error = self.max_error;
            if aes.weights.prediction_error {
                self.scales.observe(2, row.iter().map(|&e| f64::from(e)));
            }
            let divisors = self.divisors(&aes);
            let Some(ep) = self.episode_mut(win.episode) else {
                continue;
            };
            let mass = aes.window_mass(ep.len, ep.kept_count());
            let Some(state) = ep.aes.as_mut() else {
                continue;
            };
            let span = win.start..win.start + win.len;
            for (slot_error, &e) in state.errors[span.clone()].iter_mut().zip(row) {
                *slot_error = f64::from(e);
                max_error = max_error.max(f64::from(e));
            }
            // Every kept window holding a reported transition is rescored:
            // the drawn one, and with `every_position` the positions that
            // overlap it (kept windows are otherwise disjoint).
            updates.clear();
            for &(start, len, kept_slot) in &state.windows {
                if start >= span.end || start + len <= span.start {
                    continue;
                }
                let at = start..start + len;
                let p = total_priorities_scaled(
                    &aes.weights,
                    &state.lof[at.clone()],
                    &ep.ik_failures[at.clone()],
                    &state.errors[at],
                    divisors,
                )?;
                updates.push((kept_slot, aes.window_priority(p.iter().sum(), len) * mass));
            }
            self.max_error = max_error;
            for &(kept_slot, priority) in &updates {
                self.tree.set(kept_slot, priority)?;
            }
        }
        Ok(())
    }

    /// What one row drawn by [`Store::sample_windows`] covers, in
    /// expectation, computed exactly from the store's state (no draws, no
    /// generator): `None` when the store has no windows or holds nothing.
    pub fn window_coverage(&self) -> Option<WindowCoverage> {
        let WindowConfig { aes, .. } = self.config.windows?;
        let uniform = self.uniform_window_coverage()?;
        let Some(aes) = aes else {
            return Some(uniform);
        };
        let total = self.tree.total();
        let (mut ends, mut terminals, mut covered) = (0.0, 0.0, 0usize);
        let mut spans = Vec::new();
        for e in &self.episodes {
            // The transitions some kept window holds: the union of their
            // spans (they overlap with `every_position`).
            spans.clear();
            for &(start, len, slot) in e.aes.iter().flat_map(|a| &a.windows) {
                spans.push((start, start + len));
                if start + len == e.len {
                    let p = self.tree.get(slot) / total;
                    ends += p;
                    if e.terminated {
                        terminals += p;
                    }
                }
            }
            spans.sort_unstable();
            let mut reached = 0;
            for &(start, end) in &spans {
                covered += end.saturating_sub(start.max(reached));
                reached = reached.max(end);
            }
        }
        // The share the configuration names (a batch rounds it to rows);
        // with any uniform rows every held transition can be drawn.
        let share = aes.uniform_share;
        let mix = |uniform: f64, kept: f64| share * uniform + (1.0 - share) * kept;
        Some(WindowCoverage {
            transitions: if share > 0.0 {
                1.0
            } else {
                covered as f64 / self.transitions as f64
            },
            ends: mix(uniform.ends, ends),
            terminals: mix(uniform.terminals, terminals),
        })
    }

    /// [`Store::window_coverage`] of uniform windows over every position of
    /// the episodes held (the "w/o AES" sampler), whatever this store's
    /// sampler is: the same store's figures for comparison.
    pub fn uniform_window_coverage(&self) -> Option<WindowCoverage> {
        self.config.windows?;
        if self.is_empty() || self.window_positions == 0 {
            return None;
        }
        // Every episode has exactly one window position that holds its last
        // transition (a short episode has only that one).
        let positions = self.window_positions as f64;
        let terminated = self.episodes.iter().filter(|e| e.terminated).count();
        Some(WindowCoverage {
            transitions: 1.0,
            ends: self.episodes.len() as f64 / positions,
            terminals: terminated as f64 / positions,
        })
    }
}

/// What a world model's window draws cover ([`Store::window_coverage`]):
/// whether AES's kept windows let the model see every part of an episode,
/// in particular its end (the terminal transition and the last rewards).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WindowCoverage {
    /// Share of the held transitions that some drawable window holds (1
    /// for uniform windows; for AES, the kept windows' transitions).
    pub transitions: f64,
    /// Probability that a drawn row holds its episode's last transition.
    pub ends: f64,
    /// Probability that a drawn row holds a terminal transition (its
    /// episode terminated rather than being truncated).
    pub terminals: f64,
}

#[cfg(test)]
mod tests {
    use mm_core::{Episode, Observation, StepInfo};
    use rand::SeedableRng as _;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::StoreConfig;
    use crate::aes::{AesConfig, AesWeights};

    const CELLS: usize = 70;

    fn aes(informative: bool, criticality: bool, prediction_error: bool) -> AesConfig {
        AesConfig {
            weights: AesWeights {
                w1: 1.0,
                w2: 1.0,
                w3: 1.0,
                p_tc: 5.0,
                informative,
                criticality,
                prediction_error,
            },
            lof: crate::lof::LofSettings {
                lambda: 1.0,
                neighbours: 5,
                min_reach: 1.0,
                exclusion: 0,
            },
            keep_fraction: 0.25,
            alpha: 1.0,
            beta: 0.5,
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

    fn store(capacity: usize, length: usize, aes: Option<AesConfig>) -> Store {
        Store::new(StoreConfig {
            capacity,
            map_cells: CELLS,
            state_dim: 3,
            action_dim: 2,
            windows: Some(WindowConfig { length, aes }),
        })
        .unwrap_or_else(|e| panic!("{e}"))
    }

    /// Observation `t` of episode `tag`: map cell `t % 70` set, state
    /// `[tag, t, 1]`; action `[t, tag]`, reward `t`; IK failures at `ik`.
    fn episode(tag: f32, len: usize, terminated: bool, ik: &[usize]) -> Episode {
        let obs = |t: usize| {
            let mut map = vec![0.0; CELLS];
            map[t % CELLS] = 1.0;
            Observation {
                map,
                state: vec![tag, t as f32, 1.0],
            }
        };
        let mut e = Episode::start(obs(0));
        for t in 0..len {
            let info = StepInfo {
                ik_failure: ik.contains(&t),
                ..StepInfo::default()
            };
            e.push(vec![t as f32, tag], t as f32, obs(t + 1), info);
        }
        e.terminated = terminated;
        e
    }

    fn add(s: &mut Store, e: &Episode) -> u64 {
        s.add(e).unwrap_or_else(|e| panic!("{e}"))
    }

    fn sample(s: &Store, batch: usize, rng: &mut ChaCha8Rng) -> WindowBatch {
        let mut out = WindowBatch::default();
        s.sample_windows(batch, rng, &mut out)
            .unwrap_or_else(|e| panic!("{e}"));
        out
    }

    /// Share of `draws` rows drawn from `s` that hold their episode's last
    /// transition, and of those that hold a terminal one.
    fn drawn_ends(s: &Store, draws: usize) -> (f64, f64) {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let b = sample(s, draws, &mut rng);
        let (mut ends, mut terminals) = (0usize, 0usize);
        for (i, w) in b.windows.iter().enumerate() {
            let len = s.episode(w.episode).map_or(0, |e| e.len);
            ends += usize::from(w.start + w.len == len);
            let row = &b.terminals[i * b.length..(i + 1) * b.length];
            terminals += usize::from(row.contains(&1.0));
        }
        (ends as f64 / draws as f64, terminals as f64 / draws as f64)
    }

    #[test]
    fn coverage_is_what_the_draws_hold_and_keep_last_keeps_the_end() {
        let episodes = [
            episode(1.0, 20, true, &[2]),
            episode(2.0, 5, false, &[]),
            episode(3.0, 30, true, &[3, 4]),
        ];
        let fill = |aes: Option<AesConfig>| {
            let mut s = store(1000, 8, aes);
            for e in &episodes {
                add(&mut s, e);
            }
            s
        };
        // Uniform: 13 + 1 + 23 positions, one of each episode's at its end.
        let uniform = fill(None);
        let c = uniform
            .window_coverage()
            .unwrap_or_else(|| panic!("windows"));
        assert_eq!(c.transitions, 1.0);
        assert!((c.ends - 3.0 / 37.0).abs() < 1e-12, "{c:?}");
        assert!((c.terminals - 2.0 / 37.0).abs() < 1e-12, "{c:?}");
        // Each check against 20,000 draws: 5 standard errors is below 0.011.
        let close = |what: &str, exact: f64, drawn: f64| {
            assert!(
                (exact - drawn).abs() < 0.011,
                "{what}: {exact} exact, {drawn} drawn"
            );
        };
        let (e, t) = drawn_ends(&uniform, 20_000);
        close("uniform ends", c.ends, e);
        close("uniform terminals", c.terminals, t);
        // AES keeps one window of the 20- and of the 30-step episode, at
        // their IK failures near the start: only the short episode's end
        // is ever drawn, and no terminal.
        let best = fill(Some(aes(false, true, false)));
        let c = best.window_coverage().unwrap_or_else(|| panic!("windows"));
        assert_eq!(best.uniform_window_coverage(), uniform.window_coverage());
        assert!((c.transitions - 21.0 / 55.0).abs() < 1e-12, "{c:?}");
        assert!(c.ends > 0.0 && c.terminals == 0.0, "{c:?}");
        let (e, t) = drawn_ends(&best, 20_000);
        close("AES ends", c.ends, e);
        assert_eq!(t, 0.0);
        // With the last windows kept as well, every terminal end is drawn.
        let last = fill(Some(AesConfig {
            keep_last: true,
            ..aes(false, true, false)
        }));
        let ends: Vec<_> = last
            .episodes
            .iter()
            .map(|e| {
                let w = &e.aes.as_ref().unwrap_or_else(|| panic!("AES")).windows;
                (w.len(), w.iter().any(|&(s, l, _)| s + l == e.len))
            })
            .collect();
        // The 20-step episode: its best window before step 12 and the last;
        // the short one: its only window; the 30-step one: best and last.
        assert_eq!(ends, [(2, true), (1, true), (2, true)]);
        let c = last.window_coverage().unwrap_or_else(|| panic!("windows"));
        assert!((c.transitions - 37.0 / 55.0).abs() < 1e-12, "{c:?}");
        // Drawn by their priority: with only IK failures scored, the last
        // windows, which hold none, are at `eps` beside the failures' 5.
        assert!(c.terminals > 0.0 && c.terminals < c.ends, "{c:?}");
        let (e, t) = drawn_ends(&last, 20_000);
        close("keep_last ends", c.ends, e);
        close("keep_last terminals", c.terminals, t);
        // A uniform share mixes the two.
        let mixed = fill(Some(AesConfig {
            uniform_share: 0.5,
            ..aes(false, true, false)
        }));
        let c = mixed.window_coverage().unwrap_or_else(|| panic!("windows"));
        let (e, t) = drawn_ends(&mixed, 20_000);
        close("mixed ends", c.ends, e);
        close("mixed terminals", c.terminals, t);
        assert_eq!(c.transitions, 1.0);
        let none = store(1000, 8, None);
        assert_eq!(none.window_coverage(), None);
        assert_eq!(none.uniform_window_coverage(), None);
    }

    #[test]
    fn uniform_windows_are_consistent_and_cover_every_position() {
        let mut s = store(1000, 8, None);
        add(&mut s, &episode(1.0, 20, true, &[]));
        add(&mut s, &episode(2.0, 5, false, &[]));
        // Positions: 13 of the first episode, 1 (a short window) of the second.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let b = sample(&s, 2800, &mut rng);
        let mut counts = [0usize; 14];
        let mut maps = Vec::new();
        b.unpack_maps(&mut maps);
        for (i, w) in b.windows.iter().enumerate() {
            let tag = b.states[i * 9 * 3];
            assert_eq!(w.episode, if tag == 1.0 { 0 } else { 1 });
            assert_eq!(w.len, if tag == 1.0 { 8 } else { 5 });
            assert_eq!(b.first[i], f32::from(u8::from(w.start == 0)));
            for t in 0..8 {
                let real = t < w.len;
                assert_eq!(b.valid[i * 8 + t], f32::from(u8::from(real)));
                if real {
                    let step = (w.start + t) as f32;
                    assert_eq!(b.states[(i * 9 + t) * 3 + 1], step);
                    assert_eq!(b.actions[(i * 8 + t) * 2], step);
                    assert_eq!(b.rewards[i * 8 + t], step);
                    let cell = (w.start + t + 1) % CELLS;
                    assert_eq!(maps[(i * 9 + t + 1) * CELLS + cell], 1.0);
                    let terminal = tag == 1.0 && w.start + t + 1 == 20;
                    assert_eq!(b.terminals[i * 8 + t], f32::from(u8::from(terminal)));
                } else {
                    assert_eq!(b.actions[(i * 8 + t) * 2], 0.0);
                    assert_eq!(b.valid[i * 8 + t], 0.0);
                }
            }
            counts[if tag == 1.0 { w.start } else { 13 }] += 1;
            assert_eq!(b.weights[i], 1.0);
        }
        // 200 expected per position; 5 sigma is about 70.
        assert!(counts.iter().all(|&c| c.abs_diff(200) < 70), "{counts:?}");
    }

    #[test]
    fn ik_failures_decide_the_kept_window() {
        let mut s = store(10_000, 16, Some(aes(false, true, false)));
        add(&mut s, &episode(1.0, 64, false, &[40, 41, 42, 43, 44]));
        // keep_fraction 0.25 of 64 transitions in windows of 16: one window,
        // the first of those covering all five failures.
        assert_eq!(s.kept_windows(), 1);
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let b = sample(&s, 10, &mut rng);
        assert!(b.windows.iter().all(|w| w.start == 29 && w.len == 16));
        // Without the criticality term every window scores the same and
        // the earliest is kept.
        let mut off = store(10_000, 16, Some(aes(false, false, false)));
        add(&mut off, &episode(1.0, 64, false, &[40, 41, 42, 43, 44]));
        let b = sample(&off, 10, &mut rng);
        assert!(b.windows.iter().all(|w| w.start == 0));
    }

    #[test]
    fn a_uniform_share_draws_its_rows_over_every_position() {
        let failures = [40, 41, 42, 43, 44];
        let mixed = AesConfig {
            uniform_share: 0.5,
            ..aes(false, true, false)
        };
        let mut s = store(10_000, 16, Some(mixed));
        add(&mut s, &episode(1.0, 64, false, &failures));
        // One kept window (start 29, as above); the uniform half of every
        // batch covers all 49 positions, weight 1, and reports no error.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut starts = std::collections::BTreeSet::new();
        for _ in 0..200 {
            let b = sample(&s, 8, &mut rng);
            assert_eq!(b.windows.len(), 8);
            for (i, w) in b.windows.iter().enumerate() {
                if i < 4 {
                    assert_eq!((w.start, w.slot.is_some()), (29, true));
                } else {
                    assert!(w.slot.is_none());
                    assert_eq!(b.weights[i], 1.0);
                    starts.insert(w.start);
                }
            }
        }
        assert_eq!(starts.len(), 49);
        // A share of 1 draws exactly the windows AES off draws.
        let all = AesConfig {
            uniform_share: 1.0,
            ..aes(false, true, false)
        };
        let mut a = store(10_000, 16, Some(all));
        let mut u = store(10_000, 16, None);
        for (k, len) in [(1.0, 64), (2.0, 9), (3.0, 30)] {
            add(&mut a, &episode(k, len, false, &[]));
            add(&mut u, &episode(k, len, false, &[]));
        }
        let (mut ra, mut ru) = (ChaCha8Rng::seed_from_u64(4), ChaCha8Rng::seed_from_u64(4));
        assert_eq!(sample(&a, 50, &mut ra), sample(&u, 50, &mut ru));
        // Rounding: a share of 0.3 of 8 rows is 2 uniform rows.
        assert_eq!(
            AesConfig {
                uniform_share: 0.3,
                ..aes(true, true, true)
            }
            .uniform_rows(8),
            2
        );
    }

    #[test]
    fn transition_mass_samples_episodes_by_their_length() {
        // Two short episodes, one window each, equal priorities (no term
        // on): per window they are drawn equally often; weighted by their
        // transitions, the 24-step one three times as often as the 8-step
        // one: each held transition equally, which is the importance
        // weights' target, so both weigh 1.
        let massed = AesConfig {
            transition_mass: true,
            ..aes(false, false, false)
        };
        let draws = |config: AesConfig| {
            let mut s = store(10_000, 32, Some(config));
            add(&mut s, &episode(1.0, 8, false, &[]));
            add(&mut s, &episode(2.0, 24, false, &[]));
            assert_eq!(s.kept_windows(), 2);
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let b = sample(&s, 4000, &mut rng);
            let long = b.windows.iter().filter(|w| w.episode == 1).count();
            let weight = |id: u64| {
                let i = b.windows.iter().position(|w| w.episode == id);
                i.map_or(f32::NAN, |i| b.weights[i])
            };
            (long, weight(0), weight(1))
        };
        let (long, w_short, w_long) = draws(aes(false, false, false));
        assert!(long.abs_diff(2000) <= 1, "{long}");
        assert_eq!((w_short, w_long), (1.0, 1.0));
        let (long, w_short, w_long) = draws(massed);
        assert!(long.abs_diff(3000) <= 1, "{long}");
        assert_eq!((w_short, w_long), (1.0, 1.0));
        // An error report keeps the mass: with the short episode's window
        // at twice the long one's priority (errors 1.99 and 0.99, eps 0.01,
        // alpha 1) the masses are 8 x 2 against 24 x 1, drawn 2 : 3, and
        // the weights undo the priorities toward the transitions' shares
        // (1 : 3): (0.25 / 0.4)^beta against (0.75 / 0.6)^beta.
        let mut s = store(
            10_000,
            32,
            Some(AesConfig {
                transition_mass: true,
                ..aes(false, false, true)
            }),
        );
        add(&mut s, &episode(1.0, 8, false, &[]));
        add(&mut s, &episode(2.0, 24, false, &[]));
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let b = sample(&s, 64, &mut rng);
        let errors: Vec<f32> = b
            .windows
            .iter()
            .flat_map(|w| [if w.episode == 0 { 1.99 } else { 0.99 }; 32])
            .collect();
        s.update_prediction_errors(&b, &errors)
            .unwrap_or_else(|e| panic!("{e}"));
        let b = sample(&s, 5000, &mut rng);
        let short = b.windows.iter().filter(|w| w.episode == 0).count();
        assert!(short.abs_diff(2000) <= 1, "{short}");
        for (w, &weight) in b.windows.iter().zip(&b.weights) {
            let expected = if w.episode == 0 { 0.5f32.sqrt() } else { 1.0 };
            assert!((weight - expected).abs() < 1e-5, "{weight}");
        }
    }

    #[test]
    fn every_position_is_kept_drawn_by_priority_and_rescored_where_it_overlaps() {
        let every = AesConfig {
            every_position: true,
            ..aes(false, true, true)
        };
        // Capacity 30: the second 20-step episode evicts the first.
        let mut s = store(30, 8, Some(every));
        add(&mut s, &episode(1.0, 20, true, &[10]));
        // 13 positions, every transition and the end drawable.
        assert_eq!(s.kept_windows(), 13);
        let c = s.window_coverage().unwrap_or_else(|| panic!("windows"));
        assert_eq!(c.transitions, 1.0);
        // Each position's priority is its mean P_total (the IK failure's 5
        // on starts 3..=10, errors at 1 everywhere) + eps, to alpha = 1.
        let expected = |s: &Store, q: usize| {
            let ep = &s.episodes[0];
            let a = ep.aes.as_ref().unwrap_or_else(|| panic!("AES"));
            let sum: f64 = (q..q + 8)
                .map(|i| a.errors[i] + if ep.ik_failures[i] { 5.0 } else { 0.0 })
                .sum();
            sum / 8.0 + 0.01
        };
        let slot_of = |s: &Store, q: usize| {
            let a = s.episodes[0].aes.as_ref().unwrap_or_else(|| panic!("AES"));
            let (start, len, slot) = a.windows[q];
            assert_eq!((start, len), (q, 8));
            slot
        };
        let total: f64 = (0..13).map(|q| expected(&s, q)).sum();
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let b = sample(&s, 20_000, &mut rng);
        for q in 0..13 {
            assert!((s.tree.get(slot_of(&s, q)) - expected(&s, q)).abs() < 1e-12);
            let drawn = b.windows.iter().filter(|w| w.start == q).count() as f64 / 20_000.0;
            let p = expected(&s, q) / total;
            assert!(
                (drawn - p).abs() < 0.01,
                "position {q}: {drawn} drawn, {p} exact"
            );
        }
        // A zero loss reported on the window at 6 rescores the 13
        // positions it overlaps (starts 0..=12 overlap 6..14): all of them
        // here; the errors outside 6..14 stay at 1.
        let mut one = sample(&s, 1, &mut rng);
        let slot = slot_of(&s, 6);
        one.windows[0] = WindowRef {
            episode: 0,
            start: 6,
            len: 8,
            slot: Some(slot),
        };
        s.update_prediction_errors(&one, &[0.0; 8])
            .unwrap_or_else(|e| panic!("{e}"));
        for q in 0..13 {
            assert!((s.tree.get(slot_of(&s, q)) - expected(&s, q)).abs() < 1e-12);
        }
        assert!(s.tree.get(slot_of(&s, 0)) < 1.01 && s.tree.get(slot_of(&s, 12)) < 1.01);
        // A report on the window at 0 leaves the positions from 8 on alone.
        let before = s.tree.get(slot_of(&s, 8));
        one.windows[0].start = 0;
        one.windows[0].slot = Some(slot_of(&s, 0));
        s.update_prediction_errors(&one, &[2.0; 8])
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(s.tree.get(slot_of(&s, 8)), before);
        assert!((s.tree.get(slot_of(&s, 7)) - expected(&s, 7)).abs() < 1e-12);
        // Eviction frees the first episode's 13 positions for the second's.
        add(&mut s, &episode(2.0, 20, false, &[]));
        assert_eq!((s.episodes(), s.kept_windows()), (1, 13));
        assert!(
            (s.tree.total() - 13.0 * (2.0 + 0.01)).abs() < 1e-9,
            "{}",
            s.tree.total()
        );
    }

    #[test]
    fn the_lof_term_keeps_the_unusual_stretch() {
        // A robot standing still except for ten steps of motion: those
        // observations are the outliers and their window is kept.
        let mut s = store(10_000, 10, Some(aes(true, false, false)));
        let obs = |x: usize| {
            let mut map = vec![0.0; CELLS];
            map[x] = 1.0;
            map[x + 1] = 1.0;
            Observation {
                map,
                state: vec![1.0, x as f32, 1.0],
            }
        };
        let mut e = Episode::start(obs(0));
        for t in 0..60 {
            let x = if (30..40).contains(&t) {
                (t - 29) * 5
            } else {
                0
            };
            e.push(vec![0.0, 0.0], 0.0, obs(x), StepInfo::default());
        }
        add(&mut s, &e);
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let b = sample(&s, 4, &mut rng);
        // (The sharpest outliers are the first and last moving observations,
        // whose neighbours include the standing ones.)
        let w = b.windows[0];
        let overlap = (w.start + w.len).min(40).saturating_sub(w.start.max(30));
        assert!(overlap >= 5, "{w:?}");
    }

    #[test]
    fn reported_errors_move_the_sampling_priorities() {
        let mut s = store(10_000, 10, Some(aes(false, false, true)));
        let a = add(&mut s, &episode(1.0, 10, false, &[]));
        add(&mut s, &episode(2.0, 10, false, &[]));
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        // Both windows start at the initial error 1: equal priorities.
        let b = sample(&s, 2, &mut rng);
        assert!(b.weights.iter().all(|&w| (w - 1.0).abs() < 1e-6));
        // Report loss 3 on every transition of episode `a`, 0 on the other.
        let errors: Vec<f32> = b
            .windows
            .iter()
            .flat_map(|w| [if w.episode == a { 3.0 } else { 0.0 }; 10])
            .collect();
        s.update_prediction_errors(&b, &errors)
            .unwrap_or_else(|e| panic!("{e}"));
        // Priorities (3 + 0.01) and (0 + 0.01): `a` drawn 301 times as often.
        let b = sample(&s, 30_200, &mut rng);
        let from_a = b.windows.iter().filter(|w| w.episode == a).count();
        let expected = 30_200.0 * 3.01 / 3.02;
        assert!((from_a as f64 - expected).abs() < 5.0 * expected.sqrt().max(5.0));
        // Importance weights: the rare window gets weight 1, `a`
        // (0.01/3.01)^0.5 of it.
        let (wa, wb) = (
            b.weights[b.windows.iter().position(|w| w.episode == a).unwrap_or(0)],
            b.weights[b.windows.iter().position(|w| w.episode != a).unwrap_or(0)],
        );
        assert!((wb - 1.0).abs() < 1e-6 && (wa - (0.01f32 / 3.01).sqrt()).abs() < 1e-4);
        // A new episode starts at the largest reported error (3).
        let c = add(&mut s, &episode(3.0, 10, false, &[]));
        let b = sample(&s, 30_200, &mut rng);
        let from_c = b.windows.iter().filter(|w| w.episode == c).count();
        let from_a = b.windows.iter().filter(|w| w.episode == a).count();
        assert!(from_c.abs_diff(from_a) < 600, "{from_c} vs {from_a}");
    }

    #[test]
    fn bad_error_reports_are_refused_and_change_nothing() {
        let mut s = store(10_000, 10, Some(aes(false, false, true)));
        add(&mut s, &episode(1.0, 10, false, &[]));
        add(&mut s, &episode(2.0, 4, false, &[]));
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let b = sample(&s, 8, &mut rng);
        let before = s.tree.clone();
        let mut nan = vec![1.0f32; 80];
        let real = b.windows[0].len - 1;
        nan[real] = f32::NAN;
        let mut negative = vec![1.0f32; 80];
        negative[0] = -1.0;
        for bad in [vec![1.0; 79], nan, negative] {
            assert!(matches!(
                s.update_prediction_errors(&b, &bad),
                Err(Error::BadErrors(_))
            ));
        }
        assert_eq!(s.tree, before);
        // Padded steps of a short window are ignored, whatever they hold.
        let mut padded = vec![0.5f32; 80];
        for (i, w) in b.windows.iter().enumerate() {
            padded[i * 10 + w.len..(i + 1) * 10].fill(f32::NAN);
        }
        assert_eq!(s.update_prediction_errors(&b, &padded), Ok(()));
    }

    #[test]
    fn evicted_windows_are_never_drawn_and_their_reports_are_ignored() {
        let mut s = store(25, 5, Some(aes(false, false, true)));
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        add(&mut s, &episode(0.0, 10, false, &[]));
        let stale = sample(&s, 4, &mut rng);
        // 200 episodes through a store of 25 transitions: the tree grows
        // past its first 64 slots on the way only if slots leak.
        for tag in 1..200 {
            add(&mut s, &episode(tag as f32, 10, false, &[]));
        }
        assert_eq!((s.episodes(), s.kept_windows()), (2, 2));
        assert_eq!(s.tree.capacity(), 64);
        let b = sample(&s, 1000, &mut rng);
        assert!(b.windows.iter().all(|w| w.episode >= 198));
        let before = s.tree.clone();
        assert_eq!(s.update_prediction_errors(&stale, &[9.0; 20]), Ok(()));
        assert_eq!(s.tree, before);
    }

    #[test]
    fn the_window_tree_grows() {
        let mut s = store(100_000, 4, Some(aes(false, false, true)));
        for tag in 0..100 {
            add(&mut s, &episode(tag as f32, 8, false, &[]));
        }
        // Two windows per episode (0.25 * 8 / 4 rounds to... at least 1).
        let per = aes(false, false, true).kept_windows(8, 4);
        assert_eq!(s.kept_windows(), 100 * per);
        assert!(s.tree.capacity() >= 100 * per);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let b = sample(&s, 5000, &mut rng);
        let mut seen = std::collections::BTreeSet::new();
        seen.extend(b.windows.iter().map(|w| w.episode));
        assert_eq!(seen.len(), 100);
    }

    #[test]
    fn bad_settings_are_errors_naming_the_field() {
        let bad = |a: AesConfig| {
            Store::new(StoreConfig {
                capacity: 10,
                map_cells: CELLS,
                state_dim: 3,
                action_dim: 2,
                windows: Some(WindowConfig {
                    length: 4,
                    aes: Some(a),
                }),
            })
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default()
        };
        let ok = aes(true, true, true);
        assert!(bad(AesConfig { eps: 0.0, ..ok }).contains("eps"));
        assert!(bad(AesConfig { beta: 2.0, ..ok }).contains("beta"));
        assert!(
            bad(AesConfig {
                uniform_share: 1.5,
                ..ok
            })
            .contains("uniform_share")
        );
        assert!(
            bad(AesConfig {
                keep_fraction: 0.0,
                ..ok
            })
            .contains("keep_fraction")
        );
        let mut nan = ok;
        nan.lof.lambda = f32::NAN;
        assert!(bad(nan).contains("lambda"));
        let mut w = ok;
        w.weights.w3 = f64::INFINITY;
        assert!(bad(w).contains("w3"));
        let no_windows = Store::new(StoreConfig {
            capacity: 10,
            map_cells: CELLS,
            state_dim: 3,
            action_dim: 2,
            windows: None,
        })
        .unwrap_or_else(|e| panic!("{e}"));
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        assert!(matches!(
            no_windows.sample_windows(1, &mut rng, &mut WindowBatch::default()),
            Err(Error::BadConfig(_))
        ));
    }

    /// The sampling distribution over the kept windows, keyed by episode
    /// and start, of a store of `episodes` (one window each) after the
    /// world model reported `error(episode, t)` on every transition.
    fn window_distribution(
        config: AesConfig,
        episodes: &[Episode],
        error: impl Fn(usize, usize) -> f32,
    ) -> std::collections::HashMap<(u64, usize), f64> {
        let mut s = store(100_000, 10, Some(config));
        let ids: Vec<u64> = episodes.iter().map(|e| add(&mut s, e)).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let b = sample(&s, 400, &mut rng);
        let mut errors = Vec::with_capacity(b.windows.len() * 10);
        for w in &b.windows {
            let k = ids.iter().position(|&i| i == w.episode).unwrap_or(0);
            errors.extend((0..10).map(|t| {
                if t < w.len {
                    error(k, w.start + t)
                } else {
                    0.0
                }
            }));
        }
        s.update_prediction_errors(&b, &errors)
            .unwrap_or_else(|e| panic!("{e}"));
        let total: f64 = (0..s.slots.len()).map(|i| s.tree.get(i)).sum();
        (0..s.slots.len())
            .filter_map(|i| s.slots[i].map(|(e, st, _)| ((e, st), s.tree.get(i) / total)))
            .collect()
    }

    fn total_variation(
        a: &std::collections::HashMap<(u64, usize), f64>,
        b: &std::collections::HashMap<(u64, usize), f64>,
    ) -> f64 {
        let keys: std::collections::BTreeSet<_> = a.keys().chain(b.keys()).collect();
        0.5 * keys
            .into_iter()
            .map(|k| (a.get(k).unwrap_or(&0.0) - b.get(k).unwrap_or(&0.0)).abs())
            .sum::<f64>()
    }

    #[test]
    fn normalised_terms_each_change_what_is_sampled_where_raw_ones_are_swamped() {
        // Six one-window episodes: episode k has k IK failures and its own
        // outlying observation (a state jump at step 2k, for the LOF); the
        // world model's losses are in the hundreds, as its summed map loss
        // is (docs/RESULTS.md), and differ a little between episodes.
        let episodes: Vec<Episode> = (0..6)
            .map(|k| {
                let mut e = episode(k as f32, 10, false, &(0..k).collect::<Vec<_>>());
                e.observations[2 * (k % 5) + 1].state[1] += 40.0;
                e
            })
            .collect();
        let error = |k: usize, t: usize| 500.0 + 20.0 * k as f32 + t as f32;
        let with = |normalise: bool, ies: bool, tc: bool, per: bool| {
            let mut c = aes(ies, tc, per);
            c.normalise = normalise;
            window_distribution(c, &episodes, error)
        };
        for normalise in [false, true] {
            let all = with(normalise, true, true, true);
            let tv = [
                total_variation(&all, &with(normalise, false, true, true)),
                total_variation(&all, &with(normalise, true, false, true)),
                total_variation(&all, &with(normalise, true, true, false)),
            ];
            eprintln!(
                "normalise = {normalise}: total variation with p_ies, p_tc, p_per off: {tv:?}"
            );
            if normalise {
                for (term, d) in ["p_ies", "p_tc", "p_per"].iter().zip(tv) {
                    assert!(d > 0.05, "normalised: switching {term} off moves {d:.4}");
                }
            } else {
                // The raw sum: the losses swamp the LOF and IK terms.
                assert!(tv[0] < 0.01 && tv[1] < 0.01, "raw: {tv:?}");
                assert!(tv[2] > 0.05, "raw: {tv:?}");
            }
        }
    }

    #[test]
    fn spread_ties_keep_windows_away_from_the_start_and_deterministically() {
        // No term marks any stretch: every window scores the same.
        let mut c = aes(false, false, true);
        let starts = |c: AesConfig| {
            let mut s = store(100_000, 10, Some(c));
            for k in 0..20 {
                add(&mut s, &episode(k as f32, 40, false, &[]));
            }
            let mut v: Vec<usize> = s.slots.iter().flatten().map(|&(_, st, _)| st).collect();
            v.sort_unstable();
            v
        };
        let toward_start = starts(c);
        assert!(toward_start.iter().all(|&st| st == 0), "{toward_start:?}");
        c.spread_ties = true;
        let spread = starts(c);
        assert_eq!(spread, starts(c));
        assert!(
            spread.iter().filter(|&&st| st > 0).count() >= 10,
            "{spread:?}"
        );
    }
}
