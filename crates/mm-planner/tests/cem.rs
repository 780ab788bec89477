//! CEM on a known toy problem (a scalar linear system with a quadratic
//! cost, whose optimal first action the Riccati recursion gives), and the
//! pieces: elites, refit, returns, the horizon schedule, config errors.
#![expect(clippy::unwrap_used, reason = "tests")]

use mm_core::{Imagination, ObsBatch, WorldModel};
use mm_planner::toy::{Idle, Toy, optimal_first_action};
use mm_planner::{Cem, CemConfig, HorizonSchedule, PlanOutcome, refit, returns, top_k};

fn plan(config: CemConfig, x: f32, horizon: usize, seed: u64) -> f32 {
    let mut toy = Toy::new(vec![0.0, x]);
    let mut cem = Cem::new(config, 1, seed).unwrap();
    let mut out = [0.0];
    let outcome = cem.plan_env(&mut toy, &mut Idle, 1, horizon, &mut out);
    assert_eq!(outcome.unwrap(), PlanOutcome::Planned);
    out[0]
}

#[test]
fn cem_finds_the_optimal_first_action() {
    let config = CemConfig {
        candidates: 200,
        elites: 20,
        iterations: 10,
        min_std: 0.01,
        max_std: 1.0,
        gamma: 1.0,
    };
    for (x, horizon) in [(0.4, 1), (0.3, 4), (-0.25, 8)] {
        let want = optimal_first_action(f64::from(x), horizon) as f32;
        assert!(want.abs() < 1.0, "the optimum must not be clipped");
        let got = plan(config, x, horizon, 1);
        assert!(
            (got - want).abs() < 0.05,
            "x = {x}, H = {horizon}: planned {got}, optimal {want}"
        );
    }
}

#[test]
fn default_settings_get_close_too() {
    // The paper's L = 50, K = 10 with 6 iterations.
    let config = CemConfig {
        gamma: 1.0,
        ..CemConfig::default()
    };
    let want = optimal_first_action(0.3, 4) as f32;
    let got = plan(config, 0.3, 4, 2);
    assert!((got - want).abs() < 0.1, "planned {got}, optimal {want}");
}

#[test]
fn planning_is_deterministic_for_a_seed() {
    let config = CemConfig::default();
    assert_eq!(plan(config, 0.3, 4, 7), plan(config, 0.3, 4, 7));
    assert_ne!(plan(config, 0.3, 4, 7), plan(config, 0.3, 4, 8));
}

#[test]
fn elites_are_the_best_scores_best_first_ties_by_index() {
    let mut out = Vec::new();
    top_k(&[0.1, 3.0, -1.0, 3.0, 2.0], 3, &mut out);
    assert_eq!(out, vec![1, 3, 4]);
    top_k(&[f32::NAN, 1.0], 1, &mut out);
    assert_eq!(out.len(), 1);
}

#[test]
fn refit_takes_the_elites_mean_and_clamped_std() {
    // Three candidates of width 2; elites 0 and 2.
    let samples = [0.0, 1.0, 9.0, 9.0, 1.0, 1.0];
    let (mut mean, mut std) = ([0.0; 2], [0.0; 2]);
    refit(&samples, 2, &[0, 2], 0.1, 0.4, &mut mean, &mut std);
    assert_eq!(mean, [0.5, 1.0]);
    // Population std 0.5 clamped to 0.4; 0 raised to 0.1.
    assert_eq!(std, [0.4, 0.1]);
}

#[test]
fn returns_discount_and_stop_at_imagined_ends() {
    let mut out = [0.0; 2];
    // Candidate 0 continues; candidate 1 ends after its first step.
    returns(
        &[1.0, 1.0, 1.0, 1.0],
        &[1.0, 1.0, 0.0, 1.0],
        &[10.0, 10.0],
        2,
        0.5,
        &mut out,
    );
    assert_eq!(out, [1.0 + 0.5 + 0.25 * 10.0, 1.0]);
}

#[test]
fn horizon_grows_linearly_from_one_to_eight() {
    let s = HorizonSchedule {
        start: 1,
        end: 8,
        steps: 700,
    };
    assert_eq!(s.at(0), 1);
    assert_eq!(s.at(350), 5); // 4.5 rounds up
    assert_eq!(s.at(699), 8);
    assert_eq!(s.at(10_000), 8);
    assert!(HorizonSchedule { start: 0, ..s }.validate().is_err());
}

