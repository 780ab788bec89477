use rand::SeedableRng as _;
use rand_chacha::ChaCha8Rng;

use super::*;

fn small(feature_dim: usize, action_dim: usize) -> ActorCriticConfig {
    ActorCriticConfig {
        hidden: vec![8, 8],
        bins: 21,
        actor_outscale: 1.0,
        ..ActorCriticConfig::dreamer(feature_dim, action_dim, 8)
    }
}

/// A rollout batch of random features, actions, rewards and
/// continuations.
struct Batch {
    rows: usize,
    horizon: usize,
    features: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    conts: Vec<f32>,
}

impl Batch {
    fn random(rows: usize, horizon: usize, f: usize, a: usize, rng: &mut ChaCha8Rng) -> Self {
        let mut v = |n: usize, lo: f32, hi: f32| -> Vec<f32> {
            (0..n).map(|_| rng.random_range(lo..hi)).collect()
        };
        Self {
            rows,
            horizon,
            features: v((horizon + 1) * rows * f, -1.0, 1.0),
            actions: v(rows * horizon * a, -1.5, 1.5),
            rewards: v(rows * horizon, -2.0, 2.0),
            conts: v(rows * horizon, 0.5, 1.0),
        }
    }

    fn rollouts(&self) -> Rollouts<'_> {
        Rollouts {
            rows: self.rows,
            horizon: self.horizon,
            features: &self.features,
            actions: &self.actions,
            rewards: &self.rewards,
            conts: &self.conts,
        }
    }
}

/// The largest relative difference between the analytic gradient and
/// central finite differences over a sample of parameters.
fn check_gradient(
    params: &mut dyn FnMut(&mut ActorCritic) -> &mut Vec<f32>,
    grads: &dyn Fn(&ActorCritic) -> Vec<f32>,
    loss: &dyn Fn(&mut ActorCritic) -> f64,
    ac: &mut ActorCritic,
) -> f64 {
    loss(ac);
    let analytic = grads(ac);
    let len = analytic.len();
    let mut worst = 0.0f64;
    let eps = 1e-2f32;
    for i in (0..len).step_by((len / 40).max(1)) {
        let orig = params(ac)[i];
        params(ac)[i] = orig + eps;
        let up = loss(ac);
        params(ac)[i] = orig - eps;
        let down = loss(ac);
        params(ac)[i] = orig;
        let numeric = (up - down) / (2.0 * f64::from(eps));
        let g = f64::from(analytic[i]);
        let err = (numeric - g).abs() / (numeric.abs() + g.abs()).max(1e-3);
        worst = worst.max(err);
    }
    worst
}

#[test]
fn the_actor_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut ac = ActorCritic::new(small(5, 2), &mut rng).unwrap();
    let batch = Batch::random(3, 4, 5, 2, &mut rng);
    let adv: Vec<f32> = (0..12).map(|i| (i as f32 - 6.0) / 3.0).collect();
    let w: Vec<f32> = (0..12).map(|i| 1.0 - i as f32 / 20.0).collect();
    let worst = check_gradient(
        &mut |ac| &mut ac.actor.params,
        &|ac| ac.actor.grads.clone(),
        &|ac| ac.actor_pass(&batch.rollouts(), &adv, &w).unwrap().0,
        &mut ac,
    );
    assert!(worst < 2e-2, "worst relative error {worst}");
}

#[test]
fn the_critic_gradient_matches_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut ac = ActorCritic::new(small(5, 2), &mut rng).unwrap();
    // A critic away from its zero start, so the softmax is not flat.
    for p in &mut ac.critic.params {
        *p += rng.random_range(-0.3..0.3);
    }
    let batch = Batch::random(3, 4, 5, 2, &mut rng);
    let rets: Vec<f32> = (0..12).map(|i| i as f32 - 4.0).collect();
    let slow: Vec<f32> = (0..12).map(|i| 2.0 - i as f32 * 0.5).collect();
    let w: Vec<f32> = vec![0.7; 12];
    let worst = check_gradient(
        &mut |ac| &mut ac.critic.params,
        &|ac| ac.critic.grads.clone(),
        &|ac| {
            ac.critic_forward(&batch.features, 15).unwrap();
            ac.critic_pass(&batch.rollouts(), &rets, &slow, &w).unwrap()
        },
        &mut ac,
    );
    assert!(worst < 2e-2, "worst relative error {worst}");
}

#[test]
fn a_fresh_critic_values_everything_at_zero() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut ac = ActorCritic::new(small(4, 1), &mut rng).unwrap();
    let v = ac.values(&[0.3; 8], 2, false).unwrap();
    assert!(v.iter().all(|x| x.abs() < 1e-4), "{v:?}");
}

#[test]
fn the_critic_learns_a_constant_return() {
    // Reward 1 at every step, never terminating, horizon 1, gamma and
    // lambda close to 1: the critic's fixed point is large and positive;
    // after updates the values must rise well above zero.
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut config = small(3, 1);
    config.lr = 3e-3;
    let mut ac = ActorCritic::new(config, &mut rng).unwrap();
    let mut batch = Batch::random(16, 5, 3, 1, &mut rng);
    batch.rewards.fill(1.0);
    batch.conts.fill(1.0);
    for _ in 0..300 {
        ac.update(&batch.rollouts()).unwrap();
    }
    let v = ac.values(&batch.features[..48], 16, false).unwrap();
    let mean = v.iter().sum::<f32>() / 16.0;
    assert!(mean > 3.0, "mean value {mean}");
}

