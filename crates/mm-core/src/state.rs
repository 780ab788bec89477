//! The resumable state of a learning run: [`State`], named flat arrays that
//! every component (store, learners, world model, planner, environments,
//! the training loop) writes its full state into and reads it back from.
//!
//! A run saves one `State` at each of its checkpoints and a killed run
//! resumes from it exactly: a component that implements [`Resumable`]
//! must continue, after `load_state`, as it would have without the
//! interruption (same parameters, optimiser moments, counters and random
//! streams). The file format lives elsewhere (`mm-nn` writes a `State` as
//! one safetensors file); this module is plain data.
//!
//! Keys are dotted paths (`sac.actor_opt.m`); a component writes under the
//! prefix it is given. Reading a key that is missing, of another type or of
//! another length is an [`Error::State`] naming the key.

use std::collections::BTreeMap;

use rand_chacha::ChaCha8Rng;

use crate::{EpisodeMetrics, Error, Observation, Result, StepInfo};

/// One named array.
#[derive(Debug, Clone, PartialEq)]
pub enum Array {
    /// 32-bit floats.
    F32(Vec<f32>),
    /// 64-bit floats.
    F64(Vec<f64>),
    /// Unsigned 64-bit integers (counters, ids, indices).
    U64(Vec<u64>),
    /// Bytes (flags, opaque records).
    U8(Vec<u8>),
}

impl Array {
    /// Number of elements.
    pub fn len(&self) -> usize {
        match self {
            Self::F32(v) => v.len(),
            Self::F64(v) => v.len(),
            Self::U64(v) => v.len(),
            Self::U8(v) => v.len(),
        }
    }

    /// Whether it holds no element.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn type_name(&self) -> &'static str {
        match self {
            Self::F32(_) => "f32",
            Self::F64(_) => "f64",
            Self::U64(_) => "u64",
            Self::U8(_) => "u8",
        }
    }
}

/// Named arrays: the state of one or more components.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct State {
    arrays: BTreeMap<String, Array>,
}

/// A component whose whole state can be saved and restored, so that a run
/// continues after [`Resumable::load_state`] exactly as it would have.
pub trait Resumable {
    /// Writes the state under `prefix` (keys `prefix.name`).
    fn save_state(&self, prefix: &str, state: &mut State) -> Result<()>;

    /// Restores the state written by [`Resumable::save_state`] under
    /// `prefix` into a component made with the same configuration. A
    /// missing or malformed key is an error naming it; on error the
    /// component may be partly restored and must not be used.
    fn load_state(&mut self, prefix: &str, state: &State) -> Result<()>;
}

/// `prefix.name`, or `name` for an empty prefix.
pub fn key(prefix: &str, name: &str) -> String {
    if prefix.is_empty() {
        name.to_owned()
    } else {
        format!("{prefix}.{name}")
    }
}

fn state_error(key: &str, why: impl Into<String>) -> Error {
    Error::State {
        key: key.to_owned(),
        why: why.into(),
    }
}

macro_rules! getter {
    ($name:ident, $variant:ident, $ty:ty) => {
        #[doc = concat!("The `", stringify!($ty), "` array under `key`.")]
        pub fn $name(&self, key: &str) -> Result<&[$ty]> {
            match self.get(key)? {
                Array::$variant(v) => Ok(v),
                other => Err(state_error(
                    key,
                    format!(
                        "holds {} values, expected {}",
                        other.type_name(),
                        stringify!($ty)
                    ),
                )),
            }
        }
    };
}

impl State {
    /// An empty state.
    pub fn new() -> Self {
        Self::default()
    }

    /// Stores `array` under `key` (replacing what was there).
    pub fn put(&mut self, key: impl Into<String>, array: Array) {
        self.arrays.insert(key.into(), array);
    }

    /// Stores one `u64`.
    pub fn put_u64(&mut self, key: impl Into<String>, value: u64) {
        self.put(key, Array::U64(vec![value]));
    }

    /// Stores one `f64`.
    pub fn put_f64(&mut self, key: impl Into<String>, value: f64) {
        self.put(key, Array::F64(vec![value]));
    }

    /// Stores flags as bytes (0 or 1).
    pub fn put_bools(&mut self, key: impl Into<String>, values: &[bool]) {
        self.put(
            key,
            Array::U8(values.iter().map(|&b| u8::from(b)).collect()),
        );
    }

    /// Whether an array is stored under `key`.
    pub fn contains(&self, key: &str) -> bool {
        self.arrays.contains_key(key)
    }

