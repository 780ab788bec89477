//! CEM on a known toy problem (a scalar linear system with a quadratic
//! cost, whose optimal first action the Riccati recursion gives), and the
//! pieces: elites, refit, returns, the horizon schedule, config errors.
#![expect(clippy::unwrap_used, reason = "tests")]

use mm_core::{ActMode, ActionDistribution, Imagination, ObsBatch, Policy, QFunction, WorldModel};
use mm_planner::toy::{Idle, Toy, optimal_first_action};
use mm_planner::{Cem, CemConfig, HorizonSchedule, Init, PlanOutcome, refit, returns, top_k};

/// The toy's real observation of state `x`, one row.
fn real(x: f32) -> ObsBatch {
    ObsBatch::from_parts(mm_planner::toy::spec(), vec![], vec![x]).unwrap()
}

fn plan(config: CemConfig, x: f32, horizon: usize, seed: u64) -> f32 {
    let mut toy = Toy::new(vec![0.0, x]);
    let mut cem = Cem::new(config, 1, seed).unwrap();
    let mut out = [0.0];
    let outcome = cem.plan_env(&mut toy, &mut Idle, 1, &real(x), horizon, &mut out);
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
        ..CemConfig::default()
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
fn a_fork_draws_its_own_noise_and_leaves_the_main_stream_where_it_was() {
    let config = CemConfig::default();
    let toy = || Toy::new(vec![0.0, 0.3]);
    let step = |cem: &mut Cem| {
        let mut out = [0.0];
        let outcome = cem.plan_env(&mut toy(), &mut Idle, 1, &real(0.3), 4, &mut out);
        assert_eq!(outcome.unwrap(), PlanOutcome::Planned);
        out[0]
    };
    // The main stream alone: three plans.
    let mut plain = Cem::new(config, 1, 7).unwrap();
    let main: Vec<f32> = (0..3).map(|_| step(&mut plain)).collect();
    // The same with forks between them: the main plans do not move, and
    // every fork from one seed plans the same, wherever it opens.
    let mut forked = Cem::new(config, 1, 7).unwrap();
    let mut got = vec![step(&mut forked)];
    forked.fork(99);
    let first_fork = [step(&mut forked), step(&mut forked)];
    forked.rejoin();
    got.push(step(&mut forked));
    forked.fork(99);
    forked.fork(99);
    let second_fork = [step(&mut forked), step(&mut forked)];
    forked.rejoin();
    forked.rejoin();
    got.push(step(&mut forked));
    assert_eq!(got, main);
    assert_eq!(first_fork, second_fork);
    assert_ne!(first_fork[0], main[1], "the fork draws other noise");
    // A checkpoint written inside a fork holds the main stream.
    let mut a = Cem::new(config, 1, 7).unwrap();
    step(&mut a);
    a.fork(5);
    step(&mut a);
    let mut state = mm_core::state::State::new();
    mm_core::state::Resumable::save_state(&a, "cem", &mut state).unwrap();
    let mut b = Cem::new(config, 1, 0).unwrap();
    mm_core::state::Resumable::load_state(&mut b, "cem", &state).unwrap();
    assert_eq!(step(&mut b), main[1]);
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
        .plan_env(&mut toy, &mut Idle, 0, &real(0.0), 0, &mut [0.0])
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
        ..CemConfig::default()
    };
    let want = optimal_first_action(0.4, 1) as f32;
    assert!(want < -0.1, "{want}");
    let mut model = Poisoned {
        toy: Toy::new(vec![0.4]),
        poison: |_, a: f32| a < -0.1,
    };
    let mut cem = Cem::new(config, 1, 0).unwrap();
    let mut out = [0.0];
    let outcome = cem
        .plan_env(&mut model, &mut Idle, 0, &real(0.4), 1, &mut out)
        .unwrap();
    assert_eq!(outcome, PlanOutcome::Planned);
    assert!(out[0].is_finite() && out[0] >= -0.1 - 1e-6, "{}", out[0]);

    // Every return NaN: nothing is executed, the caller decides.
    let mut model = Poisoned {
        toy: Toy::new(vec![0.4]),
        poison: |_, _| true,
    };
    let mut out = [0.123];
    let outcome = cem
        .plan_env(&mut model, &mut Idle, 0, &real(0.4), 1, &mut out)
        .unwrap();
    assert_eq!(outcome, PlanOutcome::NotFinite);
    assert_eq!(out, [0.123]);
}

/// Proposes the observed state itself as the action, with a narrow spread,
/// and values nothing beyond the horizon: which observation the first
/// proposal came from shows in the action.
struct Echo;

impl Policy for Echo {
    fn act(&mut self, obs: &ObsBatch, _mode: ActMode, out: &mut [f32]) -> mm_core::Result<()> {
        for (o, s) in out.iter_mut().zip(&obs.states) {
            *o = s.clamp(-1.0, 1.0);
        }
        Ok(())
    }
}

impl ActionDistribution for Echo {
    fn action_distribution(
        &mut self,
        obs: &ObsBatch,
        mean: &mut [f32],
        std: &mut [f32],
    ) -> mm_core::Result<()> {
        self.act(obs, ActMode::Deterministic, mean)?;
        std.fill(0.01);
        Ok(())
    }
}

impl QFunction for Echo {
    fn q_values(&mut self, _o: &ObsBatch, _a: &[f32], out: &mut [f32]) -> mm_core::Result<()> {
        out.fill(0.0);
        Ok(())
    }
}