#[test]
fn the_actor_moves_towards_actions_with_higher_advantage() {
    // Imagined actions above 0 earn reward, below 0 lose it: the mean
    // action must move up.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut config = small(3, 1);
    config.lr = 1e-3;
    let mut ac = ActorCritic::new(config, &mut rng).unwrap();
    let features: Vec<f32> = (0..3 * 32).map(|_| rng.random_range(-1.0..1.0)).collect();
    let mut before = vec![0.0; 32];
    ac.act(&features[..96], 32, false, &mut rng, &mut before)
        .unwrap();
    for _ in 0..200 {
        // Horizon 1: the start's features, then the next state's.
        let mut f2 = features.clone();
        f2.extend_from_slice(&features);
        let mut actions = vec![0.0; 32];
        ac.act(&features, 32, true, &mut rng, &mut actions).unwrap();
        let rewards: Vec<f32> = actions.iter().map(|&a| a.signum()).collect();
        let batch = Rollouts {
            rows: 32,
            horizon: 1,
            features: &f2,
            actions: &actions,
            rewards: &rewards,
            conts: &[1.0; 32],
        };
        ac.update(&batch).unwrap();
    }
    let mut after = vec![0.0; 32];
    ac.act(&features, 32, false, &mut rng, &mut after).unwrap();
    let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    assert!(
        mean(&after) > mean(&before) + 0.3,
        "{} -> {}",
        mean(&before),
        mean(&after)
    );
}

#[test]
fn bad_shapes_and_settings_are_refused() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let mut ac = ActorCritic::new(small(3, 1), &mut rng).unwrap();
    let mut out = [0.0; 2];
    assert!(matches!(
        ac.act(&[0.0; 5], 2, false, &mut rng, &mut out),
        Err(Error::Shape { .. })
    ));
    let batch = Batch::random(2, 3, 3, 1, &mut rng);
    let mut r = batch.rollouts();
    r.horizon = 4;
    assert!(matches!(ac.update(&r), Err(Error::Shape { .. })));
    let mut bad = small(3, 1);
    bad.lambda = 1.5;
    assert!(matches!(
        ActorCritic::new(bad, &mut rng),
        Err(Error::Config(_))
    ));
}

#[test]
fn a_saved_state_resumes_the_same_updates() {
    use mm_core::Resumable as _;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut a = ActorCritic::new(small(3, 1), &mut rng).unwrap();
    let batch = Batch::random(4, 3, 3, 1, &mut rng);
    a.update(&batch.rollouts()).unwrap();
    let mut state = mm_core::State::new();
    a.save_state("ac", &mut state).unwrap();
    let mut b = ActorCritic::new(small(3, 1), &mut ChaCha8Rng::seed_from_u64(99)).unwrap();
    b.load_state("ac", &state).unwrap();
    let ra = a.update(&batch.rollouts()).unwrap();
    let rb = b.update(&batch.rollouts()).unwrap();
    assert_eq!(ra, rb);
    assert_eq!(a.actor.params, b.actor.params);
}

#[test]
fn saved_networks_load_and_act_the_same() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut a = ActorCritic::new(small(3, 1), &mut rng).unwrap();
    let batch = Batch::random(4, 3, 3, 1, &mut rng);
    a.update(&batch.rollouts()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dreamer.safetensors");
    a.save(&path).unwrap();
    let mut b = ActorCritic::new(small(3, 1), &mut ChaCha8Rng::seed_from_u64(99)).unwrap();
    b.load(&path).unwrap();
    let (mut x, mut y) = ([0.0f32; 4], [0.0f32; 4]);
    a.act(&batch.features[..12], 4, false, &mut rng, &mut x)
        .unwrap();
    b.act(&batch.features[..12], 4, false, &mut rng, &mut y)
        .unwrap();
    assert_eq!(x, y);
    assert_eq!(
        a.values(&batch.features[..12], 4, true).unwrap(),
        b.values(&batch.features[..12], 4, true).unwrap()
    );
    assert_eq!(a.return_stats(), b.return_stats());
}

#[test]
fn a_checkpoint_of_another_kind_or_config_is_refused() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let a = ActorCritic::new(small(3, 1), &mut rng).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dreamer.safetensors");
    a.save(&path).unwrap();
    // Another width: the config differs.
    let mut wider = ActorCritic::new(
        ActorCriticConfig {
            hidden: vec![16, 16],
            ..small(3, 1)
        },
        &mut rng,
    )
    .unwrap();
    let e = wider.load(&path).unwrap_err().to_string();
    assert!(e.contains("another config"), "{e}");
    // Another kind of file.
    let mut other = mm_nn::checkpoint::Checkpoint::new();
    other.set_meta("kind", "mm-sac");
    let sac = dir.path().join("sac.safetensors");
    other.write(&sac).unwrap();
    let mut b = ActorCritic::new(small(3, 1), &mut rng).unwrap();
    let e = b.load(&sac).unwrap_err().to_string();
    assert!(e.contains("not a Dreamer actor-critic checkpoint"), "{e}");
    // A missing file names it.
    let e = b
        .load(&dir.path().join("missing.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("missing.safetensors"), "{e}");
}
