//! The paper's method end to end on a tiny budget: SAC and the world model
//! learn from one store, the planner acts where the switches say, the
//! checkpoints are written, and a seed's run is reproducible.
#![expect(clippy::unwrap_used, reason = "tests")]

use std::path::Path;

use mm_experiment::{ResolvedConfig, Selection, TrainedSeed, resolve, train_ours_seed};

fn configs() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs")
}

fn tiny(method: &str) -> ResolvedConfig {
    let overrides = [
        "train.env_steps=600",
        "train.num_envs=2",
        "train.eval_every=300",
        "train.eval_episodes=1",
        "eval.episodes=2",
        "sac.warmup_steps=200",
        "rssm.deter=32",
        "rssm.hidden=32",
        "rssm.stoch=4",
        "rssm.classes=4",
        "rssm.updates_per_step=0.05",
        "planner.horizon_end=3",
        "planner.horizon_eval=2",
        "planner.train_plan_fraction=0.5",
        "planner.imagination=\"latent\"",
    ];
    resolve(
        &configs(),
        &Selection {
            scene: "cross-room".into(),
            method: method.into(),
            profile: "smoke".into(),
            overrides: overrides.iter().map(|s| (*s).to_owned()).collect(),
        },
    )
    .unwrap()
}

fn run(method: &str, dir: &Path) -> TrainedSeed {
    train_ours_seed(&tiny(method).config, 3, dir, |_| {}).unwrap()
}

#[test]
fn ours_trains_the_world_model_plans_and_saves_both_networks() {
    let dir = tempfile::tempdir().unwrap();
    let t = run("ours", dir.path());
    // (600 - 200) * 0.05 world-model steps on windows from SAC's store.
    assert_eq!(t.timing.wm_steps, 20);
    assert!(t.timing.planning_train > std::time::Duration::ZERO);
    assert!(t.timing.planning_eval > std::time::Duration::ZERO);
    assert!(t.timing.plans > 0);
    assert_eq!(t.curve.len(), 2);
    assert_eq!(t.final_metrics.len(), 2);
    assert!(dir.path().join("sac.safetensors").is_file());
    assert!(dir.path().join("rssm.safetensors").is_file());
    // The same seed gives the same run, planning included.
    let again = run("ours", tempfile::tempdir().unwrap().path());
    assert_eq!(t.final_metrics, again.final_metrics);
    assert_eq!(t.curve, again.curve);
}

#[test]
fn the_mpfp_switches_turn_planning_off_where_they_say() {
    let no_eval = run("ours-no-mpfp-eval", tempfile::tempdir().unwrap().path());
    assert!(no_eval.timing.planning_train > std::time::Duration::ZERO);
    assert_eq!(no_eval.timing.planning_eval, std::time::Duration::ZERO);
    let no_train = run("ours-no-mpfp-train", tempfile::tempdir().unwrap().path());
    assert_eq!(no_train.timing.planning_train, std::time::Duration::ZERO);
    assert!(no_train.timing.planning_eval > std::time::Duration::ZERO);
    // The world model trains either way (it is what planning in the other
    // phase uses).
    assert_eq!(no_train.timing.wm_steps, 20);
}