    /// The array under `key`.
    pub fn get(&self, key: &str) -> Result<&Array> {
        self.arrays
            .get(key)
            .ok_or_else(|| state_error(key, "missing (a state of another kind or version?)"))
    }

    getter!(f32s, F32, f32);
    getter!(f64s, F64, f64);
    getter!(u64s, U64, u64);
    getter!(bytes, U8, u8);

    /// The single `u64` under `key`.
    pub fn u64(&self, key: &str) -> Result<u64> {
        single(key, self.u64s(key)?)
    }

    /// The single `f64` under `key`.
    pub fn f64(&self, key: &str) -> Result<f64> {
        single(key, self.f64s(key)?)
    }

    /// The single `u64` under `key` as a `usize`.
    pub fn usize(&self, key: &str) -> Result<usize> {
        let v = self.u64(key)?;
        usize::try_from(v).map_err(|_| state_error(key, format!("{v} does not fit a usize")))
    }

    /// The flags under `key`.
    pub fn bools(&self, key: &str) -> Result<Vec<bool>> {
        self.bytes(key)?
            .iter()
            .map(|&b| match b {
                0 => Ok(false),
                1 => Ok(true),
                other => Err(state_error(key, format!("flag byte {other} is not 0 or 1"))),
            })
            .collect()
    }

    /// The `f32` array under `key`, which must hold `len` values.
    pub fn f32s_len(&self, key: &str, len: usize) -> Result<&[f32]> {
        let v = self.f32s(key)?;
        check_len(key, v.len(), len)?;
        Ok(v)
    }

    /// Copies the `f32` array under `key` into `out` (same length).
    pub fn copy_f32s(&self, key: &str, out: &mut [f32]) -> Result<()> {
        out.copy_from_slice(self.f32s_len(key, out.len())?);
        Ok(())
    }

    /// The keys and arrays, in key order.
    pub fn iter(&self) -> impl Iterator<Item = (&str, &Array)> {
        self.arrays.iter().map(|(k, v)| (k.as_str(), v))
    }

    /// Number of arrays.
    pub fn len(&self) -> usize {
        self.arrays.len()
    }

    /// Whether no array is held.
    pub fn is_empty(&self) -> bool {
        self.arrays.is_empty()
    }

    /// Stores a generator's position: its seed, stream and word position.
    pub fn put_rng(&mut self, key: &str, rng: &ChaCha8Rng) {
        self.put(format!("{key}.seed"), Array::U8(rng.get_seed().to_vec()));
        let pos = rng.get_word_pos();
        self.put(
            format!("{key}.pos"),
            Array::U64(vec![rng.get_stream(), pos as u64, (pos >> 64) as u64]),
        );
    }

    /// The generator [`State::put_rng`] stored under `key`, at the same
    /// position.
    pub fn rng(&self, key: &str) -> Result<ChaCha8Rng> {
        use rand_chacha::rand_core::SeedableRng as _;
        let seed_key = format!("{key}.seed");
        let seed: [u8; 32] = self
            .bytes(&seed_key)?
            .try_into()
            .map_err(|_| state_error(&seed_key, "a generator seed has 32 bytes"))?;
        let pos_key = format!("{key}.pos");
        let &[stream, lo, hi] = self.u64s(&pos_key)? else {
            return Err(state_error(&pos_key, "a generator position has 3 values"));
        };
        let mut rng = ChaCha8Rng::from_seed(seed);
        rng.set_stream(stream);
        rng.set_word_pos(u128::from(lo) | (u128::from(hi) << 64));
        Ok(rng)
    }

    /// Stores episode metrics (one row per episode).
    pub fn put_metrics(&mut self, key: &str, metrics: &[EpisodeMetrics]) {
        let mut ints = Vec::with_capacity(metrics.len() * 7);
        for m in metrics {
            ints.extend([
                u64::from(m.ik_failures),
                u64::from(m.base_collisions),
                u64::from(m.completed),
                u64::from(m.steps),
                u64::from(m.joint_speed_violations),
                u64::from(m.goals_reached),
                u64::from(m.goals),
            ]);
        }
        self.put(format!("{key}.counts"), Array::U64(ints));
        // A key of its own, so that files written before it load (as 0).
        self.put(
            format!("{key}.carried"),
            Array::U64(
                metrics
                    .iter()
                    .map(|m| u64::from(m.ik_failures_before_goal))
                    .collect(),
            ),
        );
        self.put(
            format!("{key}.return"),
            Array::F64(metrics.iter().map(|m| m.episode_return).collect()),
        );
    }

