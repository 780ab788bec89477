//! Jump-start roll-ins by the scripted oracle on `n2m2` (beyond the
//! paper): the oracle drives the first steps of the training episodes, the
//! share it drove is reported with each curve point, and an interrupted
//! run resumes to the uninterrupted one.
#![expect(clippy::unwrap_used, reason = "tests")]

mod common;

use common::{dirs, resumed_equals_whole, tiny};
use mm_experiment::train_sac_seed;

/// Seed 3 of `config` in a fresh folder.
fn run(config: &mm_experiment::ExperimentConfig) -> mm_experiment::TrainedSeed {
    let dir = tempfile::tempdir().unwrap();
    train_sac_seed(config, 3, dirs(dir.path()), false, |_| {}).unwrap()
}

fn guided_shares(t: &mm_experiment::TrainedSeed) -> Vec<f64> {
    t.curve
        .iter()
        .map(|p| {
            p.training
                .iter()
                .find(|(n, _)| n == "guided_share")
                .map(|(_, v)| *v)
                .unwrap()
        })
        .collect()
}

/// Roll-ins of at most 50 steps, drawn for episodes starting in the first
/// 150 of the 600 steps (2 environments: done by step 250).
const JUMP: [&str; 3] = [
    "jump_start.enabled=true",
    "jump_start.max_steps=50",
    "jump_start.anneal_steps=150",
];

#[test]
fn the_oracle_rolls_in_until_the_schedule_ends_and_changes_what_is_learned() {
    let config = tiny("n2m2", &JUMP).config;
    let guided = run(&config);
    let shares = guided_shares(&guided);
    // Roll-ins only before the first point (at 300 steps): its share is
    // positive, the second's zero.
    assert_eq!(shares.len(), 2);
    assert!(shares[0] > 0.0 && shares[0] <= 1.0, "{shares:?}");
    assert_eq!(shares[1], 0.0, "{shares:?}");
    // Without roll-ins nothing is reported and the run differs.
    let plain = tiny("n2m2", &[]).config;
    let unguided = run(&plain);
    assert!(
        unguided
            .curve
            .iter()
            .all(|p| { p.training.iter().all(|(n, _)| n != "guided_share") })
    );
    assert_ne!(guided.curve, unguided.curve);
    // The same seed gives the same guided run.
    let again = run(&config);
    assert_eq!(again.curve, guided.curve);
    assert_eq!(again.final_metrics, guided.final_metrics);
}

/// Resumed at its first checkpoint, while the roll-ins are still drawn, a
/// guided run ends where the uninterrupted one ends.
#[test]
fn a_resumed_guided_run_equals_the_uninterrupted_one() {
    let config = tiny(
        "n2m2",
        &[
            "jump_start.enabled=true",
            "jump_start.max_steps=200",
            "jump_start.anneal_steps=600",
        ],
    )
    .config;
    resumed_equals_whole(
        |c, s, d, r, p| train_sac_seed(c, s, d, r, p),
        &config,
        &["sac.safetensors"],
    );
}

#[test]
fn roll_ins_are_refused_for_a_method_with_a_filtered_belief() {
    let err = mm_experiment::resolve(
        &common::configs(),
        &mm_experiment::Selection {
            scene: "cross-room".into(),
            method: "ours".into(),
            profile: "smoke".into(),
            overrides: vec!["jump_start.enabled=true".into()],
        },
    )
    .expect_err("refused")
    .to_string();
    assert!(err.contains("jump_start.enabled"), "{err}");
}
