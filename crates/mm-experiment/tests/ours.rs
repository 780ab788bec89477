//! The paper's method end to end on a tiny budget: SAC and the world model
//! learn from one store, the planner acts where the switches say, the
//! checkpoints are written, and a seed's run is reproducible.
#![expect(clippy::unwrap_used, reason = "tests")]

mod common;

use std::path::Path;

use common::{configs, dirs, resumed_equals_whole};
use mm_experiment::{ResolvedConfig, TrainedSeed, train_ours_seed};

fn tiny(method: &str) -> ResolvedConfig {
    common::tiny(
        method,
        &[
            "rssm.updates_per_step=0.05",
            "planner.horizon_end=3",
            "planner.horizon_eval=2",
            "planner.train_plan_fraction=0.5",
            "planner.imagination=\"latent\"",
        ],
    )
}

fn run(method: &str, dir: &Path) -> TrainedSeed {
    run_config(&tiny(method).config, dir)
}

/// Seed 3 of `config`, its folder `dir`.
fn run_config(config: &mm_experiment::ExperimentConfig, dir: &Path) -> TrainedSeed {
    train_ours_seed(config, 3, dirs(dir), false, |_| {}).unwrap()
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

/// `planner.train_acts = "actor-mean"`, the control: the training steps
/// drawn to plan act with the actor's mode and never search, the world
/// model still trains and the final evaluation still plans.
#[test]
fn the_actor_mean_control_stands_in_for_the_training_plans_only() {
    let mut config = tiny("ours").config;
    config.planner.train_acts = mm_experiment::TrainActs::ActorMean;
    let t = run_config(&config, tempfile::tempdir().unwrap().path());
    assert_eq!(t.timing.planning_train, std::time::Duration::ZERO);
    assert!(t.timing.stand_ins > 0, "{:?}", t.timing);
    assert!(t.timing.planning_eval > std::time::Duration::ZERO);
    assert_eq!(t.timing.wm_steps, 20);
    // The stand-ins change what training collects.
    let planned = run("ours", tempfile::tempdir().unwrap().path());
    assert_eq!(planned.timing.stand_ins, 0);
    assert_ne!(t.curve, planned.curve);
}

/// `planner.validate = false`: the curve's validation episodes act with the
/// actor alone, exactly as where evaluation never plans, and the final
/// evaluation still plans.
#[test]
fn validating_without_planning_plans_in_the_final_evaluation_only() {
    let train = |validate: bool, eval: bool| {
        let mut config = tiny("ours-no-mpfp-train").config;
        config.planner.validate = validate;
        config.planner.eval = eval;
        run_config(&config, tempfile::tempdir().unwrap().path())
    };
    let unplanned = train(false, true);
    let never = train(true, false);
    let always = train(true, true);
    assert_eq!(unplanned.curve, never.curve);
    assert_eq!(never.timing.plans, 0);
    assert!(unplanned.timing.plans > 0);
    assert!(unplanned.timing.plans < always.timing.plans);
    assert!(unplanned.timing.planning_eval > std::time::Duration::ZERO);
}

/// `planner.own_eval_noise`: evaluation plans on noise of its own, so what
/// training does is the same whether the curve's validation plans or not,
/// and evaluating the saved networks replays the run's final evaluation.
/// On the shared stream (off) a planned validation moves training's later
/// plans.
#[test]
fn own_evaluation_noise_leaves_training_alone_and_replays_the_final_evaluation() {
    let train = |own: bool, validate: bool| {
        let mut config = tiny("ours").config;
        config.planner.own_eval_noise = own;
        config.planner.validate = validate;
        let dir = tempfile::tempdir().unwrap();
        let t = run_config(&config, dir.path());
        let replay = mm_experiment::evaluate_checkpoint(&config, 3, dir.path()).unwrap();
        (t, replay)
    };
    let (own_planned, replay) = train(true, true);
    let (own_actor, _) = train(true, false);
    assert_eq!(own_planned.training_episodes, own_actor.training_episodes);
    assert_ne!(own_planned.curve, own_actor.curve, "validation differs");
    assert_eq!(own_planned.final_metrics, own_actor.final_metrics);
    assert_eq!(replay, own_planned.final_metrics);
    let (shared_planned, _) = train(false, true);
    let (shared_actor, _) = train(false, false);
    assert_ne!(
        shared_planned.training_episodes, shared_actor.training_episodes,
        "on the shared stream a planned validation moves training"
    );
}

/// A run stopped after its first checkpoint (here by a panic at the second
/// evaluation, before anything of it is saved) and resumed from its resume
/// file ends exactly where the uninterrupted run ends: the same curve, the
/// same training episodes, the same final evaluation and networks.
#[test]
fn a_resumed_run_equals_the_uninterrupted_one() {
    resumed_equals_whole(
        |c, s, d, r, p| train_ours_seed(c, s, d, r, p),
        &tiny("ours").config,
        &["sac.safetensors", "rssm.safetensors"],
    );
}

/// `train.last_test = "actor"`: a selecting `ours` run whose best
/// evaluation is not its last tests the last networks by the actor alone
/// (what `evaluate` with `planner.eval = false` gives on them), and its
/// result is still the selected networks' planned test.
#[test]
fn a_selecting_run_tests_its_last_networks_by_the_actor_alone_where_asked() {
    let mut config = tiny("ours").config;
    config.train.eval_every = 200;
    config.train.eval_episodes = 2;
    config.train.select = mm_experiment::CheckpointSelect::Best;
    config.train.last_test = mm_experiment::LastTest::Actor;
    let dir = tempfile::tempdir().unwrap();
    let run = run_config(&config, dir.path());
    assert_ne!(
        run.selected,
        Some(config.train.env_steps),
        "the case under test: the best evaluation is not the last"
    );
    // The result is the selected networks' planned test (evaluation draws
    // its own noise, so the last networks' test before it does not move it).
    assert_eq!(
        mm_experiment::evaluate_checkpoint(&config, 3, dir.path()).unwrap(),
        run.final_metrics
    );
    let last_dir = dir.path().join(mm_experiment::LAST_DIR);
    let written: Vec<serde_json::Value> = std::fs::read_to_string(last_dir.join("episodes.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            // A line is the episode's metrics and its seed, index and
            // `perfect` beside them.
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            let line = v.as_object_mut().unwrap();
            for key in ["seed", "episode", "perfect"] {
                line.remove(key);
            }
            v
        })
        .collect();
    let as_json = |m: Vec<mm_core::EpisodeMetrics>| -> Vec<serde_json::Value> {
        m.iter().map(|m| serde_json::to_value(m).unwrap()).collect()
    };
    let mut unplanned = config.clone();
    unplanned.planner.eval = false;
    let by_actor = mm_experiment::evaluate_checkpoint(&unplanned, 3, &last_dir).unwrap();
    assert_eq!(written, as_json(by_actor));
    let by_plan = mm_experiment::evaluate_checkpoint(&config, 3, &last_dir).unwrap();
    assert_ne!(written, as_json(by_plan), "planning moves these episodes");
}

/// The tiny config with `train.select = "best"` (four evaluations).
fn selecting(select: &str) -> mm_experiment::ExperimentConfig {
    let mut config = tiny("n2m2").config;
    config.train.env_steps = 800;
    config.train.eval_every = 200;
    config.train.eval_episodes = 2;
    config.train.select = match select {
        "best" => mm_experiment::CheckpointSelect::Best,
        _ => mm_experiment::CheckpointSelect::Last,
    };
    config
}

fn same_networks(a: &Path, b: &Path) -> bool {
    let read = |d: &Path| mm_nn::checkpoint::Checkpoint::read(&d.join("sac.safetensors")).unwrap();
    read(a).tensors == read(b).tensors
}

/// `train.select = "best"`: training is unchanged, the curve runs on
/// validation episodes (not the final evaluation's), the best of its
/// evaluations is the result (its networks in the run folder, the last
/// kept in `last/`), and the final evaluation is that of those networks.
#[test]
fn the_best_checkpoint_is_selected_on_validation_episodes_and_evaluated() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let last = mm_experiment::train_sac_seed(&selecting("last"), 3, dirs(a.path()), false, |_| {})
        .unwrap();
    let config = selecting("best");
    let best = mm_experiment::train_sac_seed(&config, 3, dirs(b.path()), false, |_| {}).unwrap();
    assert_eq!(last.training_episodes, best.training_episodes);
    assert_eq!(last.selected, None);
    assert_eq!(best.curve.len(), 4);
    let metrics = |p: &mm_experiment::train::CurvePoint| p.metrics.clone();
    for (l, v) in last.curve.iter().zip(&best.curve) {
        assert_eq!(l.env_steps, v.env_steps);
        assert_ne!(
            metrics(l),
            metrics(v),
            "the validation episodes are other episodes"
        );
    }
    // The selected evaluation is the curve's best (TCR, then goals; the
    // earliest of equals).
    let criterion = mm_core::TcrCriterion {
        failure_threshold: config.eval.failure_threshold,
    };
    let score = |p: &mm_experiment::train::CurvePoint| {
        let m = mm_experiment::curve_metrics(&p.metrics, criterion);
        (m[0].1, m[5].1)
    };
    let mut expected = &best.curve[0];
    for p in &best.curve {
        if score(p) > score(expected) {
            expected = p;
        }
    }
    assert_eq!(best.selected, Some(expected.env_steps));
    let run = b.path();
    assert!(same_networks(run, &run.join(mm_experiment::BEST_DIR)));
    let last_dir = run.join(mm_experiment::LAST_DIR);
    assert!(same_networks(&last_dir, a.path()));
    // The last networks' final evaluation beside them, as the run without
    // selection evaluated them.
    let lines = std::fs::read_to_string(last_dir.join("episodes.jsonl")).unwrap();
    assert_eq!(lines.lines().count(), last.final_metrics.len());
    assert_eq!(
        mm_experiment::evaluate_checkpoint(&config, 3, &last_dir).unwrap(),
        last.final_metrics
    );
    // The final evaluation is the selected networks' on the final episodes.
    let again = mm_experiment::evaluate_checkpoint(&config, 3, run).unwrap();
    assert_eq!(again, best.final_metrics);
    if best.selected == Some(800) {
        assert_eq!(best.final_metrics, last.final_metrics);
    }
}

