//! The world model's losses, training step, filtering and imagination on a
//! small config and synthetic episodes.
#![expect(clippy::unwrap_used, reason = "tests")]

use burn::tensor::{Tensor, TensorData};
use mm_core::{Episode, ObsBatch, ObsSpec, Observation, StepInfo};
use mm_nn::LrSchedule;
use mm_replay::{Store, StoreConfig, WindowBatch, WindowConfig};
use mm_rssm::dist::{categorical_kl, kl_losses, unimix_probs};
use mm_rssm::{
    Actions, Belief, Error, ImaginationMode, MapDecoderKind, RssmConfig, TrainEngine, WorldModel,
};
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

const SIDE: usize = 8;
const STATE: usize = 5;

fn config() -> RssmConfig {
    let mut c = RssmConfig::cpu_default(SIDE, STATE, 2);
    c.encoder.channels = [2, 4, 4];
    c.encoder.output = 16;
    c.deter = 16;
    c.stoch = 4;
    c.classes = 4;
    c.hidden = 16;
    c.reward_bins = 21;
    c.lr = LrSchedule::constant(1e-3);
    c
}

/// [`config`] with the map decoder of `kind`.
fn config_with(kind: MapDecoderKind) -> RssmConfig {
    RssmConfig {
        map_decoder: kind,
        deconv_channels: [4, 3],
        ..config()
    }
}

const DECODERS: [MapDecoderKind; 2] = [MapDecoderKind::Mlp, MapDecoderKind::Conv];

fn spec() -> ObsSpec {
    ObsSpec {
        map_side: SIDE,
        map_resolution: 0.1,
        state_dim: STATE,
    }
}

/// A wall that drifts one cell per step to the left, with the state
/// carrying the step and the action.
fn obs(t: usize, a: f32) -> Observation {
    let mut map = vec![0.0; SIDE * SIDE];
    let col = SIDE - 1 - (t % SIDE);
    for r in 0..SIDE {
        map[r * SIDE + col] = 1.0;
    }
    Observation {
        map,
        state: vec![t as f32 * 0.1, a, 1.0, -0.5, (t as f32).sin()],
    }
}

fn episode(len: usize, seed: u64) -> Episode {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut e = Episode::start(obs(0, 0.0));
    for t in 0..len {
        let a: f32 = rng.random_range(-1.0..=1.0);
        e.push(vec![a, -a], -a.abs(), obs(t + 1, a), StepInfo::default());
    }
    e.terminated = true;
    e
}

fn store(length: usize) -> Store {
    let mut s = Store::new(StoreConfig {
        capacity: 10_000,
        map_cells: SIDE * SIDE,
        state_dim: STATE,
        action_dim: 2,
        windows: Some(WindowConfig { length, aes: None }),
    })
    .unwrap();
    for i in 0..4 {
        s.add(&episode(20 + i, i as u64)).unwrap();
    }
    s
}

fn batch(length: usize) -> WindowBatch {
    let s = store(length);
    let mut b = WindowBatch::default();
    s.sample_windows(4, &mut ChaCha8Rng::seed_from_u64(9), &mut b)
        .unwrap();
    b
}

fn t3(values: Vec<f32>, dims: [usize; 3]) -> Tensor<3> {
    Tensor::from_data(TensorData::new(values, dims), &mm_nn::train_device())
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap()
}

#[test]
fn kl_of_known_categoricals() {
    // Two latents of two classes: KL of (0.5, 0.5) to (0.9, 0.1) is
    // 0.5 ln(0.5/0.9) + 0.5 ln(0.5/0.1); the second latent is equal (0).
    let p = t3(vec![0.5, 0.5, 0.3, 0.7], [1, 2, 2]);
    let q = t3(vec![0.9, 0.1, 0.3, 0.7], [1, 2, 2]);
    let kl = values(categorical_kl(p, q))[0];
    let want = 0.5 * (0.5f32 / 0.9).ln() + 0.5 * (0.5f32 / 0.1).ln();
    assert!((kl - want).abs() < 1e-6, "{kl} vs {want}");
}

#[test]
fn unimix_keeps_every_class_possible() {
    let logits = t3(vec![50.0, -50.0, 0.0, 0.0], [1, 1, 4]);
    let p = values(unimix_probs(logits, 0.01));
    assert!(p.iter().all(|&v| v >= 0.01 / 4.0 - 1e-7), "{p:?}");
    assert!((p.iter().sum::<f32>() - 1.0).abs() < 1e-6);
}

