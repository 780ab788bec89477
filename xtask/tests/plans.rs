//! Run plans from the command line: idempotence, one run by index (flag,
//! SLURM or Kubernetes), cluster scripts, transfer, report, and the errors
//! that must touch no finished run.

mod common;
use common::copy_configs;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// The program with `args`, free of the cluster's index variables (a test
/// run inside a SLURM or Kubernetes job would otherwise pick them up).
fn command(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_xtask"));
    c.args(args)
        .env_remove("SLURM_ARRAY_TASK_ID")
        .env_remove("JOB_COMPLETION_INDEX");
    c
}

fn xtask(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = command(args);
    for (k, v) in env {
        c.env(k, v);
    }
    c.output().expect("run xtask")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn ok(o: &Output) {
    assert!(o.status.success(), "{}", stderr(o));
}

/// `experiment cross-room` for one seed of `n2m2` on the smoke profile,
/// with `--set` overrides, into `out`.
fn smoke_n2m2(out: &Path, sets: &[&str]) -> Vec<String> {
    let mut args: Vec<String> = [
        "experiment",
        "cross-room",
        "--profile",
        "smoke",
        "--method",
        "n2m2",
        "--seeds",
        "1",
        "--out",
        out.to_str().expect("utf-8"),
    ]
    .map(String::from)
    .to_vec();
    for set in sets {
        args.extend(["--set".to_owned(), (*set).to_owned()]);
    }
    args
}

fn run_json(out: &Path, rel: &str) -> PathBuf {
    out.join(rel).join("run.json")
}

#[test]
fn a_finished_plan_is_skipped_and_a_changed_config_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().to_str().expect("utf-8");
    let args = [
        "experiment",
        "cross-room",
        "--profile",
        "smoke",
        "--method",
        "oracle,random",
        "--seeds",
        "1",
        "--out",
        out,
    ];
    ok(&xtask(&args, &[]));
    let record = run_json(dir.path(), "cross-room/oracle/seed-0");
    let before = std::fs::read_to_string(&record).expect("run.json");
    assert!(before.contains("\"status\": \"done\""), "{before}");
    for f in [
        "reports/experiment-cross-room/results.md",
        "reports/experiment-cross-room/metrics-cross-room.png",
        "reports/experiment-cross-room/metrics-cross-room.svg",
        "cross-room/oracle/results.md",
        "cross-room/oracle/seed-0/episodes.jsonl",
        "cross-room/oracle/seed-0/episodes/episode-0.mcap",
        "cross-room/random/seed-0/episodes/episode-0.mcap",
        "plans/experiment-cross-room.jsonl",
    ] {
        assert!(dir.path().join(f).exists(), "{f} missing");
    }

    // The run's log: its tracing events.
    let log_path = dir.path().join("cross-room/oracle/seed-0/run.log");
    let log = std::fs::read_to_string(&log_path).expect("run.log");
    assert!(
        log.contains("run started") && log.contains("run done"),
        "{log}"
    );

    // The same command again does nothing but report.
    let again = xtask(&args, &[]);
    ok(&again);
    assert_eq!(
        stderr(&again).matches("(skipped)").count(),
        2,
        "{}",
        stderr(&again)
    );
    assert_eq!(std::fs::read_to_string(&record).expect("run.json"), before);
    assert_eq!(std::fs::read_to_string(&log_path).expect("run.log"), log);

    // Another configuration for the same folder: refused, nothing touched.
    let mut changed = args.to_vec();
    changed.extend(["--set", "eval.episodes=2"]);
    let o = xtask(&changed, &[]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("made with config hash"),
        "{}",
        stderr(&o)
    );
    assert_eq!(std::fs::read_to_string(&record).expect("run.json"), before);
}

