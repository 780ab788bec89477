//! The TD-MPC2 baseline as an experiment method, end to end on a tiny
//! budget: its model learns and plans, its checkpoint is written and
//! evaluated again, an interrupted run resumes exactly, and a checkpoint
//! folder of another method is refused both ways.
#![expect(clippy::unwrap_used, reason = "tests")]

mod common;

use common::{dirs, resumed_equals_whole};
use mm_experiment::{evaluate_checkpoint, train_dreamer_seed, train_tdmpc2_seed};

fn tiny(method: &str) -> mm_experiment::ExperimentConfig {
    common::tiny(
        method,
        &[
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
        ],
    )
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
    // The scenes terminate, so the termination head trains (`episodic`).
    assert!(config.tdmpc2.episodic);
    for stat in ["consistency", "termination_loss"] {
        assert!(t.curve[1].training.iter().any(|(n, _)| n == stat), "{stat}");
    }
    assert!(dir.path().join("tdmpc2.safetensors").is_file());
    let again = evaluate_checkpoint(&config, 3, dir.path()).unwrap();
    assert_eq!(again.len(), t.final_metrics.len());
    assert_eq!(again, evaluate_checkpoint(&config, 3, dir.path()).unwrap());
    // The same networks, the policy prior acting without MPPI.
    let mut prior = config.clone();
    prior.tdmpc2.plan = false;
    let unplanned = evaluate_checkpoint(&prior, 3, dir.path()).unwrap();
    assert_eq!(unplanned.len(), again.len());
    assert_ne!(unplanned, again);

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

/// A checkpoint evaluated again (`xtask evaluate`, `transfer`) acts as the
/// agent that wrote it: by its networks from the first step, not by the
/// random seed actions of an agent that has not updated. With the policy
/// prior acting (its mean, no MPPI draws) the episodes are the run's own.
#[test]
fn a_loaded_tdmpc2_checkpoint_acts_as_the_agent_that_saved_it() {
    let mut config = tiny("tdmpc2");
    config.tdmpc2.plan = false;
    let dir = tempfile::tempdir().unwrap();
    let t = train_tdmpc2_seed(&config, 3, dirs(dir.path()), false, |_| {}).unwrap();
    let again = evaluate_checkpoint(&config, 3, dir.path()).unwrap();
    assert_eq!(again, t.final_metrics);
}

#[test]
fn a_resumed_tdmpc2_run_equals_the_uninterrupted_one() {
    resumed_equals_whole(
        |c, s, d, r, p| train_tdmpc2_seed(c, s, d, r, p),
        &tiny("tdmpc2"),
        &["tdmpc2.safetensors"],
    );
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
