//! SAC's update, acting, checkpoints and agent bookkeeping.

use mm_core::{ActMode, Agent, ObsBatch, ObsSpec, Observation, Policy, StepInfo, Transition};
use mm_nn::{LrSchedule, MapEncoderConfig};
use mm_replay::{Store, StoreConfig, TransitionBatch};
use mm_sac::{Backend, Sac, SacAgent, SacAgentConfig, SacConfig};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

/// A small SAC on 8 x 8 maps and 3-value states.
fn config() -> SacConfig {
    SacConfig {
        encoder: MapEncoderConfig {
            map_side: 8,
            channels: [2, 2, 2],
            state_dim: 3,
            hidden: vec![16],
            output: 16,
            layer_norm: false,
        },
        hidden: vec![16],
        action_dim: 2,
        gamma: 0.9,
        tau: 0.05,
        lr: LrSchedule::constant(3e-3),
        init_alpha: 0.5,
        target_entropy: None,
        grad_clip: None,
        clip_norm: mm_nn::ClipNorm::PerTensor,
        critic_loss: mm_sac::CriticLoss::Mse,
        critic_layer_norm: false,
        state_input: mm_sac::StateInput::Raw,
        bc_alpha: None,
    }
}

fn obs(rng: &mut ChaCha8Rng) -> Observation {
    Observation {
        map: (0..64)
            .map(|_| f32::from(u8::from(rng.random::<f32>() < 0.2)))
            .collect(),
        state: (0..3).map(|_| rng.random::<f32>() - 0.5).collect(),
    }
}

/// A batch from a store of random transitions whose reward is the first
/// state value (learnable).
fn batch(n: usize, seed: u64) -> TransitionBatch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut store = Store::new(StoreConfig {
        capacity: 10_000,
        map_cells: 64,
        state_dim: 3,
        action_dim: 2,
        windows: None,
    })
    .expect("store");
    for _ in 0..4 {
        let mut e = mm_core::Episode::start(obs(&mut rng));
        for _ in 0..50 {
            let o = obs(&mut rng);
            let r = o.state[0];
            e.push(
                vec![rng.random_range(-1.0..1.0), 0.3],
                r,
                o,
                StepInfo::default(),
            );
        }
        store.add(&e).expect("add");
    }
    let mut b = TransitionBatch::default();
    store
        .sample_transitions(n, &mut rng, &mut b)
        .expect("sample");
    b
}

fn obs_batch(n: usize, seed: u64) -> ObsBatch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let spec = ObsSpec {
        map_side: 8,
        map_resolution: 0.1,
        state_dim: 3,
    };
    let mut b = ObsBatch::with_capacity(spec, n);
    for _ in 0..n {
        b.push(&obs(&mut rng)).expect("push");
    }
    b
}

#[test]
fn updates_are_deterministic_for_a_seed() {
    let b = batch(32, 1);
    let run = || {
        let mut sac = Sac::new(config(), 7).expect("sac");
        let reports: Vec<_> = (0..3).map(|_| sac.update(&b).expect("update")).collect();
        let mut out = vec![0.0; 2 * 5];
        sac.act(&obs_batch(5, 2), ActMode::Stochastic, &mut out)
            .expect("act");
        (format!("{reports:?}"), out)
    };
    assert_eq!(run(), run());
}

#[test]
fn the_critic_fits_a_fixed_batch_and_alpha_moves() {
    let b = batch(64, 2);
    let mut sac = Sac::new(config(), 3).expect("sac");
    let first = sac.update(&b).expect("update");
    let mut last = first;
    for _ in 0..150 {
        last = sac.update(&b).expect("update");
    }
    assert!(
        last.critic_loss < 0.5 * first.critic_loss,
        "{first:?} -> {last:?}"
    );
    assert!(last.alpha != first.alpha);
    assert_eq!(sac.updates(), 151);
}

#[test]
fn deterministic_actions_are_in_range_and_shapes_are_checked() {
    let mut sac = Sac::new(config(), 4).expect("sac");
    let o = obs_batch(6, 3);
    let mut out = vec![0.0; 12];
    sac.act(&o, ActMode::Deterministic, &mut out).expect("act");
    assert!(out.iter().all(|a| a.abs() < 1.0));
    let mut again = vec![0.0; 12];
    sac.act(&o, ActMode::Deterministic, &mut again)
        .expect("act");
    assert_eq!(out, again);
    assert!(sac.act(&o, ActMode::Deterministic, &mut [0.0; 5]).is_err());
    let q = sac.q_values(&o.maps, &o.states, &out).expect("q");
    assert_eq!(q.len(), 6);
    assert!(sac.q_values(&o.maps, &o.states, &out[..4]).is_err());
}

