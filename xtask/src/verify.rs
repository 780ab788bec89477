//! `cargo xtask verify <check>`: slow known-answer checks.
//!
//! Each check prints its figures and ends with a last line `PASS <check>` or
//! `FAIL <check>: <why>`; `verify` exits non-zero if any check failed.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Result, bail};
use mm_experiment::{Selection, available, resolve};

#[derive(Debug, clap::Args)]
pub(crate) struct Args {
    /// The check to run, or `all`.
    #[arg(required_unless_present = "list")]
    check: Option<String>,
    /// List the checks and exit.
    #[arg(long)]
    list: bool,
    /// Folder holding scenes/, methods/ and profiles/.
    #[arg(long, default_value_os_t = crate::default_configs_dir())]
    configs: PathBuf,
    /// rssm-imagination: world-model training steps per configuration.
    #[arg(long, default_value_t = mm_experiment::imagination_check::TRAIN_STEPS)]
    wm_steps: u64,
    /// rssm-imagination: recorded training episodes per scene.
    #[arg(long, default_value_t = mm_experiment::imagination_check::TRAIN_EPISODES)]
    wm_episodes: u64,
    /// rssm-imagination: only these scenes (default cross-room and
    /// dynamic-scene; comma-separated).
    #[arg(long, value_delimiter = ',')]
    wm_scenes: Vec<String>,
    /// rssm-imagination: only these window kinds (`aes`, `uniform`;
    /// default both).
    #[arg(long, value_delimiter = ',')]
    wm_windows: Vec<String>,
    /// rssm-imagination: imagined rollouts per start, each with its own
    /// latent samples; the prediction scored is their mean (1: a single
    /// sampled rollout).
    #[arg(long, default_value_t = mm_experiment::imagination_check::SAMPLES)]
    wm_samples: usize,
    /// rssm-imagination: the profile whose world model is trained (its
    /// `[rssm]` sizes, decoder, losses, learning rate, batch and engine).
    #[arg(long, default_value = mm_experiment::imagination_check::PROFILE)]
    wm_profile: String,
    /// rssm-imagination: `section.key=value` overrides on top of the
    /// profile, as `experiment --set` takes them (repeatable), e.g.
    /// `--wm-set rssm.state_scale=50`.
    #[arg(long = "wm-set")]
    wm_overrides: Vec<String>,
}

/// A check: its name, what it verifies, and the function that runs it
/// (printing its figures and returning `Err(why)` on failure).
struct Check {
    name: &'static str,
    about: &'static str,
    run: fn(&Args) -> Result<(), String>,
}

const CHECKS: &[Check] = &[
    Check {
        name: "configs",
        about: "every scene x method x profile resolves, and the paper profile has the paper's values",
        run: check_configs,
    },
    Check {
        name: "ik-roundtrip",
        about: "1e6 random UR5 configurations: ik(fk(q)) contains q, every solution exact to 1e-9",
        run: |_| crate::verify_kinematics::ik_roundtrip(),
    },
    Check {
        name: "env-oracle",
        about: "100 episodes per scene: oracle TCR >= 80%, uniform random TCR <= 5%",
        run: |args| crate::verify_env::env_oracle(&args.configs),
    },
    Check {
        name: "sac-pendulum",
        about: "SAC on Pendulum-v1, 20,000 steps x 3 seeds: mean final evaluation return >= -250",
        run: |_| crate::verify_sac::sac_pendulum_check(),
    },
    Check {
        name: "dreamer-pendulum",
        about: "Dreamer V3 (world model + actor-critic in imagination) on Pendulum-v1, 20,000 steps x 3 seeds: mean final evaluation return >= -250",
        run: |_| crate::verify_sac::dreamer_pendulum_check(),
    },
    Check {
        name: "tdmpc2-pendulum",
        about: "TD-MPC2 (latent model + MPPI) on Pendulum-v1, 20,000 steps x 3 seeds: mean final evaluation return >= -250",
        run: |_| crate::verify_sac::tdmpc2_pendulum_check(),
    },
    Check {
        name: "rssm-imagination",
        about: "world model on recorded episodes (AES and uniform windows, cross-room and dynamic-scene): 8-step open-loop imagination beats copying the last map and state",
        run: |args| {
            use mm_experiment::imagination_check as check;
            let reports = check::rssm_imagination(
                &args.configs,
                check::Budget {
                    steps: args.wm_steps,
                    episodes: args.wm_episodes,
                    test_episodes: check::TEST_EPISODES,
                    scenes: args.wm_scenes.clone(),
                    windows: args.wm_windows.clone(),
                    samples: args.wm_samples,
                    profile: args.wm_profile.clone(),
                    overrides: args.wm_overrides.clone(),
                },
                &crate::ui::Bars::new(),
            )?;
            let failures: Vec<String> = reports
                .iter()
                .filter(|r| !r.passed)
                .map(check::failure)
                .collect();
            if failures.is_empty() {
                Ok(())
            } else {
                Err(failures.join("; "))
            }
        },
    },
    Check {
        name: "cem-toy",
        about: "CEM on a linear-quadratic toy: the planned first action is the Riccati optimum within 0.05",
        run: |_| crate::verify_planner::cem_toy(),
    },
    Check {
        name: "ik-fallback",
        about: "targets 1-5 cm beyond reach: the QP fallback lands within the failure threshold",
        run: |_| crate::verify_kinematics::ik_fallback(),
    },
];

