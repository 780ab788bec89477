//! The one filtering step and the one imagination loop of the world model,
//! written once over [`Kernels`]: the operations a step needs on flat
//! row-major buffers. [`CpuKernels`] runs them on `mm-nn`'s CPU path,
//! [`BurnKernels`] on burn's tensors (the route to a GPU backend); the two
//! draw the same random numbers in the same order, so they differ only by
//! float rounding (`tests/rssm.rs`, `cpu_inference_equals_burn`).

use burn::tensor::activation::{sigmoid, softmax};
use burn::tensor::{Device, Tensor};
use mm_core::{Imagination, ObsBatch, ObsSpec};
use mm_nn::{TwoHot, symexp};
use rand_chacha::ChaCha8Rng;

use crate::dist::{sample_one_hot, unimix_probs};
use crate::error::check_len;
use crate::fast::{FastNet, Scratch};
use crate::model::RssmNet;
use crate::world_model::{Actions, Belief, Imagined, to_vec};
use crate::{Error, ImaginationMode, Result, RssmConfig};

/// What one filtering or imagination step computes, on rows of flat
/// buffers (`h` `[rows, deter]`, `z` `[rows, stoch * classes]`, features
/// `[rows, deter + stoch * classes]`).
pub(crate) trait Kernels {
    /// The model's sizes.
    fn config(&self) -> &RssmConfig;
    /// `h <- f(h, z, a)`.
    fn step(&mut self, h: &mut Vec<f32>, z: &[f32], actions: &[f32], rows: usize) -> Result<()>;
    /// The prior `p(z | h)` with unimix, `[rows, stoch * classes]`.
    fn prior_probs(&mut self, h: &[f32], rows: usize, out: &mut Vec<f32>) -> Result<()>;
    /// The posterior `q(z | h, e(o))` with unimix.
    fn post_probs(
        &mut self,
        h: &[f32],
        obs: &ObsBatch,
        rows: usize,
        out: &mut Vec<f32>,
    ) -> Result<()>;
    /// The decoded observations of features (occupancy probabilities, raw
    /// states).
    fn decode(&mut self, feat: &[f32], rows: usize) -> Result<ObsBatch>;
    /// Expected rewards and continuation probabilities of features.
    fn reward_cont(
        &mut self,
        feat: &[f32],
        rows: usize,
        rewards: &mut Vec<f32>,
        conts: &mut Vec<f32>,
    ) -> Result<()>;
}

/// `[h, z]` rows.
pub(crate) fn cat_rows(h: &[f32], d: usize, z: &[f32], sf: usize, rows: usize, out: &mut Vec<f32>) {
    out.clear();
    for r in 0..rows {
        out.extend_from_slice(&h[r * d..(r + 1) * d]);
        out.extend_from_slice(&z[r * sf..(r + 1) * sf]);
    }
}

/// The layout of decoded observations: the model's map side and state
/// width; no resolution (a decoded map is in the robot's frame, in cells).
pub(crate) fn decoded_spec(c: &RssmConfig) -> ObsSpec {
    ObsSpec {
        map_side: c.encoder.map_side,
        map_resolution: 0.0,
        state_dim: c.encoder.state_dim,
    }
}

/// Folds each row's new observation into its belief: `h = f(h, z, a_prev)`
/// then `z ~ q(z | h, e(o))`; rows with `first` set start afresh (`h = 0`)
/// (shapes already checked).
pub(crate) fn filter(
    k: &mut (impl Kernels + ?Sized),
    rng: &mut ChaCha8Rng,
    belief: &mut Belief,
    obs: &ObsBatch,
    prev_actions: &[f32],
    first: &[bool],
) -> Result<()> {
    let (d, classes) = (k.config().deter, k.config().classes);
    let n = belief.len;
    let mut h = belief.deter.clone();
    // Rows are independent through the step; rows starting an episode are
    // set to h = 0 after it.
    k.step(&mut h, &belief.stoch, prev_actions, n)?;
    for (i, &f) in first.iter().enumerate() {
        if f {
            h[i * d..(i + 1) * d].fill(0.0);
        }
    }
    let mut probs = Vec::new();
    k.post_probs(&h, obs, n, &mut probs)?;
    belief.stoch = sample_one_hot(&probs, classes, rng);
    belief.deter = h;
    Ok(())
}

