//! Range checks for the settings a component reads from an experiment
//! file: each crate's `*Params` type validates itself with a [`Checker`]
//! and names the first bad key as the file spells it (`sac.gamma`).

/// A setting out of range: its dotted key and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Violation {
    /// The key, as in the experiment file (`sac.gamma`).
    pub key: String,
    /// What is wrong with its value.
    pub message: String,
}

impl std::fmt::Display for Violation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.key, self.message)
    }
}

impl std::error::Error for Violation {}

/// Collects the first [`Violation`] of a series of checks.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Checker(Option<Violation>);

impl Checker {
    /// A checker with nothing wrong yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Records `key` as wrong with `message`, unless an earlier key was.
    pub fn fail(&mut self, key: &str, message: String) {
        if self.0.is_none() {
            self.0 = Some(Violation {
                key: key.to_owned(),
                message,
            });
        }
    }

    /// `lo <= value <= hi` (NaN fails).
    pub fn range<T: PartialOrd + std::fmt::Display + Copy>(
        &mut self,
        key: &str,
        value: T,
        lo: T,
        hi: T,
    ) {
        // `!(a <= b)` rather than `a > b` so that NaN fails.
        if !(lo <= value && value <= hi) {
            self.fail(
                key,
                format!("{value} is out of range: allowed [{lo}, {hi}]"),
            );
        }
    }

    /// `value > 0` and finite (the message shows `value` as given).
    pub fn positive<T: Into<f64> + std::fmt::Display + Copy>(&mut self, key: &str, value: T) {
        let v: f64 = value.into();
        if !(v.is_finite() && v > 0.0) {
            self.fail(
                key,
                format!("{value} is out of range: must be finite and > 0"),
            );
        }
    }

    /// `value >= 1`.
    pub fn at_least_one(&mut self, key: &str, value: u64) {
        if value < 1 {
            self.fail(key, format!("{value} is out of range: must be >= 1"));
        }
    }

    /// Adds the outcome of another component's validation.
    pub fn merge(&mut self, other: Result<(), Violation>) {
        if let Err(v) = other {
            self.fail(&v.key, v.message);
        }
    }

    /// The first violation, if any.
    pub fn finish(self) -> Result<(), Violation> {
        self.0.map_or(Ok(()), Err)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_violation_is_kept_and_nan_fails() {
        let mut c = Checker::new();
        c.range("a", 0.5, 0.0, 1.0);
        assert_eq!(c.clone().finish(), Ok(()));
        c.range("b", f64::NAN, 0.0, 1.0);
        c.positive("c", 0.0);
        let v = c.finish().expect_err("b is NaN");
        assert_eq!(v.key, "b");
        assert!(v.message.contains("NaN"), "{}", v.message);
    }
}
