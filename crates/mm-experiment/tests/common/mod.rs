//! What the learners' end-to-end tests share: a tiny budget on the smoke
//! profile, a run folder, and the check that a run interrupted at its
//! second evaluation and resumed ends where the uninterrupted one ends.
#![expect(clippy::unwrap_used, reason = "tests")]

use std::path::{Path, PathBuf};

use mm_experiment::train::Progress;
use mm_experiment::{ExperimentConfig, ResolvedConfig, SeedDirs, Selection, TrainedSeed, resolve};

/// A run in `dir` (its demonstration cache folder beside it, unused here).
pub(crate) fn dirs(dir: &Path) -> SeedDirs<'_> {
    SeedDirs {
        run: dir,
        demos: dir,
    }
}

/// The project's `configs/`.
pub(crate) fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs")
}

/// `method` on cross-room, smoke profile, at a budget of 600 steps (two
/// curve points of one episode, two test episodes, a small world model;
/// for `dreamerv3` a small actor-critic too), then `extra` overrides.
pub(crate) fn tiny(method: &str, extra: &[&str]) -> ResolvedConfig {
    let base = [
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
    ];
    resolve(
        &configs(),
        &Selection {
            scene: "cross-room".into(),
            method: method.into(),
            profile: "smoke".into(),
            overrides: base
                .iter()
                .chain(if method == "dreamerv3" {
                    &DREAMER[..]
                } else {
                    &[]
                })
                .chain(extra)
                .map(|s| (*s).to_owned())
                .collect(),
        },
    )
    .unwrap()
}

/// Dreamer's learner at the tiny budget: the smoke profile's 2 x 8
/// windows, (600 - 200) * 0.8 / 16 = 20 learning steps.
const DREAMER: [&str; 4] = [
    "dreamer.width=16",
    "dreamer.warmup_steps=200",
    "dreamer.max_starts=8",
    "dreamer.train_ratio=0.8",
];

/// A learner's training entry (`train_ours_seed` and its siblings).
pub(crate) type Train = fn(
    &ExperimentConfig,
    u64,
    SeedDirs<'_>,
    bool,
    &mut dyn FnMut(&Progress),
) -> mm_experiment::Result<TrainedSeed>;

/// Runs `config` (seed 3) whole in one folder, and in another stopped at
/// its second evaluation and resumed; checks that the resumed run said
/// it restarted at the first curve point before its first step, and ends
/// with the same curve (each point with its training statistics),
/// training episodes, final evaluation, world-model steps and checkpoint
/// `files`; and that a resume file that is not one is refused, naming it.
pub(crate) fn resumed_equals_whole(train: Train, config: &ExperimentConfig, files: &[&str]) {
    let whole_dir = tempfile::tempdir().unwrap();
    // The training episodes reported before each evaluation: together,
    // every training episode, each report right before its evaluation.
    let (mut reported, mut last) = (Vec::new(), None);
    let whole = train(config, 3, dirs(whole_dir.path()), false, &mut |p| {
        if let Progress::Evaluated(_) = p {
            assert!(
                matches!(last, Some(Progress::TrainingEpisodes(_))),
                "{last:?}"
            );
        }
        if let Progress::TrainingEpisodes(e) = p {
            reported.extend_from_slice(e);
        }
        last = Some(p.clone());
    })
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut evaluations = 0;
    let stopped = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        train(config, 3, dirs(dir.path()), false, &mut |p| {
            if matches!(p, Progress::Evaluated(_)) {
                evaluations += 1;
                assert!(evaluations < 2, "stopped at the second evaluation");
            }
        })
    }));
    assert!(stopped.is_err());
    assert!(dir.path().join(mm_experiment::RESUME_FILE).is_file());
    let mut first_reports = Vec::new();
    let resumed = train(config, 3, dirs(dir.path()), true, &mut |p| {
        if first_reports.len() < 2 {
            first_reports.push(p.clone());
        }
    })
    .unwrap();
    let every = config.train.eval_every;
    assert_eq!(resumed.resumed_from, Some(every));
    assert!(
        matches!(
            first_reports.first(),
            Some(Progress::Resumed { env_steps, latest: Some(_), .. }) if *env_steps == every
        ),
        "{first_reports:?}"
    );
    assert!(
        matches!(first_reports.get(1), Some(Progress::Steps { env_steps, .. }) if *env_steps > every),
        "{first_reports:?}"
    );
    assert!(!whole.training_episodes.is_empty());
    let ended: Vec<_> = whole.training_episodes.iter().map(|e| e.metrics).collect();
    assert_eq!(reported, ended);
    assert!(whole.curve.iter().all(|c| !c.training.is_empty()));
    assert_eq!(resumed.curve, whole.curve);
    assert_eq!(resumed.training_episodes, whole.training_episodes);
    assert_eq!(resumed.final_metrics, whole.final_metrics);
    assert_eq!(resumed.timing.wm_steps, whole.timing.wm_steps);
    // The CPU time is kept across the interruption: the resumed run counts
    // the interrupted invocation's up to its checkpoint.
    let zero = std::time::Duration::ZERO;
    assert_eq!(whole.cpu_before_resume, Some(zero));
    assert!(
        whole
            .cpu
            .is_some_and(|c| c.training > zero && c.final_evaluation > zero)
    );
    assert!(resumed.cpu_before_resume.is_some_and(|c| c > zero));
    let (w, r) = (whole.cpu.unwrap(), resumed.cpu.unwrap());
    assert!(r.training + r.curve_evaluation >= resumed.cpu_before_resume.unwrap());
    assert!(w.curve_evaluation > zero && r.curve_evaluation > zero);
    for file in files {
        let read = |d: &Path| mm_nn::checkpoint::Checkpoint::read(&d.join(file)).unwrap();
        // Compared as content (the files' metadata order is a hash map's).
        let (a, b) = (read(dir.path()), read(whole_dir.path()));
        assert!(
            a.tensors == b.tensors && a.metadata == b.metadata,
            "{file} differs"
        );
    }
    std::fs::write(dir.path().join(mm_experiment::RESUME_FILE), b"garbage").unwrap();
    let e = train(config, 3, dirs(dir.path()), true, &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(mm_experiment::RESUME_FILE) && e.contains("delete it"),
        "{e}"
    );
}
