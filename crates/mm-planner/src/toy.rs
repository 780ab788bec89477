//! A known-answer problem for the planner: a scalar linear system with a
//! quadratic cost, `x' = x + B a`, reward `-(x'^2 + R a^2)`, whose optimal
//! first action over any horizon the Riccati recursion gives
//! ([`optimal_first_action`]); with [`Idle`], an actor proposing 0 and a
//! critic valuing every horizon at 0. Used by the tests and by `cargo
//! xtask verify cem-toy`.

use mm_core::{
    ActMode, ActionDistribution, Imagination, ObsBatch, ObsSpec, Policy, QFunction, WorldModel,
};

/// The input gain.
pub const B: f32 = 0.5;
/// The action cost.
pub const R: f32 = 0.01;

/// One state value, no map.
pub fn spec() -> ObsSpec {
    ObsSpec {
        map_side: 0,
        map_resolution: 0.1,
        state_dim: 1,
    }
}

/// `x' = x + B a`, reward `-(x'^2 + R a^2)`, never ending; one state per
/// environment.
#[derive(Debug, Clone)]
pub struct Toy {
    x: Vec<f32>,
}

impl Toy {
    /// One environment per state.
    pub fn new(x: Vec<f32>) -> Self {
        Self { x }
    }

    fn state(&self, env: usize) -> mm_core::Result<f32> {
        self.x.get(env).copied().ok_or(mm_core::Error::OutOfRange {
            what: "environment index",
            value: env.to_string(),
            allowed: "below the number of toy states",
        })
    }

    fn roll(
        &self,
        env: usize,
        actions: &[f32],
        batch: usize,
        horizon: usize,
    ) -> mm_core::Result<Imagination> {
        let mut rewards = vec![0.0; batch * horizon];
        let mut last = vec![0.0; batch];
        for c in 0..batch {
            let mut x = self.state(env)?;
            for k in 0..horizon {
                let a = actions[c * horizon + k];
                x += B * a;
                rewards[c * horizon + k] = -(x * x + R * a * a);
            }
            last[c] = x;
        }
        Ok(Imagination {
            batch,
            horizon,
            rewards,
            continues: vec![1.0; batch * horizon],
            final_obs: ObsBatch::from_parts(spec(), vec![], last)?,
            actions: actions.to_vec(),
        })
    }
}

impl WorldModel for Toy {
    fn reset_env(&mut self, _env: usize) -> mm_core::Result<()> {
        Ok(())
    }

    fn observe(&mut self, obs: &ObsBatch, _prev: &[f32]) -> mm_core::Result<()> {
        self.x = obs.states.clone();
        Ok(())
    }

    fn imagine(
        &mut self,
        env: usize,
        actions: &[f32],
        batch: usize,
        horizon: usize,
    ) -> mm_core::Result<Imagination> {
        self.roll(env, actions, batch, horizon)
    }

    fn imagine_with_policy(
        &mut self,
        env: usize,
        batch: usize,
        horizon: usize,
        policy: &mut dyn FnMut(&ObsBatch, &mut [f32]) -> mm_core::Result<()>,
    ) -> mm_core::Result<Imagination> {
        let mut actions = vec![0.0; batch * horizon];
        let mut xs = vec![self.state(env)?; batch];
        for k in 0..horizon {
            let obs = ObsBatch::from_parts(spec(), vec![], xs.clone())?;
            let mut a = vec![0.0; batch];
            policy(&obs, &mut a)?;
            for c in 0..batch {
                actions[c * horizon + k] = a[c];
                xs[c] += B * a[c];
            }
        }
        self.roll(env, &actions, batch, horizon)
    }
}

/// Proposes doing nothing (the search must find the optimum itself) and
/// values nothing beyond the horizon.
#[derive(Debug)]
pub struct Idle;

impl Policy for Idle {
    fn act(&mut self, _obs: &ObsBatch, _mode: ActMode, out: &mut [f32]) -> mm_core::Result<()> {
        out.fill(0.0);
        Ok(())
    }
}

/// A proposal of nothing with a spread of 1 (the whole action range).
impl ActionDistribution for Idle {
    fn action_distribution(
        &mut self,
        _obs: &ObsBatch,
        mean: &mut [f32],
        std: &mut [f32],
    ) -> mm_core::Result<()> {
        mean.fill(0.0);
        std.fill(1.0);
        Ok(())
    }
}

/// No value beyond the horizon.
impl QFunction for Idle {
    fn q_values(&mut self, _o: &ObsBatch, _a: &[f32], out: &mut [f32]) -> mm_core::Result<()> {
        out.fill(0.0);
        Ok(())
    }
}

/// The optimal first action of the finite-horizon problem (Riccati):
/// `V_k(x) = -P_k x^2`, `P_H = 0`, `a_k = -(1 + P) B x / ((1 + P) B^2 + R)`.
pub fn optimal_first_action(x: f64, horizon: usize) -> f64 {
    let (b, r) = (f64::from(B), f64::from(R));
    let mut p = 0.0;
    let mut gain = 0.0;
    for _ in 0..horizon {
        let s = 1.0 + p;
        gain = s * b / (s * b * b + r);
        p = s * r / (s * b * b + r);
    }
    -gain * x
}
