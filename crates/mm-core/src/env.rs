//! Environments, singly ([`Env`]) and stepped together ([`VecEnv`]).

use serde::{Deserialize, Serialize};

use crate::{
    ActionSpec, EpisodeMetrics, ObsBatch, ObsSpec, Observation, Result, derive_seed, obs::check_len,
};

/// Observation and action shapes of an environment.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Observation shape.
    pub obs: ObsSpec,
    /// Action shape.
    pub action: ActionSpec,
}

/// Per-step flags: what the paper's metrics and AES's task criticality count.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct StepInfo {
    /// The arm's IK had no acceptable solution for the desired EE pose.
    pub ik_failure: bool,
    /// The commanded base motion collided (the base stayed where it was).
    pub collision: bool,
    /// Index of the goal the EE motion generator is heading for.
    pub subgoal: usize,
    /// The task was completed on this step.
    pub success: bool,
    /// Joint motion on this step exceeded the arm's velocity limit.
    pub joint_speed_violation: bool,
    /// Control periods the step covered: 1, or the periods an action was
    /// held for under [`Env::set_action_repeat`] (fewer when the episode
    /// ended inside them). A learner bootstraps past the step with
    /// `gamma^periods`, as the step's reward is `sum_t gamma^t r_t` over
    /// them (N^2M^2's `custom_sac.py`).
    #[serde(default = "one_period")]
    pub periods: u32,
}

fn one_period() -> u32 {
    1
}

impl Default for StepInfo {
    fn default() -> Self {
        Self {
            ik_failure: false,
            collision: false,
            subgoal: 0,
            success: false,
            joint_speed_violation: false,
            periods: 1,
        }
    }
}

/// The outcome of one [`Env::step`].
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// Observation after the step.
    pub obs: Observation,
    /// Reward for the step.
    pub reward: f32,
    /// The episode ended in a terminal state (no bootstrapping past it).
    pub terminated: bool,
    /// The episode was cut short (failure threshold or step limit); learners
    /// bootstrap from `obs`.
    pub truncated: bool,
    /// Per-step flags.
    pub info: StepInfo,
}

impl Step {
    /// Whether the episode is over, for either reason.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// An environment.
///
/// Actions are normalised to `[-1, 1]^dim`; an action that is not finite or is
/// out of range is rejected with [`crate::Error::InvalidAction`] and never
/// reaches the state.
pub trait Env: Send {
    /// Observation and action shapes.
    fn spec(&self) -> EnvSpec;

    /// Starts a new episode whose randomness comes from `seed` alone.
    fn reset(&mut self, seed: u64) -> Result<Observation>;

    /// Advances one step.
    fn step(&mut self, action: &[f32]) -> Result<Step>;

    /// Metrics of the current (or just finished) episode.
    fn episode_metrics(&self) -> EpisodeMetrics;

    /// Makes every following [`Env::step`] repeat its action `repeat`
    /// times (frame skip, as N^2M^2's `TaskSettableEnvSkip`, mobile-rl
    /// `scripts/modulation/utils.py`): the step's reward is
    /// `sum_t discount^t r_t` over the repeats, the episode may end on any
    /// of them, and the step's flags are those of any repeat. An
    /// environment that cannot repeat refuses anything but 1 (the default).
    fn set_action_repeat(&mut self, repeat: u32, discount: f32) -> Result<()> {
        let _ = discount;
        refuse_repeat(repeat)
    }