#[test]
fn a_non_finite_loss_stops_the_update_and_keeps_the_networks() {
    let mut b = batch(16, 5);
    let mut sac = Sac::new(config(), 5).expect("sac");
    sac.update(&b).expect("update");
    let before = format!(
        "{:?}",
        sac.q_values(&[0.0; 64], &[0.1, 0.2, 0.3], &[0.0, 0.0])
    );
    b.rewards[3] = f32::NAN;
    let err = sac
        .update(&b)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(
        err.contains("critic loss") && err.contains("step 1"),
        "{err}"
    );
    let after = format!(
        "{:?}",
        sac.q_values(&[0.0; 64], &[0.1, 0.2, 0.3], &[0.0, 0.0])
    );
    assert_eq!(before, after);
    assert_eq!(sac.updates(), 1);
}

#[test]
fn checkpoints_round_trip_and_refuse_another_config() {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("sac.safetensors");
    let b = batch(16, 6);
    let mut sac = Sac::new(config(), 6).expect("sac");
    sac.update(&b).expect("update");
    sac.save(&path).expect("save");
    let mut other = Sac::new(config(), 99).expect("sac");
    other.load(&path).expect("load");
    let o = obs_batch(4, 1);
    let (mut a, mut c) = (vec![0.0; 8], vec![0.0; 8]);
    sac.act(&o, ActMode::Deterministic, &mut a).expect("act");
    other.act(&o, ActMode::Deterministic, &mut c).expect("act");
    assert_eq!(a, c);
    assert_eq!(other.updates(), 1);
    let wider = SacConfig {
        hidden: vec![24],
        ..config()
    };
    // The file alone rebuilds the policy, with the config it records.
    let mut alone = Sac::from_checkpoint(&path, 5).expect("from its checkpoint");
    assert_eq!(alone.config(), &config());
    let mut d = vec![0.0; 8];
    alone.act(&o, ActMode::Deterministic, &mut d).expect("act");
    assert_eq!(a, d);
    let not_sac = dir.path().join("other.safetensors");
    let mut ck = mm_nn::checkpoint::Checkpoint::new();
    ck.set_meta("kind", "mm-rssm");
    ck.write(&not_sac).expect("write");
    let err = Sac::from_checkpoint(&not_sac, 0)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("not a SAC checkpoint"), "{err}");
    let mut w = Sac::new(wider, 1).expect("sac");
    let err = w
        .load(&path)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("saved with another config"), "{err}");
}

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
        demo_fraction: 0.0,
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
                demo_fraction: 0.0,
                reward_scale: 1.0,
            },
            1
        )
        .is_err()
    );
}

/// The CPU path and burn's autodiff take the same updates from the same
/// seed: losses, Q values and the policy agree after several steps, and a
/// checkpoint written by one loads into the other.
#[test]
fn cpu_and_burn_backends_agree() {
    backends_agree(config(), 1.0);
}

/// The same with N^2M^2's critic settings: Huber loss (rewards large
/// enough for TD errors beyond its quadratic zone) and global-norm
/// clipping that binds.
#[test]
fn cpu_and_burn_backends_agree_with_huber_and_global_clipping() {
    let cfg = SacConfig {
        critic_loss: mm_sac::CriticLoss::Huber,
        grad_clip: Some(0.5),
        clip_norm: mm_nn::ClipNorm::Global,
        ..config()
    };
    backends_agree(cfg, 30.0);
}

/// The same with TD3+BC's behaviour-cloning term on the last 8 rows.
#[test]
fn cpu_and_burn_backends_agree_with_behaviour_cloning() {
    let cfg = SacConfig {
        bc_alpha: Some(0.5),
        hidden: vec![16, 8],
        ..config()
    };
    backends_agree_with_demonstrations(cfg, 1.0, 12..20);
}

/// Behaviour cloning pulls the actor's deterministic action to the
/// demonstrated one; without it the same updates leave it elsewhere.
#[test]
fn behaviour_cloning_pulls_the_actor_to_the_demonstrations() {
    let demo = [0.7f32, -0.4];
    let run = |bc_alpha: Option<f32>| {
        let cfg = SacConfig {
            bc_alpha,
            ..config()
        };
        let mut sac = Sac::new(cfg, 8).expect("sac");
        let mut b = batch(32, 3);
        for a in b.actions.chunks_exact_mut(2) {
            a.copy_from_slice(&demo);
        }
        for _ in 0..300 {
            sac.update_with_demonstrations(&b, 0..32).expect("update");
        }
        let mut maps = Vec::new();
        b.unpack_maps(&b.maps, &mut maps);
        let head = sac
            .policy_head(&maps[..b.map_cells], &b.states[..3])
            .expect("head");
        let out = [head[0].tanh(), head[1].tanh()];
        ((out[0] - demo[0]).powi(2) + (out[1] - demo[1]).powi(2)).sqrt()
    };
    let (cloned, free) = (run(Some(0.05)), run(None));
    assert!(
        cloned < 0.1,
        "with BC the action is {cloned} from the demonstration"
    );
    assert!(free > 2.0 * cloned, "without BC {free}, with {cloned}");
}

