#![expect(clippy::unwrap_used, reason = "tests")]

use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

use crate::model::TdMpc2;
use crate::{Batch, LatentPlanner, TdMpc2Config, discount};

fn small() -> TdMpc2Config {
    TdMpc2Config {
        latent_dim: 8,
        mlp_dim: 6,
        enc_dim: 5,
        simnorm_dim: 4,
        num_q: 3,
        dropout: 0.2,
        bins: 11,
        ..TdMpc2Config::reference(3, 2, 200)
    }
}

struct Data {
    maps: Vec<f32>,
    states: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    terminals: Vec<f32>,
    valid: Vec<f32>,
}

fn data(c: &TdMpc2Config, b: usize, seed: u64) -> Data {
    let h = c.horizon;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut v = |n: usize, lo: f32, hi: f32| -> Vec<f32> {
        (0..n).map(|_| rng.random_range(lo..hi)).collect()
    };
    let mut valid = vec![1.0; b * h];
    let mut terminals = vec![0.0; b * h];
    // One short window (padded) ending in a terminal state.
    valid[h - 1] = 0.0;
    terminals[h - 2] = 1.0;
    Data {
        maps: Vec::new(),
        states: v(b * (h + 1) * c.state_dim, -1.0, 1.0),
        actions: v(b * h * c.action_dim, -1.0, 1.0),
        rewards: v(b * h, -3.0, 2.0),
        terminals,
        valid,
    }
}

fn batch(d: &Data, b: usize) -> Batch<'_> {
    Batch {
        batch: b,
        maps: &d.maps,
        states: &d.states,
        actions: &d.actions,
        rewards: &d.rewards,
        terminals: &d.terminals,
        valid: &d.valid,
    }
}

/// Central differences of `f` at a few parameters of `net` against `grad`.
fn fd_check(name: &str, model: &TdMpc2, net: usize, grad: &[f32], f: &dyn Fn(&TdMpc2) -> f32) {
    let len = model.params(net).len();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut worst = 0.0f32;
    let mut checked = 0;
    for _ in 0..60 {
        let i = rng.random_range(0..len);
        let h = 3e-3f32;
        let (mut a, mut b) = (model.clone(), model.clone());
        a.params_mut(net)[i] += h;
        b.params_mut(net)[i] -= h;
        let fd = (f(&a) - f(&b)) / (2.0 * h);
        let err = (fd - grad[i]).abs() / (1e-3 + fd.abs().max(grad[i].abs()));
        if fd.abs().max(grad[i].abs()) > 1e-4 {
            checked += 1;
            worst = worst.max(err);
        }
    }
    assert!(
        checked > 10,
        "{name}: only {checked} parameters with a gradient"
    );
    assert!(worst < 0.05, "{name}: worst relative error {worst}");
}

#[test]
fn model_gradients_match_finite_differences() {
    let c = small();
    let b = 4;
    let d = data(&c, b, 1);
    let mut model = TdMpc2::new(c.clone(), 0).unwrap();
    model.perturb_heads(0.3, 2);
    let loss = |m: &TdMpc2| {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        m.model_objective(&batch(&d, b), &mut rng).unwrap().loss
    };
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let pass = model.model_objective(&batch(&d, b), &mut rng).unwrap();
    assert!(pass.loss.is_finite() && pass.loss > 0.0);
    // Dynamics, reward head and Q-functions (net 1, 2, 3): their
    // parameters do not move the held-constant targets.
    for (net, name) in [(1, "dynamics"), (2, "reward"), (3, "Q-functions")] {
        fd_check(name, &model, net, &pass.grads[net], &loss);
    }
    // The encoder also encodes the targets, which the gradient holds
    // constant: check it on the reward loss alone, which has none.
    let reward_only = TdMpc2Config {
        consistency_coef: 0.0,
        value_coef: 0.0,
        reward_coef: 1.0,
        ..c
    };
    let mut model = TdMpc2::new(reward_only, 0).unwrap();
    model.perturb_heads(0.3, 2);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let pass = model.model_objective(&batch(&d, b), &mut rng).unwrap();
    fd_check("encoder", &model, 0, &pass.grads[0], &loss);
}

