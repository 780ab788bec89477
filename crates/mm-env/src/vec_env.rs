//! [`ParVecEnv`]: environments stepped in parallel on a rayon pool.

use mm_core::state::{Array, State, key};
use mm_core::{
    Env, EnvSpec, ObsBatch, Observation, Result, Resumable, VecEnv, VecStep, collect_vec_step,
    episode_seed, step_with_auto_reset,
};
use rayon::prelude::*;

/// `N` environments stepped together, in parallel, with auto-reset.
///
/// Episode `j` of environment `i` is reset with
/// `mm_core::episode_seed(seed, i, j)` and every environment owns its state,
/// so results are bit-identical whatever the number of threads.
#[derive(Debug)]
pub struct ParVecEnv<E> {
    envs: Vec<E>,
    episodes: Vec<u64>,
    seed: u64,
    pool: rayon::ThreadPool,
    /// The actions of each environment's episode in progress, flat: with
    /// the episode's seed they are the environment's whole state
    /// ([`Resumable`]).
    actions: Vec<Vec<f32>>,
    /// The latest observation of each environment.
    last: Vec<Option<Observation>>,
    /// The action repeat of each step of `actions` ([`Env::set_action_repeat`]).
    repeats: Vec<Vec<u32>>,
    /// The repeat and discount the environments step with now.
    repeat: (u32, f32),
    /// The training loop's environment steps ([`VecEnv::set_env_steps`]).
    env_steps: u64,
    /// The environment steps at which each environment's episode in
    /// progress started: its reset read them, so its replay sets them
    /// again ([`Resumable`]).
    starts: Vec<u64>,
}

impl<E: Env> ParVecEnv<E> {
    /// A vector of `envs` seeded with `seed`, stepped on `threads` threads
    /// (0: one per core). An empty `envs` is an error, as is a thread pool
    /// that cannot start.
    pub fn new(envs: Vec<E>, seed: u64, threads: usize) -> Result<Self> {
        if envs.is_empty() {
            return Err(mm_core::Error::OutOfRange {
                what: "number of environments",
                value: "0".into(),
                allowed: "at least 1",
            });
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(mm_core::Error::other)?;
        let episodes = vec![0; envs.len()];
        Ok(Self {
            actions: vec![Vec::new(); envs.len()],
            last: vec![None; envs.len()],
            repeats: vec![Vec::new(); envs.len()],
            repeat: (1, 1.0),
            env_steps: 0,
            starts: vec![0; envs.len()],
            envs,
            episodes,
            seed,
            pool,
        })
    }

    /// The environments.
    pub fn envs(&self) -> &[E] {
        &self.envs
    }

    /// The environments, mutably (for privileged controllers such as the oracle).
    pub fn envs_mut(&mut self) -> &mut [E] {
        &mut self.envs
    }

    /// Replays environment `index`'s episode in progress from its reset
    /// (as [`Resumable::load_state`] does), calling `before_step(env, t)`
    /// before its step `t`: a controller that reads the environment (the
    /// scripted oracle) rebuilds the memory it had when it drove those
    /// steps. The environment must arrive where it is now; it is an error
    /// otherwise, and for an index out of range.
    pub fn replay_episode(
        &mut self,
        index: usize,
        before_step: impl FnMut(&mut E, usize),
    ) -> Result<()> {
        let count = self.envs.len();
        let (Some(env), Some(last)) = (self.envs.get_mut(index), self.last.get(index)) else {
            return Err(mm_core::Error::OutOfRange {
                what: "replayed environment index",
                value: format!("{index} of {count}"),
                allowed: "below the number of environments",
            });
        };
        let start = episode_seed(self.seed, index, self.episodes[index]);
        env.set_env_steps(self.starts[index]);
        let obs = replay(
            env,
            index,
            start,
            &self.actions[index],
            &self.repeats[index],
            self.repeat,
            "replay",
            before_step,
        )?;
        if last.as_ref().is_some_and(|l| *l != obs) {
            return Err(replay_error(
                format!("replay.actions.{index}"),
                format!(
                    "replaying environment {index} arrives at another observation than its own"
                ),
            ));
        }
        Ok(())
    }
}

/// Resets `env` (environment `i` of a vector) with `seed` and steps it
/// through `actions` at their `repeats`, calling `before_step` before each
/// step; then sets the vector's `repeat`. Returns the last observation; an
/// episode that ends during the replay is an error.
#[expect(clippy::too_many_arguments, reason = "one replay, its parts named")]
fn replay<E: Env>(
    env: &mut E,
    i: usize,
    seed: u64,
    actions: &[f32],
    repeats: &[u32],
    repeat: (u32, f32),
    prefix: &str,
    mut before_step: impl FnMut(&mut E, usize),
) -> Result<Observation> {
    let dim = env.spec().action.dim;
    env.set_action_repeat(repeats.first().copied().unwrap_or(repeat.0), repeat.1)?;
    let mut obs = env.reset(seed)?;
    let n = actions.len() / dim;
    for (t, a) in actions.chunks_exact(dim).enumerate() {
        env.set_action_repeat(repeats[t], repeat.1)?;
        before_step(env, t);
        let step = env.step(a)?;
        if step.done() {
            return Err(replay_error(
                key(prefix, &format!("actions.{i}")),
                format!(
                    "replaying environment {i}: its episode ended after {} of {n} steps",
                    t + 1
                ),
            ));
        }
        obs = step.obs;
    }
    env.set_action_repeat(repeat.0, repeat.1)?;
    Ok(obs)
}

impl<E: Env> VecEnv for ParVecEnv<E> {
    fn spec(&self) -> EnvSpec {
        self.envs[0].spec()
    }

    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    fn reset(&mut self) -> Result<ObsBatch> {
        let seed = self.seed;
        let episodes = &self.episodes;
        let obs: Vec<Result<mm_core::Observation>> = self.pool.install(|| {
            self.envs
                .par_iter_mut()
                .enumerate()
                .map(|(i, env)| env.reset(episode_seed(seed, i, episodes[i])))
                .collect()
        });
        let mut batch = ObsBatch::with_capacity(self.spec().obs, obs.len());
        for (i, o) in obs.into_iter().enumerate() {
            let o = o?;
            batch.push(&o)?;
            self.actions[i].clear();
            self.repeats[i].clear();
            self.last[i] = Some(o);
            self.starts[i] = self.env_steps;
        }
        Ok(batch)
    }

