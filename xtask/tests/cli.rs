//! The command line as a user meets it: exit codes and one-line errors.

mod common;
use common::copy_configs;

use std::process::{Command, Output};

fn xtask(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args(args)
        .output()
        .expect("run xtask")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn experiment_prints_the_resolved_configuration() {
    let dir = tempfile::tempdir().expect("tempdir");
    let o = xtask(&[
        "experiment",
        "cross-room",
        "--profile",
        "smoke",
        "--set",
        "sac.batch_size=64",
        "--out",
        dir.path().to_str().expect("utf-8 path"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    for method in ["ours", "n2m2", "oracle"] {
        assert!(
            out.contains(&format!("resolved configuration: cross-room / {method}")),
            "{out}"
        );
    }
    assert!(out.contains("batch_size = 64"), "{out}");
    assert!(out.contains("layout = \"cross-room\""), "{out}");
    for f in [
        "cross-room/ours/seed-0/rssm.safetensors",
        "cross-room/ours/seed-0/episodes/episode-0.mcap",
        "cross-room/ours/seed-1/sac.safetensors",
        "cross-room/n2m2/curves.csv",
        "reports/experiment-cross-room/curves-cross-room.png",
        "reports/experiment-cross-room/results.md",
    ] {
        assert!(dir.path().join(f).exists(), "{f} missing");
    }
}

#[test]
fn unknown_scene_is_a_one_line_error() {
    let o = xtask(&["experiment", "no-such-scene"]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.starts_with(
            "error: unknown scene `no-such-scene` (available: cross-room, dynamic-scene, home-scene, warehouse)"
        ),
        "{err}"
    );
}

#[test]
fn misspelt_key_is_a_one_line_error_naming_file_and_key() {
    let dir = tempfile::tempdir().expect("tempdir");
    copy_configs(dir.path());
    let n2m2 = dir.path().join("methods/n2m2.toml");
    let text = std::fs::read_to_string(&n2m2)
        .expect("read")
        .replace("[planner]", "[planner]\nhorizn_eval = 4");
    std::fs::write(&n2m2, text).expect("write");
    let configs = dir.path().to_str().expect("utf-8 path");
    let o = xtask(&[
        "experiment",
        "cross-room",
        "--method",
        "n2m2",
        "--configs",
        configs,
    ]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.contains("methods/n2m2.toml: `planner.horizn_eval`: unknown field `horizn_eval`"),
        "{err}"
    );
}

#[test]
fn bad_override_and_unknown_method_fail() {
    let o = xtask(&["experiment", "cross-room", "--set", "planner.elites=500"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("--set planner.elites=500: `planner.elites`: 500 is out of range"),
        "{}",
        stderr(&o)
    );
    let o = xtask(&["experiment", "cross-room", "--method", "ours,nope"]);
    assert!(
        stderr(&o).contains("unknown method `nope`"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn verify_lists_and_runs_checks() {
    let o = xtask(&["verify", "--list"]);
    assert!(o.status.success());
    assert!(stdout(&o).contains("configs"));
    let o = xtask(&["verify", "configs"]);
    assert!(o.status.success(), "{}", stdout(&o));
    assert_eq!(stdout(&o).lines().last(), Some("PASS configs"));
    let o = xtask(&["verify", "no-such-check"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("unknown check `no-such-check`"));
}

#[test]
fn help_documents_every_subcommand() {
    let o = xtask(&["--help"]);
    let out = stdout(&o);
    for command in [
        "experiment",
        "ablation",
        "transfer",
        "report",
        "run",
        "emit",
        "verify",
        "render",
    ] {
        assert!(out.contains(command), "{command}: {out}");
    }
}
