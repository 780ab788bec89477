//! The learners on Pendulum-v1: their known-answer checks
//! (`cargo xtask verify sac-pendulum`, `cargo xtask verify dreamer-pendulum`).

use mm_core::{EpisodeMetrics, Pendulum, SequentialVecEnv};
use mm_method::{DreamerAgent, DreamerSettings, SacAgent, TdMpc2Agent, TdMpc2Settings};
use mm_nn::{LrSchedule, MapEncoderConfig};
use mm_sac::{SacAgentConfig, SacConfig};

use crate::train::{CurvePoint, Progress, TrainPlan, eval_seed, evaluate_policy, train};

/// Stable-Baselines3's (rl-zoo) SAC settings for Pendulum-v1: two hidden
/// layers of 256, Adam at 1e-3, batch 256, one update per step after 1,000
/// random steps, automatic temperature from 1.
pub fn pendulum_sac() -> SacAgentConfig {
    SacAgentConfig {
        sac: SacConfig {
            encoder: MapEncoderConfig {
                map_side: 0,
                channels: [1, 1, 1],
                state_dim: 3,
                hidden: Vec::new(),
                output: 256,
                layer_norm: false,
            },
            hidden: vec![256],
            action_dim: 1,
            gamma: 0.99,
            tau: 0.005,
            lr: LrSchedule::constant(1e-3),
            init_alpha: 1.0,
            target_entropy: None,
            grad_clip: None,
            clip_norm: mm_nn::ClipNorm::PerTensor,
            critic_loss: mm_sac::CriticLoss::Mse,
            critic_layer_norm: false,
            state_input: mm_sac::StateInput::Raw,
            bc_alpha: None,
            bc_q_filter: false,
        },
        batch_size: 256,
        replay_size: 100_000,
        updates_per_step: 1.0,
        warmup_steps: 1_000,
        backend: mm_sac::Backend::default(),
        n_step: 1,
        discount_periods: true,
        demo_fraction: 0.0,
        demo_fade_steps: None,
        reward_scale: 1.0,
    }
}

/// Trains SAC on Pendulum-v1 for `env_steps` steps with `seed`, evaluating
/// `eval_episodes` deterministic episodes every `eval_every` steps. Returns
/// the curve (the last point is the final evaluation).
pub fn sac_pendulum(
    seed: u64,
    env_steps: u64,
    eval_every: u64,
    eval_episodes: usize,
    progress: impl FnMut(&Progress),
) -> mm_core::Result<Vec<CurvePoint>> {
    let mut agent = SacAgent::new(pendulum_sac(), seed)?;
    let mut env = SequentialVecEnv::new(vec![Pendulum::new()], seed);
    let seeds: Vec<u64> = (0..eval_episodes).map(|i| eval_seed(seed, i)).collect();
    let mut eval_envs: Vec<Pendulum> = (0..eval_episodes.min(10))
        .map(|_| Pendulum::new())
        .collect();
    train(
        &mut agent,
        &mut env,
        TrainPlan {
            env_steps,
            eval_every,
            ..TrainPlan::default()
        },
        |agent| evaluate_policy(agent, &mut eval_envs, &seeds),
        progress,
    )
}