    fn step(&mut self, actions: &[f32]) -> Result<VecStep> {
        let spec = self.spec();
        let dim = spec.action.dim;
        if actions.len() != self.envs.len() * dim {
            return Err(mm_core::Error::Shape {
                what: "batched actions",
                expected: self.envs.len() * dim,
                got: actions.len(),
            });
        }
        let seed = self.seed;
        let steps: Vec<Result<mm_core::AutoResetStep>> = self.pool.install(|| {
            self.envs
                .par_iter_mut()
                .zip(self.episodes.par_iter_mut())
                .enumerate()
                .map(|(i, (env, episode))| {
                    step_with_auto_reset(env, seed, i, episode, &actions[i * dim..(i + 1) * dim])
                })
                .collect()
        });
        let steps = steps.into_iter().collect::<Result<Vec<_>>>()?;
        for (i, s) in steps.iter().enumerate() {
            if let Some(first) = &s.reset_obs {
                self.actions[i].clear();
                self.repeats[i].clear();
                self.starts[i] = self.env_steps;
                self.last[i] = Some(first.clone());
            } else {
                self.actions[i].extend_from_slice(&actions[i * dim..(i + 1) * dim]);
                self.repeats[i].push(self.repeat.0);
                self.last[i] = Some(s.step.obs.clone());
            }
        }
        collect_vec_step(spec, steps)
    }

    fn set_action_repeat(&mut self, repeat: u32, discount: f32) -> Result<()> {
        for env in &mut self.envs {
            env.set_action_repeat(repeat, discount)?;
        }
        self.repeat = (repeat, discount);
        Ok(())
    }