/// Imagines `horizon` steps from `start` (shapes already checked): actions
/// given or drawn from a policy on the decoded observations; in latent mode
/// `z` from the prior, in decode-and-re-encode mode (paper equation 7)
/// `o_hat` decoded from `(h, z_prior)` and `z` from the posterior of it.
pub(crate) fn imagine(
    k: &mut (impl Kernels + ?Sized),
    rng: &mut ChaCha8Rng,
    start: &Belief,
    horizon: usize,
    mode: ImaginationMode,
    mut actions: Actions<'_>,
    keep_steps: bool,
) -> Result<Imagined> {
    let c = k.config();
    let n = start.len;
    let (d, sf, ad, classes) = (c.deter, c.stoch_flat(), c.action_dim, c.classes);
    let spec = decoded_spec(c);
    let mut h = start.deter.clone();
    let mut z = start.stoch.clone();
    let mut out = Imagined {
        imagination: Imagination {
            batch: n,
            horizon,
            rewards: vec![0.0; n * horizon],
            continues: vec![0.0; n * horizon],
            final_obs: ObsBatch::with_capacity(spec, 0),
            actions: vec![0.0; n * horizon * ad],
        },
        steps: Vec::new(),
        belief: start.clone(),
        features: Vec::new(),
    };
    let (mut feat, mut probs) = (Vec::new(), Vec::new());
    let on_features = matches!(actions, Actions::Features(_));
    if on_features {
        out.features.reserve((horizon + 1) * n * (d + sf));
        cat_rows(&h, d, &z, sf, n, &mut feat);
        out.features.extend_from_slice(&feat);
    }
    let (mut rewards, mut conts) = (Vec::new(), Vec::new());
    let mut step_actions = vec![0.0f32; n * ad];
    let mut obs_now: Option<ObsBatch> = None;
    for step in 0..horizon {
        match &mut actions {
            Actions::Given(a) => {
                for r in 0..n {
                    let src = &a[(r * horizon + step) * ad..(r * horizon + step + 1) * ad];
                    step_actions[r * ad..(r + 1) * ad].copy_from_slice(src);
                }
            }
            Actions::Policy(policy) => {
                let obs = match obs_now.take() {
                    Some(o) => o,
                    None => {
                        cat_rows(&h, d, &z, sf, n, &mut feat);
                        k.decode(&feat, n)?
                    }
                };
                policy(&obs, &mut step_actions)?;
                check_len("imagine: policy actions", n * ad, step_actions.len())?;
            }
            Actions::Features(policy) => {
                // The features of this step are the last block kept.
                let block = n * (d + sf);
                let from = out.features.len() - block;
                policy(&out.features[from..], &mut step_actions)?;
                check_len("imagine: policy actions", n * ad, step_actions.len())?;
            }
        }
        for r in 0..n {
            out.imagination.actions[(r * horizon + step) * ad..(r * horizon + step + 1) * ad]
                .copy_from_slice(&step_actions[r * ad..(r + 1) * ad]);
        }
        k.step(&mut h, &z, &step_actions, n)?;
        k.prior_probs(&h, n, &mut probs)?;
        let z_prior = sample_one_hot(&probs, classes, rng);
        let last = step + 1 == horizon;
        let wants_obs = keep_steps || last || matches!(actions, Actions::Policy(_));
        let obs = match mode {
            ImaginationMode::Latent => {
                z = z_prior;
                None
            }
            ImaginationMode::DecodeReencode => {
                cat_rows(&h, d, &z_prior, sf, n, &mut feat);
                let o_hat = k.decode(&feat, n)?;
                k.post_probs(&h, &o_hat, n, &mut probs)?;
                z = sample_one_hot(&probs, classes, rng);
                Some(o_hat)
            }
        };
        cat_rows(&h, d, &z, sf, n, &mut feat);
        if on_features {
            out.features.extend_from_slice(&feat);
        }
        k.reward_cont(&feat, n, &mut rewards, &mut conts)?;
        for r in 0..n {
            out.imagination.rewards[r * horizon + step] = rewards[r];
            out.imagination.continues[r * horizon + step] = conts[r];
        }
        if wants_obs {
            let obs = match obs {
                Some(o) => o,
                None => k.decode(&feat, n)?,
            };
            if keep_steps {
                out.steps.push(obs.clone());
            }
            if last {
                out.imagination.final_obs = obs.clone();
            }
            obs_now = Some(obs);
        }
    }
    out.belief = Belief {
        len: n,
        deter: h,
        stoch: z,
    };
    Ok(out)
}

/// [`Kernels`] on `mm-nn`'s CPU path (the default inference).
pub(crate) struct CpuKernels<'a> {
    config: &'a RssmConfig,
    fast: &'a FastNet,
    scratch: &'a mut Scratch,
    spec: ObsSpec,
    embed: Vec<f32>,
}

impl<'a> CpuKernels<'a> {
    /// The kernels of `fast`, the flat copy of a model of `config`.
    pub(crate) fn new(config: &'a RssmConfig, fast: &'a FastNet, scratch: &'a mut Scratch) -> Self {
        Self {
            config,
            fast,
            scratch,
            spec: decoded_spec(config),
            embed: Vec::new(),
        }
    }
}

fn obs_batch(spec: ObsSpec, maps: Vec<f32>, states: Vec<f32>) -> Result<ObsBatch> {
    ObsBatch::from_parts(spec, maps, states).map_err(|e| Error::BadInput(e.to_string()))
}