/// Dreamer V3 on Pendulum-v1, sized for this machine (the reference's
/// smallest model, `size1m`, has MLPs of 64 units and 4-class latents):
/// a world model of `deter` 128, hidden 64, 8 x 8 categorical latents on
/// the 3-value state (no map), actor and critic of 3 x 64, 16 windows of
/// 32 steps per update, one update every 2 environment steps after 1,000
/// random ones (a train ratio of 264 replayed steps per environment step;
/// the reference's proprioceptive DMC runs use 512), imagination of 15
/// steps from 128 of the batch's 528 posterior states (the reference
/// starts from every one), the actor and critic at a learning rate of
/// 1e-4 (the reference's 4e-5 over about ten times the updates). The
/// reference's other behaviour settings
/// ([`mm_dreamer::ActorCriticConfig::dreamer`]).
pub fn pendulum_dreamer() -> (
    mm_rssm::RssmConfig,
    mm_dreamer::ActorCriticConfig,
    DreamerSettings,
) {
    let mut wm = mm_rssm::RssmConfig::cpu_default(0, 3, 1);
    wm.encoder = MapEncoderConfig {
        map_side: 0,
        channels: [1, 1, 1],
        state_dim: 3,
        hidden: vec![64],
        output: 64,
        layer_norm: true,
    };
    wm.deter = 128;
    wm.hidden = 64;
    wm.stoch = 8;
    wm.classes = 8;
    wm.map_decoder = mm_rssm::MapDecoderKind::Mlp;
    wm.train_engine = mm_rssm::TrainEngine::Cpu;
    wm.lr = LrSchedule::constant(3e-4);
    let mut ac = mm_dreamer::ActorCriticConfig::dreamer(wm.feature_dim(), 1, 64);
    ac.lr = 1e-4;
    let settings = DreamerSettings {
        batch: 16,
        updates_per_step: 0.5,
        warmup_steps: 1_000,
        max_starts: 128,
    };
    (wm, ac, settings)
}

/// Windows of the Dreamer pendulum check.
const PENDULUM_WINDOW: usize = 32;

/// The agent of [`dreamer_pendulum`]: [`pendulum_dreamer`]'s settings, a
/// store of `capacity` transitions, `slots` environment slots, every
/// generator from `seed`.
pub fn pendulum_dreamer_agent(
    seed: u64,
    capacity: usize,
    slots: usize,
) -> mm_core::Result<DreamerAgent> {
    use rand::SeedableRng as _;
    let (wm_config, ac_config, settings) = pendulum_dreamer();
    let store = mm_replay::Store::new(mm_replay::StoreConfig {
        capacity,
        map_cells: 0,
        state_dim: 3,
        action_dim: 1,
        windows: Some(mm_replay::WindowConfig {
            length: PENDULUM_WINDOW,
            aes: None,
        }),
    })
    .map_err(mm_core::Error::other)?;
    let world_model = mm_rssm::WorldModel::new(wm_config, mm_core::derive_seed(seed, &[1]))
        .map_err(mm_core::Error::other)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(mm_core::derive_seed(seed, &[2]));
    let ac = mm_dreamer::ActorCritic::new(ac_config, &mut rng)?;
    DreamerAgent::new(
        mm_replay::Experience::new(store),
        world_model,
        ac,
        settings,
        slots,
        seed,
    )
}

/// Trains Dreamer V3 on Pendulum-v1 ([`pendulum_dreamer`]) for
/// `env_steps` steps with `seed`, evaluating `eval_episodes`
/// deterministic episodes every `eval_every` steps (the actor's mean on
/// the filtered belief). Returns the curve (the last point is the final
/// evaluation) and where the time went.
pub fn dreamer_pendulum(
    seed: u64,
    env_steps: u64,
    eval_every: u64,
    eval_episodes: usize,
    progress: impl FnMut(&Progress),
) -> mm_core::Result<(Vec<CurvePoint>, mm_method::DreamerTiming)> {
    let slots = eval_episodes.clamp(1, 10);
    let mut agent = pendulum_dreamer_agent(seed, env_steps.max(1) as usize, slots)?;
    let mut env = SequentialVecEnv::new(vec![Pendulum::new()], seed);
    let seeds: Vec<u64> = (0..eval_episodes).map(|i| eval_seed(seed, i)).collect();
    let mut eval_envs: Vec<Pendulum> = (0..slots).map(|_| Pendulum::new()).collect();
    let curve = train(
        &mut agent,
        &mut env,
        TrainPlan {
            env_steps,
            eval_every,
            ..TrainPlan::default()
        },
        |agent| {
            agent.set_evaluating(true);
            let result = evaluate_policy(agent, &mut eval_envs, &seeds);
            agent.set_evaluating(false);
            result
        },
        progress,
    )?;
    Ok((curve, agent.timing()))
}

