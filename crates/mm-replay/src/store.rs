//! The experience store: whole episodes in order, maps bit-packed, bounded
//! by a number of transitions (oldest episodes evicted first), and uniform
//! transition batches in the contiguous layout the networks consume.

use std::collections::VecDeque;

use mm_core::Episode;
use rand::{Rng, RngExt as _};

use crate::aes::{AesConfig, TermScales, best_windows_with_ties, total_priorities_scaled};
use crate::lof::{LofSettings, Observations, is_binary, local_outlier_factor_obs, pack_map};
use crate::{Error, Result, SumTree};

/// Sizes of what the store holds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StoreConfig {
    /// Transitions kept at most; whole episodes are evicted, oldest first.
    pub capacity: usize,
    /// Cells of an occupancy map (`map_side^2`); values must be 0 or 1.
    pub map_cells: usize,
    /// Values of a state vector.
    pub state_dim: usize,
    /// Values of an action.
    pub action_dim: usize,
    /// World-model windows: their length and how they are chosen (`None`:
    /// the store serves transitions only).
    pub windows: Option<WindowConfig>,
}

/// The fixed-length windows a world model trains on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WindowConfig {
    /// Transitions per window (an episode shorter than this gives one
    /// shorter window, padded and masked in the batch).
    pub length: usize,
    /// Adaptive Experience Selection; `None` draws windows uniformly from
    /// every position of every held episode (the paper's "w/o AES").
    pub aes: Option<AesConfig>,
}

/// One stored episode: `len + 1` observations, `len` steps.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Stored {
    pub(crate) len: usize,
    /// `(len + 1) * words` words.
    pub(crate) maps: Vec<u64>,
    /// `(len + 1) * state_dim` values.
    pub(crate) states: Vec<f32>,
    /// `len * action_dim` values.
    pub(crate) actions: Vec<f32>,
    pub(crate) rewards: Vec<f32>,
    pub(crate) ik_failures: Vec<bool>,
    /// Control periods per step (`len` values, 1 unless actions were held:
    /// [`mm_core::StepInfo::periods`]).
    pub(crate) periods: Vec<u32>,
    /// The last step was terminal (not truncated).
    pub(crate) terminated: bool,
    /// Id of the episode (0 for the first ever added).
    pub(crate) id: u64,
    /// AES state of the episode (when AES is on).
    pub(crate) aes: Option<EpisodeAes>,
}

impl Stored {
    /// Kept AES windows of the episode (0 when AES is off).
    pub(crate) fn kept_count(&self) -> usize {
        self.aes.as_ref().map_or(0, |a| a.windows.len())
    }
}

/// What AES keeps per episode.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct EpisodeAes {
    /// LOF of the observation each transition leads to (`len` values).
    pub(crate) lof: Vec<f32>,
    /// Latest world-model loss per transition (`len` values).
    pub(crate) errors: Vec<f64>,
    /// The kept windows: `(start, len, slot in the window tree)`.
    pub(crate) windows: Vec<(usize, usize, usize)>,
}

/// A batch of transitions, each array row-major with the batch first:
/// `maps` / `next_maps` `[batch, words]` bit-packed (see
/// [`crate::lof::pack_map`]; [`TransitionBatch::unpack_maps`] writes them as
/// `[batch, map_cells]` 0.0 / 1.0 for a network), `states` / `next_states`
/// `[batch, state_dim]`, `actions` `[batch, action_dim]`, `rewards` and
/// `terminals` (1.0 where the transition ended the episode with a terminal
/// state: do not bootstrap) `[batch]`.
///
/// The maps stay packed until a network takes them: 32 times less memory
/// traffic in sampling, and a GPU backend can upload the bits and unpack on
/// the device.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TransitionBatch {
    /// Observation maps, packed.
    pub maps: Vec<u64>,
    /// Observation states.
    pub states: Vec<f32>,
    /// Actions.
    pub actions: Vec<f32>,
    /// Rewards.
    pub rewards: Vec<f32>,
    /// Next observation maps, packed.
    pub next_maps: Vec<u64>,
    /// Next observation states.
    pub next_states: Vec<f32>,
    /// 1.0 when the task ended (terminated) within the transition's steps:
    /// nothing to bootstrap from; else 0.0.
    pub terminals: Vec<f32>,
    /// Steps `k` from the observation to the next one (1 for one-step
    /// transitions; up to `n` for n-step ones, fewer at an episode's end):
    /// the target bootstraps with `gamma^k`.
    pub horizons: Vec<f32>,
    /// Words per packed map.
    pub words: usize,
    /// Cells per map.
    pub map_cells: usize,
}