    /// Tells the environment how many environment steps the training loop
    /// has taken (summed over a vector's environments), for a curriculum
    /// the environment keeps over its training tasks: each following
    /// [`Env::reset`] may read it. Environments without one ignore it
    /// (the default).
    fn set_env_steps(&mut self, env_steps: u64) {
        let _ = env_steps;
    }
}

/// The error of an environment without action repeat asked for `repeat`.
fn refuse_repeat(repeat: u32) -> Result<()> {
    if repeat == 1 {
        Ok(())
    } else {
        Err(crate::Error::OutOfRange {
            what: "action repeat",
            value: repeat.to_string(),
            allowed: "1 (this environment does not repeat actions)",
        })
    }
}

/// Combines the steps of one action repeated: `step` is called until it
/// has run `repeat` times or the episode ends; the reward is
/// `sum_t discount^t r_t`, the flags are set when any repeat set them
/// (the goal index is the last one), the observation is the last, and
/// `info.periods` counts the periods run.
/// For environments implementing [`Env::set_action_repeat`].
pub fn repeat_step(
    repeat: u32,
    discount: f32,
    mut step: impl FnMut() -> Result<Step>,
) -> Result<Step> {
    let mut out = step()?;
    let mut weight = 1.0f32;
    for _ in 1..repeat {
        if out.done() {
            break;
        }
        let next = step()?;
        weight *= discount;
        out.reward += weight * next.reward;
        out.obs = next.obs;
        out.terminated = next.terminated;
        out.truncated = next.truncated;
        let (a, b) = (&mut out.info, next.info);
        a.ik_failure |= b.ik_failure;
        a.collision |= b.collision;
        a.success |= b.success;
        a.joint_speed_violation |= b.joint_speed_violation;
        a.subgoal = b.subgoal;
        a.periods += b.periods;
    }
    Ok(out)
}

impl<E: Env + ?Sized> Env for Box<E> {
    fn spec(&self) -> EnvSpec {
        (**self).spec()
    }
    fn reset(&mut self, seed: u64) -> Result<Observation> {
        (**self).reset(seed)
    }
    fn step(&mut self, action: &[f32]) -> Result<Step> {
        (**self).step(action)
    }
    fn episode_metrics(&self) -> EpisodeMetrics {
        (**self).episode_metrics()
    }
    fn set_action_repeat(&mut self, repeat: u32, discount: f32) -> Result<()> {
        (**self).set_action_repeat(repeat, discount)
    }
    fn set_env_steps(&mut self, env_steps: u64) {
        (**self).set_env_steps(env_steps);
    }
}

/// The outcome of one [`VecEnv::step`], one entry per environment.
#[derive(Debug, Clone, PartialEq)]
pub struct VecStep {
    /// Next observations. For an environment whose episode just ended this is
    /// the first observation of its next episode (auto-reset); the last
    /// observation of the finished episode is in `final_obs`.
    pub obs: ObsBatch,
    /// Rewards.
    pub rewards: Vec<f32>,
    /// Terminal flags.
    pub terminated: Vec<bool>,
    /// Truncation flags.
    pub truncated: Vec<bool>,
    /// Per-step flags.
    pub infos: Vec<StepInfo>,
    /// The last observation of each episode that ended on this step.
    pub final_obs: Vec<Option<Observation>>,
    /// The metrics of each episode that ended on this step.
    pub finished: Vec<Option<EpisodeMetrics>>,
}

/// `N` environments stepped together with auto-reset.
///
/// Episode `j` of environment `i` is reset with
/// `derive_seed(seed, &[i, j])`, so results do not depend on how (or on how
/// many threads) the environments are stepped.
pub trait VecEnv {
    /// Shapes of each environment.
    fn spec(&self) -> EnvSpec;

    /// Number of environments.
    fn num_envs(&self) -> usize;

    /// Resets every environment and returns the first observations.
    fn reset(&mut self) -> Result<ObsBatch>;

    /// Steps every environment with its action (`actions` is `[num_envs, dim]`
    /// row-major), resetting those whose episode ends.
    fn step(&mut self, actions: &[f32]) -> Result<VecStep>;

    /// [`Env::set_action_repeat`] on every environment (a frame-skip
    /// curriculum calls it between steps). Vectors of environments that
    /// cannot repeat refuse anything but 1 (the default).
    fn set_action_repeat(&mut self, repeat: u32, discount: f32) -> Result<()> {
        let _ = discount;
        refuse_repeat(repeat)
    }