#[test]
fn kl_balancing_routes_gradients_and_free_bits_cut_them() {
    // Far apart (KL well above 1 nat): the dynamics term's gradient reaches
    // only the prior, the representation term's only the posterior.
    let dev = mm_nn::train_device();
    let post_logits =
        Tensor::<3>::from_data(TensorData::new(vec![3.0, -3.0, 0.0], [1, 1, 3]), &dev)
            .require_grad();
    let prior_logits =
        Tensor::<3>::from_data(TensorData::new(vec![-3.0, 3.0, 0.0], [1, 1, 3]), &dev)
            .require_grad();
    let post = unimix_probs(post_logits.clone(), 0.01);
    let prior = unimix_probs(prior_logits.clone(), 0.01);
    let (dynamics, representation, raw) = kl_losses(post.clone(), prior.clone(), 1.0);
    assert_eq!(
        values(raw.clone()),
        values(dynamics.clone()),
        "above free bits the loss is the KL"
    );
    assert!(values(dynamics.clone())[0] > 1.0);
    let grads = dynamics.sum().backward();
    let g_prior = prior_logits.grad(&grads).map(values);
    let g_post = post_logits.grad(&grads).map(values);
    assert!(g_prior.is_some_and(|g| g.iter().any(|v| v.abs() > 1e-3)));
    assert!(g_post.is_none_or(|g| g.iter().all(|v| *v == 0.0)));
    let grads = representation.sum().backward();
    let g_prior = prior_logits.grad(&grads).map(values);
    let g_post = post_logits.grad(&grads).map(values);
    assert!(g_post.is_some_and(|g| g.iter().any(|v| v.abs() > 1e-3)));
    assert!(g_prior.is_none_or(|g| g.iter().all(|v| *v == 0.0)));

    // Close (KL below 1 nat): both terms sit at the free bits, no gradient.
    let a = Tensor::<3>::from_data(TensorData::new(vec![0.1, 0.0, 0.0], [1, 1, 3]), &dev)
        .require_grad();
    let b = Tensor::<3>::from_data(TensorData::new(vec![0.0, 0.1, 0.0], [1, 1, 3]), &dev)
        .require_grad();
    let (dynamics, representation, _) = kl_losses(
        unimix_probs(a.clone(), 0.01),
        unimix_probs(b.clone(), 0.01),
        1.0,
    );
    assert_eq!(values(dynamics.clone())[0], 1.0);
    assert_eq!(values(representation.clone())[0], 1.0);
    let grads = (dynamics + representation).sum().backward();
    for t in [a, b] {
        assert!(
            t.grad(&grads)
                .map(values)
                .is_none_or(|g| g.iter().all(|v| *v == 0.0))
        );
    }
}

/// Every parameter tensor of the model, flattened.
fn params(model: &WorldModel, path: &std::path::Path) -> Vec<(String, Vec<f32>)> {
    model.save(path).unwrap();
    let ck = mm_nn::checkpoint::Checkpoint::read(path).unwrap();
    ck.tensors.into_iter().map(|(k, (_, v))| (k, v)).collect()
}

#[test]
fn one_step_changes_every_parameter_and_reports_per_transition_losses() {
    for kind in DECODERS {
        one_step_changes_every_parameter_with(kind);
    }
}

fn one_step_changes_every_parameter_with(kind: MapDecoderKind) {
    let dir = tempfile::tempdir().unwrap();
    // Without free bits: with them, a KL below 1 nat (a fresh model's)
    // gives the prior no gradient at all, as it should (tested above).
    let mut c = config_with(kind);
    c.free_bits = 0.0;
    let mut m = WorldModel::new(c, 3).unwrap();
    let b = batch(8);
    let before = params(&m, &dir.path().join("a.safetensors"));
    let stats = m.train_step(&b).unwrap();
    let after = params(&m, &dir.path().join("b.safetensors"));
    assert_eq!(before.len(), after.len());
    assert!(before.len() > 20, "{} tensors", before.len());
    for ((name, x), (_, y)) in before.iter().zip(&after) {
        assert!(
            x.iter().zip(y).any(|(p, q)| p != q),
            "{kind:?}: parameter {name} did not change"
        );
    }
    assert!(stats.loss.is_finite() && stats.loss > 0.0);
    assert_eq!(stats.per_transition.len(), 4 * 8);
    assert!(
        stats
            .per_transition
            .iter()
            .all(|v| v.is_finite() && *v > 0.0)
    );
    assert_eq!(m.steps(), 1);
}