/// TD-MPC2 on Pendulum-v1, sized for this machine: the reference's
/// settings (`config.yaml`) with a latent of 64, MLPs of 128 and an
/// encoder of 128 (its smallest published model, `model_size: 1`, has
/// 128, 384 and 256, about 13 GFLOP per update at batch 256: 0.3 s on one
/// core here), its two Q-functions at that size, 128 sub-trajectories of
/// 3 steps per update, one update per step after 1,000 seed steps
/// (`max(1000, 5 * 200)`) and as many at once, the discount of a 200-step
/// episode (0.975); MPPI at 4 iterations of 256 samples (12 from the
/// policy) and 32 elites (the reference: 6, 512, 24, 64; about 13 GFLOP
/// per step at the reference's size), temperature 0.5, when `plan`, else
/// the policy prior acts.
pub fn pendulum_tdmpc2(plan: bool) -> (mm_tdmpc2::TdMpc2Config, TdMpc2Settings) {
    let model = mm_tdmpc2::TdMpc2Config {
        latent_dim: 64,
        mlp_dim: 128,
        enc_dim: 128,
        num_q: 2,
        ..mm_tdmpc2::TdMpc2Config::reference(3, 1, 200)
    };
    let settings = TdMpc2Settings {
        batch: 128,
        updates_per_step: 1.0,
        seed_steps: 1_000,
        plan,
        mppi: mm_planner::MppiConfig {
            iterations: 4,
            samples: 256,
            elites: 32,
            policy_samples: 12,
            ..mm_planner::MppiConfig::default()
        },
    };
    (model, settings)
}

/// The agent of [`tdmpc2_pendulum`]: [`pendulum_tdmpc2`]'s settings, a
/// store of `capacity` transitions, `slots` environment slots, every
/// random choice from `seed`.
pub fn pendulum_tdmpc2_agent(
    seed: u64,
    capacity: usize,
    slots: usize,
    plan: bool,
) -> mm_core::Result<TdMpc2Agent> {
    let (config, settings) = pendulum_tdmpc2(plan);
    tdmpc2_agent_for(config, settings, seed, capacity, slots)
}

fn tdmpc2_agent_for(
    config: mm_tdmpc2::TdMpc2Config,
    settings: TdMpc2Settings,
    seed: u64,
    capacity: usize,
    slots: usize,
) -> mm_core::Result<TdMpc2Agent> {
    let store = mm_replay::Store::new(mm_replay::StoreConfig {
        capacity,
        map_cells: 0,
        state_dim: 3,
        action_dim: 1,
        windows: Some(mm_replay::WindowConfig {
            length: config.horizon,
            aes: None,
        }),
    })
    .map_err(mm_core::Error::other)?;
    let model = mm_tdmpc2::TdMpc2::new(config, mm_core::derive_seed(seed, &[3]))?;
    TdMpc2Agent::new(
        mm_replay::Experience::new(store),
        model,
        settings,
        slots,
        seed,
    )
}

