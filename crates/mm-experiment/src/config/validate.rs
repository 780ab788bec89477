//! Range checks of a resolved configuration.

use super::types::ExperimentConfig;

/// The first out-of-range key: its dotted path and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Violation {
    pub(crate) key: String,
    pub(crate) message: String,
}

struct Checker(Result<(), Violation>);

impl Checker {
    fn fail(&mut self, key: &str, message: String) {
        if self.0.is_ok() {
            self.0 = Err(Violation {
                key: key.to_owned(),
                message,
            });
        }
    }

    /// `lo <= value <= hi`, finite.
    fn range<T: PartialOrd + std::fmt::Display + Copy>(
        &mut self,
        key: &str,
        value: T,
        lo: T,
        hi: T,
    ) {
        // `!(a <= b)` rather than `a > b` so that NaN fails.
        let bad = !(lo <= value && value <= hi);
        if bad {
            self.fail(
                key,
                format!("{value} is out of range: allowed [{lo}, {hi}]"),
            );
        }
    }

    /// `value > 0`, finite.
    fn positive(&mut self, key: &str, value: f64) {
        if !(value.is_finite() && value > 0.0) {
            self.fail(
                key,
                format!("{value} is out of range: must be finite and > 0"),
            );
        }
    }

    /// `value >= 1`.
    fn at_least_one(&mut self, key: &str, value: u64) {
        if value < 1 {
            self.fail(key, format!("{value} is out of range: must be >= 1"));
        }
    }
}

impl ExperimentConfig {
    /// Checks every value against its allowed range, and the relations between
    /// values (elites <= candidates, lr_end <= lr_start, ...).
    pub(crate) fn validate(&self) -> Result<(), Violation> {
        let mut c = Checker(Ok(()));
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

        if let Err(v) = self.sac.validate() {
            c.fail(&v.key, v.message);
        }

        let a = &self.aes;
        for (k, w) in [
            ("aes.w1", a.w1),
            ("aes.w2", a.w2),
            ("aes.w3", a.w3),
            ("aes.p_tc", a.p_tc),
        ] {
            c.range(k, w, 0.0, 1e6);
        }
        c.range("aes.lambda", a.lambda, 0.0, 1e6);
        c.range("aes.lof_k", a.lof_k, 1, 1000);
        c.range("aes.keep_fraction", a.keep_fraction, 0.0, 1.0);
        c.positive("aes.keep_fraction", a.keep_fraction.into());
        c.range("aes.alpha", a.alpha, 0.0, 10.0);
        c.range("aes.beta", a.beta, 0.0, 1.0);

        let m = &self.rssm;
        c.range("rssm.deter", m.deter, 1, 65_536);
        c.range("rssm.stoch", m.stoch, 1, 1024);
        c.range("rssm.classes", m.classes, 2, 1024);
        c.range("rssm.hidden", m.hidden, 1, 65_536);
        c.range("rssm.batch", m.batch, 1, 4096);
        c.range("rssm.seq_len", m.seq_len, 2, 4096);
        c.range("rssm.lr", m.lr, 1e-9, 1.0);
        c.range("rssm.updates_per_step", m.updates_per_step, 0.0, 1000.0);
        c.range("rssm.dyn_scale", m.dyn_scale, 0.0, 1e3);
        c.range("rssm.rep_scale", m.rep_scale, 0.0, 1e3);
        c.range("rssm.state_scale", m.state_scale, 0.0, 1e3);
        for (i, ch) in m.encoder_channels.iter().enumerate() {
            c.range(&format!("rssm.encoder_channels[{i}]"), *ch, 1, 1024);
        }
        c.range("rssm.free_bits", m.free_bits, 0.0, 1e3);
        c.range("rssm.unimix", m.unimix, 0.0, 1.0);
        c.positive("rssm.grad_clip", m.grad_clip.into());

        let p = &self.planner;
        c.range("planner.candidates", p.candidates, 1, 100_000);
        c.range("planner.elites", p.elites, 1, p.candidates);
        c.range("planner.iterations", p.iterations, 1, 1000);
        c.range("planner.horizon_start", p.horizon_start, 1, 1000);
        c.range("planner.horizon_end", p.horizon_end, p.horizon_start, 1000);
        c.range("planner.horizon_eval", p.horizon_eval, 1, 1000);
        c.positive("planner.min_std", p.min_std.into());
        c.range("planner.max_std", p.max_std, p.min_std, 100.0);
        c.range(
            "planner.train_plan_fraction",
            p.train_plan_fraction,
            0.0,
            1.0,
        );
        let d = &self.demos;
        c.range("demos.episodes", d.episodes, 1, 100_000);
        c.range("demos.fraction", d.fraction, 0.0, 0.95);
        if let Some(a) = d.bc_alpha {
            c.positive("demos.bc_alpha", a.into());
        }
        c.0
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
            &|c| c.rssm.encoder_channels[1] = 0,
            "rssm.encoder_channels[1]",
            "allowed [1, 1024]",
        );
    }
}
