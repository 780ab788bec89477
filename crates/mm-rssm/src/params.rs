//! The world model as an experiment file states it (the `[rssm]` section):
//! sizes, losses and how often it trains, in the units a user sets them,
//! with their defaults taken from [`RssmConfig::cpu_default`] where that
//! states them (one place for each) and their range checks;
//! [`RssmParams::net_config`] turns them into the network for an
//! observation and action.

use mm_core::{Checker, Violation};
use serde::{Deserialize, Serialize};

use crate::{LossScales, MapDecoderKind, RssmConfig, TrainEngine};

/// The `[rssm]` section: a recurrent state-space model with Dreamer V3's
/// structure and losses, and its training schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RssmParams {
    /// Size of the deterministic state h.
    pub deter: usize,
    /// Number of categorical latents in z.
    pub stoch: usize,
    /// Classes per categorical latent.
    pub classes: usize,
    /// Width of hidden layers.
    pub hidden: usize,
    /// Windows per batch.
    pub batch: usize,
    /// Window length, transitions (the windows AES keeps and scores, and
    /// uniform sampling draws).
    pub seq_len: usize,
    /// Learning rate.
    pub lr: f64,
    /// World-model updates per environment step.
    pub updates_per_step: f32,
    /// Weight of the dynamics loss KL[sg(post) || prior].
    pub dyn_scale: f32,
    /// Weight of the representation loss KL[post || sg(prior)].
    pub rep_scale: f32,
    /// Weight of the state vector's prediction term (Dreamer V3: 1; 50 by
    /// default, the imagination check's weight; see
    /// [`LossScales::state`] and docs/PAPER-READINGS.md).
    pub state_scale: f32,
    /// The map decoder: `mlp` (one logit per cell from an MLP) or `conv`
    /// (transposed convolutions, the default; see [`MapDecoderKind`]).
    pub map_decoder: MapDecoderKind,
    /// Output channels of the world model's three map-encoder
    /// convolutions (its own widths: the policy's `[sac.encoder]` ones
    /// are too narrow for predicting maps; docs/PAPER-READINGS.md).
    pub encoder_channels: [usize; 3],
    /// Free bits of both KL terms, nats.
    pub free_bits: f32,
    /// Uniform mixture of the categorical latents.
    pub unimix: f32,
    /// Gradient clipping by global norm.
    pub grad_clip: f32,
    /// Which implementation takes the training steps: `burn` (the
    /// default) or `cpu` (`mm-nn`'s kernels); both train either map
    /// decoder (see [`TrainEngine`]).
    #[serde(skip_serializing_if = "TrainEngine::is_burn")]
    pub train_engine: TrainEngine,
}

/// The state term's default weight: the imagination check's
/// (docs/PAPER-READINGS.md), where Dreamer V3's 1 lets the map's 900 cells
/// dominate the latent.
const STATE_SCALE: f32 = 50.0;

impl Default for RssmParams {
    /// [`RssmConfig::cpu_default`]'s sizes, losses and optimiser, the
    /// state term at 50, 16 windows of 32 transitions, one model step per
    /// 50 environment steps.
    fn default() -> Self {
        let base = RssmConfig::cpu_default(1, 1, 1);
        Self {
            deter: base.deter,
            stoch: base.stoch,
            classes: base.classes,
            hidden: base.hidden,
            batch: 16,
            seq_len: 32,
            lr: base.lr.start,
            updates_per_step: 0.02,
            dyn_scale: base.loss.dynamics,
            rep_scale: base.loss.representation,
            state_scale: STATE_SCALE,
            map_decoder: base.map_decoder,
            encoder_channels: base.encoder.channels,
            free_bits: base.free_bits,
            unimix: base.unimix,
            grad_clip: base.grad_clip.unwrap_or(f32::INFINITY),
            train_engine: base.train_engine,
        }
    }
}