#[test]
fn one_run_by_index_from_the_flag_slurm_or_kubernetes() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().to_str().expect("utf-8");
    let o = xtask(
        &[
            "experiment",
            "cross-room",
            "--profile",
            "smoke",
            "--method",
            "oracle,random",
            "--seeds",
            "2",
            "--out",
            out,
            "--plan-only",
        ],
        &[],
    );
    ok(&o);
    let plan = dir.path().join("plans/experiment-cross-room.jsonl");
    let plan_s = plan.to_str().expect("utf-8");
    assert_eq!(
        std::fs::read_to_string(&plan)
            .expect("plan")
            .lines()
            .count(),
        4
    );
    assert!(
        !dir.path().join("cross-room").exists(),
        "--plan-only ran something"
    );

    // Index outside the plan: a clear error, nothing created.
    let o = xtask(&["run", "--plan", plan_s, "--index", "4"], &[]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("index 4 is outside the plan (it has 4 runs, indices 0 to 3)"),
        "{}",
        stderr(&o)
    );
    assert!(!dir.path().join("cross-room").exists());
    // No index at all.
    let o = xtask(&["run", "--plan", plan_s], &[]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("give --index"), "{}", stderr(&o));

    // Plan order: oracle seeds 0, 1, then random seeds 0, 1.
    ok(&xtask(
        &["run", "--plan", plan_s],
        &[("SLURM_ARRAY_TASK_ID", "1")],
    ));
    ok(&xtask(
        &["run", "--plan", plan_s],
        &[("JOB_COMPLETION_INDEX", "2")],
    ));
    ok(&xtask(&["run", "--plan", plan_s, "--index", "3"], &[]));
    let done = |rel: &str| run_json(dir.path(), rel).exists();
    assert!(!done("cross-room/oracle/seed-0"));
    assert!(done("cross-room/oracle/seed-1"));
    assert!(done("cross-room/random/seed-0"));
    assert!(done("cross-room/random/seed-1"));

    // Cluster scripts for the plan.
    ok(&xtask(&["emit", "slurm", "--plan", plan_s], &[]));
    let sbatch = std::fs::read_to_string(plan.with_extension("sbatch")).expect("sbatch");
    assert!(sbatch.contains("#SBATCH --array=0-3"), "{sbatch}");
    assert!(
        sbatch.contains(&format!("run --plan \"{}\"", plan.display())),
        "{sbatch}"
    );
    ok(&xtask(
        &["emit", "k8s", "--plan", plan_s, "--parallel", "2"],
        &[],
    ));
    let job = std::fs::read_to_string(plan.with_extension("k8s.yaml")).expect("manifest");
    for line in [
        "completions: 4",
        "parallelism: 2",
        "completionMode: Indexed",
    ] {
        assert!(job.contains(line), "{job}");
    }
    let o = xtask(&["emit", "pbs", "--plan", plan_s], &[]);
    assert!(
        stderr(&o).contains("unknown emit target `pbs`"),
        "{}",
        stderr(&o)
    );

    // The report reads the three finished runs and leaves the fourth out.
    let o = xtask(&["report", out], &[]);
    ok(&o);
    assert!(
        stderr(&o).contains("3 finished runs (0 unfinished, left out) in 2 groups"),
        "{}",
        stderr(&o)
    );
    let md = std::fs::read_to_string(dir.path().join("reports/all/results.md")).expect("md");
    assert!(
        md.contains("| oracle |") && md.contains("| random |"),
        "{md}"
    );
}

/// `transfer` of `n2m2` from cross-room to home-scene, one seed of the
/// smoke profile, into `out`.
fn smoke_transfer(out: &str) -> [&str; 13] {
    [
        "transfer",
        "--from",
        "cross-room",
        "--to",
        "home-scene",
        "--method",
        "n2m2",
        "--profile",
        "smoke",
        "--seeds",
        "1",
        "--out",
        out,
    ]
}

#[test]
fn a_plan_of_two_waves_runs_its_readers_after_its_trainings_on_a_cluster() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().to_str().expect("utf-8");
    let mut args = smoke_transfer(out).to_vec();
    args.push("--plan-only");
    ok(&xtask(&args, &[]));
    let plan = dir.path().join("plans/transfer-cross-room.jsonl");
    let plan_s = plan.to_str().expect("utf-8");

    // Waves and indices within them: clear errors naming the sizes; task 0
    // of wave 1 is the transfer run (plan index 1), refused while its
    // source has not trained, with no run record written.
    for (flags, env, error) in [
        (
            &["--wave", "2", "--index", "0"][..],
            &[][..],
            "wave 2 is outside the plan (it has 2 waves, of 1 and 1 runs)",
        ),
        (
            &["--wave", "1", "--index", "1"],
            &[],
            "index 1 is outside wave 1 (it has 1 runs, indices 0 to 0)",
        ),
        (
            &["--wave", "1"],
            &[("JOB_COMPLETION_INDEX", "0")],
            "is not finished: train it first",
        ),
    ] {
        let mut args = vec!["run", "--plan", plan_s];
        args.extend_from_slice(flags);
        let o = xtask(&args, env);
        assert!(!o.status.success(), "{flags:?}");
        assert!(stderr(&o).contains(error), "{flags:?}: {}", stderr(&o));
    }
    assert!(
        !run_json(dir.path(), "transfer/cross-room/home-scene/n2m2/seed-0").exists(),
        "a refused run wrote its record"
    );

    // SLURM: the job script takes the wave; the submission script submits
    // wave 1 after wave 0 succeeded.
    let o = xtask(&["emit", "slurm", "--plan", plan_s, "--parallel", "4"], &[]);
    ok(&o);
    let sbatch = std::fs::read_to_string(plan.with_extension("sbatch")).expect("sbatch");
    assert!(!sbatch.contains("#SBATCH --array"), "{sbatch}");
    assert!(sbatch.contains(" --wave \"${1:?"), "{sbatch}");
    let submit = std::fs::read_to_string(plan.with_extension("submit.sh")).expect("submit");
    assert!(
        submit.contains("wave0=$(sbatch --parsable --array=0-0%4 \"$script\" 0)"),
        "{submit}"
    );
    assert!(
        submit.contains(
            "wave1=$(sbatch --parsable --dependency=afterok:${wave0%%;*} --array=0-0%4 \"$script\" 1)"
        ),
        "{submit}"
    );
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("submit.sh"),
        "emit names both files"
    );
    // Kubernetes: one Indexed Job per wave, labelled, the second's pods
    // counting within it.
    ok(&xtask(&["emit", "k8s", "--plan", plan_s], &[]));
    let job = std::fs::read_to_string(plan.with_extension("k8s.yaml")).expect("manifest");
    assert_eq!(job.matches("kind: Job").count(), 2, "{job}");
    for line in [
        "name: sg-mm-transfer-cross-room-wave-0",
        "name: sg-mm-transfer-cross-room-wave-1",
        "sg-mm/wave: \"1\"",
        "\"--wave\", \"1\"]",
        "kubectl wait --for=condition=complete --timeout=-1s job -l sg-mm/wave=0",
    ] {
        assert!(job.contains(line), "{line}: {job}");
    }
}

