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

/// Which norm `grad_clip` bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ClipNorm {
    /// Each parameter tensor's gradient separately (burn's
    /// `GradientClippingConfig::Norm`).
    #[default]
    PerTensor,
    /// The norm of all the optimiser's gradients together (PyTorch's
    /// `clip_grad_norm_`: scaled by `clip / (norm + 1e-6)` when above),
    /// as RLlib's SAC clips (N^2M^2's `grad_clip = 10`).
    Global,
}

/// Settings of an [`Optimizer`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OptimizerConfig {
    /// The learning rate over steps.
    pub lr: LrSchedule,
    /// Clip the gradient to this L2 norm (see `clip_norm`), or not at all.
    pub grad_clip: Option<f32>,
    /// Which norm `grad_clip` bounds.
    #[serde(default)]
    pub clip_norm: ClipNorm,
    /// Adam's epsilon (PyTorch's default 1e-8).
    pub epsilon: f32,
}

impl OptimizerConfig {
    /// Adam with PyTorch's defaults, no clipping.
    pub fn adam(lr: LrSchedule) -> Self {
        Self {
            lr,
            grad_clip: None,
            clip_norm: ClipNorm::PerTensor,
            epsilon: 1e-8,
        }
    }
}

/// The factor PyTorch's `clip_grad_norm_` scales gradients by: 1 below
/// `clip`, `clip / (norm + 1e-6)` above.
pub fn global_clip_factor(norm: f32, clip: f32) -> f32 {
    (clip / (norm + 1e-6)).min(1.0)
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
        if let (Some(c), ClipNorm::PerTensor) = (config.grad_clip, config.clip_norm) {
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
        let mut grads = GradientsParams::from_grads(grads, &module);
        if let (Some(clip), ClipNorm::Global) = (self.config.grad_clip, self.config.clip_norm) {
            clip_global(&mut grads, &module, clip);
        }
        let lr = self.lr();
        self.steps += 1;
        self.inner.step(lr, module, grads)
    }
}

/// Scales every gradient of `module`'s parameters in `grads` by
/// [`global_clip_factor`] of their joint L2 norm.
fn clip_global<M: Module>(grads: &mut GradientsParams, module: &M, clip: f32) {
    use burn::module::{ModuleVisitor, Param, ParamId};
    struct Ids(Vec<(ParamId, usize)>);
    impl ModuleVisitor for Ids {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0.push((param.id, D));
        }
    }
    let mut ids = Ids(Vec::new());
    module.visit(&mut ids);
    fn squares<const D: usize>(grads: &GradientsParams, id: ParamId) -> f32 {
        grads
            .get::<D>(id)
            .map_or(0.0, |g| g.powi_scalar(2).sum().into_scalar::<f32>())
    }
    fn scale<const D: usize>(grads: &mut GradientsParams, id: ParamId, f: f32) {
        if let Some(g) = grads.remove::<D>(id) {
            grads.register::<D>(id, g.mul_scalar(f));
        }
    }
    let mut total = 0.0f32;
    for &(id, d) in &ids.0 {
        total += match d {
            1 => squares::<1>(grads, id),
            2 => squares::<2>(grads, id),
            3 => squares::<3>(grads, id),
            4 => squares::<4>(grads, id),
            _ => 0.0,
        };
    }
    let f = global_clip_factor(total.sqrt(), clip);
    if f < 1.0 {
        for &(id, d) in &ids.0 {
            match d {
                1 => scale::<1>(grads, id, f),
                2 => scale::<2>(grads, id, f),
                3 => scale::<3>(grads, id, f),
                4 => scale::<4>(grads, id, f),
                _ => {}
            }
        }
    }
}