impl Kernels for CpuKernels<'_> {
    fn config(&self) -> &RssmConfig {
        self.config
    }

    fn step(&mut self, h: &mut Vec<f32>, z: &[f32], actions: &[f32], rows: usize) -> Result<()> {
        self.fast.step(h, z, actions, rows, self.scratch);
        Ok(())
    }

    fn prior_probs(&mut self, h: &[f32], rows: usize, out: &mut Vec<f32>) -> Result<()> {
        self.fast.prior_probs(h, rows, out, self.scratch);
        Ok(())
    }

    fn post_probs(
        &mut self,
        h: &[f32],
        obs: &ObsBatch,
        rows: usize,
        out: &mut Vec<f32>,
    ) -> Result<()> {
        let mut e = std::mem::take(&mut self.embed);
        let embedded = self
            .fast
            .embed(&obs.maps, &obs.states, rows, &mut e, self.scratch);
        if embedded.is_ok() {
            self.fast.post_probs(h, &e, rows, out, self.scratch);
        }
        self.embed = e;
        embedded
    }

    fn decode(&mut self, feat: &[f32], rows: usize) -> Result<ObsBatch> {
        let (mut maps, mut states) = (Vec::new(), Vec::new());
        self.fast
            .decode(feat, rows, &mut maps, &mut states, self.scratch)?;
        obs_batch(self.spec, maps, states)
    }

    fn reward_cont(
        &mut self,
        feat: &[f32],
        rows: usize,
        rewards: &mut Vec<f32>,
        conts: &mut Vec<f32>,
    ) -> Result<()> {
        self.fast
            .reward_cont(feat, rows, rewards, conts, self.scratch);
        Ok(())
    }
}

/// [`Kernels`] on burn's tensors, each step's buffers moved onto the
/// device and back (exact copies).
pub(crate) struct BurnKernels<'a> {
    pub(crate) net: &'a RssmNet,
    pub(crate) config: &'a RssmConfig,
    pub(crate) twohot: &'a TwoHot,
    pub(crate) device: Device,
}

/// A borrowed buffer as a `[rows, cols]` tensor (an exact copy).
fn tensor2(values: &[f32], rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    crate::world_model::tensor2(values.to_vec(), rows, cols, device)
}

impl BurnKernels<'_> {
    fn probs(&self, logits: Tensor<2>, rows: usize) -> Vec<f32> {
        let c = self.config;
        to_vec(unimix_probs(
            logits.reshape([rows, c.stoch, c.classes]),
            c.unimix,
        ))
    }
}

impl Kernels for BurnKernels<'_> {
    fn config(&self) -> &RssmConfig {
        self.config
    }

    fn step(&mut self, h: &mut Vec<f32>, z: &[f32], actions: &[f32], rows: usize) -> Result<()> {
        let c = self.config;
        let dev = &self.device;
        let next = self.net.step(
            tensor2(h, rows, c.deter, dev),
            tensor2(z, rows, c.stoch_flat(), dev),
            tensor2(actions, rows, c.action_dim, dev),
        );
        *h = to_vec(next);
        Ok(())
    }

    fn prior_probs(&mut self, h: &[f32], rows: usize, out: &mut Vec<f32>) -> Result<()> {
        let logits = self
            .net
            .prior_logits(tensor2(h, rows, self.config.deter, &self.device));
        *out = self.probs(logits, rows);
        Ok(())
    }

    fn post_probs(
        &mut self,
        h: &[f32],
        obs: &ObsBatch,
        rows: usize,
        out: &mut Vec<f32>,
    ) -> Result<()> {
        let c = self.config;
        let dev = &self.device;
        let e = self.net.embed(
            tensor2(&obs.maps, rows, c.map_cells(), dev),
            tensor2(&obs.states, rows, c.encoder.state_dim, dev),
        );
        let logits = self.net.post_logits(tensor2(h, rows, c.deter, dev), e);
        *out = self.probs(logits, rows);
        Ok(())
    }

    fn decode(&mut self, feat: &[f32], rows: usize) -> Result<ObsBatch> {
        let c = self.config;
        let feat = tensor2(feat, rows, c.deter + c.stoch_flat(), &self.device);
        let maps = to_vec(sigmoid(self.net.map_logits(feat.clone())));
        let states = to_vec(symexp(self.net.state_dec.forward(feat)));
        obs_batch(decoded_spec(c), maps, states)
    }

    fn reward_cont(
        &mut self,
        feat: &[f32],
        rows: usize,
        rewards: &mut Vec<f32>,
        conts: &mut Vec<f32>,
    ) -> Result<()> {
        let c = self.config;
        let feat = tensor2(feat, rows, c.deter + c.stoch_flat(), &self.device);
        let reward_probs = softmax(self.net.reward_dec.forward(feat.clone()), 1);
        *rewards = to_vec(self.twohot.decode(reward_probs));
        *conts = to_vec(sigmoid(self.net.cont_dec.forward(feat)));
        Ok(())
    }
}