#[test]
fn the_state_weight_scales_the_state_term_alone() {
    const STATE_DEC: &str = "rssm.state_dec.";
    let dir = tempfile::tempdir().unwrap();
    let b = batch(8);
    assert!(b.weights.iter().all(|w| *w == 1.0), "uniform windows");
    let step = |weight: f32| {
        let mut c = config();
        c.loss.state = weight;
        let mut m = WorldModel::new(c, 3).unwrap();
        let before = params(&m, &dir.path().join("before.safetensors"));
        assert!(before.iter().any(|(name, _)| name.starts_with(STATE_DEC)));
        let stats = m.train_step(&b).unwrap();
        let after = params(&m, &dir.path().join("after.safetensors"));
        let changed: Vec<String> = before
            .iter()
            .zip(&after)
            .filter(|((_, x), (_, y))| x != y)
            .map(|((name, _), _)| name.clone())
            .collect();
        (stats, changed)
    };
    let (one, _) = step(1.0);
    let (three, _) = step(3.0);
    // The same parameters and draws: every term is the same, the total
    // grows by twice the state's.
    assert_eq!(one.state, three.state);
    assert_eq!(one.map, three.map);
    let grown = three.loss - one.loss;
    assert!(
        (grown - 2.0 * one.state).abs() <= 1e-4 * three.loss.abs().max(1.0),
        "total {} -> {}, state term {}",
        one.loss,
        three.loss,
        one.state
    );
    // At weight 0 the state decoder gets no gradient; everything else moves.
    let (_, changed) = step(0.0);
    assert!(!changed.is_empty());
    assert!(
        changed.iter().all(|name| !name.starts_with(STATE_DEC)),
        "changed at weight 0: {changed:?}"
    );
}

#[test]
fn training_lowers_the_loss_on_a_fixed_batch() {
    let mut m = WorldModel::new(config(), 4).unwrap();
    let b = batch(8);
    let first = m.train_step(&b).unwrap();
    let mut last = first.clone();
    for _ in 0..200 {
        last = m.train_step(&b).unwrap();
    }
    assert!(
        last.map < 0.6 * first.map,
        "map {} -> {}",
        first.map,
        last.map
    );
    assert!(
        last.loss < first.loss,
        "loss {} -> {}",
        first.loss,
        last.loss
    );
}

#[test]
fn train_on_reports_errors_to_the_store() {
    let mut s = store(8);
    let mut m = WorldModel::new(config(), 5).unwrap();
    let stats = m
        .train_on(&mut s, 4, &mut ChaCha8Rng::seed_from_u64(1))
        .unwrap();
    assert_eq!(stats.per_transition.len(), 32);
}

#[test]
fn bad_batches_and_observations_are_errors_naming_the_input() {
    let mut m = WorldModel::new(config(), 6).unwrap();
    let mut b = batch(8);
    b.actions.pop();
    let e = m.train_step(&b).unwrap_err();
    assert!(
        matches!(&e, Error::Shape { what, .. } if what.contains("actions")),
        "{e}"
    );

    let mut b = batch(8);
    b.rewards[3] = f32::NAN;
    let e = m.train_step(&b).unwrap_err();
    assert!(
        e.to_string().contains("window rewards: value 3 is NaN"),
        "{e}"
    );
    assert_eq!(m.steps(), 0);

    // A learning rate that blows the parameters up: training stops at the
    // first non-finite loss, and that step changes nothing.
    let mut c = config();
    c.lr = LrSchedule::constant(1e30);
    let mut m = WorldModel::new(c, 6).unwrap();
    let b = batch(8);
    let dir = tempfile::tempdir().unwrap();
    let e = loop {
        let before = params(&m, &dir.path().join("x"));
        match m.train_step(&b) {
            Ok(_) => assert!(m.steps() < 50, "the loss stayed finite"),
            Err(e) => {
                assert_eq!(
                    before,
                    params(&m, &dir.path().join("y")),
                    "a failed step changed the model"
                );
                break e;
            }
        }
    };
    assert!(matches!(e, Error::NotFinite { .. }), "{e}");

    let wrong = ObsSpec {
        map_side: SIDE,
        map_resolution: 0.1,
        state_dim: STATE + 1,
    };
    let o = Observation {
        map: vec![0.0; SIDE * SIDE],
        state: vec![0.0; STATE + 1],
    };
    let obs = ObsBatch::from_observations(wrong, [&o]).unwrap();
    let mut belief = m.initial_belief(1);
    let e = m
        .observe(&mut belief, &obs, &[0.0, 0.0], &[true])
        .unwrap_err();
    assert!(e.to_string().contains("state values"), "{e}");
    let obs = ObsBatch::from_observations(spec(), [&obs_at(0)]).unwrap();
    let e = m.observe(&mut belief, &obs, &[0.0], &[true]).unwrap_err();
    assert!(e.to_string().contains("previous actions"), "{e}");
}

