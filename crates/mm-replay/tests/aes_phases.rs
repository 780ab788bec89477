//! AES on recorded cross-room episodes: the kept windows concentrate on the
//! door, pick and place phases and on IK failures, while uniform windows
//! follow the episodes' lengths (issue 5; the table is in
//! `docs/notebook/results-log.md`, "AES on recorded episodes"). Run with
//! `--nocapture` to see the table.
#![expect(
    clippy::print_stdout,
    reason = "the tests print the tables of docs/notebook/results-log.md"
)]

use mm_core::Episode;
use mm_env::{EnvConfig, GoalKind, Layout, MmEnv, SceneConfig};
use mm_replay::aes::AesConfig;
use mm_replay::lof::LofSettings;
use mm_replay::{Store, StoreConfig, WindowBatch, WindowConfig};
use rand::SeedableRng as _;
use rand_chacha::ChaCha8Rng;

/// Phases of a transition.
const PHASES: [&str; 4] = ["navigate", "door", "pick", "place"];

/// Distance of the desired EE position from a pick, door or place goal
/// within which a step belongs to that goal's phase, m.
const NEAR: f64 = 0.4;

/// One cross-room episode driven by the oracle, with bursts of random
/// commands (so that some IK failures happen), and the phase
/// of each of its transitions.
///
/// The episodes are recorded with the simulator semantics the AES defaults
/// were chosen on (the first sessions': rotation gaps in radians, the arm
/// holding its joints on a failure, no sub-goal head start). Under
/// N^2M^2's semantics (the simulator's defaults since) the same defaults
/// select more navigation than the episodes hold
/// (docs/notebook/results-log.md, "AES on recorded episodes"): revisiting
/// AES's scales is issue 25's.
fn record(seed: u64) -> (Episode, Vec<usize>) {
    let first_semantics = EnvConfig {
        rotation_gap: mm_env::RotationGap::Angle,
        arm_on_failure: mm_env::ArmOnFailure::Hold,
        subgoal_pause: 0.0,
        reward: mm_env::RewardConfig {
            ik_failure: 1.0,
            gap_cap: Some(4.0),
            ..mm_env::RewardConfig::default()
        },
        ..EnvConfig::default()
    };
    let mut env = MmEnv::new(
        first_semantics,
        SceneConfig {
            layout: Layout::CrossRoom,
            ..SceneConfig::default()
        },
        20,
    )
    .expect("valid config");
    env.record_trace(true);
    let episode = mm_env::record_oracle_with_bursts(&mut env, seed, seed).expect("episode");
    let goals = &env.scene().goals;
    let phases = env
        .trace()
        .iter()
        .map(|s| {
            let near = |g: usize| {
                goals.get(g).is_some_and(|g: &mm_env::Goal| {
                    (g.pose.translation.vector - s.desired).norm() < NEAR
                })
            };
            let g = s.info.subgoal;
            // The goal being approached, or the one just left.
            let at = [g, g.wrapping_sub(1)].into_iter().find(|&g| near(g));
            match goals.get(g).map(|x| x.kind) {
                Some(GoalKind::DoorOpen) => 1,
                _ => match at.and_then(|g| goals.get(g)).map(|x| x.kind) {
                    Some(GoalKind::DoorGrasp | GoalKind::DoorOpen) => 1,
                    Some(GoalKind::Pick) => 2,
                    Some(GoalKind::Place) => 3,
                    _ => 0,
                },
            }
        })
        .collect();
    (episode, phases)
}

/// Fractions of the transitions covered by `draws` sampled windows (with
/// multiplicity) per phase, and the fraction with an IK failure.
fn selected(
    store: &Store,
    phases: &[Vec<usize>],
    ik: &[Vec<bool>],
    rng: &mut ChaCha8Rng,
) -> ([f64; 4], f64) {
    let mut batch = WindowBatch::default();
    let (mut counts, mut failures, mut total) = ([0usize; 4], 0usize, 0usize);
    for _ in 0..250 {
        store.sample_windows(16, rng, &mut batch).expect("windows");
        for w in &batch.windows {
            let e = w.episode as usize;
            for t in w.start..w.start + w.len {
                counts[phases[e][t]] += 1;
                failures += usize::from(ik[e][t]);
                total += 1;
            }
        }
    }
    (
        counts.map(|c| c as f64 / total as f64),
        failures as f64 / total as f64,
    )
}

fn store_with(aes: Option<AesConfig>) -> Store {
    Store::new(StoreConfig {
        capacity: 100_000,
        map_cells: 900,
        state_dim: mm_env::STATE_DIM,
        action_dim: 2,
        windows: Some(WindowConfig { length: 32, aes }),
    })
    .expect("valid store")
}

/// Recorded episodes with their phases and IK failures.
struct Recorded {
    episodes: Vec<Episode>,
    phases: Vec<Vec<usize>>,
    ik: Vec<Vec<bool>>,
}