pub(crate) fn run(args: &Args) -> Result<ExitCode> {
    if args.list {
        for c in CHECKS {
            println!("{:<20} {}", c.name, c.about);
        }
        return Ok(ExitCode::SUCCESS);
    }
    let name = args.check.as_deref().unwrap_or("all");
    let selected: Vec<&Check> = match name {
        "all" => CHECKS.iter().collect(),
        _ => match CHECKS.iter().find(|c| c.name == name) {
            Some(c) => vec![c],
            None => bail!(
                "unknown check `{name}` (available: all, {})",
                CHECKS.iter().map(|c| c.name).collect::<Vec<_>>().join(", ")
            ),
        },
    };
    let mut failed = false;
    for c in selected {
        match (c.run)(args) {
            Ok(()) => println!("PASS {}", c.name),
            Err(why) => {
                failed = true;
                println!("FAIL {}: {why}", c.name);
            }
        }
    }
    Ok(if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

fn check_configs(args: &Args) -> Result<(), String> {
    let list = |kind| available(&args.configs, kind).map_err(|e| e.to_string());
    let (scenes, methods, profiles) = (list("scenes")?, list("methods")?, list("profiles")?);
    for required in ["cross-room", "warehouse", "home-scene", "dynamic-scene"] {
        if !scenes.iter().any(|s| s == required) {
            return Err(format!("scene `{required}` is missing"));
        }
    }
    let mut count = 0;
    for scene in &scenes {
        for method in &methods {
            for profile in &profiles {
                let selection = Selection {
                    scene: scene.clone(),
                    method: method.clone(),
                    profile: profile.clone(),
                    overrides: Vec::new(),
                };
                resolve(&args.configs, &selection).map_err(|e| e.to_string())?;
                count += 1;
            }
        }
    }
    println!(
        "resolved {count} configurations ({} scenes x {} methods x {} profiles)",
        scenes.len(),
        methods.len(),
        profiles.len()
    );
    let paper = resolve(
        &args.configs,
        &Selection {
            scene: "cross-room".into(),
            method: "ours".into(),
            profile: "paper".into(),
            overrides: Vec::new(),
        },
    )
    .map_err(|e| e.to_string())?
    .config;
    let expect = |what: &str, ok: bool| {
        if ok {
            Ok(())
        } else {
            Err(format!("paper profile: {what}"))
        }
    };
    expect("train.env_steps = 5e6", paper.train.env_steps == 5_000_000)?;
    expect("sac.lr_start = 1e-4", paper.sac.lr_start == 1e-4)?;
    expect("sac.lr_end = 1e-6", paper.sac.lr_end == 1e-6)?;
    expect("sac.gamma = 0.99", paper.sac.gamma == 0.99)?;
    expect(
        "aes.w1 = w2 = w3 = 1",
        [paper.aes.w1, paper.aes.w2, paper.aes.w3] == [1.0; 3],
    )?;
    expect(
        "planner horizon 1 -> 8, 8 in evaluation",
        (
            paper.planner.horizon_start,
            paper.planner.horizon_end,
            paper.planner.horizon_eval,
        ) == (1, 8, 8),
    )?;
    expect(
        "planner L = 50, K = 10",
        (paper.planner.candidates, paper.planner.elites) == (50, 10),
    )?;
    expect(
        "100 evaluation episodes x 3 seeds",
        (paper.eval.episodes, paper.run.seeds) == (100, 3),
    )?;
    expect("failure threshold 20", paper.eval.failure_threshold == 20)?;
    println!(
        "paper profile: 5e6 steps, lr 1e-4 -> 1e-6, gamma 0.99, w 1/1/1, H 1 -> 8 (8 eval), L 50, K 10, 100 episodes x 3 seeds"
    );
    Ok(())
}