fn obs_at(t: usize) -> Observation {
    obs(t, 0.0)
}

#[test]
fn imagination_has_the_shapes_asked_for_and_is_deterministic_per_seed() {
    let run = |mode: ImaginationMode| {
        let mut m = WorldModel::new(config(), 7).unwrap();
        let b = batch(8);
        for _ in 0..3 {
            m.train_step(&b).unwrap();
        }
        let mut belief = m.initial_belief(2);
        let o = ObsBatch::from_observations(spec(), [&obs_at(0), &obs_at(3)]).unwrap();
        m.observe(&mut belief, &o, &[0.0; 4], &[true, true])
            .unwrap();
        let start = belief.repeat_rows(3);
        assert_eq!(start.len, 6);
        let actions: Vec<f32> = (0..6 * 4 * 2).map(|i| ((i as f32) * 0.3).sin()).collect();
        let given = m
            .imagine(&start, 4, mode, Actions::Given(&actions), true)
            .unwrap();
        assert_eq!(given.imagination.rewards.len(), 24);
        assert_eq!(given.imagination.continues.len(), 24);
        assert_eq!(given.steps.len(), 4);
        assert_eq!(given.imagination.final_obs.len(), 6);
        assert_eq!(given.imagination.actions, actions);
        if mode == ImaginationMode::Latent {
            // The last step's observation is what the final state decodes to.
            assert_eq!(m.decode(&given.belief).unwrap(), given.steps[3]);
        }
        assert!(
            given
                .imagination
                .continues
                .iter()
                .all(|p| (0.0..=1.0).contains(p))
        );
        assert!(
            given
                .imagination
                .final_obs
                .maps
                .iter()
                .all(|p| (0.0..=1.0).contains(p))
        );
        let mut calls = 0;
        let mut policy = |obs: &ObsBatch, out: &mut [f32]| {
            calls += 1;
            assert_eq!(obs.len(), 6);
            for (i, a) in out.iter_mut().enumerate() {
                *a = if i % 2 == 0 { 0.5 } else { -0.5 };
            }
            Ok(())
        };
        let by_policy = m
            .imagine(&start, 5, mode, Actions::Policy(&mut policy), false)
            .unwrap();
        assert_eq!(calls, 5);
        assert!(by_policy.steps.is_empty());
        assert_eq!(by_policy.imagination.final_obs.len(), 6);
        (given, by_policy)
    };
    for mode in [ImaginationMode::DecodeReencode, ImaginationMode::Latent] {
        let (a1, b1) = run(mode);
        let (a2, b2) = run(mode);
        assert_eq!(a1, a2, "{mode:?} is not deterministic for a seed");
        assert_eq!(b1, b2);
    }
    let m = &mut WorldModel::new(config(), 7).unwrap();
    let start = m.initial_belief(1);
    let e = m
        .imagine(
            &start,
            2,
            ImaginationMode::Latent,
            Actions::Given(&[0.0; 3]),
            false,
        )
        .unwrap_err();
    assert!(e.to_string().contains("action sequences"), "{e}");
    let e = m
        .imagine(
            &start,
            0,
            ImaginationMode::Latent,
            Actions::Given(&[]),
            false,
        )
        .unwrap_err();
    assert!(e.to_string().contains("horizon"), "{e}");
    let mut short = m.initial_belief(2);
    short.deter.pop();
    let e = m.decode(&short).unwrap_err();
    assert!(e.to_string().contains("decode: h"), "{e}");
}