impl TransitionBatch {
    /// Transitions in the batch.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether the batch is empty.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Writes `packed` maps of this batch (`maps` or `next_maps`) as
    /// `[batch, map_cells]` 0.0 / 1.0 values into `out` (resized).
    pub fn unpack_maps(&self, packed: &[u64], out: &mut Vec<f32>) {
        unpack_maps(packed, self.words, self.map_cells, out);
    }
}

/// Writes consecutive packed maps (`words` words each) as `cells` 0.0 / 1.0
/// values each into `out` (resized to `maps * cells`). On x86-64 the loop is
/// also compiled for AVX-512 and AVX2 and the best copy the CPU supports
/// runs (same results).
pub fn unpack_maps(packed: &[u64], words: usize, cells: usize, out: &mut Vec<f32>) {
    let n = packed.len().checked_div(words).unwrap_or(0);
    out.resize(n * cells, 0.0);
    if n == 0 {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        #[target_feature(enable = "avx2,avx512f")]
        fn avx512(packed: &[u64], words: usize, cells: usize, out: &mut [f32]) {
            unpack_loop(packed, words, cells, out);
        }
        #[target_feature(enable = "avx2")]
        fn avx2(packed: &[u64], words: usize, cells: usize, out: &mut [f32]) {
            unpack_loop(packed, words, cells, out);
        }
        if has!("avx512f") && has!("avx2") {
            #[expect(
                unsafe_code,
                reason = "the CPU features the function needs were detected just above"
            )]
            // SAFETY: the features are available on this CPU (checked above).
            unsafe {
                avx512(packed, words, cells, out);
            }
            return;
        }
        if has!("avx2") {
            #[expect(
                unsafe_code,
                reason = "the CPU features the function needs were detected just above"
            )]
            // SAFETY: the feature is available on this CPU (checked above).
            unsafe {
                avx2(packed, words, cells, out);
            }
            return;
        }
    }
    unpack_loop(packed, words, cells, out);
}

#[inline(always)]
fn unpack_loop(packed: &[u64], words: usize, cells: usize, out: &mut [f32]) {
    for (m, o) in packed.chunks_exact(words).zip(out.chunks_exact_mut(cells)) {
        unpack_map(m, o);
    }
}

/// A kept window before it enters the tree: `(start, len, summed P_total)`.
type ScoredWindow = (usize, usize, f64);

/// The shared experience store.
#[derive(Debug, Clone)]
pub struct Store {
    pub(crate) config: StoreConfig,
    pub(crate) words: usize,
    pub(crate) episodes: VecDeque<Stored>,
    /// Transitions held.
    pub(crate) transitions: usize,
    /// `starts[i]`: transitions before episode `i` (for uniform sampling).
    pub(crate) starts: Vec<usize>,
    /// `window_starts[i]`: window positions before episode `i` (for uniform
    /// windows; an episode has `max(1, len - length + 1)`).
    pub(crate) window_starts: Vec<usize>,
    /// Window positions held.
    pub(crate) window_positions: usize,
    pub(crate) next_id: u64,
    /// The kept windows' priorities (AES).
    pub(crate) tree: SumTree,
    /// `slots[s]`: the kept window in tree slot `s`: `(episode id, start,
    /// len)`, or `None` for a free slot.
    pub(crate) slots: Vec<Option<(u64, usize, usize)>>,
    pub(crate) free: Vec<usize>,
    /// Kept windows held.
    pub(crate) kept: usize,
    /// The largest prediction error reported so far (or the initial one).
    pub(crate) max_error: f64,
    /// Running means of equation 6's raw terms (kept whether or not
    /// [`AesConfig::normalise`] divides by them).
    pub(crate) scales: TermScales,
}