/// When the best evaluation is the last one (here the only one), the
/// selected networks are the last, and their final evaluation is the last
/// networks' one, the same as evaluating the run's checkpoint again.
#[test]
fn a_best_evaluation_at_the_end_serves_as_both_final_evaluations() {
    let mut config = selecting("best");
    config.train.eval_every = config.train.env_steps;
    let dir = tempfile::tempdir().unwrap();
    let best = mm_experiment::train_sac_seed(&config, 3, dirs(dir.path()), false, |_| {}).unwrap();
    assert_eq!(best.curve.len(), 1);
    assert_eq!(best.selected, Some(config.train.env_steps));
    let run = dir.path();
    let last_dir = run.join(mm_experiment::LAST_DIR);
    assert!(same_networks(run, &last_dir));
    let lines = std::fs::read_to_string(last_dir.join("episodes.jsonl")).unwrap();
    assert_eq!(lines.lines().count(), best.final_metrics.len());
    assert_eq!(
        mm_experiment::evaluate_checkpoint(&config, 3, run).unwrap(),
        best.final_metrics
    );
    assert_eq!(
        mm_experiment::evaluate_checkpoint(&config, 3, &last_dir).unwrap(),
        best.final_metrics
    );
}

/// A selecting run interrupted after its second evaluation resumes to the
/// same selection and final evaluation as the uninterrupted one.
#[test]
fn a_resumed_selecting_run_selects_as_the_uninterrupted_one() {
    let config = selecting("best");
    let whole_dir = tempfile::tempdir().unwrap();
    let whole =
        mm_experiment::train_sac_seed(&config, 3, dirs(whole_dir.path()), false, |_| {}).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut evaluations = 0;
    let stopped = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        mm_experiment::train_sac_seed(&config, 3, dirs(dir.path()), false, |p| {
            if matches!(p, mm_experiment::train::Progress::Evaluated(_)) {
                evaluations += 1;
                assert!(evaluations < 3, "stopped at the third evaluation");
            }
        })
    }));
    assert!(stopped.is_err());
    let resumed =
        mm_experiment::train_sac_seed(&config, 3, dirs(dir.path()), true, |_| {}).unwrap();
    assert_eq!(resumed.resumed_from, Some(400));
    assert_eq!(resumed.curve, whole.curve);
    assert_eq!(resumed.selected, whole.selected);
    assert_eq!(resumed.final_metrics, whole.final_metrics);
    assert!(same_networks(dir.path(), whole_dir.path()));
}

