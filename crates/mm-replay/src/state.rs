//! The store's whole state as a [`mm_core::State`]: the held episodes (maps
//! bit-packed as stored), their AES scores, prediction errors and kept
//! windows, the window tree and its free slots, and the counters, so that
//! a resumed run samples exactly the windows and transitions it would
//! have.

use std::collections::VecDeque;

use mm_core::state::{Array, State, check_len, key, periods as step_periods};
use mm_core::{Result, Resumable};

use crate::store::{EpisodeAes, Store, Stored};
use crate::sumtree::SumTree;

/// `None` in a slot triple.
const FREE: u64 = u64::MAX;

fn bad(key: &str, why: impl Into<String>) -> mm_core::Error {
    mm_core::Error::State {
        key: key.to_owned(),
        why: why.into(),
    }
}

fn to_usize(key: &str, v: u64) -> Result<usize> {
    usize::try_from(v).map_err(|_| bad(key, format!("{v} does not fit a usize")))
}

/// Reads consecutive runs of a flat array.
struct Cursor<'a, T> {
    key: String,
    values: &'a [T],
    at: usize,
}

impl<'a, T> Cursor<'a, T> {
    fn new(key: String, values: &'a [T]) -> Self {
        Self { key, values, at: 0 }
    }

    fn take(&mut self, n: usize) -> Result<&'a [T]> {
        let end = self.at + n;
        let run = self.values.get(self.at..end).ok_or_else(|| {
            bad(
                &self.key,
                format!(
                    "holds {} values, needs more than {}",
                    self.values.len(),
                    self.at
                ),
            )
        })?;
        self.at = end;
        Ok(run)
    }

    fn finish(&self) -> Result<()> {
        check_len(&self.key, self.values.len(), self.at)
    }
}