#[test]
fn termination_gradients_match_finite_differences() {
    let c = TdMpc2Config {
        episodic: true,
        termination_coef: 1.5,
        ..small()
    };
    let b = 4;
    let mut d = data(&c, b, 4);
    d.terminals[2 * c.horizon - 1] = 1.0;
    let loss = |m: &TdMpc2| {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        m.model_objective(&batch(&d, b), &mut rng).unwrap().loss
    };
    let mut model = TdMpc2::new(c.clone(), 0).unwrap();
    model.perturb_heads(0.3, 2);
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let pass = model.model_objective(&batch(&d, b), &mut rng).unwrap();
    assert!(pass.termination_loss > 0.0, "{}", pass.termination_loss);
    fd_check("termination head", &model, 5, &pass.term_grads, &loss);
    fd_check(
        "dynamics with terminations",
        &model,
        1,
        &pass.grads[1],
        &loss,
    );
    // The termination loss alone reaches the encoder through the rollout
    // (no held-constant target in it).
    let alone = TdMpc2Config {
        consistency_coef: 0.0,
        value_coef: 0.0,
        reward_coef: 0.0,
        ..c
    };
    let mut model = TdMpc2::new(alone, 0).unwrap();
    model.perturb_heads(0.3, 2);
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let pass = model.model_objective(&batch(&d, b), &mut rng).unwrap();
    assert!((pass.loss - 1.5 * pass.termination_loss).abs() < 1e-6);
    fd_check("encoder by terminations", &model, 0, &pass.grads[0], &loss);
    fd_check("dynamics by terminations", &model, 1, &pass.grads[1], &loss);
}

#[test]
fn a_predicted_termination_stops_a_plans_rewards_and_value() {
    use mm_planner::SequenceValue as _;
    let plain = TdMpc2::new(small(), 3).unwrap();
    let mut episodic = TdMpc2::new(
        TdMpc2Config {
            episodic: true,
            ..small()
        },
        3,
    )
    .unwrap();
    // The termination head is drawn last: the other networks are the same.
    let z = plain.encode(&[], &[0.1, 0.2, 0.3], 1).unwrap();
    assert_eq!(z, episodic.encode(&[], &[0.1, 0.2, 0.3], 1).unwrap());
    assert!(plain.terminations(&z, 1).unwrap().is_none());
    let (h, n) = (3, 4);
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let actions: Vec<f32> = (0..h * n * 2)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let values = |m: &TdMpc2| {
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let mut out = vec![0.0; n];
        LatentPlanner::new(m, z.clone(), &mut rng)
            .unwrap()
            .values(&actions, h, n, &mut out)
            .unwrap();
        out
    };
    // The head's output bias (its last parameter): never, then always.
    *episodic.params_mut(5).last_mut().unwrap() = -100.0;
    assert_eq!(values(&plain), values(&episodic));
    *episodic.params_mut(5).last_mut().unwrap() = 100.0;
    let p = episodic.terminations(&z, 1).unwrap().unwrap();
    assert!(p[0] > 0.99, "{p:?}");
    // Only the first step's reward counts.
    let zn: Vec<f32> = (0..n).flat_map(|_| z.clone()).collect();
    let first = episodic.rewards(&zn, &actions[..n * 2], n).unwrap();
    assert_eq!(values(&episodic), first);
}

#[test]
fn policy_gradient_matches_finite_differences() {
    let c = small();
    let mut model = TdMpc2::new(c.clone(), 0).unwrap();
    model.perturb_heads(0.3, 3);
    let b = 5;
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let states: Vec<f32> = (0..2 * b * 3)
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    let z = model.encode(&[], &states, 2 * b).unwrap();
    let f = |m: &TdMpc2| {
        let mut r = ChaCha8Rng::seed_from_u64(4);
        m.policy_objective(&z, b, &mut r, Some(1.7)).unwrap().0
    };
    let mut r = ChaCha8Rng::seed_from_u64(4);
    let (_, grads, scale) = model.policy_objective(&z, b, &mut r, Some(1.7)).unwrap();
    assert_eq!(scale, 1.7);
    fd_check("policy", &model, 4, &grads, &f);
}

#[test]
fn updates_fit_a_fixed_batch() {
    let c = TdMpc2Config {
        dropout: 0.0,
        lr: 3e-3,
        ..small()
    };
    let b = 16;
    let d = data(&c, b, 3);
    let mut model = TdMpc2::new(c, 7).unwrap();
    let first = model.update(&batch(&d, b)).unwrap();
    let mut last = first;
    for _ in 0..300 {
        last = model.update(&batch(&d, b)).unwrap();
    }
    assert_eq!(model.updates(), 301);
    assert!(
        last.reward_loss < 0.7 * first.reward_loss,
        "{first:?} -> {last:?}"
    );
    assert!(
        last.consistency < first.consistency,
        "{first:?} -> {last:?}"
    );
    assert!(last.pi_loss.is_finite() && last.scale >= 1.0);
    // Same seed, same data: the same model.
    let mut again = TdMpc2::new(model.config().clone(), 7).unwrap();
    let r = again.update(&batch(&d, b)).unwrap();
    assert_eq!(r, first);
}