/// The `n2m2` smoke run the re-evaluation tests train and evaluate again.
fn evaluated_n2m2_spec() -> mm_experiment::RunSpec {
    mm_experiment::RunSpec {
        scene: "cross-room".into(),
        method: "n2m2".into(),
        profile: "smoke".into(),
        overrides: vec!["eval.episodes=3".into(), "env.frame_skip.max=3".into()],
        seed: 0,
        from: None,
        evaluates: None,
    }
}

#[test]
fn a_finished_run_is_evaluated_again_under_other_settings_and_bad_requests_are_refused() {
    use mm_experiment::{Plan, execute, reevaluate_run, reevaluation_dir, runs::load_run};
    let out = tempfile::tempdir().unwrap();
    let spec = evaluated_n2m2_spec();
    let plan = Plan::new(&configs(), out.path(), vec![spec]).unwrap();
    let planned = &plan.runs[0];
    execute(planned, None, &mut |_| {}, &|| {}).unwrap();
    let dir = planned.dir();
    let trained = load_run(&dir).unwrap();

    // As trained: the run's own final evaluation, episode for episode.
    let same = reevaluate_run(&configs(), &dir, &[]).unwrap();
    assert_eq!(same.episodes, trained.episodes);
    assert_eq!(
        same.written,
        reevaluation_dir(&dir, &[]).join("episodes.jsonl")
    );
    assert!(same.written.exists());

    // Another rate: each action held 3 periods, counted per period.
    let held = vec!["eval.action_repeat=3".to_owned()];
    let other = reevaluate_run(&configs(), &dir, &held).unwrap();
    assert_eq!(other.episodes.len(), 3);
    assert_ne!(other.episodes, trained.episodes);
    assert!(
        reevaluation_dir(&dir, &held)
            .join("episodes.jsonl")
            .exists()
    );

    let err = reevaluate_run(&configs(), &dir, &["sac.tau=0.1".into()])
        .unwrap_err()
        .to_string();
    assert!(err.contains("only evaluation settings"), "{err}");
    let err = reevaluate_run(&configs(), &dir, &["planner.horizon_end=2".into()])
        .unwrap_err()
        .to_string();
    assert!(err.contains("planner.horizon_end"), "{err}");
    let err = reevaluate_run(&configs(), out.path(), &[])
        .unwrap_err()
        .to_string();
    assert!(err.contains("no run.json"), "{err}");
    // A run whose configuration no longer resolves to its hash.
    let record = dir.join("run.json");
    let text = std::fs::read_to_string(&record).unwrap();
    let hash = &trained.record.config_hash;
    std::fs::write(&record, text.replace(hash.as_str(), "0123456789abcdef")).unwrap();
    let err = reevaluate_run(&configs(), &dir, &[])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("the config files changed since it was trained"),
        "{err}"
    );
}