    /// [`Env::set_env_steps`] on every environment (the training loop
    /// calls it before each step); the default ignores it.
    fn set_env_steps(&mut self, env_steps: u64) {
        let _ = env_steps;
    }
}

/// The outcome of stepping one environment of a vector with auto-reset.
#[derive(Debug, Clone, PartialEq)]
pub struct AutoResetStep {
    /// The step itself (its `obs` is the last of the episode if it ended).
    pub step: Step,
    /// The first observation of the next episode, if the episode ended.
    pub reset_obs: Option<Observation>,
    /// The finished episode's metrics, if it ended.
    pub finished: Option<EpisodeMetrics>,
}

/// Steps `env` (environment `index` of a vector seeded with `seed`, on its
/// episode `*episode`) and resets it when the episode ends, advancing
/// `*episode`. Shared by every [`VecEnv`] so that they all derive seeds alike.
pub fn step_with_auto_reset<E: Env + ?Sized>(
    env: &mut E,
    seed: u64,
    index: usize,
    episode: &mut u64,
    action: &[f32],
) -> Result<AutoResetStep> {
    let step = env.step(action)?;
    if !step.done() {
        return Ok(AutoResetStep {
            step,
            reset_obs: None,
            finished: None,
        });
    }
    let finished = Some(env.episode_metrics());
    *episode += 1;
    let reset_obs = Some(env.reset(episode_seed(seed, index, *episode))?);
    Ok(AutoResetStep {
        step,
        reset_obs,
        finished,
    })
}

/// The reset seed of episode `episode` of environment `index`.
pub fn episode_seed(seed: u64, index: usize, episode: u64) -> u64 {
    derive_seed(seed, &[index as u64, episode])
}

/// Collects per-environment [`AutoResetStep`]s into a [`VecStep`].
pub fn collect_vec_step(spec: EnvSpec, steps: Vec<AutoResetStep>) -> Result<VecStep> {
    let n = steps.len();
    let mut out = VecStep {
        obs: ObsBatch::with_capacity(spec.obs, n),
        rewards: Vec::with_capacity(n),
        terminated: Vec::with_capacity(n),
        truncated: Vec::with_capacity(n),
        infos: Vec::with_capacity(n),
        final_obs: Vec::with_capacity(n),
        finished: Vec::with_capacity(n),
    };
    for s in steps {
        out.rewards.push(s.step.reward);
        out.terminated.push(s.step.terminated);
        out.truncated.push(s.step.truncated);
        out.infos.push(s.step.info);
        out.finished.push(s.finished);
        match s.reset_obs {
            Some(first) => {
                out.obs.push(&first)?;
                out.final_obs.push(Some(s.step.obs));
            }
            None => {
                out.obs.push(&s.step.obs)?;
                out.final_obs.push(None);
            }
        }
    }
    Ok(out)
}

/// A [`VecEnv`] that steps its environments one after the other on the
/// calling thread. The reference implementation: parallel vectors must give
/// bit-identical results.
#[derive(Debug)]
pub struct SequentialVecEnv<E> {
    envs: Vec<E>,
    episodes: Vec<u64>,
    seed: u64,
}

impl<E: Env> SequentialVecEnv<E> {
    /// A vector of `envs`, seeded with `seed`. Panics if `envs` is empty.
    pub fn new(envs: Vec<E>, seed: u64) -> Self {
        assert!(
            !envs.is_empty(),
            "a vector environment needs at least one environment"
        );
        let episodes = vec![0; envs.len()];
        Self {
            envs,
            episodes,
            seed,
        }
    }

    /// The environments.
    pub fn envs(&self) -> &[E] {
        &self.envs
    }
}

impl<E: Env> VecEnv for SequentialVecEnv<E> {
    fn spec(&self) -> EnvSpec {
        self.envs[0].spec()
    }

    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    fn reset(&mut self) -> Result<ObsBatch> {
        let spec = self.spec();
        let mut batch = ObsBatch::with_capacity(spec.obs, self.envs.len());
        for (i, env) in self.envs.iter_mut().enumerate() {
            batch.push(&env.reset(episode_seed(self.seed, i, self.episodes[i]))?)?;
        }
        Ok(batch)
    }