impl Store {
    /// An empty store (maps may have 0 cells: state-only observations).
    /// Errors: a zero capacity or action size, a zero window
    /// length, an AES setting out of range ([`AesConfig::validate`]).
    pub fn new(config: StoreConfig) -> Result<Self> {
        if config.capacity == 0 || config.action_dim == 0 {
            return Err(Error::BadConfig(format!(
                "store sizes must be positive, got {config:?}"
            )));
        }
        let mut max_error = 0.0;
        if let Some(w) = &config.windows {
            if w.length == 0 {
                return Err(Error::BadConfig("windows.length = 0".into()));
            }
            if let Some(aes) = &w.aes {
                aes.validate()?;
                max_error = aes.initial_error;
            }
        }
        Ok(Self {
            config,
            words: config.map_cells.div_ceil(64),
            episodes: VecDeque::new(),
            transitions: 0,
            starts: Vec::new(),
            window_starts: Vec::new(),
            window_positions: 0,
            next_id: 0,
            tree: SumTree::new(64),
            slots: vec![None; 64],
            free: (0..64).rev().collect(),
            kept: 0,
            max_error,
            scales: TermScales::default(),
        })
    }

    /// The sizes the store was made with.
    pub fn config(&self) -> &StoreConfig {
        &self.config
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.transitions
    }

    /// Whether no transition is held.
    pub fn is_empty(&self) -> bool {
        self.transitions == 0
    }

    /// Episodes held.
    pub fn episodes(&self) -> usize {
        self.episodes.len()
    }

    /// Kept (AES) windows held; 0 when AES is off.
    pub fn kept_windows(&self) -> usize {
        self.kept
    }

    /// Adds a finished episode (at least one step), scores it with AES when
    /// AES is on, and evicts the oldest episodes while more than `capacity`
    /// transitions are held (the new one is always kept, even if longer
    /// than the capacity). Returns its id.
    /// Refused, with the store unchanged: inconsistent lengths, a map of the
    /// wrong size or with a value other than 0 and 1, a state or action of
    /// the wrong size, any non-finite value.
    pub fn add(&mut self, episode: &Episode) -> Result<u64> {
        let mut stored = self.pack(episode)?;
        let windows = self.config.windows;
        if let Some(WindowConfig {
            length,
            aes: Some(aes),
        }) = windows
        {
            let lof = self.lof_of(&stored, &aes)?;
            self.scales
                .observe_episode(&aes.weights, &lof, &stored.ik_failures);
            let scored = self.choose_windows(&stored, &aes, &lof, length)?;
            let mut kept = Vec::with_capacity(scored.len());
            let mass = aes.window_mass(stored.len, scored.len());
            for (start, len, score) in scored {
                let slot = self.take_slot();
                self.tree
                    .set(slot, aes.window_priority(score, len) * mass)?;
                self.slots[slot] = Some((stored.id, start, len));
                self.kept += 1;
                kept.push((start, len, slot));
            }
            stored.aes = Some(EpisodeAes {
                lof,
                errors: vec![self.max_error; stored.len],
                windows: kept,
            });
        }
        self.transitions += stored.len;
        self.episodes.push_back(stored);
        while self.transitions > self.config.capacity && self.episodes.len() > 1 {
            if let Some(old) = self.episodes.pop_front() {
                self.transitions -= old.len;
                for &(_, _, slot) in old.aes.iter().flat_map(|a| &a.windows) {
                    self.tree.set(slot, 0.0)?;
                    self.slots[slot] = None;
                    self.free.push(slot);
                    self.kept -= 1;
                }
            }
        }
        self.reindex();
        let id = self.next_id;
        self.next_id += 1;
        Ok(id)
    }

    /// Recomputes the sampling offsets of the held episodes.
    pub(crate) fn reindex(&mut self) {
        let length = self.config.windows.map_or(1, |w| w.length);
        self.starts.clear();
        self.window_starts.clear();
        let (mut at, mut positions) = (0, 0);
        for e in &self.episodes {
            self.starts.push(at);
            self.window_starts.push(positions);
            at += e.len;
            positions += e.len.saturating_sub(length) + 1;
        }
        self.transitions = at;
        self.window_positions = positions;
    }

    /// The LOF of the observation each transition of a packed episode leads
    /// to (ones when the informative term is off).
    fn lof_of(&self, stored: &Stored, aes: &AesConfig) -> Result<Vec<f32>> {
        let n = stored.len + 1;
        if !aes.weights.informative {
            return Ok(vec![1.0; stored.len]);
        }
        let obs = Observations {
            maps: &stored.maps,
            words: self.words,
            states: &stored.states,
            dim: self.config.state_dim,
        };
        let settings = LofSettings {
            neighbours: aes.lof.neighbours.min(n - 1),
            ..aes.lof
        };
        let mut all = local_outlier_factor_obs(&obs, &settings)?;
        all.remove(0);
        Ok(all)
    }