#[test]
fn the_search_starts_from_the_actor_on_the_real_observation() {
    // The belief says x = 0.3, the real observation 0.7. An unclearable
    // margin declines every plan, so the executed action is the actor's
    // first one: its mean on the real observation under `Init::Actor`, on
    // the belief under `Init::Rollout`.
    let config = CemConfig {
        candidates: 8,
        elites: 2,
        iterations: 1,
        trust_margin: Some(1e9),
        ..CemConfig::default()
    };
    for (init, want) in [(Init::Actor, 0.7), (Init::Rollout, 0.3)] {
        let mut toy = Toy::new(vec![0.3]);
        let mut cem = Cem::new(CemConfig { init, ..config }, 1, 0).unwrap();
        let mut out = [0.0];
        let outcome = cem.plan_env(&mut toy, &mut Echo, 0, &real(0.7), 2, &mut out);
        assert_eq!(outcome.unwrap(), PlanOutcome::Declined, "{init:?}");
        assert!((out[0] - want).abs() < 1e-6, "{init:?}: {}", out[0]);
        // Candidate 0 of every iteration is the actor's sequence.
        let (samples, _) = cem.last_candidates();
        assert_eq!(&samples[..2], cem.actor_sequence(), "{init:?}");
    }
    // Under `Init::Actor` the spread is the actor's (0.01), so every
    // candidate stays near its proposal; under `Init::Rollout` it is
    // `max_std` and the candidates spread over the range.
    let spread = |init| {
        let mut toy = Toy::new(vec![0.3]);
        let mut cem = Cem::new(CemConfig { init, ..config }, 1, 3).unwrap();
        let _ = cem
            .plan_env(&mut toy, &mut Echo, 0, &real(0.7), 1, &mut [0.0])
            .unwrap();
        let (samples, _) = cem.last_candidates();
        samples
            .iter()
            .map(|a| (a - samples[0]).abs())
            .fold(0.0f32, f32::max)
    };
    assert!(spread(Init::Actor) < 0.1, "{}", spread(Init::Actor));
    assert!(spread(Init::Rollout) > 0.3, "{}", spread(Init::Rollout));
}

#[test]
fn a_plan_that_clears_the_margin_is_executed_and_one_that_does_not_is_declined() {
    // From x = 0.4 doing nothing (the actor's proposal, Idle) costs 0.16
    // per step; the optimum saves a good part of that.
    let config = CemConfig {
        candidates: 200,
        elites: 20,
        iterations: 6,
        min_std: 0.01,
        gamma: 1.0,
        ..CemConfig::default()
    };
    let run = |margin: Option<f32>| {
        let mut toy = Toy::new(vec![0.4]);
        let mut cem = Cem::new(
            CemConfig {
                trust_margin: margin,
                ..config
            },
            1,
            0,
        )
        .unwrap();
        let mut out = [0.5];
        let outcome = cem
            .plan_env(&mut toy, &mut Idle, 0, &real(0.4), 1, &mut out)
            .unwrap();
        (outcome, out[0])
    };
    let (outcome, a) = run(Some(0.01));
    assert_eq!(outcome, PlanOutcome::Planned);
    let want = optimal_first_action(0.4, 1) as f32;
    assert!((a - want).abs() < 0.05, "{a} vs {want}");
    assert_eq!(run(Some(10.0)), (PlanOutcome::Declined, 0.0));
    // A margin without the actor's sequence to compare with is refused.
    let err = Cem::new(
        CemConfig {
            trust_margin: Some(0.1),
            actor_candidate: false,
            ..config
        },
        1,
        0,
    )
    .unwrap_err();
    assert!(err.to_string().contains("actor_candidate"), "{err}");
}

/// Planning a vector's environments side by side is the same search as
/// planning them one after another: on the toy, whose imagination draws no
/// random numbers, the actions and outcomes are equal bit for bit (the
/// candidates' noise is drawn in the sequential order), with and without
/// the trust margin; shapes are checked.
#[test]
fn planning_envs_together_equals_planning_them_in_turn() {
    let xs = [0.3_f32, -0.25, 0.1];
    for trust_margin in [None, Some(0.05)] {
        let config = CemConfig {
            candidates: 20,
            elites: 4,
            iterations: 3,
            trust_margin,
            ..CemConfig::default()
        };
        let mut toy = Toy::new(xs.to_vec());
        let mut one = Cem::new(config, 1, 11).unwrap();
        let mut sequential = Vec::new();
        for (env, &x) in xs.iter().enumerate() {
            let mut out = [0.0];
            let outcome = one.plan_env(&mut toy, &mut Idle, env, &real(x), 4, &mut out);
            sequential.push((outcome.unwrap(), out[0]));
        }
        let mut all = Cem::new(config, 1, 11).unwrap();
        let obs = ObsBatch::from_parts(mm_planner::toy::spec(), vec![], xs.to_vec()).unwrap();
        let mut out = [0.0; 3];
        let outcomes = all
            .plan_envs(&mut toy, &mut Idle, &[0, 1, 2], &obs, 4, &mut out)
            .unwrap();
        let together: Vec<_> = outcomes.into_iter().zip(out).collect();
        assert_eq!(together, sequential, "trust margin {trust_margin:?}");
        // The diagnostics describe the last environment, as after
        // sequential calls.
        assert_eq!(all.last_candidates(), one.last_candidates());
        assert_eq!(all.imagined_advantage(), one.imagined_advantage());
        assert_eq!(all.last_mean(), one.last_mean());
    }
    let mut cem = Cem::new(CemConfig::default(), 1, 0).unwrap();
    let mut toy = Toy::new(xs.to_vec());
    let obs = ObsBatch::from_parts(mm_planner::toy::spec(), vec![], xs.to_vec()).unwrap();
    let e = cem
        .plan_envs(&mut toy, &mut Idle, &[0, 1], &obs, 4, &mut [0.0; 2])
        .unwrap_err();
    assert!(e.to_string().contains("real observation rows"), "{e}");
}
