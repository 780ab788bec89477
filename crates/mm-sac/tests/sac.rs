//! SAC's update, acting and checkpoints, on both backends (the agent that
//! owns a store is `mm-method`'s, tested there).

use mm_core::ActMode;
use mm_sac::{Backend, Sac, SacConfig};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

mod common;

use common::{batch, config, obs_batch};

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
fn the_action_distribution_is_the_deterministic_action_and_the_samples_spread() {
    use mm_core::ActionDistribution as _;
    let mut sac = Sac::new(config(), 5).expect("sac");
    let o = obs_batch(4, 3);
    let (mut mean, mut std) = (vec![0.0; 8], vec![0.0; 8]);
    sac.action_distribution(&o, &mut mean, &mut std)
        .expect("distribution");
    let mut det = vec![0.0; 8];
    sac.act(&o, ActMode::Deterministic, &mut det).expect("act");
    assert_eq!(mean, det);
    assert!(std.iter().all(|s| s.is_finite() && *s > 0.0), "{std:?}");
    // The spread is the samples' to first order: over many samples of one
    // observation, the empirical standard deviation is near it.
    let one = obs_batch(1, 3);
    let (mut m1, mut s1) = (vec![0.0; 2], vec![0.0; 2]);
    sac.action_distribution(&one, &mut m1, &mut s1)
        .expect("distribution");
    let many =
        mm_core::ObsBatch::from_observations(one.spec(), vec![&one.get(0); 2000]).expect("batch");
    let mut samples = vec![0.0; 4000];
    sac.act(&many, ActMode::Stochastic, &mut samples)
        .expect("act");
    for (j, predicted) in s1.iter().enumerate() {
        let xs: Vec<f32> = samples.iter().skip(j).step_by(2).copied().collect();
        let m = xs.iter().sum::<f32>() / xs.len() as f32;
        let sd = (xs.iter().map(|x| (x - m).powi(2)).sum::<f32>() / xs.len() as f32).sqrt();
        assert!(
            (sd - *predicted).abs() < 0.3 * *predicted + 0.02,
            "dim {j}: sampled {sd}, predicted {}",
            *predicted
        );
    }
    assert!(
        sac.action_distribution(&o, &mut mean, &mut [0.0; 3])
            .is_err()
    );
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

/// The actor's deterministic action, `tanh(mu)`, on the batch's first
/// observation.
fn first_mean_action(sac: &mut Sac, b: &mm_replay::TransitionBatch) -> [f32; 2] {
    let mut maps = Vec::new();
    b.unpack_maps(&b.maps, &mut maps);
    let head = sac
        .policy_head(&maps[..b.map_cells], &b.states[..3])
        .expect("head");
    [head[0].tanh(), head[1].tanh()]
}

/// The same with the Q-filter on the cloning term: both paths clone the
/// same rows (the demonstrated actions here are the batch's random ones,
/// so the critic ranks some above the policy's sample and some below).
#[test]
fn cpu_and_burn_backends_agree_with_a_q_filtered_cloning_term() {
    let cfg = SacConfig {
        bc_alpha: Some(0.5),
        bc_q_filter: true,
        hidden: vec![16, 8],
        ..config()
    };
    backends_agree_with_demonstrations(cfg, 1.0, 4..20);
}

/// A demonstrator whose action the rewards show to be bad: cloned
/// without the Q-filter, the actor goes to it; with the filter the critic
/// ranks it below the actor's own action, the rows stop being cloned and
/// the actor goes where the rewards are.
#[test]
fn the_q_filter_stops_cloning_a_demonstrated_action_the_critic_ranks_lower() {
    let (good, bad) = ([0.5f32, -0.3], [-0.7f32, 0.6]);
    let reward = |a: &[f32]| -((a[0] - good[0]).powi(2) + (a[1] - good[1]).powi(2));
    let run = |q_filter: bool| {
        let cfg = SacConfig {
            bc_alpha: Some(0.5),
            bc_q_filter: q_filter,
            gamma: 0.0,
            ..config()
        };
        let mut sac = Sac::new(cfg, 8).expect("sac");
        let mut b = batch(32, 3);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        // Rows 0..16: the agent's own actions, spread over the range;
        // rows 16..32: the demonstrator's bad action.
        for (i, a) in b.actions.chunks_exact_mut(2).enumerate() {
            if i < 16 {
                a[0] = rng.random_range(-1.0..1.0);
                a[1] = rng.random_range(-1.0..1.0);
            } else {
                a.copy_from_slice(&bad);
            }
        }
        b.rewards = b.actions.chunks_exact(2).map(reward).collect();
        let mut kept = None;
        for _ in 0..400 {
            kept = sac
                .update_with_demonstrations(&b, 16..32)
                .expect("update")
                .bc_kept;
        }
        let out = first_mean_action(&mut sac, &b);
        let dist = |t: [f32; 2]| ((out[0] - t[0]).powi(2) + (out[1] - t[1]).powi(2)).sqrt();
        (dist(good), dist(bad), kept.expect("a cloning term"))
    };
    let (to_good, to_bad, kept) = run(true);
    assert!(
        to_good < to_bad,
        "filtered: {to_good} from the good action, {to_bad} from the bad one"
    );
    assert!(kept < 0.2, "filtered: {kept} of the bad rows still cloned");
    let (to_good, to_bad, kept) = run(false);
    assert!(
        to_bad < to_good,
        "unfiltered: {to_good} from the good action, {to_bad} from the bad one"
    );
    assert_eq!(kept, 1.0);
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
        let out = first_mean_action(&mut sac, &b);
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
        assert_eq!(rc.bc_kept, rb.bc_kept, "step {step}: the rows cloned");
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
fn the_demonstrations_share_fades_to_none_and_a_zero_fade_is_refused() {
    let agent = |fade: Option<u64>| mm_sac::SacAgentConfig {
        sac: config(),
        batch_size: 8,
        replay_size: 100,
        updates_per_step: 1.0,
        warmup_steps: 0,
        backend: Backend::Cpu,
        n_step: 1,
        discount_periods: true,
        demo_fraction: 0.5,
        demo_fade_steps: fade,
        reward_scale: 1.0,
    };
    let constant = mm_sac::SacLearner::new(agent(None), 1).expect("learner");
    assert_eq!(constant.demo_share(1_000_000), 0.5);
    let fading = mm_sac::SacLearner::new(agent(Some(100)), 1).expect("learner");
    assert_eq!(fading.demo_share(0), 0.5);
    assert_eq!(fading.demo_share(50), 0.25);
    assert_eq!(fading.demo_share(100), 0.0);
    assert_eq!(fading.demo_share(1_000), 0.0);
    let err = mm_sac::SacLearner::new(agent(Some(0)), 1).expect_err("a zero fade");
    assert!(err.to_string().contains("demo_fade_steps"), "{err}");
}