    /// The divisors of equation 6's terms: the running means when AES
    /// normalises, ones otherwise.
    pub(crate) fn divisors(&self, aes: &AesConfig) -> [f64; 3] {
        if aes.normalise {
            self.scales.divisors()
        } else {
            [1.0; 3]
        }
    }

    /// The kept windows `(start, len, summed P_total)` of a packed episode,
    /// its prediction errors all at the current maximum.
    fn choose_windows(
        &self,
        stored: &Stored,
        aes: &AesConfig,
        lof: &[f32],
        length: usize,
    ) -> Result<Vec<ScoredWindow>> {
        let errors = vec![self.max_error; stored.len];
        let p = total_priorities_scaled(
            &aes.weights,
            lof,
            &stored.ik_failures,
            &errors,
            self.divisors(aes),
        )?;
        let ties = aes
            .spread_ties
            .then(|| mm_core::derive_seed(stored.id, &[0x7e5]));
        let n = stored.len;
        if n < length {
            return Ok(vec![(0, n, p.iter().sum())]);
        }
        if aes.every_position {
            return Ok((0..=n - length)
                .map(|s| (s, length, p[s..s + length].iter().sum()))
                .collect());
        }
        let count = aes.kept_windows(n, length);
        // With `keep_last` the best windows come from the transitions
        // before the last window, which is kept beside them.
        let before = if aes.keep_last { n - length } else { n };
        let mut kept: Vec<ScoredWindow> = best_windows_with_ties(&p[..before], length, count, ties)
            .into_iter()
            .map(|(s, score)| (s, length, score))
            .collect();
        if aes.keep_last {
            kept.push((n - length, length, p[n - length..].iter().sum()));
        }
        Ok(kept)
    }

    /// A free slot of the window tree, growing the tree when none is left.
    fn take_slot(&mut self) -> usize {
        if let Some(s) = self.free.pop() {
            return s;
        }
        let old = self.tree.capacity();
        let mut tree = SumTree::new(2 * old);
        for i in 0..old {
            // Copies priorities that were accepted once: cannot fail.
            let _ = tree.set(i, self.tree.get(i));
        }
        self.tree = tree;
        self.slots.resize(2 * old, None);
        self.free.extend((old + 1..2 * old).rev());
        old
    }

    /// The held episode with this id, if not evicted.
    pub(crate) fn episode(&self, id: u64) -> Option<&Stored> {
        let first = self.episodes.front()?.id;
        let i = usize::try_from(id.checked_sub(first)?).ok()?;
        self.episodes.get(i)
    }

    pub(crate) fn episode_mut(&mut self, id: u64) -> Option<&mut Stored> {
        let first = self.episodes.front()?.id;
        let i = usize::try_from(id.checked_sub(first)?).ok()?;
        self.episodes.get_mut(i)
    }