#[test]
fn checkpoints_round_trip_and_refuse_another_config() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rssm.safetensors");
    let mut m = WorldModel::new(config(), 8).unwrap();
    m.train_step(&batch(8)).unwrap();
    m.save(&path).unwrap();
    let mut n = WorldModel::new(config(), 99).unwrap();
    n.load(&path).unwrap();
    assert_eq!(n.steps(), 1);
    assert_eq!(
        params(&m, &dir.path().join("m")),
        params(&n, &dir.path().join("n"))
    );
    let mut other = config();
    other.deter = 24;
    let mut o = WorldModel::new(other, 1).unwrap();
    let e = o.load(&path).unwrap_err();
    assert!(e.to_string().contains("saved with another config"), "{e}");
}

#[test]
fn filtered_model_serves_the_core_trait() {
    use mm_core::WorldModel as _;
    let mut f = mm_rssm::Filtered::new(
        WorldModel::new(config(), 10).unwrap(),
        2,
        ImaginationMode::Latent,
    );
    let o = ObsBatch::from_observations(spec(), [&obs_at(0), &obs_at(1)]).unwrap();
    f.observe(&o, &[0.0; 4]).unwrap();
    assert_eq!(f.starting, vec![false, false]);
    let im = f.imagine(1, &[0.1; 3 * 2 * 2], 3, 2).unwrap();
    assert_eq!((im.batch, im.horizon, im.rewards.len()), (3, 2, 6));
    assert_eq!(im.final_obs.len(), 3);
    let mut policy = |obs: &ObsBatch, out: &mut [f32]| {
        assert_eq!(obs.len(), 4);
        out.fill(0.2);
        Ok(())
    };
    let im = f.imagine_with_policy(0, 4, 3, &mut policy).unwrap();
    assert!(im.actions.iter().all(|&a| a == 0.2));
    f.reset_env(0).unwrap();
    assert_eq!(f.starting, vec![true, false]);
    assert!(f.imagine(2, &[0.0; 4], 1, 2).is_err());
    assert!(f.reset_env(5).is_err());
}

fn close(what: &str, a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * (1.0 + x.abs().max(y.abs())),
            "{what}[{i}]: cpu {x} vs burn {y}"
        );
    }
}

#[test]
fn cpu_inference_equals_burn() {
    for kind in DECODERS {
        cpu_inference_equals_burn_with(kind);
    }
}