impl RssmParams {
    /// Checks every value against its allowed range (NaN fails), naming
    /// the first bad key as the experiment file spells it.
    pub fn validate(&self) -> Result<(), Violation> {
        let mut c = Checker::new();
        c.range("rssm.deter", self.deter, 1, 65_536);
        c.range("rssm.stoch", self.stoch, 1, 1024);
        c.range("rssm.classes", self.classes, 2, 1024);
        c.range("rssm.hidden", self.hidden, 1, 65_536);
        c.range("rssm.batch", self.batch, 1, 4096);
        c.range("rssm.seq_len", self.seq_len, 2, 4096);
        c.range("rssm.lr", self.lr, 1e-9, 1.0);
        c.range("rssm.updates_per_step", self.updates_per_step, 0.0, 1000.0);
        c.range("rssm.dyn_scale", self.dyn_scale, 0.0, 1e3);
        c.range("rssm.rep_scale", self.rep_scale, 0.0, 1e3);
        c.range("rssm.state_scale", self.state_scale, 0.0, 1e3);
        for (i, ch) in self.encoder_channels.iter().enumerate() {
            c.range(&format!("rssm.encoder_channels[{i}]"), *ch, 1, 1024);
        }
        c.range("rssm.free_bits", self.free_bits, 0.0, 1e3);
        c.range("rssm.unimix", self.unimix, 0.0, 1.0);
        c.positive("rssm.grad_clip", f64::from(self.grad_clip));
        c.finish()
    }

    /// The network for a `map_side` map, `state_dim` state values and
    /// `action_dim` actions: these sizes and losses, the policy's
    /// map-encoder design (paper section 5.1) at `encoder_channels` with
    /// an `hidden`-wide embedding, a constant learning rate.
    pub fn net_config(&self, map_side: usize, state_dim: usize, action_dim: usize) -> RssmConfig {
        let mut c = RssmConfig::cpu_default(map_side, state_dim, action_dim);
        c.encoder.channels = self.encoder_channels;
        c.encoder.output = self.hidden;
        c.deter = self.deter;
        c.stoch = self.stoch;
        c.classes = self.classes;
        c.hidden = self.hidden;
        c.unimix = self.unimix;
        c.free_bits = self.free_bits;
        c.loss = LossScales {
            prediction: 1.0,
            dynamics: self.dyn_scale,
            representation: self.rep_scale,
            state: self.state_scale,
        };
        c.map_decoder = self.map_decoder;
        c.lr = mm_nn::LrSchedule::constant(self.lr);
        c.grad_clip = Some(self.grad_clip);
        c.train_engine = self.train_engine;
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_are_the_networks_and_valid() {
        let p = RssmParams::default();
        assert_eq!(p.validate(), Ok(()));
        let net = p.net_config(30, 41, 2);
        let cpu = RssmConfig::cpu_default(30, 41, 2);
        assert_eq!(net.encoder, cpu.encoder);
        assert_eq!(
            (net.deter, net.stoch, net.classes),
            (cpu.deter, cpu.stoch, cpu.classes)
        );
        assert_eq!(net.grad_clip, cpu.grad_clip);
        assert_eq!(net.loss.state, STATE_SCALE);
        assert!(net.validate().is_ok());
    }

    #[test]
    fn a_bad_value_names_its_key() {
        let p = RssmParams {
            classes: 1,
            ..RssmParams::default()
        };
        assert_eq!(p.validate().expect_err("one class").key, "rssm.classes");
    }

    #[test]
    fn the_cpu_engine_trains_either_decoder_and_burn_is_left_out_of_files() {
        let cpu = RssmParams {
            train_engine: TrainEngine::Cpu,
            ..RssmParams::default()
        };
        assert_eq!(cpu.map_decoder, MapDecoderKind::Conv);
        assert_eq!(cpu.validate(), Ok(()));
        let ok = RssmParams {
            map_decoder: MapDecoderKind::Mlp,
            ..cpu
        };
        assert_eq!(ok.validate(), Ok(()));
        assert_eq!(ok.net_config(30, 41, 2).train_engine, TrainEngine::Cpu);
        let text = serde_json::to_string(&RssmParams::default()).expect("serialises");
        assert!(!text.contains("train_engine"), "{text}");
        let text = serde_json::to_string(&ok).expect("serialises");
        assert!(text.contains("\"train_engine\":\"cpu\""), "{text}");
    }
}
