//! The training loop and the batched evaluation on Pendulum with scripted
//! agents: budgets, evaluation points, episode accounting, order of results
//! and stopping on an update error.

use mm_core::{
    ActMode, Agent, ObsBatch, Pendulum, Policy, Result, SequentialVecEnv, Transition, UpdateStats,
};
use mm_experiment::train::{
    Guide, JumpStart, Progress, TrainPlan, evaluate_policy, train, train_resumable,
};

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

/// Records every transition's environment, action and episode end.
struct Recorder {
    torque: f32,
    seen: Vec<(usize, f32, bool)>,
}

impl Policy for Recorder {
    fn act(&mut self, obs: &ObsBatch, _mode: ActMode, out: &mut [f32]) -> Result<()> {
        assert_eq!(out.len(), obs.len());
        out.fill(self.torque);
        Ok(())
    }
}

impl Agent for Recorder {
    fn observe(&mut self, transitions: &[Transition]) -> Result<()> {
        self.seen.extend(
            transitions
                .iter()
                .map(|t| (t.env_index, t.action[0], t.terminated || t.truncated)),
        );
        Ok(())
    }
    fn update(&mut self, _env_steps: u64) -> Result<UpdateStats> {
        Ok(Vec::new())
    }
}

/// A guide that pushes with its own constant torque.
struct Push(f32);

impl<V: ?Sized> Guide<V> for Push {
    fn act(&mut self, _env: &mut V, _index: usize, out: &mut [f32]) -> Result<()> {
        out.fill(self.0);
        Ok(())
    }
}

#[test]
fn jump_start_guides_a_drawn_prefix_of_each_episode_and_anneals_to_none() {
    // Pendulum episodes last 200 steps; 4 environments in lockstep end
    // theirs together every 800 environment steps.
    let js = JumpStart {
        max_steps: 150,
        anneal_steps: 2_400,
        seed: 9,
    };
    let plan = TrainPlan {
        env_steps: 4_000,
        eval_every: 1_000,
        jump_start: Some(js),
        ..TrainPlan::default()
    };
    let mut agent = Recorder {
        torque: 0.5,
        seen: Vec::new(),
    };
    let mut vec_env = SequentialVecEnv::new(envs(4), 3);
    let mut guide = Push(-0.25);
    let mut shares = Vec::new();
    train_resumable(
        &mut agent,
        &mut vec_env,
        plan,
        None,
        Some(&mut guide),
        |_, _| Ok(Vec::new()),
        |_, _, _| Ok(()),
        |p| {
            if let Progress::Evaluated(point) = p {
                let share = point.training.iter().find(|(n, _)| n == "guided_share");
                shares.push(share.expect("the guided share is reported").1);
            }
        },
    )
    .expect("trains");
    let mut total_guided = 0;
    for env in 0..4 {
        let actions: Vec<(f32, bool)> = agent
            .seen
            .iter()
            .filter(|s| s.0 == env)
            .map(|s| (s.1, s.2))
            .collect();
        let mut start = 0;
        let mut episode = 0u64;
        while start < actions.len() {
            let len = actions[start..]
                .iter()
                .position(|a| a.1)
                .map_or(actions.len() - start, |p| p + 1);
            let episode_actions = &actions[start..start + len];
            let guided = episode_actions.iter().take_while(|a| a.0 == -0.25).count();
            // The episode starting at environment step 800 e is guided for
            // the length drawn then, and never again after its prefix.
            let expected = js.draw(800 * episode, env) as usize;
            assert_eq!(guided, expected.min(len), "env {env}, episode {episode}");
            assert!(episode_actions[guided..].iter().all(|a| a.0 == 0.5));
            total_guided += guided;
            start += len;
            episode += 1;
        }
        assert_eq!(episode, 5, "five episodes of 200 steps per environment");
    }
    assert!(total_guided > 0, "some steps are guided");
    assert_eq!(js.max_at(2_400), 0);
    assert_eq!(js.max_at(0), 150);
    // Four evaluations; none guides after the roll-ins have annealed.
    assert_eq!(shares.len(), 4);
    assert!(shares[0] > 0.0 && shares[3] == 0.0, "{shares:?}");
    let sum: f64 = shares.iter().sum::<f64>() * 1_000.0;
    assert!(
        (sum - total_guided as f64).abs() < 1e-6,
        "{sum} against {total_guided}"
    );
}

#[test]
fn jump_start_without_a_guide_is_refused() {
    let mut agent = Recorder {
        torque: 0.5,
        seen: Vec::new(),
    };
    let mut vec_env = SequentialVecEnv::new(envs(2), 3);
    let plan = TrainPlan {
        env_steps: 100,
        eval_every: 100,
        jump_start: Some(JumpStart {
            max_steps: 10,
            anneal_steps: 100,
            seed: 1,
        }),
        ..TrainPlan::default()
    };
    let err = train(&mut agent, &mut vec_env, plan, |_| Ok(Vec::new()), |_| {})
        .expect_err("refused")
        .to_string();
    assert!(err.contains("no guide"), "{err}");
    assert!(agent.seen.is_empty(), "nothing stepped");
}