    /// The metrics [`State::put_metrics`] stored under `key`.
    pub fn metrics(&self, key: &str) -> Result<Vec<EpisodeMetrics>> {
        let returns = self.f64s(&format!("{key}.return"))?;
        let counts_key = format!("{key}.counts");
        let counts = self.u64s(&counts_key)?;
        check_len(&counts_key, counts.len(), returns.len() * 7)?;
        let small =
            |v: u64| u32::try_from(v).map_err(|_| state_error(&counts_key, "count overflows"));
        let carried_key = format!("{key}.carried");
        let carried = if self.contains(&carried_key) {
            let c = self.u64s(&carried_key)?;
            check_len(&carried_key, c.len(), returns.len())?;
            c.to_vec()
        } else {
            vec![0; returns.len()]
        };
        counts
            .chunks_exact(7)
            .zip(returns)
            .zip(carried)
            .map(|((c, &r), before)| {
                Ok(EpisodeMetrics {
                    ik_failures: small(c[0])?,
                    base_collisions: small(c[1])?,
                    completed: c[2] != 0,
                    steps: small(c[3])?,
                    episode_return: r,
                    joint_speed_violations: small(c[4])?,
                    goals_reached: small(c[5])?,
                    goals: small(c[6])?,
                    ik_failures_before_goal: u32::try_from(before)
                        .map_err(|_| state_error(&carried_key, "count overflows"))?,
                })
            })
            .collect()
    }

    /// Stores observations (all with the same map and state sizes).
    pub fn put_observations(&mut self, key: &str, observations: &[Observation]) {
        let (cells, dim) = observations
            .first()
            .map_or((0, 0), |o| (o.map.len(), o.state.len()));
        self.put(
            format!("{key}.shape"),
            Array::U64(vec![observations.len() as u64, cells as u64, dim as u64]),
        );
        self.put(
            format!("{key}.maps"),
            Array::F32(
                observations
                    .iter()
                    .flat_map(|o| o.map.iter().copied())
                    .collect(),
            ),
        );
        self.put(
            format!("{key}.states"),
            Array::F32(
                observations
                    .iter()
                    .flat_map(|o| o.state.iter().copied())
                    .collect(),
            ),
        );
    }

    /// The observations [`State::put_observations`] stored under `key`.
    pub fn observations(&self, key: &str) -> Result<Vec<Observation>> {
        let shape_key = format!("{key}.shape");
        let &[n, cells, dim] = self.u64s(&shape_key)? else {
            return Err(state_error(&shape_key, "an observation shape has 3 values"));
        };
        let size = |v: u64| usize::try_from(v).map_err(|_| state_error(&shape_key, "too large"));
        let (n, cells, dim) = (size(n)?, size(cells)?, size(dim)?);
        let maps_key = format!("{key}.maps");
        let maps = self.f32s_len(&maps_key, n * cells)?;
        let states = self.f32s_len(&format!("{key}.states"), n * dim)?;
        Ok((0..n)
            .map(|i| Observation {
                map: maps[i * cells..(i + 1) * cells].to_vec(),
                state: states[i * dim..(i + 1) * dim].to_vec(),
            })
            .collect())
    }

    /// Stores per-step flags.
    pub fn put_infos(&mut self, key: &str, infos: &[StepInfo]) {
        let mut v = Vec::with_capacity(infos.len() * 5);
        for i in infos {
            v.extend([
                u64::from(i.ik_failure),
                u64::from(i.collision),
                i.subgoal as u64,
                u64::from(i.success),
                u64::from(i.joint_speed_violation),
            ]);
        }
        self.put(key, Array::U64(v));
        // The control periods only where an action was held (frame skip),
        // so files without them read as one period per step.
        if infos.iter().any(|i| i.periods != 1) {
            self.put(
                format!("{key}.periods"),
                Array::U64(infos.iter().map(|i| u64::from(i.periods)).collect()),
            );
        }
    }

    /// The flags [`State::put_infos`] stored under `key`.
    pub fn infos(&self, key: &str) -> Result<Vec<StepInfo>> {
        let v = self.u64s(key)?;
        if v.len() % 5 != 0 {
            return Err(state_error(key, "per-step flags come in fives"));
        }
        let periods_key = format!("{key}.periods");
        let steps = v.len() / 5;
        let held = if self.contains(&periods_key) {
            let p = self.u64s(&periods_key)?;
            check_len(&periods_key, p.len(), steps)?;
            periods(&periods_key, p)?
        } else {
            vec![1; steps]
        };
        v.chunks_exact(5)
            .zip(held)
            .map(|(c, periods)| {
                Ok(StepInfo {
                    ik_failure: c[0] != 0,
                    collision: c[1] != 0,
                    subgoal: usize::try_from(c[2])
                        .map_err(|_| state_error(key, "goal index overflows"))?,
                    success: c[3] != 0,
                    joint_speed_violation: c[4] != 0,
                    periods,
                })
            })
            .collect()
    }
}