fn cpu_inference_equals_burn_with(kind: MapDecoderKind) {
    use mm_rssm::Inference;
    // Two identical models (same seed, same training): one on each path.
    let mut cpu = WorldModel::new(config_with(kind), 7).unwrap();
    let mut burn = WorldModel::new(config_with(kind), 7).unwrap();
    burn.set_inference(Inference::Burn);
    assert_eq!(cpu.inference(), Inference::Cpu);
    let b = batch(8);
    for _ in 0..3 {
        let x = cpu.train_step(&b).unwrap();
        let y = burn.train_step(&b).unwrap();
        assert_eq!(x.loss, y.loss, "training is burn's on both");
    }
    // Filtering: three environments over a few steps, one restarting.
    let rows = 3;
    let (mut bc, mut bb) = (cpu.initial_belief(rows), burn.initial_belief(rows));
    for t in 0..4 {
        let o: Vec<Observation> = (0..rows).map(|r| obs_at(t + r)).collect();
        let batch = ObsBatch::from_observations(spec(), o.iter()).unwrap();
        let prev: Vec<f32> = (0..rows * 2).map(|i| (i as f32 * 0.3).sin()).collect();
        let first: Vec<bool> = (0..rows).map(|r| t == 0 || (t == 2 && r == 1)).collect();
        cpu.observe(&mut bc, &batch, &prev, &first).unwrap();
        burn.observe(&mut bb, &batch, &prev, &first).unwrap();
        close("filtered h", &bc.deter, &bb.deter, 1e-4);
        assert_eq!(bc.stoch, bb.stoch, "filtered z at step {t}");
    }
    // Imagination from the filtered beliefs, given actions and a policy,
    // in both modes.
    let start = bc.repeat_rows(4);
    let horizon = 5;
    let actions: Vec<f32> = (0..start.len * horizon * 2)
        .map(|i| (i as f32 * 0.17).cos())
        .collect();
    for mode in [ImaginationMode::DecodeReencode, ImaginationMode::Latent] {
        let x = cpu
            .imagine(&start, horizon, mode, Actions::Given(&actions), true)
            .unwrap();
        let y = burn
            .imagine(&start, horizon, mode, Actions::Given(&actions), true)
            .unwrap();
        let what = format!("{mode:?} given");
        close(
            &format!("{what} rewards"),
            &x.imagination.rewards,
            &y.imagination.rewards,
            1e-4,
        );
        close(
            &format!("{what} continues"),
            &x.imagination.continues,
            &y.imagination.continues,
            1e-4,
        );
        close(
            &format!("{what} maps"),
            &x.imagination.final_obs.maps,
            &y.imagination.final_obs.maps,
            1e-4,
        );
        close(
            &format!("{what} states"),
            &x.imagination.final_obs.states,
            &y.imagination.final_obs.states,
            1e-4,
        );
        close(&format!("{what} h"), &x.belief.deter, &y.belief.deter, 1e-4);
        assert_eq!(x.belief.stoch, y.belief.stoch, "{what} z");
        assert_eq!(x.steps.len(), y.steps.len());
        let mut policy = |o: &ObsBatch, a: &mut [f32]| -> mm_rssm::Result<()> {
            for (r, row) in a.chunks_exact_mut(2).enumerate() {
                row[0] = o.states[r * STATE].tanh();
                row[1] = -o.maps[r * SIDE * SIDE + 3];
            }
            Ok(())
        };
        let x = cpu
            .imagine(&start, horizon, mode, Actions::Policy(&mut policy), false)
            .unwrap();
        let y = burn
            .imagine(&start, horizon, mode, Actions::Policy(&mut policy), false)
            .unwrap();
        let what = format!("{mode:?} policy");
        close(
            &format!("{what} actions"),
            &x.imagination.actions,
            &y.imagination.actions,
            1e-4,
        );
        close(
            &format!("{what} rewards"),
            &x.imagination.rewards,
            &y.imagination.rewards,
            1e-4,
        );
        close(
            &format!("{what} maps"),
            &x.imagination.final_obs.maps,
            &y.imagination.final_obs.maps,
            1e-4,
        );
    }
}

/// Filtering a training window with `observe` and decoding each step
/// reconstructs it as well as the training loss says: the inference path
/// runs the same recurrence as training (a mismatch, such as another
/// first-step rule, shows here as a reconstruction far worse than the
/// loss).
#[test]
fn filtered_reconstruction_matches_the_training_loss() {
    let mut m = WorldModel::new(config(), 11).unwrap();
    let b = batch(8);
    for _ in 0..300 {
        m.train_step(&b).unwrap();
    }
    let stats = m.train_step(&b).unwrap();
    let mut maps = Vec::new();
    b.unpack_maps(&mut maps);
    let (steps, cells) = (b.length + 1, SIDE * SIDE);
    let (mut state_se, mut map_bce, mut n) = (0.0f64, 0.0f64, 0.0f64);
    for w in 0..b.batch {
        let mut belief = m.initial_belief(1);
        for j in 0..steps {
            if j > 0 && b.valid[w * b.length + j - 1] == 0.0 {
                break;
            }
            let row = w * steps + j;
            let o = ObsBatch::from_parts(
                spec(),
                maps[row * cells..(row + 1) * cells].to_vec(),
                b.states[row * STATE..(row + 1) * STATE].to_vec(),
            )
            .unwrap();
            let prev = if j == 0 {
                vec![0.0; 2]
            } else {
                b.actions[(w * b.length + j - 1) * 2..(w * b.length + j) * 2].to_vec()
            };
            m.observe(&mut belief, &o, &prev, &[j == 0]).unwrap();
            let d = m.decode(&belief).unwrap();
            let symlog = |v: f32| f64::from(v.signum() * v.abs().ln_1p());
            for (p, y) in d.states.iter().zip(&o.states) {
                state_se += (symlog(*p) - symlog(*y)).powi(2);
            }
            for (p, y) in d.maps.iter().zip(&o.maps) {
                let p = f64::from(*p).clamp(1e-7, 1.0 - 1e-7);
                map_bce -= if *y > 0.5 { p.ln() } else { (1.0 - p).ln() };
            }
            n += 1.0;
        }
    }
    let (state, map) = (state_se / n, map_bce / n);
    eprintln!(
        "train state {} map {}; filtered state {state} map {map}",
        stats.state, stats.map
    );
    assert!(
        state < 2.0 * f64::from(stats.state) + 0.05 && map < 2.0 * f64::from(stats.map) + 0.5,
        "filtered reconstruction state {state} map {map}, training loss state {} map {}",
        stats.state,
        stats.map
    );
}

