//! The results of a tiny `n2m2` run and a tiny `ours` run, fingerprinted:
//! a restructure of the learners (who owns the store, where the method
//! lives, which backend switch runs a network) must leave every training
//! episode, every curve point and every final evaluation episode
//! bit-identical. The fingerprints are pinned per CPU feature set (the
//! matrix kernels dispatch on AVX-512, AVX2 and FMA at run time, and
//! their sums may round differently); on a CPU with no pinned fingerprint
//! the test checks that two runs of the same seed agree and prints the
//! fingerprint to pin. `SGMM_BLESS=1` rewrites the pinned value of this
//! CPU after a change that is meant to change results.
#![expect(clippy::unwrap_used, reason = "tests")]

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use mm_experiment::{
    ResolvedConfig, SeedDirs, Selection, TrainedSeed, resolve, train_ours_seed, train_sac_seed,
};
use sha2::{Digest as _, Sha256};

fn configs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs")
}

fn golden_file() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/fingerprints.txt")
}

/// The smoke profile cut to seconds, the world model small.
fn tiny(method: &str) -> ResolvedConfig {
    let overrides = [
        "train.env_steps=600",
        "train.num_envs=2",
        "train.eval_every=300",
        "train.eval_episodes=2",
        "eval.episodes=3",
        "sac.warmup_steps=200",
        "rssm.deter=32",
        "rssm.hidden=32",
        "rssm.stoch=4",
        "rssm.classes=4",
        "rssm.updates_per_step=0.05",
        "planner.horizon_end=3",
        "planner.horizon_eval=2",
        "planner.train_plan_fraction=0.5",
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

fn train(method: &str) -> TrainedSeed {
    let dir = tempfile::tempdir().unwrap();
    let dirs = SeedDirs {
        run: dir.path(),
        demos: dir.path(),
    };
    let config = tiny(method).config;
    if method == "n2m2" {
        train_sac_seed(&config, 7, dirs, false, |_| {}).unwrap()
    } else {
        train_ours_seed(&config, 7, dirs, false, |_| {}).unwrap()
    }
}

/// SHA-256 of everything a run's `episodes.jsonl`, `curve.jsonl` and
/// `training-episodes.jsonl` are written from (`{:?}` prints every float
/// exactly), but the curve points' training clocks, which no two runs
/// share.
fn fingerprint(t: &TrainedSeed) -> String {
    let mut curve = t.curve.clone();
    for p in &mut curve {
        p.training
            .retain(|(n, _)| !mm_experiment::clock::is_clock(n));
    }
    let text = format!(
        "{:?}\n{:?}\n{:?}",
        curve, t.final_metrics, t.training_episodes
    );
    let digest = Sha256::digest(text.as_bytes());
    digest.iter().fold(String::new(), |mut s, b| {
        let _ = write!(s, "{b:02x}");
        s
    })
}

/// The CPU features the kernels dispatch on.
fn cpu() -> String {
    #[cfg(target_arch = "x86_64")]
    {
        let mut s = String::from("x86_64");
        for (name, on) in [
            ("avx512f", std::arch::is_x86_feature_detected!("avx512f")),
            ("avx2", std::arch::is_x86_feature_detected!("avx2")),
            ("fma", std::arch::is_x86_feature_detected!("fma")),
        ] {
            if on {
                s.push('+');
                s.push_str(name);
            }
        }
        s
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        std::env::consts::ARCH.to_owned()
    }
}

/// `(cpu, method) -> fingerprint` lines of the golden file.
fn pinned() -> Vec<(String, String, String)> {
    std::fs::read_to_string(golden_file())
        .unwrap_or_default()
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .filter_map(|l| {
            let mut f = l.split_whitespace();
            Some((
                f.next()?.to_owned(),
                f.next()?.to_owned(),
                f.next()?.to_owned(),
            ))
        })
        .collect()
}

fn check(method: &str) {
    let got = fingerprint(&train(method));
    let cpu = cpu();
    let mut lines = pinned();
    let want = lines
        .iter()
        .find(|(c, m, _)| *c == cpu && m == method)
        .map(|(_, _, f)| f.clone());
    if std::env::var_os("SGMM_BLESS").is_some() {
        lines.retain(|(c, m, _)| !(*c == cpu && m == method));
        lines.push((cpu, method.to_owned(), got));
        lines.sort();
        let mut text = String::from(
            "# cpu method sha256 (crates/mm-experiment/tests/golden.rs; SGMM_BLESS=1 rewrites this CPU's lines)\n",
        );
        for (c, m, f) in &lines {
            let _ = writeln!(text, "{c} {m} {f}");
        }
        std::fs::write(golden_file(), text).unwrap();
        return;
    }
    match want {
        Some(want) => assert_eq!(
            got, want,
            "{method}'s tiny run changed on {cpu}: a restructure must leave results bit-identical (SGMM_BLESS=1 re-pins it after an intended change)"
        ),
        None => {
            let again = fingerprint(&train(method));
            assert_eq!(got, again, "{method}: the same seed must give the same run");
            eprintln!("no pinned fingerprint for {method} on {cpu}: {got}");
        }
    }
}

#[test]
fn n2m2_results_are_pinned() {
    check("n2m2");
}

#[test]
fn ours_results_are_pinned() {
    check("ours");
}
