//! Adam on a flat parameter vector, step for step the arithmetic of burn's
//! `Adam` (betas 0.9 / 0.999, its bias-correction form) with the same
//! per-tensor gradient clipping and learning-rate schedule as
//! [`Optimizer`](crate::Optimizer).

use super::Layout;
use crate::{Error, OptimizerConfig, Result};

const BETA1: f32 = 0.9;
const BETA2: f32 = 0.999;

/// Adam's moments and step count for one network.
#[derive(Debug, Clone)]
pub struct Adam {
    config: OptimizerConfig,
    m: Vec<f32>,
    v: Vec<f32>,
    steps: u64,
}

impl Adam {
    /// Zero moments for `len` parameters; refuses the settings
    /// [`Optimizer::new`](crate::Optimizer::new) refuses.
    pub fn new(config: OptimizerConfig, len: usize) -> Result<Self> {
        // The same checks as the burn optimiser, by building one.
        crate::Optimizer::new(config)?;
        Ok(Self {
            config,
            m: vec![0.0; len],
            v: vec![0.0; len],
            steps: 0,
        })
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The learning rate of the next step.
    pub fn lr(&self) -> f64 {
        self.config.lr.at(self.steps)
    }

    /// One step on `params` with gradients `grads` (same layout, clipped
    /// in place per tensor when the config clips). A non-finite gradient
    /// is refused, naming the tensor and the step, with nothing changed.
    pub fn step(
        &mut self,
        what: &str,
        layout: &Layout,
        params: &mut [f32],
        grads: &mut [f32],
    ) -> Result<()> {
        if params.len() != self.m.len() || grads.len() != params.len() {
            return Err(Error::Shape {
                what: "Adam parameters",
                expected: self.m.len(),
                got: params.len().min(grads.len()),
            });
        }
        for slot in &layout.slots {
            let g = &mut grads[slot.range.clone()];
            let norm_sq: f32 = g.iter().map(|v| v * v).sum();
            if !norm_sq.is_finite() {
                return Err(Error::NotFinite {
                    what: format!("{what}: gradient of {}", slot.name),
                    step: self.steps,
                });
            }
            if let Some(clip) = self.config.grad_clip {
                let coef = (clip / (norm_sq.sqrt() + f32::MIN_POSITIVE)).min(1.0);
                if coef < 1.0 {
                    g.iter_mut().for_each(|v| *v *= coef);
                }
            }
        }
        let lr = self.lr() as f32;
        self.steps += 1;
        let t = self.steps.min(i32::MAX as u64) as i32;
        let bc2_sqrt = (1.0 - BETA2.powi(t)).sqrt();
        let factor = bc2_sqrt / (1.0 - BETA1.powi(t));
        let eps = self.config.epsilon * bc2_sqrt;
        let first = self.steps == 1;
        for (((p, &g), m), v) in params
            .iter_mut()
            .zip(grads.iter())
            .zip(&mut self.m)
            .zip(&mut self.v)
        {
            if first {
                *m = (1.0 - BETA1) * g;
                *v = (1.0 - BETA2) * g * g;
            } else {
                *m = BETA1 * *m + (1.0 - BETA1) * g;
                *v = BETA2 * *v + (1.0 - BETA2) * g * g;
            }
            *p -= lr * (*m * factor / (v.sqrt() + eps));
        }
        Ok(())
    }
}