    fn pack(&self, episode: &Episode) -> Result<Stored> {
        let bad = |why: String| Err(Error::BadEpisode(why));
        episode
            .validate()
            .map_err(|e| Error::BadEpisode(e.to_string()))?;
        let c = &self.config;
        let len = episode.len();
        if len == 0 {
            return bad("an episode needs at least one step".into());
        }
        let mut maps = vec![0u64; (len + 1) * self.words];
        let mut states = Vec::with_capacity((len + 1) * c.state_dim);
        for (t, o) in episode.observations.iter().enumerate() {
            if o.map.len() != c.map_cells {
                return bad(format!(
                    "observation {t}: map has {} cells, expected {}",
                    o.map.len(),
                    c.map_cells
                ));
            }
            if !is_binary(&o.map)
                && let Some(v) = o.map.iter().find(|&&v| v != 0.0 && v != 1.0)
            {
                return bad(format!(
                    "observation {t}: map value {v} is not 0 or 1 (maps are stored as bits)"
                ));
            }
            if o.state.len() != c.state_dim {
                return bad(format!(
                    "observation {t}: state has {} values, expected {}",
                    o.state.len(),
                    c.state_dim
                ));
            }
            if let Some(v) = o.state.iter().find(|v| !v.is_finite()) {
                return bad(format!("observation {t}: state value {v} is not finite"));
            }
            pack_map(&o.map, &mut maps[t * self.words..(t + 1) * self.words]);
            states.extend_from_slice(&o.state);
        }
        let mut actions = Vec::with_capacity(len * c.action_dim);
        for (t, a) in episode.actions.iter().enumerate() {
            if a.len() != c.action_dim || a.iter().any(|v| !v.is_finite()) {
                return bad(format!(
                    "action {t}: {a:?} is not {} finite values",
                    c.action_dim
                ));
            }
            actions.extend_from_slice(a);
        }
        if let Some((t, r)) = episode
            .rewards
            .iter()
            .enumerate()
            .find(|(_, r)| !r.is_finite())
        {
            return bad(format!("reward {t}: {r} is not finite"));
        }
        if let Some(t) = episode.infos.iter().position(|i| i.periods == 0) {
            return bad(format!("step {t} covers 0 control periods (at least 1)"));
        }
        Ok(Stored {
            len,
            maps,
            states,
            actions,
            rewards: episode.rewards.clone(),
            ik_failures: episode.infos.iter().map(|i| i.ik_failure).collect(),
            periods: episode.infos.iter().map(|i| i.periods).collect(),
            terminated: episode.terminated,
            id: self.next_id,
            aes: None,
        })
    }

    /// Fills `out` with `batch` transitions drawn uniformly (with
    /// replacement) from all held transitions. The buffers in `out` are
    /// reused.
    pub fn sample_transitions(
        &self,
        batch: usize,
        rng: &mut impl Rng,
        out: &mut TransitionBatch,
    ) -> Result<()> {
        self.sample_n_step(batch, NStep::ONE, rng, out, false)
    }

    /// Draws `batch` positions uniformly (with replacement) from all held
    /// transitions and writes each as an n-step transition: the
    /// observation at `t`, its action, the discounted sum `sum_{i<k}
    /// gamma^i r_{t+i}` of the `k = min(n, len - t)` rewards that follow,
    /// and the observation at `t + k` (`horizons` holds `k`, `terminals` 1
    /// when the episode terminated at `t + k`). Steps whose action was held
    /// for several control periods count each period: `i` and `k` are then
    /// sums of the steps' periods. With `append`, the
    /// transitions are added after those already in `out` (two stores'
    /// samples in one batch); otherwise `out` is overwritten, its buffers
    /// reused.
    pub fn sample_n_step(
        &self,
        batch: usize,
        n_step: NStep,
        rng: &mut impl Rng,
        out: &mut TransitionBatch,
        append: bool,
    ) -> Result<()> {
        if self.transitions == 0 {
            return Err(Error::Empty);
        }
        if n_step.n == 0 || !(n_step.gamma.is_finite() && (0.0..=1.0).contains(&n_step.gamma)) {
            return Err(Error::BadConfig(format!(
                "n-step returns need n >= 1 and gamma in [0, 1], got n = {} and gamma = {}",
                n_step.n, n_step.gamma
            )));
        }
        let c = &self.config;
        let (w, sd, ad) = (self.words, c.state_dim, c.action_dim);
        let start = if append {
            if !out.is_empty() && (out.words != w || out.map_cells != c.map_cells) {
                return Err(Error::BadConfig(format!(
                    "cannot append transitions of {} map cells to a batch of {}",
                    c.map_cells, out.map_cells
                )));
            }
            out.len()
        } else {
            0
        };
        out.words = w;
        out.map_cells = c.map_cells;
        let total = start + batch;
        // Every new entry is overwritten below; resizing only allocates.
        out.maps.resize(total * w, 0);
        out.next_maps.resize(total * w, 0);
        out.states.resize(total * sd, 0.0);
        out.next_states.resize(total * sd, 0.0);
        out.actions.resize(total * ad, 0.0);
        out.rewards.resize(total, 0.0);
        out.terminals.resize(total, 0.0);
        out.horizons.resize(total, 0.0);
        for b in start..total {
            let g = rng.random_range(0..self.transitions);
            let e = self.starts.partition_point(|&s| s <= g) - 1;
            let ep = &self.episodes[e];
            let t = g - self.starts[e];
            let k = n_step.n.min(ep.len - t);
            let u = t + k;
            out.maps[b * w..(b + 1) * w].copy_from_slice(&ep.maps[t * w..(t + 1) * w]);
            out.next_maps[b * w..(b + 1) * w].copy_from_slice(&ep.maps[u * w..(u + 1) * w]);
            out.states[b * sd..(b + 1) * sd].copy_from_slice(&ep.states[t * sd..(t + 1) * sd]);
            out.next_states[b * sd..(b + 1) * sd].copy_from_slice(&ep.states[u * sd..(u + 1) * sd]);
            out.actions[b * ad..(b + 1) * ad].copy_from_slice(&ep.actions[t * ad..(t + 1) * ad]);
            let mut ret = 0.0f32;
            let mut discount = 1.0f32;
            let mut periods = 0u32;
            for (r, &p) in ep.rewards[t..u].iter().zip(&ep.periods[t..u]) {
                let p = if n_step.per_period { p } else { 1 };
                ret += discount * r;
                // A held action's step spans `p` periods of discount
                // (`powi(1)` is `gamma` exactly).
                discount *= n_step.gamma.powi(p as i32);
                periods += p;
            }
            out.rewards[b] = ret;
            out.terminals[b] = f32::from(u8::from(ep.terminated && u == ep.len));
            out.horizons[b] = periods as f32;
        }
        Ok(())
    }
}