impl Resumable for Store {
    fn save_state(&self, prefix: &str, state: &mut State) -> Result<()> {
        let k = |name: &str| key(prefix, name);
        let eps = &self.episodes;
        state.put(
            k("episodes.len"),
            Array::U64(eps.iter().map(|e| e.len as u64).collect()),
        );
        state.put(
            k("episodes.id"),
            Array::U64(eps.iter().map(|e| e.id).collect()),
        );
        state.put_bools(
            k("episodes.terminated"),
            &eps.iter().map(|e| e.terminated).collect::<Vec<_>>(),
        );
        let cat_u64 = |f: fn(&Stored) -> &[u64]| eps.iter().flat_map(f).copied().collect();
        let cat_f32 = |f: fn(&Stored) -> &[f32]| eps.iter().flat_map(f).copied().collect();
        state.put(k("episodes.maps"), Array::U64(cat_u64(|e| &e.maps)));
        state.put(k("episodes.states"), Array::F32(cat_f32(|e| &e.states)));
        state.put(k("episodes.actions"), Array::F32(cat_f32(|e| &e.actions)));
        state.put(k("episodes.rewards"), Array::F32(cat_f32(|e| &e.rewards)));
        state.put_bools(
            k("episodes.ik_failures"),
            &eps.iter()
                .flat_map(|e| e.ik_failures.iter().copied())
                .collect::<Vec<_>>(),
        );
        // Held actions' periods only when some step held one, so stores
        // without frame skip write (and read back) what they always did.
        if eps.iter().any(|e| e.periods.iter().any(|&p| p != 1)) {
            state.put(
                k("episodes.periods"),
                Array::U64(
                    eps.iter()
                        .flat_map(|e| e.periods.iter().map(|&p| u64::from(p)))
                        .collect(),
                ),
            );
        }
        state.put_bools(
            k("episodes.aes"),
            &eps.iter().map(|e| e.aes.is_some()).collect::<Vec<_>>(),
        );
        let aes: Vec<&EpisodeAes> = eps.iter().filter_map(|e| e.aes.as_ref()).collect();
        state.put(
            k("aes.lof"),
            Array::F32(aes.iter().flat_map(|a| a.lof.iter().copied()).collect()),
        );
        state.put(
            k("aes.errors"),
            Array::F64(aes.iter().flat_map(|a| a.errors.iter().copied()).collect()),
        );
        state.put(
            k("aes.windows.count"),
            Array::U64(aes.iter().map(|a| a.windows.len() as u64).collect()),
        );
        state.put(
            k("aes.windows"),
            Array::U64(
                aes.iter()
                    .flat_map(|a| a.windows.iter())
                    .flat_map(|&(s, l, slot)| [s as u64, l as u64, slot as u64])
                    .collect(),
            ),
        );
        state.put_u64(k("tree.capacity"), self.tree.capacity as u64);
        state.put(k("tree.nodes"), Array::F64(self.tree.nodes.clone()));
        state.put(
            k("slots"),
            Array::U64(
                self.slots
                    .iter()
                    .flat_map(|s| match s {
                        Some((id, start, len)) => [*id, *start as u64, *len as u64],
                        None => [FREE; 3],
                    })
                    .collect(),
            ),
        );
        state.put(
            k("free"),
            Array::U64(self.free.iter().map(|&f| f as u64).collect()),
        );
        state.put_u64(k("kept"), self.kept as u64);
        state.put_u64(k("next_id"), self.next_id);
        state.put_f64(k("max_error"), self.max_error);
        let sc = &self.scales;
        state.put(
            k("term_scales"),
            Array::F64(sc.sums.iter().chain(&sc.counts).copied().collect()),
        );
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, state: &State) -> Result<()> {
        let k = |name: &str| key(prefix, name);
        let (words, dim, adim) = (self.words, self.config.state_dim, self.config.action_dim);
        let lens = state.u64s(&k("episodes.len"))?;
        let n = lens.len();
        let ids = state.u64s(&k("episodes.id"))?;
        check_len(&k("episodes.id"), ids.len(), n)?;
        let terminated = state.bools(&k("episodes.terminated"))?;
        check_len(&k("episodes.terminated"), terminated.len(), n)?;
        let has_aes = state.bools(&k("episodes.aes"))?;
        check_len(&k("episodes.aes"), has_aes.len(), n)?;
        let mut maps = Cursor::new(k("episodes.maps"), state.u64s(&k("episodes.maps"))?);
        let mut states = Cursor::new(k("episodes.states"), state.f32s(&k("episodes.states"))?);
        let mut actions = Cursor::new(k("episodes.actions"), state.f32s(&k("episodes.actions"))?);
        let mut rewards = Cursor::new(k("episodes.rewards"), state.f32s(&k("episodes.rewards"))?);
        let ik_all = state.bools(&k("episodes.ik_failures"))?;
        let mut ik = Cursor::new(k("episodes.ik_failures"), &ik_all);
        let periods_key = k("episodes.periods");
        let periods_all: Option<&[u64]> = if state.contains(&periods_key) {
            Some(state.u64s(&periods_key)?)
        } else {
            None
        };
        let mut periods = periods_all.map(|p| Cursor::new(periods_key.clone(), p));
        let mut lof = Cursor::new(k("aes.lof"), state.f32s(&k("aes.lof"))?);
        let mut errors = Cursor::new(k("aes.errors"), state.f64s(&k("aes.errors"))?);
        let mut counts = Cursor::new(k("aes.windows.count"), state.u64s(&k("aes.windows.count"))?);
        let mut windows = Cursor::new(k("aes.windows"), state.u64s(&k("aes.windows"))?);
        let mut episodes = VecDeque::with_capacity(n);
        for i in 0..n {
            let len = to_usize(&k("episodes.len"), lens[i])?;
            let aes = if has_aes[i] {
                let raw = counts.take(1)?[0];
                let count = to_usize(&counts.key, raw)?;
                let wins = windows
                    .take(3 * count)?
                    .chunks_exact(3)
                    .map(|w| {
                        Ok((
                            to_usize(&windows.key, w[0])?,
                            to_usize(&windows.key, w[1])?,
                            to_usize(&windows.key, w[2])?,
                        ))
                    })
                    .collect::<Result<Vec<_>>>()?;
                Some(EpisodeAes {
                    lof: lof.take(len)?.to_vec(),
                    errors: errors.take(len)?.to_vec(),
                    windows: wins,
                })
            } else {
                None
            };
            let held = match &mut periods {
                Some(c) => step_periods(&periods_key, c.take(len)?)?,
                None => vec![1; len],
            };
            episodes.push_back(Stored {
                len,
                periods: held,
                maps: maps.take((len + 1) * words)?.to_vec(),
                states: states.take((len + 1) * dim)?.to_vec(),
                actions: actions.take(len * adim)?.to_vec(),
                rewards: rewards.take(len)?.to_vec(),
                ik_failures: ik.take(len)?.to_vec(),
                terminated: terminated[i],
                id: ids[i],
                aes,
            });
        }
        maps.finish()?;
        states.finish()?;
        actions.finish()?;
        rewards.finish()?;
        ik.finish()?;
        if let Some(c) = periods {
            c.finish()?;
        }
        lof.finish()?;
        errors.finish()?;
        counts.finish()?;
        windows.finish()?;
        let capacity = state.usize(&k("tree.capacity"))?;
        let mut tree = SumTree::new(capacity);
        let nodes = state.f64s(&k("tree.nodes"))?;
        check_len(&k("tree.nodes"), nodes.len(), tree.nodes.len())?;
        tree.nodes.copy_from_slice(nodes);
        let slots_raw = state.u64s(&k("slots"))?;
        check_len(&k("slots"), slots_raw.len(), 3 * capacity)?;
        let slots = slots_raw
            .chunks_exact(3)
            .map(|s| {
                if s[0] == FREE {
                    Ok(None)
                } else {
                    Ok(Some((
                        s[0],
                        to_usize(&k("slots"), s[1])?,
                        to_usize(&k("slots"), s[2])?,
                    )))
                }
            })
            .collect::<Result<Vec<_>>>()?;
        let free = state
            .u64s(&k("free"))?
            .iter()
            .map(|&f| to_usize(&k("free"), f))
            .collect::<Result<Vec<_>>>()?;
        self.episodes = episodes;
        self.tree = tree;
        self.slots = slots;
        self.free = free;
        self.kept = state.usize(&k("kept"))?;
        self.next_id = state.u64(&k("next_id"))?;
        self.max_error = state.f64(&k("max_error"))?;
        // Resume files from before the running scales hold none: they
        // start again from what is reported next.
        self.scales = crate::aes::TermScales::default();
        if state.contains(&k("term_scales")) {
            let v = state.f64s(&k("term_scales"))?;
            check_len(&k("term_scales"), v.len(), 6)?;
            if v.iter().any(|x| !x.is_finite() || *x < 0.0) {
                return Err(bad(
                    &k("term_scales"),
                    "running scales must be finite and non-negative",
                ));
            }
            self.scales.sums.copy_from_slice(&v[..3]);
            self.scales.counts.copy_from_slice(&v[3..]);
        }
        self.reindex();
        Ok(())
    }
}

