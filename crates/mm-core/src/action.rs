//! Actions: normalised continuous commands in `[-1, 1]^dim`.

use serde::{Deserialize, Serialize};

use crate::{Error, Result, obs::check_len};

/// Shape of an action. Every component is normalised to `[-1, 1]`; an
/// environment scales it to physical units (for the Husky base: forward
/// velocity and yaw rate).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ActionSpec {
    /// Number of components (2 for the mobile base).
    pub dim: usize,
}

impl ActionSpec {
    /// Checks the length, finiteness and range of `action`.
    pub fn check(&self, action: &[f32]) -> Result<()> {
        check_len("action", self.dim, action.len())?;
        check_action(action)
    }
}

/// Checks that every component is finite and within `[-1, 1]`.
pub fn check_action(action: &[f32]) -> Result<()> {
    match action
        .iter()
        .position(|v| !v.is_finite() || !(-1.0..=1.0).contains(v))
    {
        Some(index) => Err(Error::InvalidAction {
            index,
            value: action[index],
        }),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actions_must_be_finite_and_normalised() {
        let spec = ActionSpec { dim: 2 };
        assert!(spec.check(&[1.0, -1.0]).is_ok());
        assert!(spec.check(&[0.0]).is_err());
        for bad in [f32::NAN, f32::INFINITY, 1.0001, -3.0] {
            let err = spec.check(&[0.0, bad]).expect_err("rejected");
            assert!(
                matches!(err, Error::InvalidAction { index: 1, .. }),
                "{err}"
            );
        }
    }
}