    fn set_env_steps(&mut self, env_steps: u64) {
        for env in &mut self.envs {
            env.set_env_steps(env_steps);
        }
        self.env_steps = env_steps;
    }
}

fn replay_error(key: String, why: String) -> mm_core::Error {
    mm_core::Error::State { key, why }
}

/// The vector's seed, each environment's episode index, the actions of its
/// episode in progress and its latest observation. Restoring resets each
/// environment on its episode's seed and replays the actions (an
/// environment's state is a function of its seed and actions), then checks
/// that it arrives at the saved observation: a different one, or an
/// episode that ends during the replay, is an error (an environment that is
/// not deterministic, or another scene or config). With frame skip, each
/// step's action repeat is saved and replayed too (not written when every
/// repeat is 1, so that older files load unchanged); so are the
/// environment steps each episode started at (not written when all are 0).
/// Loading leaves the vector at the latest of those steps: the training
/// loop sets its own count before its next step.
impl<E: Env> Resumable for ParVecEnv<E> {
    fn save_state(&self, prefix: &str, state: &mut State) -> Result<()> {
        state.put_u64(key(prefix, "seed"), self.seed);
        state.put(key(prefix, "episodes"), Array::U64(self.episodes.clone()));
        for (i, a) in self.actions.iter().enumerate() {
            state.put(key(prefix, &format!("actions.{i}")), Array::F32(a.clone()));
        }
        let last: Option<Vec<Observation>> = self.last.iter().cloned().collect();
        if let Some(last) = last {
            state.put_observations(&key(prefix, "last"), &last);
        }
        let repeated = self.repeat.0 != 1 || self.repeats.iter().flatten().any(|&r| r != 1);
        if repeated {
            state.put_u64(key(prefix, "repeat"), u64::from(self.repeat.0));
            state.put(key(prefix, "discount"), Array::F32(vec![self.repeat.1]));
            for (i, r) in self.repeats.iter().enumerate() {
                let r = r.iter().map(|&r| u64::from(r)).collect();
                state.put(key(prefix, &format!("repeats.{i}")), Array::U64(r));
            }
        }
        if self.starts.iter().any(|&s| s != 0) {
            state.put(key(prefix, "starts"), Array::U64(self.starts.clone()));
        }
        Ok(())
    }

    fn load_state(&mut self, prefix: &str, state: &State) -> Result<()> {
        let seed_key = key(prefix, "seed");
        if state.u64(&seed_key)? != self.seed {
            return Err(replay_error(
                seed_key,
                "saved by a vector with another seed".into(),
            ));
        }
        let episodes_key = key(prefix, "episodes");
        let episodes = state.u64s(&episodes_key)?.to_vec();
        mm_core::state::check_len(&episodes_key, episodes.len(), self.envs.len())?;
        let actions = (0..self.envs.len())
            .map(|i| Ok(state.f32s(&key(prefix, &format!("actions.{i}")))?.to_vec()))
            .collect::<Result<Vec<_>>>()?;
        let last_key = key(prefix, "last");
        let saved = state.observations(&last_key)?;
        mm_core::state::check_len(&last_key, saved.len(), self.envs.len())?;
        let dim = self.spec().action.dim;
        let (repeat, repeats) = if state.contains(&key(prefix, "repeat")) {
            let to_u32 = |k: &str, v: u64| {
                u32::try_from(v)
                    .map_err(|_| replay_error(k.into(), format!("repeat {v} too large")))
            };
            let repeat_key = key(prefix, "repeat");
            let repeat = to_u32(&repeat_key, state.u64(&repeat_key)?)?;
            let discount_key = key(prefix, "discount");
            let discount = state.f32s_len(&discount_key, 1)?[0];
            let repeats = (0..self.envs.len())
                .map(|i| {
                    let k = key(prefix, &format!("repeats.{i}"));
                    let r = state.u64s(&k)?;
                    mm_core::state::check_len(&k, r.len(), actions[i].len() / dim)?;
                    r.iter().map(|&v| to_u32(&k, v)).collect::<Result<Vec<_>>>()
                })
                .collect::<Result<Vec<_>>>()?;
            ((repeat, discount), repeats)
        } else {
            let repeats = actions.iter().map(|a| vec![1; a.len() / dim]).collect();
            ((1, 1.0), repeats)
        };
        let starts_key = key(prefix, "starts");
        let starts = if state.contains(&starts_key) {
            let s = state.u64s(&starts_key)?.to_vec();
            mm_core::state::check_len(&starts_key, s.len(), self.envs.len())?;
            s
        } else {
            vec![0; self.envs.len()]
        };
        let seed = self.seed;
        let replayed: Vec<Result<Observation>> = self.pool.install(|| {
            self.envs
                .par_iter_mut()
                .enumerate()
                .map(|(i, env)| {
                    let start = episode_seed(seed, i, episodes[i]);
                    env.set_env_steps(starts[i]);
                    replay(
                        env,
                        i,
                        start,
                        &actions[i],
                        &repeats[i],
                        repeat,
                        prefix,
                        |_, _| {},
                    )
                })
                .collect()
        });
        for (i, (obs, saved)) in replayed.into_iter().zip(&saved).enumerate() {
            let obs = obs?;
            if &obs != saved {
                return Err(replay_error(
                    key(prefix, &format!("actions.{i}")),
                    format!(
                        "replaying environment {i} arrives at another observation than the saved one (another scene or config, or an environment that is not deterministic)"
                    ),
                ));
            }
            self.last[i] = Some(obs);
        }
        self.episodes = episodes;
        self.actions = actions;
        self.repeats = repeats;
        self.repeat = repeat;
        let latest = starts.iter().copied().max().unwrap_or(0);
        self.starts = starts;
        self.set_env_steps(latest);
        Ok(())
    }
}

#[cfg(test)]
#[expect(clippy::unwrap_used, reason = "tests")]
mod tests {
    use mm_core::{Pendulum, Resumable as _, State, VecEnv as _};