impl Recorded {
    fn new(seeds: std::ops::Range<u64>) -> Self {
        let (mut episodes, mut phases, mut ik) = (Vec::new(), Vec::new(), Vec::new());
        for seed in seeds {
            let (e, p) = record(seed);
            ik.push(e.infos.iter().map(|i| i.ik_failure).collect());
            episodes.push(e);
            phases.push(p);
        }
        Self {
            episodes,
            phases,
            ik,
        }
    }

    /// Fractions of all transitions per phase, and with an IK failure.
    fn shares(&self) -> ([f64; 4], f64) {
        let steps: usize = self.phases.iter().map(Vec::len).sum();
        let mut share = [0.0f64; 4];
        for &x in self.phases.iter().flatten() {
            share[x] += 1.0 / steps as f64;
        }
        let failures = self.ik.iter().flatten().filter(|&&x| x).count();
        (share, failures as f64 / steps as f64)
    }

    /// The selected fractions with windows chosen as `aes` says.
    fn select(&self, aes: Option<AesConfig>, seed: u64) -> ([f64; 4], f64) {
        let mut store = store_with(aes);
        for e in &self.episodes {
            store.add(e).expect("add");
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        selected(&store, &self.phases, &self.ik, &mut rng)
    }
}

/// The paper's LOF as written (scikit-learn's, no floor, no zone).
fn as_written() -> AesConfig {
    let d = AesConfig::default();
    AesConfig {
        lof: LofSettings::scikit_learn(d.lof.lambda, d.lof.neighbours),
        ..d
    }
}

#[test]
fn aes_windows_concentrate_on_manipulation_and_ik_failures() {
    // Held-out seeds: the defaults were chosen on seeds 0-9 (`settings_grid`).
    let r = Recorded::new(10..22);
    let (share, share_ik) = r.shares();
    let (uni, uni_ik) = r.select(None, 1);
    let (aes, aes_ik) = r.select(Some(AesConfig::default()), 2);
    let (paper, paper_ik) = r.select(Some(as_written()), 3);
    let steps: usize = r.phases.iter().map(Vec::len).sum();
    println!(
        "{} cross-room episodes (seeds 10-21), {steps} transitions, windows of 32\n",
        r.episodes.len()
    );
    println!(
        "| phase | share of the episodes | uniform windows | AES (defaults) | AES, LOF as written |"
    );
    println!("|---|---|---|---|---|");
    for (i, name) in PHASES.iter().enumerate() {
        println!(
            "| {name} | {:.3} | {:.3} | {:.3} | {:.3} |",
            share[i], uni[i], aes[i], paper[i]
        );
    }
    println!("| IK failure | {share_ik:.3} | {uni_ik:.3} | {aes_ik:.3} | {paper_ik:.3} |");
    // Uniform windows follow the episodes (edges are covered a little less).
    for i in 0..4 {
        assert!(
            (uni[i] - share[i]).abs() < 0.06,
            "uniform {uni:?} vs {share:?}"
        );
    }
    assert!((uni_ik - share_ik).abs() < 0.01);
    assert!(share_ik > 0.0, "the recorded episodes have no IK failure");
    // AES concentrates on IK failures (the criticality term) and, more
    // weakly, on picking and placing (the LOF term); it does not on door
    // opening, a long, slow phase (docs/notebook/results-log.md: what limits it).
    let pick_place = |f: &[f64; 4]| f[2] + f[3];
    assert!(
        pick_place(&aes) > 1.3 * pick_place(&share),
        "AES {aes:?} vs the episodes' {share:?}"
    );
    assert!(
        aes[0] < share[0],
        "AES {aes:?} selects more navigation than the episodes {share:?}"
    );
    assert!(
        aes_ik > 3.0 * share_ik,
        "IK failures: AES {aes_ik} vs the episodes' {share_ik}"
    );
}

/// How the LOF defaults were chosen: the selected fractions over a grid of
/// settings on seeds 0-9 (`cargo test -p mm-replay --test aes_phases --
/// --ignored --nocapture`).
#[test]
#[ignore = "a diagnostic grid, about a minute"]
fn settings_grid() {
    let r = Recorded::new(0..10);
    let (share, share_ik) = r.shares();
    println!("episodes: {share:.3?}, IK failures {share_ik:.3}");
    for exclusion in [0usize, 32, 64, 96] {
        for min_reach in [0.0f32, 1.0] {
            for lambda in [0.0f32, 20.0, 200.0] {
                for k in [5usize, 20] {
                    let d = AesConfig::default();
                    let aes = AesConfig {
                        lof: LofSettings {
                            lambda,
                            neighbours: k,
                            min_reach,
                            exclusion,
                        },
                        ..d
                    };
                    let (f, ik) = r.select(Some(aes), 9);
                    println!(
                        "exclusion {exclusion:3} min_reach {min_reach} lambda {lambda:5} k {k:2}: \
                         navigate {:.2} door {:.2} pick {:.2} place {:.2} | IK {ik:.3}",
                        f[0], f[1], f[2], f[3]
                    );
                }
            }
        }
    }
}