#[test]
fn networks_evaluated_on_another_scene_act_as_their_transfer_run_and_take_evaluation_settings() {
    use mm_experiment::{
        Plan, RunSpec, execute, reevaluate_run_on, reevaluation_dir, reevaluation_dir_on,
        runs::load_run,
    };
    let out = tempfile::tempdir().unwrap();
    let trained = evaluated_n2m2_spec();
    let transfer = RunSpec {
        scene: "home-scene".into(),
        from: Some("cross-room".into()),
        ..trained.clone()
    };
    let plan = Plan::new(&configs(), out.path(), vec![trained, transfer]).unwrap();
    for planned in &plan.runs {
        execute(planned, None, &mut |_| {}, &|| {}).unwrap();
    }
    let (dir, transfer_dir) = (plan.runs[0].dir(), plan.runs[1].dir());
    let transferred = load_run(&transfer_dir).unwrap().episodes;

    // On the target scene: the transfer run's episodes, one for one.
    let on = reevaluate_run_on(&configs(), &dir, Some("home-scene"), &[]).unwrap();
    assert_eq!(on.episodes, transferred);
    assert_eq!(
        on.written,
        reevaluation_dir_on(&dir, Some("home-scene"), &[]).join("episodes.jsonl")
    );
    assert!(on.written.exists());
    // Its own scene named: the run's own evaluation, in its own folder.
    let own = reevaluate_run_on(&configs(), &dir, Some("cross-room"), &[]).unwrap();
    assert_eq!(own.episodes, load_run(&dir).unwrap().episodes);
    assert_eq!(
        own.written,
        reevaluation_dir(&dir, &[]).join("episodes.jsonl")
    );
    // With an evaluation setting on top, which a transfer run cannot take
    // without training its source again.
    let held = vec!["eval.action_repeat=3".to_owned()];
    let other = reevaluate_run_on(&configs(), &dir, Some("home-scene"), &held).unwrap();
    assert_ne!(other.episodes, transferred);
    assert!(
        reevaluation_dir_on(&dir, Some("home-scene"), &held)
            .join("episodes.jsonl")
            .exists()
    );
    let err = reevaluate_run_on(&configs(), &dir, Some("no-such-scene"), &[])
        .unwrap_err()
        .to_string();
    assert!(err.contains("no-such-scene"), "{err}");
    let err = reevaluate_run_on(
        &configs(),
        &dir,
        Some("home-scene"),
        &["sac.tau=0.1".into()],
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("only evaluation settings"), "{err}");
}