/// The same with LayerNorm in the Q heads (RLPD's critics) and symlog
/// state inputs.
#[test]
fn cpu_and_burn_backends_agree_with_layer_norm_critics_and_symlog_states() {
    let cfg = SacConfig {
        critic_layer_norm: true,
        state_input: mm_sac::StateInput::Symlog,
        hidden: vec![16, 8],
        ..config()
    };
    backends_agree(cfg, 1.0);
}

#[test]
fn symlog_states_squash_large_values_and_keep_small_ones() {
    let s = [0.0f32, 0.01, -0.5, 8.0, -100.0];
    let out = mm_sac::StateInput::Symlog.apply(&s);
    let want = [0.0f32, 0.00995, -0.405465, 2.197225, -4.61512];
    for (a, b) in out.iter().zip(want) {
        assert!((a - b).abs() < 1e-4, "{a} vs {b}");
    }
    assert!(matches!(
        mm_sac::StateInput::Raw.apply(&s),
        std::borrow::Cow::Borrowed(_)
    ));
}

fn backends_agree(cfg: SacConfig, reward_scale: f32) {
    backends_agree_with_demonstrations(cfg, reward_scale, 0..0);
}

fn backends_agree_with_demonstrations(
    mut cfg: SacConfig,
    reward_scale: f32,
    demo_rows: std::ops::Range<usize>,
) {
    cfg.encoder.map_side = 12;
    cfg.encoder.channels = [3, 4, 2];
    let rng_batch = |seed| {
        let mut b = batch(20, seed);
        b.rewards.iter_mut().for_each(|r| *r *= reward_scale);
        // batch() draws 8x8 maps; rebuild 12x12 ones from the same bits.
        let words = 144usize.div_ceil(64);
        b.map_cells = 144;
        b.words = words;
        b.maps = (0..20 * words)
            .map(|i| (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15))
            .collect();
        b.next_maps = b.maps.iter().map(|w| w.rotate_left(7)).collect();
        b
    };
    let mut cpu = Sac::with_backend(cfg.clone(), 8, Backend::Cpu).expect("cpu");
    let mut burn = Sac::with_backend(cfg.clone(), 8, Backend::Burn).expect("burn");
    for step in 0..4 {
        let b = rng_batch(step);
        let (rc, rb) = (
            cpu.update_with_demonstrations(&b, demo_rows.clone())
                .expect("cpu"),
            burn.update_with_demonstrations(&b, demo_rows.clone())
                .expect("burn"),
        );
        for (what, c, w) in [
            ("critic loss", rc.critic_loss, rb.critic_loss),
            ("actor loss", rc.actor_loss, rb.actor_loss),
            ("alpha", rc.alpha, rb.alpha),
            ("entropy", rc.entropy, rb.entropy),
            ("q mean", rc.q_mean, rb.q_mean),
        ] {
            assert!(
                (c - w).abs() <= 1e-3 * w.abs().max(1.0),
                "step {step} {what}: {c} vs {w}"
            );
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let maps: Vec<f32> = (0..5 * 144)
        .map(|_| f32::from(u8::from(rng.random::<f32>() < 0.3)))
        .collect();
    let states: Vec<f32> = (0..5 * 3).map(|_| rng.random_range(-1.0..1.0)).collect();
    let actions: Vec<f32> = (0..5 * 2).map(|_| rng.random_range(-1.0..1.0)).collect();
    let close = |a: &[f32], b: &[f32], what: &str| {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert!(
                (x - y).abs() <= 1e-3 * y.abs().max(1.0),
                "{what}: {x} vs {y}"
            );
        }
    };
    let head_cpu = cpu.policy_head(&maps, &states).expect("head");
    close(
        &head_cpu,
        &burn.policy_head(&maps, &states).expect("head"),
        "policy head",
    );
    let q_cpu = cpu.q_values(&maps, &states, &actions).expect("q");
    close(
        &q_cpu,
        &burn.q_values(&maps, &states, &actions).expect("q"),
        "Q",
    );

    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("cpu.safetensors");
    cpu.save(&path).expect("save");
    let mut other = Sac::with_backend(cfg, 99, Backend::Burn).expect("burn");
    other.load(&path).expect("a CPU checkpoint loads into burn");
    close(
        &other.policy_head(&maps, &states).expect("head"),
        &head_cpu,
        "loaded head",
    );
    close(
        &other.q_values(&maps, &states, &actions).expect("q"),
        &q_cpu,
        "loaded Q",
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