/// [`config`] trained by `engine`, with an Adam whose first step is
/// linear in the gradient (epsilon and learning rate 1e4, no clipping:
/// `delta = -g / (1 + |g| / 1e4)`), so that one step's parameter change
/// compares the two paths' gradients.
fn linear_step_config(engine: TrainEngine, decoder: MapDecoderKind) -> RssmConfig {
    RssmConfig {
        lr: LrSchedule::constant(1e4),
        epsilon: 1e4,
        grad_clip: None,
        free_bits: 0.5,
        train_engine: engine,
        ..config_with(decoder)
    }
}

/// A batch whose windows run past their episodes' ends (padding steps)
/// and cross terminals.
fn padded_batch() -> WindowBatch {
    let s = store(24);
    let mut b = WindowBatch::default();
    s.sample_windows(4, &mut ChaCha8Rng::seed_from_u64(5), &mut b)
        .unwrap();
    assert!(b.valid.contains(&0.0), "the batch has padding steps");
    b
}

#[test]
fn cpu_training_equals_burn() {
    let dir = tempfile::tempdir().unwrap();
    for (which, b, decoder) in [
        ("full windows", batch(8), MapDecoderKind::Mlp),
        ("padded windows", padded_batch(), MapDecoderKind::Mlp),
        ("conv decoder, full windows", batch(8), MapDecoderKind::Conv),
        (
            "conv decoder, padded windows",
            padded_batch(),
            MapDecoderKind::Conv,
        ),
    ] {
        let mut burn = WorldModel::new(linear_step_config(TrainEngine::Burn, decoder), 11).unwrap();
        let mut cpu = WorldModel::new(linear_step_config(TrainEngine::Cpu, decoder), 11).unwrap();
        let before = params(&burn, &dir.path().join("before.safetensors"));
        assert_eq!(before, params(&cpu, &dir.path().join("same.safetensors")));
        let sb = burn.train_step(&b).unwrap();
        let sc = cpu.train_step(&b).unwrap();
        for (what, x, y) in [
            ("loss", sc.loss, sb.loss),
            ("map", sc.map, sb.map),
            ("state", sc.state, sb.state),
            ("reward", sc.reward, sb.reward),
            ("cont", sc.cont, sb.cont),
            ("kl", sc.kl, sb.kl),
        ] {
            close(&format!("{which}: {what}"), &[x], &[y], 1e-4);
        }
        close(
            &format!("{which}: per-transition losses"),
            &sc.per_transition,
            &sb.per_transition,
            1e-4,
        );
        // The parameter change is minus the gradient (to 1e-4 of it).
        let after_b = params(&burn, &dir.path().join("burn.safetensors"));
        let after_c = params(&cpu, &dir.path().join("cpu.safetensors"));
        let mut moved = 0;
        for (((name, p0), (_, pb)), (_, pc)) in before.iter().zip(&after_b).zip(&after_c) {
            let db: Vec<f32> = pb.iter().zip(p0).map(|(a, b)| a - b).collect();
            let dc: Vec<f32> = pc.iter().zip(p0).map(|(a, b)| a - b).collect();
            let scale = db.iter().fold(0.0f32, |m, v| m.max(v.abs()));
            for (i, (x, y)) in dc.iter().zip(&db).enumerate() {
                assert!(
                    (x - y).abs() <= 1e-3 * scale + 1e-5,
                    "{which}: gradient of {name}[{i}]: cpu {x} vs burn {y} (largest {scale})"
                );
            }
            moved += usize::from(scale > 0.0);
        }
        assert!(moved > 20, "{which}: {moved} tensors moved");
        assert_eq!(cpu.steps(), 1);
    }
}

#[test]
fn cpu_training_tracks_burn_over_steps_and_resumes() {
    for decoder in DECODERS {
        tracks_burn_and_resumes(decoder);
    }
}