#[cfg(test)]
#[expect(clippy::unwrap_used, reason = "tests")]
mod tests {
    use mm_core::{Episode, Observation, StepInfo};
    use rand::SeedableRng as _;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::aes::AesConfig;
    use crate::{StoreConfig, WindowBatch, WindowConfig};

    fn episode(tag: f32, len: usize) -> Episode {
        let obs = |t: usize| Observation {
            map: (0..16)
                .map(|c| f32::from(u8::from((c + t).is_multiple_of(3))))
                .collect(),
            state: vec![tag + t as f32 * 0.1, -tag],
        };
        let mut e = Episode::start(obs(0));
        for t in 0..len {
            let info = StepInfo {
                ik_failure: t % 7 == 3,
                ..StepInfo::default()
            };
            e.push(vec![0.1 * t as f32, -0.5], tag, obs(t + 1), info);
        }
        e.terminated = len.is_multiple_of(2);
        e
    }

    fn store(aes: bool) -> Store {
        Store::new(StoreConfig {
            capacity: 60,
            map_cells: 16,
            state_dim: 2,
            action_dim: 2,
            windows: Some(WindowConfig {
                length: 4,
                aes: aes.then(AesConfig::default),
            }),
        })
        .expect("a store")
    }

    /// A restored store samples the same windows, takes the same error
    /// reports and evicts the same episodes as the one it was saved from.
    #[test]
    fn a_restored_store_continues_identically() {
        for aes in [true, false] {
            let mut a = store(aes);
            for i in 0..5 {
                a.add(&episode(i as f32, 9 + i)).expect("added");
            }
            let mut state = State::new();
            a.save_state("store", &mut state).expect("saved");
            let mut b = store(aes);
            b.load_state("store", &state).expect("loaded");
            let (mut ra, mut rb) = (ChaCha8Rng::seed_from_u64(3), ChaCha8Rng::seed_from_u64(3));
            for i in 0..6 {
                let (mut wa, mut wb) = (WindowBatch::default(), WindowBatch::default());
                a.sample_windows(5, &mut ra, &mut wa).expect("sampled");
                b.sample_windows(5, &mut rb, &mut wb).expect("sampled");
                assert_eq!(wa, wb);
                let errors = vec![0.5 + i as f32; 5 * 4];
                a.update_prediction_errors(&wa, &errors).expect("reported");
                b.update_prediction_errors(&wb, &errors).expect("reported");
                a.add(&episode(10.0 + i as f32, 11)).expect("added");
                b.add(&episode(10.0 + i as f32, 11)).expect("added");
            }
            let (mut sa, mut sb) = (State::new(), State::new());
            a.save_state("s", &mut sa).expect("saved");
            b.save_state("s", &mut sb).expect("saved");
            assert_eq!(sa, sb);
        }
    }

    #[test]
    fn a_state_of_another_size_is_refused_naming_the_key() {
        let mut a = store(true);
        a.add(&episode(1.0, 9)).expect("added");
        let mut state = State::new();
        a.save_state("store", &mut state).expect("saved");
        state.put("store.episodes.rewards", Array::F32(vec![0.0; 3]));
        let e = store(true)
            .load_state("store", &state)
            .unwrap_err()
            .to_string();
        assert!(e.contains("store.episodes.rewards"), "{e}");
    }
}