#[test]
fn the_planner_scores_and_proposes_sequences() {
    use mm_planner::{Mppi, MppiConfig, MppiOutcome, SequenceValue as _};
    let c = small();
    let model = TdMpc2::new(c.clone(), 1).unwrap();
    let z = model.encode(&[], &[0.1, 0.2, 0.3], 1).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut planner = LatentPlanner::new(&model, z.clone(), &mut rng).unwrap();
    let mut seqs = vec![0.0; 3 * 4 * 2];
    planner.policy_sequences(3, 4, &mut seqs).unwrap();
    assert!(seqs.iter().all(|a| a.abs() <= 1.0));
    let mut values = [0.0; 4];
    planner.values(&seqs, 3, 4, &mut values).unwrap();
    assert!(values.iter().all(|v| v.is_finite()));
    let config = MppiConfig {
        samples: 32,
        elites: 4,
        policy_samples: 4,
        ..MppiConfig::default()
    };
    let mut mppi = Mppi::new(config, 2).unwrap();
    let (mut warm, mut a) = (vec![0.0; 6], [0.0f32; 2]);
    let mut prng = ChaCha8Rng::seed_from_u64(1);
    let o = mppi
        .plan(&mut planner, &mut warm, true, true, &mut prng, &mut a)
        .unwrap();
    assert_eq!(o, MppiOutcome::Planned);
    assert!(a.iter().all(|v| v.abs() <= 1.0));
    assert!(LatentPlanner::new(&model, vec![0.0; 3], &mut rng).is_err());
}

#[test]
fn bad_settings_and_shapes_are_refused() {
    let ok = small();
    assert!(ok.validate().is_ok());
    for (bad, what) in [
        (
            TdMpc2Config {
                latent_dim: 10,
                ..small()
            },
            "SimNorm",
        ),
        (
            TdMpc2Config {
                num_q: 1,
                ..small()
            },
            "num_q",
        ),
        (
            TdMpc2Config {
                dropout: 1.0,
                ..small()
            },
            "dropout",
        ),
        (
            TdMpc2Config {
                gamma: 1.5,
                ..small()
            },
            "gamma",
        ),
        (
            TdMpc2Config {
                horizon: 0,
                ..small()
            },
            "horizon",
        ),
        (TdMpc2Config { lr: 0.0, ..small() }, "lr"),
    ] {
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains(what), "{e}");
    }
    let model = TdMpc2::new(ok.clone(), 0).unwrap();
    assert!(model.encode(&[], &[0.0; 4], 1).is_err());
    let d = data(&ok, 2, 0);
    let mut m = model.clone();
    let mut short = batch(&d, 2);
    short.rewards = &d.rewards[1..];
    assert!(
        m.update(&short)
            .unwrap_err()
            .to_string()
            .contains("batch rewards")
    );
    assert!((discount(200) - 0.975).abs() < 1e-6);
    assert_eq!(discount(10), 0.95);
    assert_eq!(discount(100_000), 0.995);
}

#[test]
fn save_load_and_resume_state_round_trip_and_refuse_what_does_not_fit() {
    use mm_core::Resumable as _;
    let c = small();
    let b = 4;
    let d = data(&c, b, 2);
    let mut a = TdMpc2::new(c.clone(), 1).unwrap();
    a.update(&batch(&d, b)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tdmpc2.safetensors");
    a.save(&path).unwrap();
    let mut fresh = TdMpc2::new(c.clone(), 9).unwrap();
    fresh.load(&path).unwrap();
    let z = [0.3, -0.1, 0.5];
    assert_eq!(
        a.encode(&[], &z, 1).unwrap(),
        fresh.encode(&[], &z, 1).unwrap()
    );
    // Another config is refused, naming the file.
    let mut other = TdMpc2::new(
        TdMpc2Config {
            mlp_dim: 7,
            ..c.clone()
        },
        0,
    )
    .unwrap();
    let e = other.load(&path).unwrap_err().to_string();
    assert!(e.contains("tdmpc2.safetensors"), "{e}");
    // A missing file too.
    assert!(fresh.load(&dir.path().join("none.safetensors")).is_err());
    // With a termination head: saved, loaded, and refused by a model
    // without one.
    let ec = TdMpc2Config {
        episodic: true,
        ..c.clone()
    };
    let mut e = TdMpc2::new(ec.clone(), 1).unwrap();
    e.update(&batch(&d, b)).unwrap();
    let epath = dir.path().join("episodic.safetensors");
    e.save(&epath).unwrap();
    let mut e2 = TdMpc2::new(ec, 4).unwrap();
    e2.load(&epath).unwrap();
    let ez = e.encode(&[], &z, 1).unwrap();
    assert_eq!(
        e.terminations(&ez, 1).unwrap(),
        e2.terminations(&ez, 1).unwrap()
    );
    assert!(fresh.load(&epath).is_err());
    // The resume state continues bit for bit.
    let mut state = mm_core::State::new();
    a.save_state("m", &mut state).unwrap();
    let mut resumed = TdMpc2::new(c, 5).unwrap();
    resumed.load_state("m", &state).unwrap();
    let (ra, rb) = (
        a.update(&batch(&d, b)).unwrap(),
        resumed.update(&batch(&d, b)).unwrap(),
    );
    assert_eq!(ra, rb);
    assert_eq!(resumed.updates(), 2);
}