#[test]
fn bad_configs_are_errors_naming_the_setting() {
    let e = |c: CemConfig| Cem::new(c, 2, 0).unwrap_err().to_string();
    let d = CemConfig::default();
    assert!(e(CemConfig { elites: 60, ..d }).contains("elites"));
    assert!(e(CemConfig { min_std: 0.0, ..d }).contains("min_std"));
    assert!(e(CemConfig { max_std: -1.0, ..d }).contains("max_std"));
    assert!(e(CemConfig { iterations: 0, ..d }).contains("iterations"));
    let mut cem = Cem::new(d, 1, 0).unwrap();
    let mut toy = Toy::new(vec![0.0]);
    let err = cem
        .plan_env(&mut toy, &mut Idle, 0, 0, &mut [0.0])
        .unwrap_err();
    assert!(err.to_string().contains("horizon"), "{err}");
}

/// The toy system, its imagined rewards poisoned where `poison` says
/// (candidate index, first action).
struct Poisoned<F: FnMut(usize, f32) -> bool> {
    toy: Toy,
    poison: F,
}

impl<F: FnMut(usize, f32) -> bool> WorldModel for Poisoned<F> {
    fn reset_env(&mut self, env: usize) -> mm_core::Result<()> {
        self.toy.reset_env(env)
    }
    fn observe(&mut self, obs: &ObsBatch, prev: &[f32]) -> mm_core::Result<()> {
        self.toy.observe(obs, prev)
    }
    fn imagine(
        &mut self,
        env: usize,
        actions: &[f32],
        batch: usize,
        horizon: usize,
    ) -> mm_core::Result<Imagination> {
        let mut im = self.toy.imagine(env, actions, batch, horizon)?;
        for c in 0..batch {
            if (self.poison)(c, actions[c * horizon]) {
                im.rewards[c * horizon] = f32::NAN;
            }
        }
        Ok(im)
    }
    fn imagine_with_policy(
        &mut self,
        env: usize,
        batch: usize,
        horizon: usize,
        policy: &mut dyn FnMut(&ObsBatch, &mut [f32]) -> mm_core::Result<()>,
    ) -> mm_core::Result<Imagination> {
        self.toy.imagine_with_policy(env, batch, horizon, policy)
    }
}

#[test]
fn non_finite_returns_are_never_elites_and_never_executed() {
    // Non-finite scores rank below every finite one, NaN included.
    let mut elites = Vec::new();
    top_k(&[f32::NAN, -5.0, f32::INFINITY, -1.0], 2, &mut elites);
    assert_eq!(elites, vec![3, 1]);

    // The optimum from x = 0.4 is a negative action; poisoning every
    // candidate that starts below -0.1 leaves only worse ones finite.
    let config = CemConfig {
        candidates: 200,
        elites: 20,
        iterations: 6,
        min_std: 0.01,
        max_std: 1.0,
        gamma: 1.0,
    };
    let want = optimal_first_action(0.4, 1) as f32;
    assert!(want < -0.1, "{want}");
    let mut model = Poisoned {
        toy: Toy::new(vec![0.4]),
        poison: |_, a: f32| a < -0.1,
    };
    let mut cem = Cem::new(config, 1, 0).unwrap();
    let mut out = [0.0];
    let outcome = cem.plan_env(&mut model, &mut Idle, 0, 1, &mut out).unwrap();
    assert_eq!(outcome, PlanOutcome::Planned);
    assert!(out[0].is_finite() && out[0] >= -0.1 - 1e-6, "{}", out[0]);

    // Every return NaN: nothing is executed, the caller decides.
    let mut model = Poisoned {
        toy: Toy::new(vec![0.4]),
        poison: |_, _| true,
    };
    let mut out = [0.123];
    let outcome = cem.plan_env(&mut model, &mut Idle, 0, 1, &mut out).unwrap();
    assert_eq!(outcome, PlanOutcome::NotFinite);
    assert_eq!(out, [0.123]);
}
