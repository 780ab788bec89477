//! End to end over the shipped `configs/`: every combination resolves, and the
//! default run's resolved configuration is pinned by a snapshot.

use std::path::{Path, PathBuf};

use mm_experiment::{Selection, available, resolve};

fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs")
}

#[test]
fn every_shipped_combination_resolves() {
    let root = configs();
    let list = |k| available(&root, k).expect("list");
    let (scenes, methods, profiles) = (list("scenes"), list("methods"), list("profiles"));
    assert_eq!(
        scenes,
        ["cross-room", "dynamic-scene", "home-scene", "warehouse"]
    );
    assert_eq!(profiles, ["default", "paper", "quick", "smoke"]);
    for scene in &scenes {
        for method in &methods {
            for profile in &profiles {
                let sel = Selection {
                    scene: scene.clone(),
                    method: method.clone(),
                    profile: profile.clone(),
                    overrides: vec![],
                };
                if let Err(e) = resolve(&root, &sel) {
                    panic!("{scene}/{method}/{profile}: {e}");
                }
            }
        }
    }
}

#[test]
fn default_run_configuration_snapshot() {
    let sel = Selection {
        scene: "cross-room".into(),
        method: "ours".into(),
        profile: "quick".into(),
        overrides: vec![],
    };
    let resolved = resolve(&configs(), &sel).expect("resolves");
    let text = toml::to_string(&resolved.config).expect("serialises");
    expect_test::expect_file!["snapshots/cross-room-ours-quick.toml"].assert_eq(&text);
}
