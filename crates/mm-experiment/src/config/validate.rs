//! Range checks of a resolved configuration.

use super::types::{ExperimentConfig, MethodKind, TrainActs};

use mm_core::Checker;
pub(crate) use mm_core::Violation;

impl ExperimentConfig {
    /// Checks every value against its allowed range, and the relations between
    /// values (elites <= candidates, lr_end <= lr_start, ...).
    pub(crate) fn validate(&self) -> Result<(), Violation> {
        let mut c = Checker::new();
        let (run, s, e, t, v) = (&self.run, &self.scene, &self.env, &self.train, &self.eval);
        c.range("run.seeds", run.seeds, 1, 1000);

        for check in [s.validate(), e.validate()] {
            if let Err(mm_env::Error::Config { key, message }) = check {
                c.fail(&key, message);
            }
        }

        c.at_least_one("train.num_envs", t.num_envs as u64);
        c.range("train.num_envs", t.num_envs, 1, 1024);
        c.at_least_one("train.eval_every", t.eval_every);
        c.range("train.eval_episodes", t.eval_episodes, 0, 100_000);
        c.range("eval.episodes", v.episodes, 1, 1_000_000);
        c.range("eval.failure_threshold", v.failure_threshold, 1, 100_000);
        c.range("eval.record_episodes", v.record_episodes, 0, v.episodes);
        c.range("eval.action_repeat", v.action_repeat, 1, 100);

        c.merge(self.sac.validate());
        c.merge(self.aes.validate());
        c.merge(self.rssm.validate());
        c.merge(self.dreamer.validate());
        c.merge(self.tdmpc2.validate());

        let p = &self.planner;
        c.range("planner.candidates", p.candidates, 1, 100_000);
        c.range("planner.elites", p.elites, 1, p.candidates);
        c.range("planner.iterations", p.iterations, 1, 1000);
        c.range("planner.horizon_start", p.horizon_start, 1, 1000);
        c.range("planner.horizon_end", p.horizon_end, p.horizon_start, 1000);
        c.range("planner.horizon_eval", p.horizon_eval, 1, 1000);
        c.positive("planner.min_std", f64::from(p.min_std));
        c.range("planner.max_std", p.max_std, p.min_std, 100.0);
        c.range(
            "planner.train_plan_fraction",
            p.train_plan_fraction,
            0.0,
            1.0,
        );
        if p.train_acts == TrainActs::ActorMean && !p.train {
            c.fail(
                "planner.train_acts",
                "`actor-mean` acts on the training steps drawn to plan: set planner.train = true"
                    .into(),
            );
        }
        if let Some(m) = p.trust_margin {
            if !m.is_finite() {
                c.fail("planner.trust_margin", format!("{m} must be finite"));
            } else if !p.actor_candidate {
                c.fail(
                    "planner.trust_margin",
                    "compares the elites with the actor's sequence: set planner.actor_candidate = true"
                        .into(),
                );
            }
        }
        let d = &self.demos;
        c.range("demos.episodes", d.episodes, 1, 100_000);
        c.range("demos.fraction", d.fraction, 0.0, 0.95);
        if let Some(a) = d.bc_alpha {
            c.positive("demos.bc_alpha", f64::from(a));
        }
        if let Some(f) = d.fade_until {
            c.range("demos.fade_until", f, 0.0, 1.0);
            c.positive("demos.fade_until", f64::from(f));
        }
        if d.q_filter && d.bc_alpha.is_none() {
            c.fail(
                "demos.q_filter",
                "filters the cloning term: set demos.bc_alpha".into(),
            );
        }
        let own_only = match self.method.kind {
            MethodKind::Dreamerv3 => {
                Some("dreamerv3 (its world model and actor-critic have no demonstration batches)")
            }
            MethodKind::Tdmpc2 => Some("tdmpc2 (its model has no demonstration batches)"),
            _ => None,
        };
        if let Some(what) = own_only.filter(|_| d.enabled) {
            c.fail(
                "demos.enabled",
                format!("{what} learns from its own experience only"),
            );
        }
        let j = &self.jump_start;
        if j.enabled {
            c.range("jump_start.max_steps", j.max_steps, 1, 100_000);
            c.at_least_one("jump_start.anneal_steps", j.anneal_steps);
            if self.method.kind != MethodKind::N2m2 {
                c.fail(
                    "jump_start.enabled",
                    "roll-ins need a method without a filtered belief (n2m2): the others filter \
                     their belief with the actions they chose, not the oracle's"
                        .into(),
                );
            }
        }
        c.finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        assert_eq!(ExperimentConfig::default().validate(), Ok(()));
    }

    #[test]
    fn violations_name_the_key_and_range() {
        let check = |f: &dyn Fn(&mut ExperimentConfig), key: &str, needle: &str| {
            let mut cfg = ExperimentConfig::default();
            f(&mut cfg);
            let v = cfg.validate().expect_err("must be rejected");
            assert_eq!(v.key, key);
            assert!(v.message.contains(needle), "{}", v.message);
        };
        check(&|c| c.sac.gamma = 1.5, "sac.gamma", "allowed [0, 1]");
        check(&|c| c.sac.gamma = f32::NAN, "sac.gamma", "NaN");
        check(
            &|c| c.planner.elites = 60,
            "planner.elites",
            "allowed [1, 50]",
        );
        check(
            &|c| c.planner.horizon_eval = 0,
            "planner.horizon_eval",
            "allowed [1, 1000]",
        );
        check(&|c| c.planner.min_std = 0.0, "planner.min_std", "> 0");
        check(&|c| c.sac.lr_end = 1e-3, "sac.lr_end", "out of range");
        check(&|c| c.run.seeds = 0, "run.seeds", "allowed [1, 1000]");
        check(&|c| c.demos.bc_alpha = Some(-1.0), "demos.bc_alpha", "> 0");
        check(
            &|c| c.demos.fade_until = Some(0.0),
            "demos.fade_until",
            "> 0",
        );
        check(
            &|c| c.demos.fade_until = Some(1.5),
            "demos.fade_until",
            "out of range",
        );
        check(
            &|c| c.demos.q_filter = true,
            "demos.q_filter",
            "set demos.bc_alpha",
        );
        check(
            &|c| c.planner.trust_margin = Some(1.0),
            "planner.trust_margin",
            "actor_candidate",
        );
        check(
            &|c| {
                c.planner.train_acts = TrainActs::ActorMean;
                c.planner.train = false;
            },
            "planner.train_acts",
            "planner.train = true",
        );
        check(
            &|c| {
                c.method.kind = MethodKind::Dreamerv3;
                c.demos.enabled = true;
            },
            "demos.enabled",
            "own experience",
        );
        check(
            &|c| c.jump_start.enabled = true,
            "jump_start.enabled",
            "filtered belief",
        );
        check(
            &|c| {
                c.method.kind = MethodKind::N2m2;
                c.jump_start.enabled = true;
                c.jump_start.max_steps = 0;
            },
            "jump_start.max_steps",
            "allowed [1, 100000]",
        );
        check(
            &|c| c.dreamer.lambda = 2.0,
            "dreamer.lambda",
            "allowed [0, 1]",
        );
        check(
            &|c| c.rssm.encoder_channels[1] = 0,
            "rssm.encoder_channels[1]",
            "allowed [1, 1024]",
        );
    }
}
