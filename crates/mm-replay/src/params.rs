//! AES as an experiment file states it (the `[aes]` section): the
//! paper's weights and ablation switches and the store's selection
//! settings, in the units a user sets them, with their defaults taken from
//! [`AesConfig::default`] (one place for each) and their range checks;
//! [`AesParams::window_config`] turns them into the store's windows.

use mm_core::{Checker, Violation};
use serde::{Deserialize, Serialize};

use crate::WindowConfig;
use crate::aes::{AesConfig, AesWeights};
use crate::lof::LofSettings;

/// The `[aes]` section: Adaptive Experience Selection (paper, equations
/// 3-6) and its ablations (Table 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AesParams {
    /// AES on; off means uniform windows ("w/o all AES").
    pub enabled: bool,
    /// Use the informative-experience signal p_ies (LOF).
    pub use_ies: bool,
    /// Use the task-criticality signal p_tc (IK failures).
    pub use_tc: bool,
    /// Use the prediction-error signal p_per.
    pub use_per: bool,
    /// Weight w1 of `max(0, LOF - 1)` (paper: 1.0).
    pub w1: f32,
    /// Weight w2 of task criticality (paper: 1.0).
    pub w2: f32,
    /// Weight w3 of prediction error (paper: 1.0).
    pub w3: f32,
    /// Priority P_tc of a transition with an IK failure.
    pub p_tc: f32,
    /// Weight lambda of the state-vector cosine term in equation 3.
    pub lambda: f32,
    /// Neighbours k of the local outlier factor.
    pub lof_k: usize,
    /// Share of an episode's candidate windows kept.
    pub keep_fraction: f32,
    /// Priority exponent alpha of proportional sampling.
    pub alpha: f32,
    /// Importance-weight exponent beta.
    pub beta: f32,
    /// Equation 6's terms each divided by its running mean, so that with
    /// unit weights each can change what is sampled
    /// ([`AesConfig::normalise`]); absent: the paper's raw sum, so configs
    /// without it keep their hash. The `ours*` method files set it.
    #[serde(skip_serializing_if = "is_false")]
    pub normalise: bool,
    /// Equal window scores ordered by a hash of the episode and the start,
    /// not toward the episode's start ([`AesConfig::spread_ties`]); absent:
    /// off. The `ours*` method files set it.
    #[serde(skip_serializing_if = "is_false")]
    pub spread_ties: bool,
    /// Share of every world-model batch drawn as uniform windows, the rest
    /// by AES ([`AesConfig::uniform_share`]); absent: 0, the paper's AES,
    /// so configs without it keep their hash.
    #[serde(skip_serializing_if = "is_zero")]
    pub uniform_share: f32,
    /// A kept window's sampling mass weighted by the transitions it stands
    /// for, so that equal priorities sample every transition equally
    /// ([`AesConfig::transition_mass`]); absent: off, the paper's reading,
    /// so configs without it keep their hash.
    #[serde(skip_serializing_if = "is_false")]
    pub transition_mass: bool,
    /// Every episode also keeps its last window, beside its best ones
    /// ([`AesConfig::keep_last`]); absent: off, the paper's reading, so
    /// configs without it keep their hash.
    #[serde(skip_serializing_if = "is_false")]
    pub keep_last: bool,
    /// Every window position kept and drawn by its own priority, none
    /// discarded ([`AesConfig::every_position`]); absent: off, the paper's
    /// reading, so configs without it keep their hash.
    #[serde(skip_serializing_if = "is_false")]
    pub every_position: bool,
}

fn is_false(v: &bool) -> bool {
    !*v
}

fn is_zero(v: &f32) -> bool {
    *v == 0.0
}

impl Default for AesParams {
    /// Everything on, at [`AesConfig::default`]'s values.
    #[allow(clippy::cast_possible_truncation)]
    fn default() -> Self {
        let base = AesConfig::default();
        let w = base.weights;
        Self {
            enabled: true,
            use_ies: w.informative,
            use_tc: w.criticality,
            use_per: w.prediction_error,
            w1: w.w1 as f32,
            w2: w.w2 as f32,
            w3: w.w3 as f32,
            p_tc: w.p_tc as f32,
            lambda: base.lof.lambda,
            lof_k: base.lof.neighbours,
            keep_fraction: base.keep_fraction as f32,
            alpha: base.alpha as f32,
            beta: base.beta as f32,
            normalise: base.normalise,
            spread_ties: base.spread_ties,
            uniform_share: base.uniform_share as f32,
            transition_mass: base.transition_mass,
            keep_last: base.keep_last,
            every_position: base.every_position,
        }
    }
}

