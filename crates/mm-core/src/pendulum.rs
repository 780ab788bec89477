//! Pendulum-v1 (gymnasium's dynamics), a known-answer environment for the
//! learners: swing a pendulum up and hold it with a bounded torque.
//!
//! `g = 10`, `m = 1`, `l = 1`, `dt = 0.05`, speed within `+-8`, torque
//! within `+-2` (the normalised action times 2), 200 steps then truncated,
//! reward `-(theta^2 + 0.1 thetadot^2 + 0.001 u^2)` with `theta` wrapped to
//! `[-pi, pi)`. Observation: no map, state `[cos theta, sin theta,
//! thetadot]`. A reset draws `theta` in `[-pi, pi]` and `thetadot` in
//! `[-1, 1]` from the seed.

use crate::{
    ActionSpec, Env, EnvSpec, EpisodeMetrics, Error, ObsSpec, Observation, Result, Step, StepInfo,
    derive_seed,
};

const G: f64 = 10.0;
const M: f64 = 1.0;
const L: f64 = 1.0;
const DT: f64 = 0.05;
const MAX_SPEED: f64 = 8.0;
const MAX_TORQUE: f64 = 2.0;
/// Steps of an episode.
pub const PENDULUM_STEPS: u32 = 200;

/// The pendulum.
#[derive(Debug, Clone, Default)]
pub struct Pendulum {
    theta: f64,
    thetadot: f64,
    steps: u32,
    episode_return: f64,
    started: bool,
}

impl Pendulum {
    /// A pendulum (call [`Env::reset`] before stepping).
    pub fn new() -> Self {
        Self::default()
    }

    fn observe(&self) -> Observation {
        Observation {
            map: Vec::new(),
            state: vec![
                self.theta.cos() as f32,
                self.theta.sin() as f32,
                self.thetadot as f32,
            ],
        }
    }
}

fn uniform(seed: u64, i: u64, low: f64, high: f64) -> f64 {
    let u = (derive_seed(seed, &[i]) >> 11) as f64 / (1u64 << 53) as f64;
    low + (high - low) * u
}

fn wrap(x: f64) -> f64 {
    (x + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
}

impl Env for Pendulum {
    fn spec(&self) -> EnvSpec {
        EnvSpec {
            obs: ObsSpec {
                map_side: 0,
                map_resolution: 0.0,
                state_dim: 3,
            },
            action: ActionSpec { dim: 1 },
        }
    }

    fn reset(&mut self, seed: u64) -> Result<Observation> {
        self.theta = uniform(seed, 0, -std::f64::consts::PI, std::f64::consts::PI);
        self.thetadot = uniform(seed, 1, -1.0, 1.0);
        self.steps = 0;
        self.episode_return = 0.0;
        self.started = true;
        Ok(self.observe())
    }

    fn step(&mut self, action: &[f32]) -> Result<Step> {
        if !self.started {
            return Err(Error::EpisodeOver);
        }
        self.spec().action.check(action)?;
        let u = f64::from(action[0]) * MAX_TORQUE;
        let (th, thdot) = (self.theta, self.thetadot);
        let cost = wrap(th).powi(2) + 0.1 * thdot.powi(2) + 0.001 * u.powi(2);
        let new_thdot = (thdot + (3.0 * G / (2.0 * L) * th.sin() + 3.0 / (M * L * L) * u) * DT)
            .clamp(-MAX_SPEED, MAX_SPEED);
        self.theta = th + new_thdot * DT;
        self.thetadot = new_thdot;
        self.steps += 1;
        self.episode_return -= cost;
        let truncated = self.steps >= PENDULUM_STEPS;
        if truncated {
            self.started = false;
        }
        Ok(Step {
            obs: self.observe(),
            reward: -cost as f32,
            terminated: false,
            truncated,
            info: StepInfo::default(),
        })
    }

    fn episode_metrics(&self) -> EpisodeMetrics {
        EpisodeMetrics {
            steps: self.steps,
            episode_return: self.episode_return,
            ..EpisodeMetrics::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn follows_gymnasium_dynamics() {
        let mut p = Pendulum::new();
        p.reset(3).unwrap_or_else(|e| panic!("{e}"));
        // Known state: hanging at theta = pi/2, at rest, torque +2.
        p.theta = std::f64::consts::FRAC_PI_2;
        p.thetadot = 0.0;
        let s = p.step(&[1.0]).unwrap_or_else(|e| panic!("{e}"));
        // thdot = 0 + (15 sin(pi/2) + 3 * 2) * 0.05 = 1.05; theta += 1.05 * 0.05.
        assert!((p.thetadot - 1.05).abs() < 1e-12);
        assert!((p.theta - (std::f64::consts::FRAC_PI_2 + 0.0525)).abs() < 1e-12);
        let cost = std::f64::consts::FRAC_PI_2.powi(2) + 0.001 * 4.0;
        assert!((f64::from(s.reward) + cost).abs() < 1e-5);
        assert_eq!(s.obs.state.len(), 3);
        // The speed is clamped, angles wrap in the cost.
        p.thetadot = 7.9;
        p.step(&[1.0]).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(p.thetadot, 8.0);
        assert!((wrap(3.0 * std::f64::consts::PI) - (-std::f64::consts::PI)).abs() < 1e-12);
    }

    #[test]
    fn episodes_are_200_steps_and_seeded() {
        let mut p = Pendulum::new();
        let a = p.reset(5).unwrap_or_else(|e| panic!("{e}"));
        let b = Pendulum::new().reset(5).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(a, b);
        for t in 0..200 {
            let s = p.step(&[0.0]).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(s.truncated, t == 199);
        }
        assert!(p.step(&[0.0]).is_err());
        assert_eq!(p.episode_metrics().steps, 200);
        let mut q = Pendulum::new();
        q.reset(1).unwrap_or_else(|e| panic!("{e}"));
        assert!(q.step(&[1.5]).is_err());
        assert!(q.step(&[f32::NAN]).is_err());
    }
}
