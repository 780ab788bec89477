//! Helpers of the command-line tests.

use std::path::Path;

/// Copies the checkout's `configs/` (scenes, methods, profiles) to `to`, for
/// tests that edit a config file.
pub(crate) fn copy_configs(to: &Path) {
    let from = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
    for kind in ["scenes", "methods", "profiles"] {
        std::fs::create_dir_all(to.join(kind)).expect("mkdir");
        for entry in std::fs::read_dir(from.join(kind)).expect("read configs") {
            let path = entry.expect("entry").path();
            std::fs::copy(&path, to.join(kind).join(path.file_name().expect("name")))
                .expect("copy");
        }
    }
}