#[test]
fn a_plan_whose_configs_changed_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let configs = dir.path().join("configs");
    copy_configs(&configs);
    let out = dir.path().join("runs");
    ok(&xtask(
        &[
            "experiment",
            "cross-room",
            "--profile",
            "smoke",
            "--method",
            "oracle",
            "--seeds",
            "1",
            "--out",
            out.to_str().expect("utf-8"),
            "--configs",
            configs.to_str().expect("utf-8"),
            "--plan-only",
        ],
        &[],
    ));
    let smoke = configs.join("profiles/smoke.toml");
    let text = std::fs::read_to_string(&smoke).expect("read");
    std::fs::write(&smoke, text.replace("episodes = 4", "episodes = 3")).expect("write");
    let plan = out.join("plans/experiment-cross-room.jsonl");
    let o = xtask(
        &[
            "run",
            "--plan",
            plan.to_str().expect("utf-8"),
            "--index",
            "0",
        ],
        &[],
    );
    assert!(!o.status.success());
    assert!(stderr(&o).contains("make the plan again"), "{}", stderr(&o));
    assert!(!out.join("cross-room").exists());
}

#[test]
fn transfer_evaluates_checkpoints_and_names_a_bad_one() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().to_str().expect("utf-8");
    let args = smoke_transfer(out);
    ok(&xtask(&args, &[]));
    let target = dir
        .path()
        .join("transfer/cross-room/home-scene/n2m2/seed-0");
    assert!(target.join("run.json").exists());
    let log = std::fs::read_to_string(dir.path().join("cross-room/n2m2/seed-0/run.log"))
        .expect("run.log");
    assert!(
        log.contains("evaluation during training; checkpoint written"),
        "{log}"
    );
    assert!(log.contains("final evaluation"), "{log}");
    // The transferred policy's episode on the target scene, as a log.
    let log = std::fs::metadata(target.join("episodes/episode-0.mcap")).expect("mcap");
    assert!(log.len() > 10_000, "{} bytes", log.len());
    assert!(
        dir.path()
            .join("reports/transfer-cross-room/transfer-cross-room-home-scene.png")
            .exists()
    );
    let md = std::fs::read_to_string(dir.path().join("reports/transfer-cross-room/results.md"))
        .expect("md");
    assert!(
        md.contains("Trained on cross-room, evaluated without retraining"),
        "{md}"
    );

    // A corrupted checkpoint, then a missing one: clear errors, and the
    // finished training run stays done.
    std::fs::remove_dir_all(&target).expect("rm");
    let ck = dir.path().join("cross-room/n2m2/seed-0/sac.safetensors");
    std::fs::write(&ck, b"not a checkpoint").expect("corrupt");
    let o = xtask(&args, &[]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("sac.safetensors: cannot load the checkpoint"),
        "{}",
        stderr(&o)
    );
    std::fs::remove_file(&ck).expect("rm");
    let o = xtask(&args, &[]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("sac.safetensors"), "{}", stderr(&o));
    let source = dir.path().join("cross-room/n2m2/seed-0/run.json");
    assert!(
        std::fs::read_to_string(source)
            .expect("run.json")
            .contains("\"done\"")
    );
}

