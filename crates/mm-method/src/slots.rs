//! What the agents that filter a belief per environment slot share: the
//! checks of a batch of slots and the stream of episodes not in use.

use mm_rssm::{Belief, Filtered};

/// The per-slot state of one stream of episodes (training or evaluation):
/// beliefs, episode starts and the last executed actions.
#[derive(Debug, Clone)]
pub(crate) struct Stream {
    pub(crate) belief: Belief,
    pub(crate) starting: Vec<bool>,
    pub(crate) prev: Vec<f32>,
}

impl Stream {
    /// A stream like `wm`'s, with no previous actions.
    pub(crate) fn like(wm: &Filtered, action_dim: usize) -> Self {
        Self {
            belief: wm.belief.clone(),
            starting: wm.starting.clone(),
            prev: vec![0.0; wm.belief.len * action_dim],
        }
    }

    /// Swaps this stream with the one in use (`wm`'s beliefs and `prev`).
    pub(crate) fn swap(&mut self, wm: &mut Filtered, prev: &mut Vec<f32>) {
        std::mem::swap(&mut wm.belief, &mut self.belief);
        std::mem::swap(&mut wm.starting, &mut self.starting);
        std::mem::swap(prev, &mut self.prev);
    }
}

/// Writes both streams under `prefix`: the one in use (`wm`'s beliefs
/// and episode starts, `prev`), the stashed one, and whether the
/// evaluation stream is the one in use.
pub(crate) fn save_streams(
    prefix: &str,
    state: &mut mm_core::State,
    wm: &Filtered,
    prev: &[f32],
    stash: &Stream,
    evaluating: bool,
) {
    use mm_core::state::{Array, key};
    wm.belief.save_state(&key(prefix, "belief"), state);
    state.put_bools(key(prefix, "starting"), &wm.starting);
    state.put(key(prefix, "prev"), Array::F32(prev.to_vec()));
    stash.belief.save_state(&key(prefix, "stash.belief"), state);
    state.put_bools(key(prefix, "stash.starting"), &stash.starting);
    state.put(key(prefix, "stash.prev"), Array::F32(stash.prev.clone()));
    state.put_bools(key(prefix, "evaluating"), &[evaluating]);
}

/// Reads what [`save_streams`] wrote under `prefix` into `wm`, `prev`
/// and `stash` (each checked against the slots); returns whether the
/// evaluation stream is the one in use.
pub(crate) fn load_streams(
    prefix: &str,
    state: &mm_core::State,
    wm: &mut Filtered,
    prev: &mut [f32],
    stash: &mut Stream,
) -> mm_core::Result<bool> {
    use mm_core::state::{check_len, key};
    let flags = |name: &str, len: usize| -> mm_core::Result<Vec<bool>> {
        let k = key(prefix, name);
        let v = state.bools(&k)?;
        check_len(&k, v.len(), len)?;
        Ok(v)
    };
    wm.belief.load_state(&key(prefix, "belief"), state)?;
    let slots = wm.belief.len;
    wm.starting = flags("starting", slots)?;
    state.copy_f32s(&key(prefix, "prev"), prev)?;
    stash
        .belief
        .load_state(&key(prefix, "stash.belief"), state)?;
    stash.starting = flags("stash.starting", slots)?;
    state.copy_f32s(&key(prefix, "stash.prev"), &mut stash.prev)?;
    Ok(flags("evaluating", 1)?[0])
}

/// Every slot below `slots_len`.
pub(crate) fn check_slots(slots: &[usize], slots_len: usize) -> mm_core::Result<()> {
    match slots.iter().find(|&&s| s >= slots_len) {
        Some(&bad) => Err(mm_core::Error::OutOfRange {
            what: "environment slot",
            value: bad.to_string(),
            allowed: "below the number of slots the agent was made for",
        }),
        None => Ok(()),
    }
}

/// One slot per observation and `action_dim` actions for each.
pub(crate) fn check_batch(
    observations: usize,
    slots: usize,
    actions: usize,
    action_dim: usize,
) -> mm_core::Result<()> {
    for (what, expected, got) in [
        ("slots of the observations", observations, slots),
        ("actions for the slots", observations * action_dim, actions),
    ] {
        if expected != got {
            return Err(mm_core::Error::Shape {
                what,
                expected,
                got,
            });
        }
    }
    Ok(())
}

/// Starts an episode in each of `slots` (`slots` checked by the caller):
/// a fresh belief and no previous action.
pub(crate) fn begin_episodes(
    wm: &mut Filtered,
    prev: &mut [f32],
    slots: &[usize],
    action_dim: usize,
) -> mm_core::Result<()> {
    for &s in slots {
        mm_core::WorldModel::reset_env(wm, s)?;
        prev[s * action_dim..(s + 1) * action_dim].fill(0.0);
    }
    Ok(())
}

/// Keeps each slot's executed action (`out`, one row per slot) for the
/// next filtering step.
pub(crate) fn record_actions(prev: &mut [f32], slots: &[usize], out: &[f32], action_dim: usize) {
    let ad = action_dim;
    for (i, &s) in slots.iter().enumerate() {
        prev[s * ad..(s + 1) * ad].copy_from_slice(&out[i * ad..(i + 1) * ad]);
    }
}

/// The previous actions of `slots`, one row each, into `out` (what the
/// filter folds in with each slot's new observation).
pub(crate) fn previous_actions(
    prev: &[f32],
    slots: &[usize],
    action_dim: usize,
    out: &mut Vec<f32>,
) {
    out.clear();
    for &s in slots {
        out.extend_from_slice(&prev[s * action_dim..(s + 1) * action_dim]);
    }
}