#[test]
fn plan_check_rolls_the_candidates_out_in_the_simulator_and_refuses_what_does_not_plan() {
    use mm_experiment::{Plan, PlanCheckBudget, execute, plan_check};
    let out = tempfile::tempdir().unwrap();
    let spec = |method: &str| smoke_spec(method, None, 1);
    let plan = Plan::new(&configs(), out.path(), vec![spec("ours"), spec("n2m2")]).unwrap();
    for planned in &plan.runs {
        execute(planned, None, &mut |_| {}, &|| {}).unwrap();
    }
    let budget = PlanCheckBudget {
        episodes: 1,
        every: 5,
        allow_config_drift: false,
    };
    let mut episodes_seen = 0;
    let check = plan_check(&configs(), &plan.runs[0].dir(), &[], budget, |e, _| {
        episodes_seen = e;
    })
    .unwrap();
    assert_eq!(episodes_seen, 1);
    assert!(check.config_drift.is_none());
    assert!(!check.probes.is_empty());
    let candidates = tiny("ours").config.planner.candidates;
    for p in &check.probes {
        assert_eq!(p.imagined.len(), candidates);
        assert_eq!(p.real.len(), candidates);
        assert!(p.real.iter().all(|r| r.is_finite()), "{:?}", p.real);
        assert!(p.actor_real.is_finite() && p.plan_real.is_finite());
        // The actor's sequence is candidate 0 (ours.toml), rolled out
        // from the same state: the same real return.
        assert!((p.real[0] - p.actor_real).abs() < 1e-4, "{p:?}");
        assert!(p.imagined_advantage.is_finite());
        assert!(p.spearman.is_nan() || (-1.0..=1.0).contains(&p.spearman));
    }
    assert!(check.markdown().contains("Spearman"));
    assert_eq!(check.probes_jsonl().lines().count(), check.probes.len());
    let err = plan_check(&configs(), &plan.runs[1].dir(), &[], budget, |_, _| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("does not plan"), "{err}");
}