fn tracks_burn_and_resumes(decoder: MapDecoderKind) {
    let config = |engine| RssmConfig {
        train_engine: engine,
        ..config_with(decoder)
    };
    let mut burn = WorldModel::new(config(TrainEngine::Burn), 4).unwrap();
    let mut cpu = WorldModel::new(config(TrainEngine::Cpu), 4).unwrap();
    let s = store(8);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut b = WindowBatch::default();
    let mut state = mm_core::State::new();
    for step in 0..6 {
        s.sample_windows(4, &mut rng, &mut b).unwrap();
        let lb = burn.train_step(&b).unwrap().loss;
        let lc = cpu.train_step(&b).unwrap().loss;
        close(
            &format!("{decoder:?}: loss at step {step}"),
            &[lc],
            &[lb],
            1e-3,
        );
        if step == 2 {
            mm_core::Resumable::save_state(&cpu, "wm", &mut state).unwrap();
        }
    }
    // Resuming after step 2 continues as the uninterrupted run did.
    let mut resumed = WorldModel::new(config(TrainEngine::Cpu), 99).unwrap();
    mm_core::Resumable::load_state(&mut resumed, "wm", &state).unwrap();
    let mut again = WorldModel::new(config(TrainEngine::Cpu), 4).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for step in 0..6 {
        s.sample_windows(4, &mut rng, &mut b).unwrap();
        let l = again.train_step(&b).unwrap().loss;
        if step > 2 {
            let lr = resumed.train_step(&b).unwrap().loss;
            assert_eq!(l, lr, "{decoder:?}: step {step} after resuming");
        }
    }
}

/// A policy on the model's features (Dreamer V3's actor) sees the start's
/// features and then every imagined step's, which come back in
/// `Imagined::features`; with the same actions given instead, the same
/// rollout (same generator state) predicts the same rewards. The training
/// step's posterior states cover every real step of the batch, each
/// finite, one-hot in `z`.
#[test]
fn a_feature_policy_sees_every_imagined_state_and_training_reports_posteriors() {
    let mut m = WorldModel::new(config(), 21).unwrap();
    m.set_keep_posterior(true);
    let b = batch(6);
    let stats = m.train_step(&b).unwrap();
    let post = stats.posterior.expect("posterior kept");
    let real = b.batch + b.valid.iter().filter(|&&v| v > 0.0).count();
    assert_eq!(post.len, real);
    let c = m.config().clone();
    let (f, sf) = (c.feature_dim(), c.stoch_flat());
    assert_eq!(post.deter.len(), real * c.deter);
    assert!(post.deter.iter().all(|v| v.is_finite()));
    for row in post.stoch.chunks_exact(sf) {
        let ones = row.iter().filter(|&&v| v == 1.0).count();
        assert_eq!(ones, c.stoch, "one class per latent");
    }
    let start = Belief {
        len: 3,
        deter: post.deter[..3 * c.deter].to_vec(),
        stoch: post.stoch[..3 * sf].to_vec(),
    };
    let horizon = 4;
    let mut seen: Vec<Vec<f32>> = Vec::new();
    let mut policy = |feat: &[f32], out: &mut [f32]| -> mm_rssm::Result<()> {
        seen.push(feat.to_vec());
        for (r, a) in out.chunks_exact_mut(2).enumerate() {
            a[0] = feat[r * f].tanh();
            a[1] = -0.3;
        }
        Ok(())
    };
    let mut twin = WorldModel::new(config(), 21).unwrap();
    twin.train_step(&b).unwrap();
    let by_features = m
        .imagine(
            &start,
            horizon,
            ImaginationMode::Latent,
            Actions::Features(&mut policy),
            false,
        )
        .unwrap();
    assert_eq!(seen.len(), horizon);
    assert_eq!(by_features.features.len(), (horizon + 1) * 3 * f);
    assert_eq!(seen[0], m.features(&start).unwrap());
    for (t, s) in seen.iter().enumerate() {
        assert_eq!(s[..], by_features.features[t * 3 * f..(t + 1) * 3 * f]);
    }
    let given = twin
        .imagine(
            &start,
            horizon,
            ImaginationMode::Latent,
            Actions::Given(&by_features.imagination.actions),
            false,
        )
        .unwrap();
    assert!(given.features.is_empty());
    assert_eq!(given.imagination.rewards, by_features.imagination.rewards);
}
