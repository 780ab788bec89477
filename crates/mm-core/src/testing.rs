//! Test doubles for code that is generic over the traits of `mm-core`.

use crate::{
    ActionSpec, EnvSpec, EpisodeMetrics, Error, ObsSpec, Observation, Result, Step, StepInfo,
};

/// A one-dimensional environment: the state moves by the action each step and
/// the episode completes after `length` steps. Its reward is the action, so
/// the optimal policy always pushes `+1`. Its 2 x 2 "map" is the sign of the
/// position. The reset seed sets the start position, so seeding is visible.
#[derive(Debug, Clone)]
pub struct LineEnv {
    length: u32,
    position: f32,
    steps: u32,
    metrics: EpisodeMetrics,
    done: bool,
}

impl LineEnv {
    /// An environment whose episodes last `length` steps.
    pub fn new(length: u32) -> Self {
        Self {
            length,
            position: 0.0,
            steps: 0,
            metrics: EpisodeMetrics::default(),
            done: true,
        }
    }

    fn obs(&self) -> Observation {
        let occupied = if self.position > 0.0 { 1.0 } else { 0.0 };
        Observation {
            map: vec![occupied; 4],
            state: vec![self.position],
        }
    }
}

impl crate::Env for LineEnv {
    fn spec(&self) -> EnvSpec {
        EnvSpec {
            obs: ObsSpec {
                map_side: 2,
                map_resolution: 1.0,
                state_dim: 1,
            },
            action: ActionSpec { dim: 1 },
        }
    }

    fn reset(&mut self, seed: u64) -> Result<Observation> {
        self.position = (seed % 7) as f32 - 3.0;
        self.steps = 0;
        self.metrics = EpisodeMetrics::default();
        self.done = false;
        Ok(self.obs())
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        if self.done {
            return Err(Error::EpisodeOver);
        }
        self.spec().action.check(action)?;
        self.position += action[0];
        self.steps += 1;
        let terminated = self.steps >= self.length;
        self.done = terminated;
        self.metrics.steps = self.steps;
        self.metrics.episode_return += f64::from(action[0]);
        self.metrics.completed = terminated;
        Ok(Step {
            obs: self.obs(),
            reward: action[0],
            terminated,
            truncated: false,
            info: StepInfo {
                success: terminated,
                ..StepInfo::default()
            },
        })
    }

    fn episode_metrics(&self) -> EpisodeMetrics {
        self.metrics
    }
}
