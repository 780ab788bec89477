//! The typed configuration of one run and its resolution from layered files.
//!
//! A run's configuration is resolved from, in order (later wins):
//! 1. the documented defaults of the structs below;
//! 2. `configs/scenes/<scene>.toml`;
//! 3. `configs/methods/<method>.toml`;
//! 4. `configs/profiles/<profile>.toml` (budgets: steps, episodes, seeds),
//!    then its `[methods.<method>]` section if it has one (the profile's
//!    settings for one method: a method file cannot set what a profile sets);
//! 5. command-line overrides, `--set section.key=value` (Hydra style).
//!
//! Every layer is checked on its own as it is applied: an unknown key, a wrong
//! type or an out-of-range value is an error naming the layer's file, the
//! dotted key and the allowed values.

mod load;
mod types;
mod validate;

pub use load::{ResolvedConfig, Selection, available, resolve};
pub use types::*;
