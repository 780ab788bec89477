//! The TD-MPC2 baseline as an experiment method, end to end on a tiny
//! budget: its model learns and plans, its checkpoint is written and
//! evaluated again, an interrupted run resumes exactly, and a checkpoint
//! folder of another method is refused both ways.
#![expect(clippy::unwrap_used, reason = "tests")]

use std::path::Path;

use mm_experiment::{
    SeedDirs, Selection, evaluate_checkpoint, resolve, train_dreamer_seed, train_tdmpc2_seed,
};

fn dirs(dir: &Path) -> SeedDirs<'_> {
    SeedDirs {
        run: dir,
        demos: dir,
    }
}

fn tiny(method: &str) -> mm_experiment::ExperimentConfig {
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
        "dreamer.width=16",
        "dreamer.warmup_steps=200",
        "dreamer.max_starts=8",
        "dreamer.train_ratio=0.8",
        "tdmpc2.latent_dim=16",
        "tdmpc2.mlp_dim=16",
        "tdmpc2.enc_dim=16",
        "tdmpc2.batch=8",
        "tdmpc2.seed_steps=200",
        "tdmpc2.updates_per_step=0.05",
        "tdmpc2.iterations=2",
        // Each layer is checked as it comes: the shares before the total.
        "tdmpc2.policy_samples=2",
        "tdmpc2.elites=4",
        "tdmpc2.samples=16",
    ];
    resolve(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs"),
        &Selection {
            scene: "cross-room".into(),
            method: method.into(),
            profile: "smoke".into(),
            overrides: overrides.iter().map(|s| (*s).to_owned()).collect(),
        },
    )
    .unwrap()
    .config
}

#[test]
fn tdmpc2_trains_plans_saves_and_evaluates_its_model_again() {
    let config = tiny("tdmpc2");
    let dir = tempfile::tempdir().unwrap();
    let t = train_tdmpc2_seed(&config, 3, dirs(dir.path()), false, |_| {}).unwrap();
    // 200 updates at once after the seed steps (once the store holds an
    // episode), then 0.05 per step: 200 + 400 * 0.05 = 220.
    assert_eq!(t.timing.wm_steps, 220);
    assert!(t.timing.planning_train > std::time::Duration::ZERO);
    assert_eq!(t.curve.len(), 2);
    assert!(t.curve[1].training.iter().any(|(n, _)| n == "consistency"));
    assert!(dir.path().join("tdmpc2.safetensors").is_file());
    let again = evaluate_checkpoint(&config, 3, dir.path()).unwrap();
    assert_eq!(again.len(), t.final_metrics.len());
    assert_eq!(again, evaluate_checkpoint(&config, 3, dir.path()).unwrap());

    // Another method's folder is refused, naming whose it is, both ways.
    let e = evaluate_checkpoint(&tiny("dreamerv3"), 3, dir.path())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("holds a checkpoint of `tdmpc2`") && e.contains("not of `dreamerv3`"),
        "{e}"
    );
    let dreamer_dir = tempfile::tempdir().unwrap();
    let mut dreamer = tiny("dreamerv3");
    dreamer.train.env_steps = 300;
    train_dreamer_seed(&dreamer, 3, dirs(dreamer_dir.path()), false, |_| {}).unwrap();
    let e = evaluate_checkpoint(&config, 3, dreamer_dir.path())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("holds a checkpoint of `dreamerv3`") && e.contains("not of `tdmpc2`"),
        "{e}"
    );
}

#[test]
fn a_resumed_tdmpc2_run_equals_the_uninterrupted_one() {
    let config = tiny("tdmpc2");
    let whole_dir = tempfile::tempdir().unwrap();
    let whole = train_tdmpc2_seed(&config, 3, dirs(whole_dir.path()), false, |_| {}).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut evaluations = 0;
    let stopped = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        train_tdmpc2_seed(&config, 3, dirs(dir.path()), false, |p| {
            if matches!(p, mm_experiment::train::Progress::Evaluated(_)) {
                evaluations += 1;
                assert!(evaluations < 2, "stopped at the second evaluation");
            }
        })
    }));
    assert!(stopped.is_err());
    let resumed = train_tdmpc2_seed(&config, 3, dirs(dir.path()), true, |_| {}).unwrap();
    assert_eq!(resumed.resumed_from, Some(300));
    assert_eq!(resumed.curve, whole.curve);
    assert_eq!(resumed.final_metrics, whole.final_metrics);
    let read =
        |d: &Path| mm_nn::checkpoint::Checkpoint::read(&d.join("tdmpc2.safetensors")).unwrap();
    let (a, b) = (read(dir.path()), read(whole_dir.path()));
    assert!(a.tensors == b.tensors && a.metadata == b.metadata);
}

#[test]
fn tdmpc2_refuses_demonstrations() {
    let mut config = tiny("tdmpc2");
    config.demos.enabled = true;
    let dir = tempfile::tempdir().unwrap();
    let e = train_tdmpc2_seed(&config, 3, dirs(dir.path()), false, |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("own experience"), "{e}");
}
