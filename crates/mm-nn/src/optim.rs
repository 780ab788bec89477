//! Adam with the paper's learning-rate schedule and gradient clipping.

use burn::module::Module;
use burn::optim::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::Gradients;
use burn::tensor::Tensor;
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The learning rate over update steps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LrSchedule {
    /// At step 0.
    pub start: f64,
    /// From `steps` on.
    pub end: f64,
    /// Steps of the linear decay (0: `start` throughout).
    pub steps: u64,
}

impl LrSchedule {
    /// The paper's schedule (section 5.1): 1e-4 decayed linearly to 1e-6
    /// over `steps` updates.
    pub fn paper(steps: u64) -> Self {
        Self {
            start: 1e-4,
            end: 1e-6,
            steps,
        }
    }

    /// A constant rate.
    pub fn constant(lr: f64) -> Self {
        Self {
            start: lr,
            end: lr,
            steps: 0,
        }
    }

    /// The rate at update `step`.
    pub fn at(&self, step: u64) -> f64 {
        if self.steps == 0 {
            return self.start;
        }
        if step >= self.steps {
            return self.end;
        }
        let f = step as f64 / self.steps as f64;
        self.start + (self.end - self.start) * f
    }
}

/// Settings of an [`Optimizer`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OptimizerConfig {
    /// The learning rate over steps.
    pub lr: LrSchedule,
    /// Clip each parameter's gradient to this L2 norm (burn clips per
    /// parameter tensor), or not at all.
    pub grad_clip: Option<f32>,
    /// Adam's epsilon (PyTorch's default 1e-8).
    pub epsilon: f32,
}

impl OptimizerConfig {
    /// Adam with PyTorch's defaults, no clipping.
    pub fn adam(lr: LrSchedule) -> Self {
        Self {
            lr,
            grad_clip: None,
            epsilon: 1e-8,
        }
    }
}

/// Adam over one module, counting its steps for the schedule.
#[derive(Clone)]
pub struct Optimizer {
    pub(crate) inner: ModuleOptimizer,
    config: OptimizerConfig,
    pub(crate) steps: u64,
}

impl std::fmt::Debug for Optimizer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Optimizer")
            .field("config", &self.config)
            .field("steps", &self.steps)
            .finish_non_exhaustive()
    }
}

impl Optimizer {
    /// A fresh optimiser (no moments yet).
    pub fn new(config: OptimizerConfig) -> Result<Self> {
        let lr_ok = |v: f64| v.is_finite() && v >= 0.0;
        if !lr_ok(config.lr.start) || !lr_ok(config.lr.end) {
            return Err(Error::Config(format!(
                "learning rate {:?} must be finite and non-negative",
                config.lr
            )));
        }
        if config
            .grad_clip
            .is_some_and(|c| !(c.is_finite() && c > 0.0))
        {
            return Err(Error::Config(format!(
                "gradient clip {:?} must be positive",
                config.grad_clip
            )));
        }
        let mut adam = AdamConfig::new().with_epsilon(config.epsilon);
        if let Some(c) = config.grad_clip {
            adam = adam.with_grad_clipping(Some(GradientClippingConfig::Norm(c)));
        }
        Ok(Self {
            inner: adam.init(),
            config,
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

    /// Minimises `loss` (a one-value tensor) over `module`'s parameters: a
    /// NaN or infinite loss is an error naming `what` and the step, and the
    /// module is returned unchanged in the error's place by the caller
    /// keeping its copy.
    pub fn minimise<M: Module>(&mut self, what: &str, loss: Tensor<1>, module: M) -> Result<M> {
        let value = loss.clone().into_scalar::<f32>();
        if !value.is_finite() {
            return Err(Error::NotFinite {
                what: format!("{what} ({value})"),
                step: self.steps,
            });
        }
        let grads = loss.backward();
        Ok(self.apply(grads, module))
    }

    /// One step on gradients already computed (for several modules sharing
    /// one backward pass: each takes its own parameters' gradients).
    pub fn apply<M: Module>(&mut self, grads: Gradients, module: M) -> M {
        let grads = GradientsParams::from_grads(grads, &module);
        let lr = self.lr();
        self.steps += 1;
        self.inner.step(lr, module, grads)
    }
}
