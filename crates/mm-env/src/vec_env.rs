//! [`ParVecEnv`]: environments stepped in parallel on a rayon pool.

use mm_core::{
    Env, EnvSpec, ObsBatch, Result, VecEnv, VecStep, collect_vec_step, episode_seed,
    step_with_auto_reset,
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
}

impl<E: Env> ParVecEnv<E> {
    /// A vector of `envs` seeded with `seed`, stepped on `threads` threads
    /// (0: one per core). Panics if `envs` is empty or the pool cannot start.
    pub fn new(envs: Vec<E>, seed: u64, threads: usize) -> Self {
        assert!(
            !envs.is_empty(),
            "a vector environment needs at least one environment"
        );
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("a rayon pool starts");
        let episodes = vec![0; envs.len()];
        Self {
            envs,
            episodes,
            seed,
            pool,
        }
    }

    /// The environments.
    pub fn envs(&self) -> &[E] {
        &self.envs
    }

    /// The environments, mutably (for privileged controllers such as the oracle).
    pub fn envs_mut(&mut self) -> &mut [E] {
        &mut self.envs
    }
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
        for o in obs {
            batch.push(&o?)?;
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
        collect_vec_step(spec, steps.into_iter().collect::<Result<Vec<_>>>()?)
    }
}