    use super::ParVecEnv;

    fn actions(t: usize) -> Vec<f32> {
        (0..3)
            .map(|i| ((t * 7 + i * 3) % 11) as f32 / 5.5 - 1.0)
            .collect()
    }

    #[test]
    fn an_empty_vector_is_an_error() {
        let e = ParVecEnv::<Pendulum>::new(Vec::new(), 1, 1)
            .unwrap_err()
            .to_string();
        assert!(e.contains("number of environments"), "{e}");
    }

    /// An episode in progress is replayed from its reset, the hook called
    /// before each of its steps, and the vector steps on as before; an
    /// index out of range is an error.
    #[test]
    fn an_episode_in_progress_is_replayed_with_a_hook_per_step() {
        let mut a = ParVecEnv::new(vec![Pendulum::default(); 3], 5, 1).unwrap();
        let mut b = ParVecEnv::new(vec![Pendulum::default(); 3], 5, 1).unwrap();
        a.reset().unwrap();
        b.reset().unwrap();
        for t in 0..230 {
            a.step(&actions(t)).unwrap();
            b.step(&actions(t)).unwrap();
        }
        // 230 steps: the first 200-step episode ended, 30 of the next done.
        let mut seen = Vec::new();
        a.replay_episode(1, |_, t| seen.push(t)).unwrap();
        assert_eq!(seen, (0..30).collect::<Vec<_>>());
        for t in 230..260 {
            assert_eq!(a.step(&actions(t)).unwrap(), b.step(&actions(t)).unwrap());
        }
        let e = a.replay_episode(3, |_, _| {}).unwrap_err().to_string();
        assert!(e.contains("replayed environment index"), "{e}");
    }

    /// Saved in the middle of episodes (after the first ones ended) and
    /// restored into a fresh vector, it steps on exactly as the original.
    #[test]
    fn a_restored_vector_steps_on_identically() {
        let make = || ParVecEnv::new(vec![Pendulum::default(); 3], 11, 1).unwrap();
        let mut a = make();
        a.reset().expect("reset");
        for t in 0..230 {
            a.step(&actions(t)).expect("step");
        }
        let mut state = State::new();
        a.save_state("env", &mut state).expect("saved");
        let mut b = make();
        b.load_state("env", &state).expect("restored");
        for t in 230..500 {
            assert_eq!(
                a.step(&actions(t)).expect("step"),
                b.step(&actions(t)).expect("step")
            );
        }
        let mut other = ParVecEnv::new(vec![Pendulum::default(); 3], 12, 1).unwrap();
        let e = other.load_state("env", &state).unwrap_err().to_string();
        assert!(e.contains("env.seed"), "{e}");
        // Actions that do not lead where the saved state was are refused.
        let mut tampered = state.clone();
        tampered.put("env.actions.1", mm_core::state::Array::F32(vec![0.5; 3]));
        let e = make().load_state("env", &tampered).unwrap_err().to_string();
        assert!(
            e.contains("env.actions.1") && e.contains("another observation"),
            "{e}"
        );
    }
}