/// `render` drives the base with a checkpoint trained under `--set`
/// overrides: it takes the run's configuration from the `run.json` beside
/// the checkpoint (the profile alone gives another learning-rate schedule,
/// which the checkpoint refuses).
#[test]
fn a_checkpoint_trained_with_overrides_renders_with_its_runs_config() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().to_str().expect("utf-8");
    let args = smoke_n2m2(
        Path::new(out),
        &["train.env_steps=1000", "train.eval_every=1000"],
    );
    ok(&xtask(
        &args.iter().map(String::as_str).collect::<Vec<_>>(),
        &[],
    ));
    let ck = dir.path().join("cross-room/n2m2/seed-0/sac.safetensors");
    let png = dir.path().join("render.png");
    let render = |flags: &[&str]| {
        let mut args = vec!["render", "cross-room"];
        args.extend_from_slice(flags);
        let (ck, png) = (ck.to_str().expect("utf-8"), png.to_str().expect("utf-8"));
        args.extend(["--checkpoint", ck, "--out", png]);
        xtask(&args, &[])
    };
    let o = render(&[]);
    ok(&o);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("configuration of run cross-room / n2m2 / seed 0")
            && stdout.contains("train.env_steps=1000"),
        "{stdout}"
    );
    assert!(std::fs::metadata(&png).expect("png").len() > 1_000);

    // Without the run's record the profile's own configuration is used,
    // and the checkpoint refuses it by name.
    std::fs::remove_file(ck.with_file_name("run.json")).expect("rm");
    let o = render(&["--method", "n2m2", "--profile", "smoke"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("saved with another config"),
        "{}",
        stderr(&o)
    );
}

/// A training run killed with SIGKILL after its first checkpoint resumes
/// from it when the plan runs again, and ends exactly as the same run
/// uninterrupted: the same training episodes (with their step counts), the
/// same learning curve, the same final evaluation.
#[test]
fn a_run_killed_mid_training_resumes_exactly() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (whole, killed) = (dir.path().join("whole"), dir.path().join("killed"));
    let args = |out: &Path| {
        smoke_n2m2(
            out,
            &[
                "train.env_steps=2500",
                "train.eval_every=500",
                "eval.record_episodes=0",
            ],
        )
    };
    let run = |v: &[String]| xtask(&v.iter().map(String::as_str).collect::<Vec<_>>(), &[]);
    ok(&run(&args(&whole)));

    let mut plan_only = args(&killed);
    plan_only.push("--plan-only".into());
    ok(&run(&plan_only));
    let plan = killed.join("plans/experiment-cross-room.jsonl");
    let run_dir = killed.join("cross-room/n2m2/seed-0");
    let resume = run_dir.join("resume.safetensors");
    let run_index_0 = [
        "run",
        "--plan",
        plan.to_str().expect("utf-8"),
        "--index",
        "0",
    ];
    let mut child = command(&run_index_0)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn xtask run");
    let started = std::time::Instant::now();
    while !resume.exists() {
        assert!(
            started.elapsed() < std::time::Duration::from_secs(300),
            "no checkpoint after 5 minutes"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    child.kill().expect("SIGKILL"); // `Child::kill` is SIGKILL on Unix
    child.wait().expect("reaped");
    let record = std::fs::read_to_string(run_dir.join("run.json")).expect("run.json");
    assert!(
        record.contains("\"status\": \"running\"") && !run_dir.join("curve.jsonl").exists(),
        "the run finished before it was killed; give it a longer budget: {record}"
    );

    // Again: it resumes from the checkpoint, not from the beginning.
    ok(&xtask(&run_index_0, &[]));
    let log = std::fs::read_to_string(run_dir.join("run.log")).expect("run.log");
    assert!(
        log.contains("resuming from its latest checkpoint") && log.contains("resumed from"),
        "{log}"
    );
    assert!(!resume.exists(), "a finished run keeps no resume file");
    let seed_dir = |root: &Path| root.join("cross-room/n2m2/seed-0");
    for file in ["training-episodes.jsonl", "episodes.jsonl"] {
        let read = |root: &Path| {
            std::fs::read_to_string(seed_dir(root).join(file))
                .unwrap_or_else(|e| panic!("{file}: {e}"))
        };
        assert!(
            read(&killed) == read(&whole),
            "{file} differs after the resume"
        );
    }
    // The curve as read back: every point equal but for its training
    // clocks, which differ between any two runs (`CurvePoint`'s equality).
    let curve = |root: &Path| {
        mm_experiment::runs::load_run(&seed_dir(root))
            .expect("a finished run")
            .curve
    };
    assert!(
        curve(&killed) == curve(&whole),
        "curve.jsonl differs after the resume"
    );
    let episodes = std::fs::read_to_string(run_dir.join("training-episodes.jsonl")).expect("read");
    assert!(episodes.lines().count() > 4, "{episodes}");
    let record = std::fs::read_to_string(run_dir.join("run.json")).expect("run.json");
    assert!(record.contains("\"status\": \"done\""), "{record}");
}