/// How many rewards a sampled transition sums before it bootstraps, and
/// their discount.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NStep {
    /// Rewards summed (1: the one-step transition).
    pub n: usize,
    /// Their discount.
    pub gamma: f32,
    /// Whether a step that held its action for `k` control periods counts
    /// `k` of discount and horizon ([`mm_core::StepInfo::periods`];
    /// N^2M^2's `gamma ** frame_skip`), or one.
    pub per_period: bool,
}

impl NStep {
    /// One-step transitions.
    pub const ONE: NStep = NStep {
        n: 1,
        gamma: 1.0,
        per_period: true,
    };
}

/// Writes the bits of a packed map as 0.0 / 1.0 values (bit `i` of word
/// `w` -> cell `64 w + i`), 64 cells per word with no branch, which the
/// compiler vectorises.
#[inline(always)]
pub(crate) fn unpack_map(words: &[u64], out: &mut [f32]) {
    for (cells, &w) in out.chunks_mut(64).zip(words) {
        if let Ok(cells) = <&mut [f32; 64]>::try_from(&mut *cells) {
            // A fixed length the compiler unrolls and vectorises.
            for (i, c) in cells.iter_mut().enumerate() {
                *c = ((w >> i) & 1) as u32 as f32;
            }
        } else {
            for (i, c) in cells.iter_mut().enumerate() {
                *c = ((w >> i) & 1) as u32 as f32;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use mm_core::{Observation, StepInfo};
    use rand::SeedableRng as _;

    use super::*;

    fn config(capacity: usize) -> StoreConfig {
        StoreConfig {
            capacity,
            map_cells: 70,
            state_dim: 3,
            action_dim: 2,
            windows: None,
        }
    }

    /// An episode whose observation `t` encodes `(tag, t)`: map cell
    /// `t % 70` set, state `[tag, t, 0]`; action `[t, -t]`, reward `t`.
    fn episode(tag: f32, len: usize, terminated: bool) -> Episode {
        let obs = |t: usize| {
            let mut map = vec![0.0; 70];
            map[t % 70] = 1.0;
            Observation {
                map,
                state: vec![tag, t as f32, 0.0],
            }
        };
        let mut e = Episode::start(obs(0));
        for t in 0..len {
            let info = StepInfo {
                ik_failure: t % 3 == 0,
                ..StepInfo::default()
            };
            e.push(vec![t as f32, -(t as f32)], t as f32, obs(t + 1), info);
        }
        e.terminated = terminated;
        e
    }

    #[test]
    fn unpacking_inverts_packing() {
        for cells in [1usize, 7, 8, 63, 64, 65, 900] {
            let map: Vec<f32> = (0..cells)
                .map(|c| f32::from(u8::from((c * 7 + c / 3) % 5 < 2)))
                .collect();
            let mut words = vec![0u64; cells.div_ceil(64)];
            pack_map(&map, &mut words);
            let mut back = vec![-1.0; cells];
            unpack_map(&words, &mut back);
            assert_eq!(back, map, "{cells} cells");
        }
    }

    #[test]
    fn evicts_whole_episodes_oldest_first() {
        let mut s = Store::new(config(25)).unwrap_or_else(|e| panic!("{e}"));
        for tag in 0..4 {
            s.add(&episode(tag as f32, 10, false))
                .unwrap_or_else(|e| panic!("{e}"));
        }
        assert_eq!((s.len(), s.episodes()), (20, 2));
        assert_eq!(s.episodes[0].states[0], 2.0);
        // One episode longer than the capacity is still kept alone.
        s.add(&episode(9.0, 40, true))
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((s.len(), s.episodes()), (40, 1));
    }

    #[test]
    fn samples_are_consistent_transitions() {
        let mut s = Store::new(config(1000)).unwrap_or_else(|e| panic!("{e}"));
        s.add(&episode(1.0, 7, true))
            .unwrap_or_else(|e| panic!("{e}"));
        s.add(&episode(2.0, 12, false))
            .unwrap_or_else(|e| panic!("{e}"));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut b = TransitionBatch::default();
        s.sample_transitions(500, &mut rng, &mut b)
            .unwrap_or_else(|e| panic!("{e}"));
        let mut terminal_seen = false;
        let (mut maps, mut next_maps) = (Vec::new(), Vec::new());
        b.unpack_maps(&b.maps, &mut maps);
        b.unpack_maps(&b.next_maps, &mut next_maps);
        for i in 0..500 {
            let (tag, t) = (b.states[i * 3], b.states[i * 3 + 1]);
            assert_eq!(b.next_states[i * 3], tag);
            assert_eq!(b.next_states[i * 3 + 1], t + 1.0);
            assert_eq!(b.actions[i * 2], t);
            assert_eq!(b.rewards[i], t);
            let tu = t as usize;
            assert_eq!(maps[i * 70..(i + 1) * 70].iter().sum::<f32>(), 1.0);
            assert_eq!(maps[i * 70 + tu % 70], 1.0);
            assert_eq!(next_maps[i * 70 + (tu + 1) % 70], 1.0);
            let terminal = tag == 1.0 && tu == 6;
            assert_eq!(b.terminals[i], f32::from(u8::from(terminal)));
            terminal_seen |= terminal;
        }
        assert!(terminal_seen);
        assert!(b.horizons.iter().all(|&h| h == 1.0));
    }

    #[test]
    fn n_step_samples_sum_discounted_rewards_and_stop_at_the_episode_end() {
        let mut s = Store::new(config(1000)).unwrap_or_else(|e| panic!("{e}"));
        s.add(&episode(1.0, 7, true))
            .unwrap_or_else(|e| panic!("{e}"));
        s.add(&episode(2.0, 12, false))
            .unwrap_or_else(|e| panic!("{e}"));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let mut b = TransitionBatch::default();
        let n_step = NStep {
            n: 3,
            gamma: 0.5,
            per_period: true,
        };
        s.sample_n_step(400, n_step, &mut rng, &mut b, false)
            .unwrap_or_else(|e| panic!("{e}"));
        let mut short_seen = [false; 2];
        for i in 0..400 {
            let (tag, t) = (b.states[i * 3], b.states[i * 3 + 1] as usize);
            let len = if tag == 1.0 { 7 } else { 12 };
            let k = 3.min(len - t);
            assert_eq!(b.horizons[i], k as f32);
            assert_eq!(b.next_states[i * 3 + 1], (t + k) as f32);
            // Rewards are t, t + 1, ...: sum_i 0.5^i (t + i).
            let want: f32 = (0..k).map(|j| 0.5f32.powi(j as i32) * (t + j) as f32).sum();
            assert!(
                (b.rewards[i] - want).abs() < 1e-6,
                "{} vs {want}",
                b.rewards[i]
            );
            // Terminal only where the terminated episode ends.
            let terminal = tag == 1.0 && t + k == 7;
            assert_eq!(b.terminals[i], f32::from(u8::from(terminal)));
            if k < 3 {
                short_seen[usize::from(tag == 2.0)] = true;
            }
        }
        assert_eq!(short_seen, [true, true], "both episode ends were sampled");
        // Appending a second store's samples keeps the first ones.
        let first = b.clone();
        s.sample_n_step(100, NStep::ONE, &mut rng, &mut b, true)
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(b.len(), 500);
        assert_eq!(b.states[..1200], first.states[..]);
        assert_eq!(b.maps[..400 * b.words], first.maps[..]);
        assert!(b.horizons[400..].iter().all(|&h| h == 1.0));
        let bad = NStep {
            n: 0,
            gamma: 0.5,
            per_period: true,
        };
        assert!(s.sample_n_step(1, bad, &mut rng, &mut b, false).is_err());
    }

    #[test]
    fn held_actions_discount_and_bootstrap_over_their_periods() {
        // Step t holds its action for 1 + (t % 3) periods: 1, 2, 3, 1, 2, ...
        let periods = |t: usize| 1 + (t % 3) as u32;
        let mut e = episode(1.0, 9, false);
        for (t, info) in e.infos.iter_mut().enumerate() {
            info.periods = periods(t);
        }
        let mut s = Store::new(config(1000)).unwrap_or_else(|e| panic!("{e}"));
        s.add(&e).unwrap_or_else(|e| panic!("{e}"));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut b = TransitionBatch::default();
        let gamma = 0.5f32;
        let n_step = NStep {
            n: 2,
            gamma,
            per_period: true,
        };
        s.sample_n_step(200, n_step, &mut rng, &mut b, false)
            .unwrap_or_else(|e| panic!("{e}"));
        for i in 0..200 {
            let t = b.states[i * 3 + 1] as usize;
            let k = 2.min(9 - t);
            // Reward r_t = t, the next one discounted over step t's periods.
            let mut want = t as f32;
            let mut horizon = periods(t);
            if k == 2 {
                want += gamma.powi(periods(t) as i32) * (t + 1) as f32;
                horizon += periods(t + 1);
            }
            assert_eq!(b.horizons[i], horizon as f32, "step {t}");
            assert!(
                (b.rewards[i] - want).abs() < 1e-6,
                "step {t}: {} vs {want}",
                b.rewards[i]
            );
        }
        // Counted per step instead: the one-period transitions of old.
        let per_step = NStep {
            per_period: false,
            ..n_step
        };
        s.sample_n_step(50, per_step, &mut rng, &mut b, false)
            .unwrap_or_else(|e| panic!("{e}"));
        for i in 0..50 {
            let t = b.states[i * 3 + 1] as usize;
            assert_eq!(b.horizons[i], 2.min(9 - t) as f32);
        }
        // The periods survive a save and a load.
        let mut state = mm_core::State::new();
        mm_core::Resumable::save_state(&s, "s", &mut state).unwrap_or_else(|e| panic!("{e}"));
        let mut back = Store::new(config(1000)).unwrap_or_else(|e| panic!("{e}"));
        mm_core::Resumable::load_state(&mut back, "s", &state).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back.episodes[0].periods, s.episodes[0].periods);
        // A step of no period is refused.
        e.infos[4].periods = 0;
        let err = s.add(&e).expect_err("0 periods");
        assert!(err.to_string().contains("0 control periods"), "{err}");
    }

    #[test]
    fn bad_episodes_are_refused_and_change_nothing() {
        let mut s = Store::new(config(100)).unwrap_or_else(|e| panic!("{e}"));
        s.add(&episode(1.0, 5, false))
            .unwrap_or_else(|e| panic!("{e}"));
        let mut grey = episode(2.0, 5, false);
        grey.observations[2].map[0] = 0.5;
        let mut nan = episode(2.0, 5, false);
        nan.actions[1][0] = f32::NAN;
        let mut short = episode(2.0, 5, false);
        short.observations[3].state.pop();
        let mut ragged = episode(2.0, 5, false);
        ragged.rewards.pop();
        for bad in [grey, nan, short, ragged, episode(2.0, 0, false)] {
            assert!(matches!(s.add(&bad), Err(Error::BadEpisode(_))));
        }
        assert_eq!((s.len(), s.episodes()), (5, 1));
        let empty = Store::new(config(10)).unwrap_or_else(|e| panic!("{e}"));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        assert_eq!(
            empty.sample_transitions(1, &mut rng, &mut TransitionBatch::default()),
            Err(Error::Empty)
        );
    }
}
