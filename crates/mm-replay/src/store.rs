//! The experience store: whole episodes in order, maps bit-packed, bounded
//! by a number of transitions (oldest episodes evicted first), and uniform
//! transition batches in the contiguous layout the networks consume.

use std::collections::VecDeque;

use mm_core::Episode;
use rand::{Rng, RngExt as _};

use crate::lof::pack_map;
use crate::{Error, Result};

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
    /// The last step was terminal (not truncated).
    pub(crate) terminated: bool,
    /// Id of the episode (0 for the first ever added).
    pub(crate) id: u64,
}

/// A batch of transitions, each array row-major with the batch first:
/// `maps` / `next_maps` `[batch, map_cells]` (0.0 or 1.0), `states` /
/// `next_states` `[batch, state_dim]`, `actions` `[batch, action_dim]`,
/// `rewards` and `terminals` (1.0 where the transition ended the episode
/// with a terminal state: do not bootstrap) `[batch]`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TransitionBatch {
    /// Observation maps.
    pub maps: Vec<f32>,
    /// Observation states.
    pub states: Vec<f32>,
    /// Actions.
    pub actions: Vec<f32>,
    /// Rewards.
    pub rewards: Vec<f32>,
    /// Next observation maps.
    pub next_maps: Vec<f32>,
    /// Next observation states.
    pub next_states: Vec<f32>,
    /// 1.0 for a terminal transition, else 0.0.
    pub terminals: Vec<f32>,
    /// The batch's packed maps while sampling (reused between calls).
    packed: Vec<u64>,
}

/// The shared experience store.
#[derive(Debug, Clone)]
pub struct Store {
    config: StoreConfig,
    words: usize,
    episodes: VecDeque<Stored>,
    /// Transitions held.
    transitions: usize,
    /// `starts[i]`: transitions before episode `i` (for uniform sampling).
    starts: Vec<usize>,
    next_id: u64,
}

