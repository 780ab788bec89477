//! The training loop and the batched evaluation on Pendulum with scripted
//! agents: budgets, evaluation points, episode accounting, order of results
//! and stopping on an update error.

use mm_core::{
    ActMode, Agent, ObsBatch, Pendulum, Policy, Result, SequentialVecEnv, Transition, UpdateStats,
};
use mm_experiment::train::{Progress, TrainPlan, evaluate_policy, train};

/// Constant torque; counts what it saw; its update fails from `fail_at`
/// environment steps on.
struct Scripted {
    torque: f32,
    observed: usize,
    fail_at: Option<u64>,
}

impl Policy for Scripted {
    fn act(&mut self, obs: &ObsBatch, _mode: ActMode, out: &mut [f32]) -> Result<()> {
        assert_eq!(out.len(), obs.len());
        out.fill(self.torque);
        Ok(())
    }
}

impl Agent for Scripted {
    fn observe(&mut self, transitions: &[Transition]) -> Result<()> {
        self.observed += transitions.len();
        Ok(())
    }
    fn update(&mut self, env_steps: u64) -> Result<UpdateStats> {
        match self.fail_at {
            Some(at) if env_steps >= at => Err(mm_core::Error::other(std::io::Error::other(
                format!("critic loss (NaN) is not finite at step {env_steps}"),
            ))),
            // An update every other vector step (of 4 environments).
            _ => Ok(vec![
                ("updates", f64::from(u8::from(env_steps.is_multiple_of(8)))),
                ("steps", env_steps as f64),
            ]),
        }
    }
}

fn envs(n: usize) -> Vec<Pendulum> {
    (0..n).map(|_| Pendulum::new()).collect()
}

#[test]
fn train_keeps_the_budget_and_evaluates_on_schedule() {
    let mut agent = Scripted {
        torque: 0.5,
        observed: 0,
        fail_at: None,
    };
    let mut vec_env = SequentialVecEnv::new(envs(4), 3);
    let mut eval_envs = envs(3);
    let seeds = [11, 12, 13, 14, 15];
    let mut evals = 0;
    let mut last_steps = 0;
    let curve = train(
        &mut agent,
        &mut vec_env,
        TrainPlan {
            env_steps: 1_000,
            eval_every: 400,
            ..TrainPlan::default()
        },
        |a| {
            evals += 1;
            evaluate_policy(a, &mut eval_envs, &seeds)
        },
        |p| {
            if let Progress::Steps { env_steps, .. } = p {
                assert!(*env_steps > last_steps, "steps only grow");
                last_steps = *env_steps;
            }
        },
    )
    .expect("trains");
    // 4 environments: 1,000 steps in 250 vector steps.
    assert_eq!(agent.observed, 1_000);
    assert_eq!(last_steps, 1_000);
    // Evaluations at 400 and 800 steps, and one at the end of the budget.
    let at: Vec<u64> = curve.iter().map(|c| c.env_steps).collect();
    assert_eq!(at, [400, 800, 1_000], "evaluation points");
    assert_eq!(evals, 3);
    // Pendulum episodes are 200 steps: each of the 4 environments runs 250
    // steps and finishes one episode, counted as it ends.
    assert_eq!(curve.last().map(|c| c.episodes), Some(4));
    for c in &curve {
        assert_eq!(c.metrics.len(), seeds.len(), "one result per seed");
    }
    // Each point's training statistics: the means over the updates since
    // the previous point (steps 8, 16, ..., 400; 408, ..., 800; 808, ...,
    // 1,000), reports without an update left out.
    let steps: Vec<Vec<(String, f64)>> = curve.iter().map(|c| c.training.clone()).collect();
    let want = |m: f64| vec![("steps".to_owned(), m)];
    assert_eq!(steps, [want(204.0), want(604.0), want(904.0)]);
}

#[test]
fn evaluation_returns_one_result_per_seed_in_seed_order() {
    let seeds = [5, 6, 7, 8, 9, 10, 11];
    let mut agent = Scripted {
        torque: -1.0,
        observed: 0,
        fail_at: None,
    };
    // Fewer environments than seeds: environments are reused.
    let batched = evaluate_policy(&mut agent, &mut envs(3), &seeds).expect("evaluates");
    assert_eq!(batched.len(), seeds.len());
    // The same seed alone in one environment gives the same episode.
    for (i, &seed) in seeds.iter().enumerate() {
        let alone = evaluate_policy(&mut agent, &mut envs(1), &[seed]).expect("evaluates");
        assert_eq!(alone[0], batched[i], "seed {seed}");
    }
    // Different starts give different returns.
    assert_ne!(batched[0].episode_return, batched[1].episode_return);
}

#[test]
fn an_update_error_stops_training_and_is_reported() {
    let mut agent = Scripted {
        torque: 0.0,
        observed: 0,
        fail_at: Some(600),
    };
    let mut vec_env = SequentialVecEnv::new(envs(2), 1);
    let mut evals = 0;
    let err = train(
        &mut agent,
        &mut vec_env,
        TrainPlan {
            env_steps: 2_000,
            eval_every: 500,
            ..TrainPlan::default()
        },
        |_| {
            evals += 1;
            Ok(Vec::new())
        },
        |_| {},
    )
    .expect_err("the update fails");
    assert!(err.to_string().contains("not finite at step 600"), "{err}");
    // The evaluation at 500 steps ran (and with it, in the experiment, the
    // checkpoint); nothing after the failure.
    assert_eq!(evals, 1);
    assert_eq!(agent.observed, 600);
}