impl AesParams {
    /// Checks every value against its allowed range (NaN fails), naming
    /// the first bad key as the experiment file spells it.
    pub fn validate(&self) -> Result<(), Violation> {
        let mut c = Checker::new();
        for (k, w) in [
            ("aes.w1", self.w1),
            ("aes.w2", self.w2),
            ("aes.w3", self.w3),
            ("aes.p_tc", self.p_tc),
        ] {
            c.range(k, w, 0.0, 1e6);
        }
        c.range("aes.lambda", self.lambda, 0.0, 1e6);
        c.range("aes.lof_k", self.lof_k, 1, 1000);
        c.range("aes.keep_fraction", self.keep_fraction, 0.0, 1.0);
        c.positive("aes.keep_fraction", f64::from(self.keep_fraction));
        c.range("aes.alpha", self.alpha, 0.0, 10.0);
        c.range("aes.beta", self.beta, 0.0, 1.0);
        c.range("aes.uniform_share", self.uniform_share, 0.0, 1.0);
        c.finish()
    }

    /// The store's windows of `length` transitions: chosen by AES with
    /// these weights and switches, or uniformly when `enabled` is off.
    /// The settings the section does not state keep
    /// [`AesConfig::default`]'s values.
    pub fn window_config(&self, length: usize) -> WindowConfig {
        let base = AesConfig::default();
        let aes = self.enabled.then_some(AesConfig {
            weights: AesWeights {
                w1: f64::from(self.w1),
                w2: f64::from(self.w2),
                w3: f64::from(self.w3),
                p_tc: f64::from(self.p_tc),
                informative: self.use_ies,
                criticality: self.use_tc,
                prediction_error: self.use_per,
            },
            lof: LofSettings {
                lambda: self.lambda,
                neighbours: self.lof_k,
                ..base.lof
            },
            keep_fraction: f64::from(self.keep_fraction),
            alpha: f64::from(self.alpha),
            beta: f64::from(self.beta),
            normalise: self.normalise,
            spread_ties: self.spread_ties,
            uniform_share: f64::from(self.uniform_share),
            transition_mass: self.transition_mass,
            keep_last: self.keep_last,
            every_position: self.every_position,
            ..base
        });
        WindowConfig { length, aes }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_are_the_stores_and_round_trip() {
        let p = AesParams::default();
        assert_eq!(p.validate(), Ok(()));
        let w = p.window_config(32);
        assert_eq!(w.length, 32);
        let aes = w.aes.expect("AES is on by default");
        let base = AesConfig::default();
        assert_eq!(aes.weights, base.weights);
        assert_eq!(aes.lof, base.lof);
        assert!((aes.keep_fraction - base.keep_fraction).abs() < 1e-7);
        assert_eq!(aes.uniform_share, 0.0);
        let mixed = AesParams {
            uniform_share: 0.5,
            ..p.clone()
        };
        let share = mixed.window_config(32).aes.map(|a| a.uniform_share);
        assert_eq!(share, Some(0.5));
        // Written only when set, so that configs without it keep their hash.
        let written = |p: &AesParams| serde_json::to_string(p).unwrap_or_default();
        assert!(!written(&p).contains("uniform_share"));
        assert!(written(&mixed).contains("\"uniform_share\":0.5"));
        assert!(!written(&p).contains("transition_mass"));
        let massed = AesParams {
            transition_mass: true,
            ..p.clone()
        };
        assert!(written(&massed).contains("\"transition_mass\":true"));
        assert_eq!(
            massed.window_config(32).aes.map(|a| a.transition_mass),
            Some(true)
        );
        assert!(!written(&p).contains("keep_last"));
        let last = AesParams {
            keep_last: true,
            ..p.clone()
        };
        assert!(written(&last).contains("\"keep_last\":true"));
        assert_eq!(last.window_config(32).aes.map(|a| a.keep_last), Some(true));
        assert!(!written(&p).contains("every_position"));
        let every = AesParams {
            every_position: true,
            ..p.clone()
        };
        assert!(written(&every).contains("\"every_position\":true"));
        let aes = every.window_config(32).aes;
        assert_eq!(aes.map(|a| a.every_position), Some(true));
        let off = AesParams {
            enabled: false,
            ..p
        };
        assert!(off.window_config(8).aes.is_none());
    }

    #[test]
    fn a_bad_value_names_its_key() {
        let p = AesParams {
            beta: 1.5,
            ..AesParams::default()
        };
        assert_eq!(p.validate().expect_err("beta > 1").key, "aes.beta");
        let p = AesParams {
            uniform_share: -0.1,
            ..AesParams::default()
        };
        let key = p.validate().expect_err("a negative share").key;
        assert_eq!(key, "aes.uniform_share");
    }
}
