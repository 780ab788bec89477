//! The N^2M^2 agent's bookkeeping: warm-up, the replay ratio, the store it
//! owns, the critic a planner reads, and an exact resume.

#[path = "../../mm-sac/tests/common/mod.rs"]
mod common;

use common::{config, obs, obs_batch};
use mm_core::{ActMode, Agent, Policy, StepInfo, Transition};
use mm_method::SacAgent;
use mm_sac::{Backend, SacAgentConfig};
use rand::SeedableRng as _;
use rand_chacha::ChaCha8Rng;

/// A small agent: batch 8, one update per 2 steps after 20 warm-up steps.
fn agent_config() -> SacAgentConfig {
    SacAgentConfig {
        sac: config(),
        batch_size: 8,
        replay_size: 1000,
        updates_per_step: 0.5,
        warmup_steps: 20,
        backend: Backend::Cpu,
        n_step: 1,
        discount_periods: true,
        demo_fraction: 0.0,
        demo_fade_steps: None,
        reward_scale: 1.0,
    }
}

#[test]
fn the_agent_warms_up_then_keeps_the_replay_ratio() {
    let cfg = agent_config();
    let mut agent = SacAgent::new(cfg, 1).expect("agent");
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let o = obs_batch(1, 4);
    let mut steps = 0u64;
    let mut a = [0.0f32; 2];
    let mut last = obs(&mut rng);
    for t in 0..60u64 {
        agent.act(&o, ActMode::Stochastic, &mut a).expect("act");
        let next = obs(&mut rng);
        let done = t % 10 == 9;
        agent
            .observe(&[Transition {
                env_index: 0,
                obs: last.clone(),
                action: a.to_vec(),
                reward: 0.1,
                next_obs: next.clone(),
                terminated: false,
                truncated: done,
                info: StepInfo::default(),
            }])
            .expect("observe");
        last = next;
        steps += 1;
        agent.update(steps).expect("update");
    }
    // Episodes enter the store when they end: 6 of 10 steps.
    assert_eq!(agent.store().len(), 60);
    // 0.5 updates per step after 20 steps of warm-up.
    assert_eq!(agent.sac().updates(), 20);
    assert!(
        SacAgent::new(
            SacAgentConfig {
                sac: config(),
                batch_size: 0,
                replay_size: 10,
                updates_per_step: 1.0,
                warmup_steps: 0,
                backend: Backend::Burn,
                n_step: 1,
                discount_periods: true,
                demo_fraction: 0.0,
                demo_fade_steps: None,
                reward_scale: 1.0,
            },
            1
        )
        .is_err()
    );
}

#[test]
fn the_agent_is_the_planners_critic() {
    use mm_core::QFunction as _;
    let cfg = agent_config();
    let mut agent = SacAgent::new(cfg, 2).expect("agent");
    let o = obs_batch(3, 5);
    let actions = [0.1, -0.2, 0.5, 0.5, -0.9, 0.0];
    let mut q = [0.0f32; 3];
    agent.q_values(&o, &actions, &mut q).expect("q");
    let want = agent
        .sac_mut()
        .q_values(&o.maps, &o.states, &actions)
        .expect("q");
    assert_eq!(q.to_vec(), want);
    let err = agent
        .q_values(&o, &actions, &mut [0.0; 2])
        .expect_err("a short output is refused");
    assert!(err.to_string().contains("Q values"), "{err}");
}

/// Drives an agent for `steps` steps of 2 environments from `from` on
/// (episodes of 10 steps, some still open at the end) and returns what it
/// did: the actions taken and the update statistics.
fn drive(agent: &mut SacAgent, from: u64, steps: u64) -> Vec<String> {
    let mut log = Vec::new();
    let mut a = [0.0f32; 4];
    for t in from..from + steps {
        let mut rng = ChaCha8Rng::seed_from_u64(t);
        let o = obs_batch(2, t);
        agent.act(&o, ActMode::Stochastic, &mut a).expect("act");
        let transitions: Vec<Transition> = (0..2)
            .map(|i| Transition {
                env_index: i,
                obs: o.get(i),
                action: a[2 * i..2 * i + 2].to_vec(),
                reward: o.get(i).state[0],
                next_obs: obs(&mut rng),
                terminated: t % 10 == 9 && i == 0,
                truncated: t % 10 == 9 && i == 1,
                info: StepInfo::default(),
            })
            .collect();
        agent.observe(&transitions).expect("observe");
        let stats = agent.update(2 * (t + 1)).expect("update");
        log.push(format!("{a:?} {stats:?}"));
    }
    log
}

/// An agent saved mid-run (mid-episode) and restored into a freshly made
/// one continues exactly as the original: same actions, same updates, same
/// state afterwards, on both backends.
#[test]
fn a_restored_agent_continues_exactly() {
    use mm_core::{Resumable as _, State};
    for backend in [Backend::Cpu, Backend::Burn] {
        let cfg = SacAgentConfig {
            backend,
            ..agent_config()
        };
        let mut original = SacAgent::new(cfg.clone(), 5).expect("agent");
        drive(&mut original, 0, 25);
        let mut state = State::new();
        original.save_state("agent", &mut state).expect("saved");
        let mut restored = SacAgent::new(cfg.clone(), 99).expect("agent");
        restored.load_state("agent", &state).expect("loaded");
        assert_eq!(
            drive(&mut original, 25, 20),
            drive(&mut restored, 25, 20),
            "{backend:?}"
        );
        let (mut a, mut b) = (State::new(), State::new());
        original.save_state("agent", &mut a).expect("saved");
        restored.save_state("agent", &mut b).expect("saved");
        // burn's optimiser records list the parameters in hash-map order:
        // equal content, other bytes. Everything else is equal bit for bit.
        let differing: Vec<&str> = a
            .iter()
            .filter(|(k, v)| !k.ends_with(".record") && b.get(k).ok() != Some(*v))
            .map(|(k, _)| k)
            .collect();
        assert!(differing.is_empty(), "{backend:?}: {differing:?}");
        assert_eq!(a.len(), b.len());
        // A state of the other backend is refused, naming a key.
        let other = if backend == Backend::Cpu {
            Backend::Burn
        } else {
            Backend::Cpu
        };
        let mut wrong = SacAgent::new(
            SacAgentConfig {
                backend: other,
                ..cfg
            },
            1,
        )
        .expect("agent");
        let e = wrong
            .load_state("agent", &state)
            .expect_err("refused")
            .to_string();
        assert!(e.contains("agent.sac."), "{e}");
    }
}