/// Trains TD-MPC2 on Pendulum-v1 ([`pendulum_tdmpc2`]) for `env_steps`
/// steps with `seed`, evaluating `eval_episodes` episodes every
/// `eval_every` steps (MPPI without its exploration noise, or the
/// policy's mean). Returns the curve and where the time went.
pub fn tdmpc2_pendulum(
    seed: u64,
    env_steps: u64,
    eval_every: u64,
    eval_episodes: usize,
    plan: bool,
    progress: impl FnMut(&Progress),
) -> mm_core::Result<(Vec<CurvePoint>, mm_method::TdMpc2Timing)> {
    let slots = eval_episodes.clamp(1, 10);
    let mut agent = pendulum_tdmpc2_agent(seed, env_steps.max(1) as usize, slots, plan)?;
    let mut env = SequentialVecEnv::new(vec![Pendulum::new()], seed);
    let seeds: Vec<u64> = (0..eval_episodes).map(|i| eval_seed(seed, i)).collect();
    let mut eval_envs: Vec<Pendulum> = (0..slots).map(|_| Pendulum::new()).collect();
    let curve = train(
        &mut agent,
        &mut env,
        TrainPlan {
            env_steps,
            eval_every,
            ..TrainPlan::default()
        },
        |agent| {
            agent.set_evaluating(true);
            let result = evaluate_policy(agent, &mut eval_envs, &seeds);
            agent.set_evaluating(false);
            result
        },
        progress,
    )?;
    Ok((curve, agent.timing()))
}

/// Mean return of evaluation episodes.
pub fn mean_return(metrics: &[EpisodeMetrics]) -> f64 {
    if metrics.is_empty() {
        return f64::NAN;
    }
    metrics.iter().map(|m| m.episode_return).sum::<f64>() / metrics.len() as f64
}