/// `ours-no-mpfp-eval` (`method.evaluates = "ours"`) trains nothing: it
/// evaluates `ours`'s networks of the same seed without planning, exactly
/// what evaluating that run again with `planner.eval=false` gives; before
/// `ours` has trained, or when its configuration differs from `ours`'s in
/// anything but evaluation settings, it is refused with the reason.
#[test]
fn an_evaluation_variant_evaluates_its_methods_networks_and_refuses_a_different_training() {
    use mm_experiment::{Plan, execute, reevaluate_run, runs::load_run};
    let out = tempfile::tempdir().unwrap();
    let spec = |method: &str, evaluates: Option<&str>| smoke_spec(method, evaluates, 2);
    let variant = spec("ours-no-mpfp-eval", Some("ours"));
    assert_eq!(variant.source(), Some(spec("ours", None)));

    // A variant whose method file trains otherwise than `ours` (here:
    // `ours-no-mpfp-eval` with another target rate): refused, naming the
    // key. (`--set` overrides apply to the variant and its source alike.)
    let copy = tempfile::tempdir().unwrap();
    for kind in ["scenes", "methods", "profiles"] {
        std::fs::create_dir_all(copy.path().join(kind)).unwrap();
        for e in std::fs::read_dir(configs().join(kind)).unwrap() {
            let p = e.unwrap().path();
            std::fs::copy(&p, copy.path().join(kind).join(p.file_name().unwrap())).unwrap();
        }
    }
    let text = std::fs::read_to_string(configs().join("methods/ours-no-mpfp-eval.toml")).unwrap();
    std::fs::write(
        copy.path().join("methods/ours-other-tau.toml"),
        format!("{text}\n[sac]\ntau = 0.1\n"),
    )
    .unwrap();
    let other = spec("ours-other-tau", Some("ours"));
    let plan = Plan::new(copy.path(), out.path(), vec![other]).unwrap();
    let err = execute(&plan.runs[0], None, &mut |_| {}, &|| {})
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("sac.tau") && err.contains("evaluates `ours`"),
        "{err}"
    );

    let plan = Plan::new(&configs(), out.path(), vec![variant, spec("ours", None)]).unwrap();
    assert_eq!(plan.waves(), vec![vec![1], vec![0]]);
    let err = execute(&plan.runs[0], None, &mut |_| {}, &|| {})
        .unwrap_err()
        .to_string();
    assert!(err.contains("is not finished"), "{err}");
    execute(&plan.runs[1], None, &mut |_| {}, &|| {}).unwrap();
    execute(&plan.runs[0], None, &mut |_| {}, &|| {}).unwrap();
    let got = load_run(&plan.runs[0].dir()).unwrap();
    let want = reevaluate_run(
        &configs(),
        &plan.runs[1].dir(),
        &["planner.eval=false".into()],
    )
    .unwrap();
    assert_eq!(got.episodes.len(), 2);
    assert_eq!(got.episodes, want.episodes);
    assert!(
        !plan.runs[0].dir().join("sac.safetensors").exists(),
        "the variant trained networks of its own"
    );
}

/// Seed 0 of `method` on cross-room at the smoke profile, trained 600
/// steps with one curve point, tested on `test_episodes` episodes.
fn smoke_spec(
    method: &str,
    evaluates: Option<&str>,
    test_episodes: usize,
) -> mm_experiment::RunSpec {
    mm_experiment::RunSpec {
        scene: "cross-room".into(),
        method: method.into(),
        profile: "smoke".into(),
        overrides: vec![
            format!("eval.episodes={test_episodes}"),
            "train.env_steps=600".into(),
            "train.eval_every=600".into(),
            "train.eval_episodes=1".into(),
            "run.seeds=1".into(),
        ],
        seed: 0,
        from: None,
        evaluates: evaluates.map(str::to_owned),
    }
}