/// The one value of a key's array.
fn single<T: Copy>(key: &str, values: &[T]) -> Result<T> {
    match values {
        [v] => Ok(*v),
        v => Err(state_error(
            key,
            format!("holds {} values, expected 1", v.len()),
        )),
    }
}

/// The control periods per step ([`StepInfo::periods`]) stored as `values`
/// under `key`; an error naming the key for a count of 0 or one that does
/// not fit.
pub fn periods(key: &str, values: &[u64]) -> Result<Vec<u32>> {
    values
        .iter()
        .map(|&p| {
            u32::try_from(p).ok().filter(|&n| n >= 1).ok_or_else(|| {
                state_error(
                    key,
                    format!("a step covers 1 or more control periods, got {p}"),
                )
            })
        })
        .collect()
}

/// An error unless a key's array has the expected length.
pub fn check_len(key: &str, got: usize, expected: usize) -> Result<()> {
    if got == expected {
        Ok(())
    } else {
        Err(state_error(
            key,
            format!("holds {got} values, expected {expected} (another configuration?)"),
        ))
    }
}

#[cfg(test)]
#[expect(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;
    use rand::{RngExt as _, SeedableRng as _};

    #[test]
    fn a_generator_resumes_where_it_stopped() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..13 {
            let _: u32 = rng.random();
        }
        let mut state = State::new();
        state.put_rng("r", &rng);
        let mut back = state.rng("r").expect("stored");
        for _ in 0..100 {
            assert_eq!(rng.random::<u64>(), back.random::<u64>());
        }
    }

    #[test]
    fn wrong_keys_types_and_lengths_are_named() {
        let mut state = State::new();
        state.put("a.x", Array::F32(vec![1.0, 2.0]));
        state.put_u64("a.n", 3);
        let e = state.u64("a.missing").unwrap_err().to_string();
        assert!(e.contains("a.missing") && e.contains("missing"), "{e}");
        let e = state.u64s("a.x").unwrap_err().to_string();
        assert!(e.contains("a.x") && e.contains("f32"), "{e}");
        let e = state.f32s_len("a.x", 3).unwrap_err().to_string();
        assert!(e.contains("holds 2 values, expected 3"), "{e}");
        assert_eq!(state.u64("a.n").expect("one"), 3);
    }

    #[test]
    fn records_round_trip() {
        let mut state = State::new();
        let obs = vec![
            Observation {
                map: vec![0.0, 1.0],
                state: vec![0.5],
            },
            Observation {
                map: vec![1.0, 1.0],
                state: vec![-0.25],
            },
        ];
        let infos = vec![StepInfo {
            ik_failure: true,
            subgoal: 2,
            ..StepInfo::default()
        }];
        let metrics = vec![EpisodeMetrics {
            ik_failures: 3,
            completed: true,
            episode_return: -1.5,
            goals: 3,
            ik_failures_before_goal: 2,
            ..EpisodeMetrics::default()
        }];
        state.put_observations("o", &obs);
        state.put_infos("i", &infos);
        state.put_metrics("m", &metrics);
        state.put_bools("b", &[true, false]);
        assert_eq!(state.observations("o").expect("obs"), obs);
        assert_eq!(state.infos("i").expect("infos"), infos);
        assert_eq!(state.metrics("m").expect("metrics"), metrics);
        assert_eq!(state.bools("b").expect("flags"), vec![true, false]);
        // A file written before the carried-in count loads with 0.
        state.arrays.remove("m.carried");
        let old = state.metrics("m").expect("metrics of an older file");
        assert_eq!(old[0].ik_failures_before_goal, 0);
        assert_eq!(old[0].ik_failures, 3);
        state.put("m.carried", Array::U64(vec![1, 2]));
        let e = state.metrics("m").unwrap_err().to_string();
        assert!(e.contains("m.carried"), "{e}");

        // Held actions' periods round-trip; one period per step writes no key.
        assert!(!state.contains("i.periods"));
        let held = vec![
            StepInfo {
                periods: 8,
                ..StepInfo::default()
            },
            StepInfo::default(),
        ];
        state.put_infos("h", &held);
        assert_eq!(state.infos("h").expect("held"), held);
        state.put("h.periods", Array::U64(vec![8, 0]));
        let e = state.infos("h").unwrap_err().to_string();
        assert!(e.contains("h.periods"), "{e}");
    }
}
