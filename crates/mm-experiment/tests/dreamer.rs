//! The Dreamer V3 baseline as an experiment method, end to end on a tiny
//! budget: its world model and actor-critic learn, their checkpoints are
//! written and evaluated again, an interrupted run resumes exactly, and a
//! checkpoint folder of another method is refused.
#![expect(clippy::unwrap_used, reason = "tests")]

mod common;

use common::{dirs, resumed_equals_whole};
use mm_experiment::{ExperimentConfig, evaluate_checkpoint, train_dreamer_seed, train_sac_seed};

fn tiny(method: &str) -> ExperimentConfig {
    common::tiny(method, &[]).config
}

#[test]
fn dreamer_trains_saves_and_evaluates_its_networks_again() {
    let config = tiny("dreamerv3");
    let dir = tempfile::tempdir().unwrap();
    let t = train_dreamer_seed(&config, 3, dirs(dir.path()), false, |_| {}).unwrap();
    assert_eq!(t.timing.wm_steps, 20);
    assert!(t.timing.behaviour_training > std::time::Duration::ZERO);
    assert_eq!(t.timing.plans, 0);
    assert_eq!(t.curve.len(), 2);
    assert!(t.curve[1].training.iter().any(|(n, _)| n == "value_loss"));
    for file in ["rssm.safetensors", "dreamer.safetensors"] {
        assert!(dir.path().join(file).is_file(), "{file}");
    }
    // The saved networks evaluate again, reproducibly (the belief filter
    // samples its latents from the loaded model's generator, so not the
    // trained agent's episodes: its generator moved on through training).
    let again = evaluate_checkpoint(&config, 3, dir.path()).unwrap();
    assert_eq!(again.len(), t.final_metrics.len());
    assert_eq!(again, evaluate_checkpoint(&config, 3, dir.path()).unwrap());

    // Another method's folder is refused, naming whose it is, both ways.
    let e = evaluate_checkpoint(&tiny("n2m2"), 3, dir.path())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("holds a checkpoint of `dreamerv3`") && e.contains("not of `n2m2`"),
        "{e}"
    );
    let sac_dir = tempfile::tempdir().unwrap();
    let n2m2 = ExperimentConfig {
        train: mm_experiment::TrainConfig {
            env_steps: 300,
            ..tiny("n2m2").train
        },
        ..tiny("n2m2")
    };
    train_sac_seed(&n2m2, 3, dirs(sac_dir.path()), false, |_| {}).unwrap();
    let e = evaluate_checkpoint(&config, 3, sac_dir.path())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("holds a checkpoint of `n2m2`") && e.contains("not of `dreamerv3`"),
        "{e}"
    );
}

#[test]
fn a_resumed_dreamer_run_equals_the_uninterrupted_one() {
    resumed_equals_whole(
        |c, s, d, r, p| train_dreamer_seed(c, s, d, r, p),
        &tiny("dreamerv3"),
        &["rssm.safetensors", "dreamer.safetensors"],
    );
}

#[test]
fn dreamer_refuses_demonstrations() {
    let mut config = tiny("dreamerv3");
    config.demos.enabled = true;
    let dir = tempfile::tempdir().unwrap();
    let e = train_dreamer_seed(&config, 3, dirs(dir.path()), false, |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("own experience"), "{e}");
}
