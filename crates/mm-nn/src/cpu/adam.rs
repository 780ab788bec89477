//! Adam on a flat parameter vector, step for step the arithmetic of burn's
//! `Adam` (betas 0.9 / 0.999, its bias-correction form) with the same
//! per-tensor gradient clipping and learning-rate schedule as
//! [`Optimizer`](crate::Optimizer).

use super::Layout;
use crate::{Error, OptimizerConfig, Result};

const BETA1: f32 = 0.9;
const BETA2: f32 = 0.999;
/// Gradient entries below this magnitude count as zero (their squares
/// times `1 - BETA2` would be subnormal).
const GRAD_FLOOR: f32 = 1e-15;
/// Moments below this magnitude count as zero (they decay into the
/// subnormal range otherwise).
const MOMENT_FLOOR: f32 = 1e-30;

/// `x`, or 0 when `|x| < floor` (a select, so the loop stays vectorised).
#[inline(always)]
fn flush(x: f32, floor: f32) -> f32 {
    if x.abs() < floor { 0.0 } else { x }
}

/// Adam's moments and step count for one network.
#[derive(Debug, Clone)]
pub struct Adam {
    config: OptimizerConfig,
    pub(crate) m: Vec<f32>,
    pub(crate) v: Vec<f32>,
    pub(crate) steps: u64,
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
        let per_tensor = self.config.clip_norm == crate::ClipNorm::PerTensor;
        let mut total_sq = 0.0f32;
        for slot in &layout.slots {
            let g = &mut grads[slot.range.clone()];
            let norm_sq = sum_squares(g);
            if !norm_sq.is_finite() {
                return Err(Error::NotFinite {
                    what: format!("{what}: gradient of {}", slot.name),
                    step: self.steps,
                });
            }
            total_sq += norm_sq;
            if let (Some(clip), true) = (self.config.grad_clip, per_tensor) {
                let coef = (clip / (norm_sq.sqrt() + f32::MIN_POSITIVE)).min(1.0);
                if coef < 1.0 {
                    g.iter_mut().for_each(|v| *v *= coef);
                }
            }
        }
        if let (Some(clip), false) = (self.config.grad_clip, per_tensor) {
            let coef = crate::global_clip_factor(total_sq.sqrt(), clip);
            if coef < 1.0 {
                grads.iter_mut().for_each(|v| *v *= coef);
            }
        }
        let lr = self.lr() as f32;
        self.steps += 1;
        let t = self.steps.min(i32::MAX as u64) as i32;
        let bc2_sqrt = (1.0 - BETA2.powi(t)).sqrt();
        let factor = bc2_sqrt / (1.0 - BETA1.powi(t));
        let eps = self.config.epsilon * bc2_sqrt;
        let moments = self.m.iter_mut().zip(self.v.iter_mut());
        let all = params.iter_mut().zip(grads.iter()).zip(moments);
        // Denormals are flushed to zero on the way in: a gradient entry that
        // stays at 0 lets its moments decay through the subnormal range for
        // a thousand steps, where every multiply takes a microcode assist
        // (an Adam step measured 34x slower, `cargo bench -p mm-nn`). The
        // flushed values move a parameter by less than `lr * 1e-7` (Adam
        // divides by `sqrt(v) + eps`, eps 1e-8), so this is burn's
        // arithmetic for every value that matters.
        if self.steps == 1 {
            for ((p, &g), (m, v)) in all {
                let g = flush(g, GRAD_FLOOR);
                *m = (1.0 - BETA1) * g;
                *v = (1.0 - BETA2) * g * g;
                *p -= lr * (*m * factor / (v.sqrt() + eps));
            }
        } else {
            for ((p, &g), (m, v)) in all {
                let g = flush(g, GRAD_FLOOR);
                *m = BETA1 * flush(*m, MOMENT_FLOOR) + (1.0 - BETA1) * g;
                *v = BETA2 * flush(*v, MOMENT_FLOOR) + (1.0 - BETA2) * g * g;
                *p -= lr * (*m * factor / (v.sqrt() + eps));
            }
        }
        Ok(())
    }
}

/// The sum of squares in 16 independent lanes (a sequential sum is bound
/// by the latency of one addition per element; only the clipping
/// threshold and the finiteness check read it), entries below
/// [`GRAD_FLOOR`] counted as zero so that no square is subnormal.
fn sum_squares(g: &[f32]) -> f32 {
    const LANES: usize = 16;
    let sq = |v: f32| {
        let v = flush(v, GRAD_FLOOR);
        v * v
    };
    let mut acc = [0.0f32; LANES];
    let mut chunks = g.chunks_exact(LANES);
    for c in &mut chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a += sq(v);
        }
    }
    let tail: f32 = chunks.remainder().iter().map(|&v| sq(v)).sum();
    acc.iter().sum::<f32>() + tail
}