#[cfg(test)]
#[expect(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;
    use crate::train::TrainPlan;

    #[test]
    fn dreamer_learns_on_pendulum_end_to_end() {
        // A short run: random steps, then world-model and actor-critic
        // updates; the curve's returns are finite pendulum returns.
        let (curve, timing) = dreamer_pendulum(0, 1_400, 1_400, 2, |_| {}).unwrap();
        assert_eq!(timing.updates, 200);
        let last = curve.last().unwrap();
        let r = mean_return(&last.metrics);
        assert!(r.is_finite() && (-3_300.0..=0.0).contains(&r), "{r}");
    }

    #[test]
    fn tdmpc2_learns_on_pendulum_end_to_end() {
        // Seed steps, the burst of updates, then updates while planning
        // with MPPI, at small sizes.
        let (mut config, mut settings) = pendulum_tdmpc2(true);
        config.latent_dim = 16;
        config.mlp_dim = 32;
        config.enc_dim = 32;
        settings.batch = 16;
        settings.seed_steps = 200;
        settings.mppi.samples = 64;
        settings.mppi.elites = 8;
        settings.mppi.policy_samples = 4;
        let mut agent = tdmpc2_agent_for(config, settings, 0, 1_000, 1).unwrap();
        let mut env = SequentialVecEnv::new(vec![Pendulum::new()], 0);
        let mut eval_envs = vec![Pendulum::new()];
        let curve = train(
            &mut agent,
            &mut env,
            TrainPlan {
                env_steps: 400,
                eval_every: 400,
                ..TrainPlan::default()
            },
            |agent| {
                agent.set_evaluating(true);
                let r = evaluate_policy(agent, &mut eval_envs, &[eval_seed(0, 0)]);
                agent.set_evaluating(false);
                r
            },
            |_| {},
        )
        .unwrap();
        let timing = agent.timing();
        assert_eq!(
            timing.updates, 400,
            "200 at once after the seed steps, then one per step"
        );
        assert_eq!(timing.not_finite, 0);
        assert!(timing.acting > std::time::Duration::ZERO);
        let r = mean_return(&curve.last().unwrap().metrics);
        assert!(r.is_finite() && (-3_300.0..=0.0).contains(&r), "{r}");
    }

    #[test]
    fn a_resumed_tdmpc2_agent_continues_exactly_and_its_checkpoint_reloads() {
        use mm_core::{ActMode, Agent as _, Env as _, Policy as _, Resumable as _};
        let small = || {
            let (mut config, mut settings) = pendulum_tdmpc2(true);
            config.latent_dim = 16;
            config.mlp_dim = 16;
            config.enc_dim = 16;
            settings.batch = 8;
            settings.seed_steps = 100;
            settings.mppi.samples = 32;
            settings.mppi.elites = 4;
            settings.mppi.policy_samples = 2;
            (config, settings)
        };
        let (config, settings) = small();
        let mut a = tdmpc2_agent_for(config.clone(), settings, 3, 2_000, 1).unwrap();
        let mut env = SequentialVecEnv::new(vec![Pendulum::new()], 3);
        train(
            &mut a,
            &mut env,
            TrainPlan {
                // Past the first episode's end (200 steps), when the store
                // has its first episode.
                env_steps: 250,
                eval_every: 10_000,
                ..TrainPlan::default()
            },
            |_| Ok(Vec::new()),
            |_| {},
        )
        .unwrap();
        assert!(a.timing().updates > 0);
        let mut state = mm_core::State::new();
        a.save_state("agent", &mut state).unwrap();
        let mut b = tdmpc2_agent_for(config.clone(), settings, 99, 2_000, 1).unwrap();
        b.load_state("agent", &state).unwrap();
        let mut p = Pendulum::new();
        let obs = p.reset(7).unwrap();
        let mut batch = mm_core::ObsBatch::with_capacity(p.spec().obs, 1);
        batch.push(&obs).unwrap();
        let (mut x, mut y) = ([0.0f32], [0.0f32]);
        a.act(&batch, ActMode::Stochastic, &mut x).unwrap();
        b.act(&batch, ActMode::Stochastic, &mut y).unwrap();
        assert_eq!(x, y);
        let (sa, sb) = (a.update(260).unwrap(), b.update(260).unwrap());
        assert!(!sa.is_empty());
        assert_eq!(sa, sb);
        // The checkpoint: saved, reloaded into a fresh agent, the same
        // deterministic action; another config's agent refuses it.
        let dir = tempfile::tempdir().unwrap();
        a.save(dir.path()).unwrap();
        let mut c = tdmpc2_agent_for(config.clone(), settings, 5, 2_000, 1).unwrap();
        c.load(dir.path()).unwrap();
        let mut wide = config;
        wide.mlp_dim = 24;
        let mut d = tdmpc2_agent_for(wide, settings, 5, 2_000, 1).unwrap();
        assert!(d.load(dir.path()).is_err());
        let m = a.model().encode(&[], &batch.states, 1).unwrap();
        assert_eq!(m, c.model().encode(&[], &batch.states, 1).unwrap());
    }

    #[test]
    fn a_resumed_dreamer_agent_continues_exactly() {
        use mm_core::{ActMode, Agent as _, Env as _, Policy as _, Resumable as _};
        let mut a = pendulum_dreamer_agent(3, 5_000, 1).unwrap();
        let mut env = SequentialVecEnv::new(vec![Pendulum::new()], 3);
        train(
            &mut a,
            &mut env,
            TrainPlan {
                env_steps: 1_100,
                eval_every: 10_000,
                ..TrainPlan::default()
            },
            |_| Ok(Vec::new()),
            |_| {},
        )
        .unwrap();
        assert!(a.timing().updates > 0);
        let mut state = mm_core::State::new();
        a.save_state("agent", &mut state).unwrap();
        let mut b = pendulum_dreamer_agent(99, 5_000, 1).unwrap();
        b.load_state("agent", &state).unwrap();
        let mut p = Pendulum::new();
        let obs = p.reset(7).unwrap();
        let mut batch = mm_core::ObsBatch::with_capacity(p.spec().obs, 1);
        batch.push(&obs).unwrap();
        let (mut x, mut y) = ([0.0f32], [0.0f32]);
        a.act(&batch, ActMode::Stochastic, &mut x).unwrap();
        b.act(&batch, ActMode::Stochastic, &mut y).unwrap();
        assert_eq!(x, y);
        let (sa, sb) = (a.update(1_120).unwrap(), b.update(1_120).unwrap());
        assert!(!sa.is_empty());
        assert_eq!(sa, sb);
    }
}
