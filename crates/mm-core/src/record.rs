//! Records of experience: single transitions and whole episodes.

use serde::{Deserialize, Serialize};

use crate::{EpisodeMetrics, Error, Observation, Result, StepInfo};

/// One transition `(o, a, r, o')` with its flags.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    /// Index of the environment it came from, within its vector.
    pub env_index: usize,
    /// Observation before the action.
    pub obs: Observation,
    /// Normalised action.
    pub action: Vec<f32>,
    /// Reward.
    pub reward: f32,
    /// Observation after the action (the episode's last if it ended).
    pub next_obs: Observation,
    /// Terminal: do not bootstrap from `next_obs`.
    pub terminated: bool,
    /// Truncated: the episode ended but learners bootstrap.
    pub truncated: bool,
    /// Per-step flags.
    pub info: StepInfo,
}

/// A whole episode, in order: `observations` has one more element than the
/// per-step arrays (the observation after the last action).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Episode {
    /// `o_0 .. o_T`.
    pub observations: Vec<Observation>,
    /// `a_0 .. a_{T-1}`.
    pub actions: Vec<Vec<f32>>,
    /// `r_0 .. r_{T-1}`.
    pub rewards: Vec<f32>,
    /// Per-step flags.
    pub infos: Vec<StepInfo>,
    /// Whether the last step was terminal (rather than truncated).
    pub terminated: bool,
    /// Metrics of the episode.
    pub metrics: EpisodeMetrics,
}

impl Episode {
    /// Starts an episode from its first observation.
    pub fn start(first: Observation) -> Self {
        Self {
            observations: vec![first],
            ..Self::default()
        }
    }

    /// Number of steps (transitions).
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// Whether no step has been taken.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// Appends a step.
    pub fn push(&mut self, action: Vec<f32>, reward: f32, next: Observation, info: StepInfo) {
        self.actions.push(action);
        self.rewards.push(reward);
        self.infos.push(info);
        self.observations.push(next);
    }

    /// Checks the invariant between the arrays' lengths.
    pub fn validate(&self) -> Result<()> {
        let t = self.actions.len();
        for (what, got) in [
            ("episode observations", self.observations.len()),
            ("episode rewards", self.rewards.len() + 1),
            ("episode infos", self.infos.len() + 1),
        ] {
            if got != t + 1 {
                return Err(Error::Shape {
                    what,
                    expected: t + 1,
                    got,
                });
            }
        }
        Ok(())
    }

    /// Transition `i` as a [`Transition`] (copies).
    pub fn transition(&self, i: usize) -> Transition {
        let last = i + 1 == self.len();
        Transition {
            env_index: 0,
            obs: self.observations[i].clone(),
            action: self.actions[i].clone(),
            reward: self.rewards[i],
            next_obs: self.observations[i + 1].clone(),
            terminated: last && self.terminated,
            truncated: last && !self.terminated,
            info: self.infos[i],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_keeps_one_more_observation_than_steps() {
        let obs = |v: f32| Observation {
            map: vec![],
            state: vec![v],
        };
        let mut ep = Episode::start(obs(0.0));
        ep.push(vec![0.5], 1.0, obs(1.0), StepInfo::default());
        ep.push(vec![-0.5], 2.0, obs(2.0), StepInfo::default());
        ep.terminated = true;
        ep.validate().expect("consistent");
        assert_eq!(ep.len(), 2);
        let t = ep.transition(1);
        assert_eq!(t.obs.state, vec![1.0]);
        assert_eq!(t.next_obs.state, vec![2.0]);
        assert!(t.terminated && !t.truncated);
        assert!(!ep.transition(0).terminated);
        ep.rewards.pop();
        assert!(ep.validate().is_err());
    }
}
