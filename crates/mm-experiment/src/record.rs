//! Evaluation episodes recorded as MCAP logs (`mm-mcap`): the first
//! `eval.record_episodes` final-evaluation episodes of a run, replayed with
//! the run's saved networks (or its scripted controller) on the same episode
//! seeds, with the simulator's trace.

use std::path::{Path, PathBuf};

use mm_core::{ActMode, Env as _, ObsBatch, Observation, Policy, derive_seed};
use mm_env::MmEnv;
use mm_mcap::{Episode, Frame, OccupancyGrid, RunInfo, write_episode};
use nalgebra::Isometry3;
use rand::{RngExt as _, SeedableRng as _};
use rand_chacha::ChaCha8Rng;

use crate::eval::eval_episode_seed;
use crate::learn::{load_policy, make_env};
use crate::{ConfigError, ExperimentConfig, MethodKind, Result};

/// The arm's frames in a log: the DH base, then the frame after each joint.
const LINKS: [&str; 7] = [
    "ur5_base",
    "ur5_shoulder",
    "ur5_upper_arm",
    "ur5_forearm",
    "ur5_wrist_1",
    "ur5_wrist_2",
    "ur5_flange",
];

/// The robot-centric map of an observation as a grid in `base_link` (x
/// ahead, y left): observation row 0 is the far edge ahead and column 0 the
/// robot's left, so grid cell `(r, c)` is observation cell
/// `(side-1-c, side-1-r)`.
fn local_grid(obs: &Observation, side: usize, res: f64) -> OccupancyGrid {
    let mut cells = vec![0u8; side * side];
    for r in 0..side {
        for c in 0..side {
            let v = obs.map[(side - 1 - c) * side + (side - 1 - r)];
            cells[r * side + c] = if v > 0.5 { 100 } else { 0 };
        }
    }
    let half = 0.5 * side as f64 * res;
    OccupancyGrid {
        origin: Isometry3::translation(-half, -half, 0.0),
        resolution: res,
        cols: side as u32,
        rows: side as u32,
        cells,
    }
}

fn global_grid(env: &MmEnv, res: f64) -> OccupancyGrid {
    let raster = env.scene().world.height_raster(res);
    OccupancyGrid {
        origin: Isometry3::translation(raster.x0, raster.y0, 0.0),
        resolution: raster.resolution,
        cols: raster.width as u32,
        rows: raster.height as u32,
        cells: raster
            .data
            .iter()
            .map(|&h| if h > 0.0 { 100 } else { 0 })
            .collect(),
    }
}

/// Records the first `config.eval.record_episodes` evaluation episodes of
/// run seed `seed` into `out/episode-<e>.mcap`: a learning method with the
/// networks in `checkpoints`, a scripted one with its controller. Returns
/// the files written.
pub(crate) fn record_episodes(
    config: &ExperimentConfig,
    seed: u64,
    checkpoints: Option<&Path>,
    out: &Path,
    info: &RunInfo,
) -> Result<Vec<PathBuf>> {
    let n = config.eval.record_episodes;
    if n == 0 {
        return Ok(Vec::new());
    }
    let kind = config.method.kind;
    let mut policy: Option<Box<dyn Policy + Send>> = match (kind, checkpoints) {
        (MethodKind::Oracle | MethodKind::Random, _) => None,
        (_, Some(dir)) => Some(load_policy(config, seed, dir)?),
        (_, None) => {
            return Err(ConfigError::Run {
                dir: out.to_owned(),
                message: format!("{kind:?}: no checkpoints to record episodes with"),
            });
        }
    };
    let sim = |e: &dyn std::fmt::Display| ConfigError::Run {
        dir: out.to_owned(),
        message: format!("recording an episode: {e}"),
    };
    let mut env = make_env(config)?;
    env.record_trace(true);
    let spec = env.spec();
    let side = spec.obs.map_side;
    let res = f64::from(config.env.map_resolution);
    let dt = f64::from(config.env.dt);
    let link_names: Vec<String> = LINKS.iter().map(|s| (*s).to_owned()).collect();
    let mut written = Vec::with_capacity(n);
    for e in 0..n as u64 {
        let episode_seed = eval_episode_seed(seed, e);
        let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(episode_seed, &[1]));
        let mut obs = env.reset(episode_seed).map_err(|e| sim(&e))?;
        if let Some(p) = &mut policy {
            p.begin_episodes(&[0]).map_err(|e| sim(&e))?;
        }
        let global = global_grid(&env, res);
        let mut maps = Vec::new();
        loop {
            let action = match &mut policy {
                Some(p) => {
                    let batch =
                        ObsBatch::from_observations(spec.obs, [&obs]).map_err(|e| sim(&e))?;
                    let mut a = [0.0f32; 2];
                    p.act_slots(&batch, &[0], ActMode::Deterministic, &mut a)
                        .map_err(|e| sim(&e))?;
                    a
                }
                None if kind == MethodKind::Oracle => env.oracle_action(),
                None => [rng.random_range(-1.0..=1.0), rng.random_range(-1.0..=1.0)],
            };
            let step = env.step(&action).map_err(|e| sim(&e))?;
            let done = step.done();
            obs = step.obs;
            maps.push(local_grid(&obs, side, res));
            if done {
                break;
            }
        }
        let robot = env.robot();
        let mount = robot.model.mount;
        let frames: Vec<Frame> = env
            .trace()
            .iter()
            .zip(maps)
            .enumerate()
            .map(|(i, (t, local_map))| {
                let mut links = vec![mount];
                links.extend(
                    robot
                        .model
                        .arm
                        .link_frames(&t.joints)
                        .iter()
                        .map(|f| mount * f),
                );
                Frame {
                    time_s: (i + 1) as f64 * dt,
                    base: t.base.isometry(),
                    links,
                    local_map,
                    planned_ee: Isometry3::translation(t.desired.x, t.desired.y, t.desired.z),
                    achieved_ee: Isometry3::translation(t.achieved.x, t.achieved.y, t.achieved.z),
                    ik_failed: t.info.ik_failure,
                    collided: t.info.collision,
                }
            })
            .collect();
        let path = out.join(format!("episode-{e}.mcap"));
        let info = RunInfo {
            episode: e,
            ..info.clone()
        };
        write_episode(
            &path,
            &Episode {
                info: &info,
                link_names: &link_names,
                global_map: &global,
                frames: &frames,
            },
        )
        .map_err(|e| sim(&e))?;
        written.push(path);
    }
    Ok(written)
}