impl Store {
    /// An empty store; a zero capacity or size is an error.
    pub fn new(config: StoreConfig) -> Result<Self> {
        if config.capacity == 0 || config.map_cells == 0 || config.action_dim == 0 {
            return Err(Error::BadEpisode(format!(
                "store sizes must be positive, got {config:?}"
            )));
        }
        Ok(Self {
            config,
            words: config.map_cells.div_ceil(64),
            episodes: VecDeque::new(),
            transitions: 0,
            starts: Vec::new(),
            next_id: 0,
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

    /// Adds a finished episode (at least one step), evicting the oldest
    /// episodes while more than `capacity` transitions are held (the new one
    /// is always kept, even if longer than the capacity). Returns its id.
    /// Refused, with the store unchanged: inconsistent lengths, a map of the
    /// wrong size or with a value other than 0 and 1, a state or action of
    /// the wrong size, any non-finite value.
    pub fn add(&mut self, episode: &Episode) -> Result<u64> {
        let stored = self.pack(episode)?;
        self.transitions += stored.len;
        self.episodes.push_back(stored);
        while self.transitions > self.config.capacity && self.episodes.len() > 1 {
            if let Some(old) = self.episodes.pop_front() {
                self.transitions -= old.len;
            }
        }
        self.starts.clear();
        let mut at = 0;
        for e in &self.episodes {
            self.starts.push(at);
            at += e.len;
        }
        let id = self.next_id;
        self.next_id += 1;
        Ok(id)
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
            if let Some(v) = o.map.iter().find(|&&v| v != 0.0 && v != 1.0) {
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
        Ok(Stored {
            len,
            maps,
            states,
            actions,
            rewards: episode.rewards.clone(),
            ik_failures: episode.infos.iter().map(|i| i.ik_failure).collect(),
            terminated: episode.terminated,
            id: self.next_id,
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
        if self.transitions == 0 {
            return Err(Error::Empty);
        }
        let c = &self.config;
        let (w, sd, ad, cells) = (self.words, c.state_dim, c.action_dim, c.map_cells);
        // Every array is overwritten below; resizing only allocates.
        out.maps.resize(batch * cells, 0.0);
        out.next_maps.resize(batch * cells, 0.0);
        out.states.resize(batch * sd, 0.0);
        out.next_states.resize(batch * sd, 0.0);
        out.actions.resize(batch * ad, 0.0);
        out.rewards.resize(batch, 0.0);
        out.terminals.resize(batch, 0.0);
        // Two passes: first the small gathers (and the packed maps into one
        // contiguous scratch), whose independent cache misses the CPU
        // overlaps; then the bit unpacking, from cache.
        let packed = &mut out.packed;
        packed.resize(batch * 2 * w, 0);
        for b in 0..batch {
            let g = rng.random_range(0..self.transitions);
            let e = self.starts.partition_point(|&s| s <= g) - 1;
            let ep = &self.episodes[e];
            let t = g - self.starts[e];
            packed[b * 2 * w..(b + 1) * 2 * w].copy_from_slice(&ep.maps[t * w..(t + 2) * w]);
            out.states[b * sd..(b + 1) * sd].copy_from_slice(&ep.states[t * sd..(t + 1) * sd]);
            out.next_states[b * sd..(b + 1) * sd]
                .copy_from_slice(&ep.states[(t + 1) * sd..(t + 2) * sd]);
            out.actions[b * ad..(b + 1) * ad].copy_from_slice(&ep.actions[t * ad..(t + 1) * ad]);
            out.rewards[b] = ep.rewards[t];
            out.terminals[b] = f32::from(u8::from(ep.terminated && t + 1 == ep.len));
        }
        for b in 0..batch {
            let p = &out.packed[b * 2 * w..(b + 1) * 2 * w];
            unpack_map(&p[..w], &mut out.maps[b * cells..(b + 1) * cells]);
            unpack_map(&p[w..], &mut out.next_maps[b * cells..(b + 1) * cells]);
        }
        Ok(())
    }
}

/// The eight cells of every byte value, as 0.0 / 1.0 (bit `i` -> cell `i`).
const BYTE_CELLS: [[f32; 8]; 256] = {
    let mut t = [[0.0f32; 8]; 256];
    let mut v = 0;
    while v < 256 {
        let mut i = 0;
        while i < 8 {
            t[v][i] = ((v >> i) & 1) as f32;
            i += 1;
        }
        v += 1;
    }
    t
};

/// Writes the bits of a packed map as 0.0 / 1.0 values, eight cells per
/// table lookup.
pub(crate) fn unpack_map(words: &[u64], out: &mut [f32]) {
    let mut chunks = out.chunks_exact_mut(8);
    let mut bytes = words.iter().flat_map(|w| w.to_le_bytes());
    for (chunk, byte) in chunks.by_ref().zip(bytes.by_ref()) {
        chunk.copy_from_slice(&BYTE_CELLS[usize::from(byte)]);
    }
    let rest = chunks.into_remainder();
    if let Some(byte) = bytes.next() {
        let n = rest.len();
        rest.copy_from_slice(&BYTE_CELLS[usize::from(byte)][..n]);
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
        for i in 0..500 {
            let (tag, t) = (b.states[i * 3], b.states[i * 3 + 1]);
            assert_eq!(b.next_states[i * 3], tag);
            assert_eq!(b.next_states[i * 3 + 1], t + 1.0);
            assert_eq!(b.actions[i * 2], t);
            assert_eq!(b.rewards[i], t);
            let tu = t as usize;
            assert_eq!(b.maps[i * 70..(i + 1) * 70].iter().sum::<f32>(), 1.0);
            assert_eq!(b.maps[i * 70 + tu % 70], 1.0);
            assert_eq!(b.next_maps[i * 70 + (tu + 1) % 70], 1.0);
            let terminal = tag == 1.0 && tu == 6;
            assert_eq!(b.terminals[i], f32::from(u8::from(terminal)));
            terminal_seen |= terminal;
        }
        assert!(terminal_seen);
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