    fn step(&mut self, actions: &[f32]) -> Result<VecStep> {
        let spec = self.spec();
        let dim = spec.action.dim;
        check_len("batched actions", self.envs.len() * dim, actions.len())?;
        let mut steps = Vec::with_capacity(self.envs.len());
        for (i, (env, episode)) in self.envs.iter_mut().zip(&mut self.episodes).enumerate() {
            let action = &actions[i * dim..(i + 1) * dim];
            steps.push(step_with_auto_reset(env, self.seed, i, episode, action)?);
        }
        collect_vec_step(spec, steps)
    }

    fn set_action_repeat(&mut self, repeat: u32, discount: f32) -> Result<()> {
        self.envs
            .iter_mut()
            .try_for_each(|e| e.set_action_repeat(repeat, discount))
    }

    fn set_env_steps(&mut self, env_steps: u64) {
        for env in &mut self.envs {
            env.set_env_steps(env_steps);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::LineEnv;

    #[test]
    fn sequential_vec_env_auto_resets_with_derived_seeds() {
        let envs = (0..3).map(|_| LineEnv::new(4)).collect();
        let mut vec = SequentialVecEnv::new(envs, 11);
        let first = vec.reset().expect("reset");
        assert_eq!(first.len(), 3);
        let mut finished = 0;
        for _ in 0..8 {
            let out = vec.step(&[1.0, 1.0, 1.0]).expect("step");
            for i in 0..3 {
                assert_eq!(out.final_obs[i].is_some(), out.finished[i].is_some());
                if let Some(m) = &out.finished[i] {
                    finished += 1;
                    assert!(m.completed);
                    assert_eq!(m.steps, 4);
                }
            }
        }
        assert_eq!(finished, 6);
        assert!(vec.step(&[1.0, 1.0]).is_err(), "wrong action count");
        assert!(vec.step(&[1.0, f32::NAN, 1.0]).is_err(), "NaN action");
        assert!(vec.set_action_repeat(1, 0.9).is_ok());
        let err = vec
            .set_action_repeat(3, 0.9)
            .expect_err("LineEnv cannot repeat");
        assert!(err.to_string().contains("action repeat"), "{err}");
    }

    fn step_of(reward: f32, done: bool, ik: bool, subgoal: usize) -> Step {
        Step {
            obs: Observation {
                map: vec![],
                state: vec![reward],
            },
            reward,
            terminated: false,
            truncated: done,
            info: StepInfo {
                ik_failure: ik,
                subgoal,
                ..StepInfo::default()
            },
        }
    }

    #[test]
    fn repeat_step_discounts_rewards_ors_flags_and_stops_at_the_end() {
        let script = [
            step_of(1.0, false, false, 0),
            step_of(2.0, false, true, 1),
            step_of(4.0, false, false, 1),
        ];
        let mut calls = 0;
        let s = repeat_step(3, 0.5, || {
            calls += 1;
            Ok(script[calls - 1].clone())
        })
        .expect("step");
        assert_eq!(calls, 3);
        assert_eq!(s.reward, 1.0 + 0.5 * 2.0 + 0.25 * 4.0);
        assert!(s.info.ik_failure, "a failure in any repeat is the step's");
        assert_eq!(s.info.subgoal, 1);
        assert_eq!(s.obs.state, vec![4.0], "the last observation");
        assert_eq!(s.info.periods, 3);

        let ends = [step_of(1.0, false, false, 0), step_of(3.0, true, false, 0)];
        let mut calls = 0;
        let s = repeat_step(8, 0.5, || {
            calls += 1;
            Ok(ends[calls - 1].clone())
        })
        .expect("step");
        assert_eq!(calls, 2, "no step past the episode's end");
        assert_eq!(s.info.periods, 2, "the periods that ran");
        assert!(s.truncated);
        assert_eq!(s.reward, 2.5);
    }
}
