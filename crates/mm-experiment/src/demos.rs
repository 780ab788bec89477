//! The scripted oracle's demonstrations, recorded once per scene and
//! configuration and cached as a replay store (`<out>/demos/`), for the
//! methods that learn from them beside their own experience (`[demos]`).

use std::path::{Path, PathBuf};

use mm_core::{Env as _, Episode, Resumable as _, State, derive_seed};
use mm_env::MmEnv;
use mm_replay::{Store, StoreConfig};
use rayon::prelude::*;
use sha2::{Digest as _, Sha256};

use crate::{ConfigError, ExperimentConfig, Result};

/// Domain separator of demonstration episode seeds (disjoint from the
/// training and evaluation seeds, which never mix it in).
const DEMO_DOMAIN: u64 = 0x6465_6d6f_6e73_7472; // "demonstr"

/// Bumped when the recording itself changes (the oracle, the episode
/// seeds), so that an old cache is not taken for a new one.
const RECORDING_VERSION: u32 = 1;

/// The reset seed of demonstration episode `episode`.
pub fn demo_episode_seed(episode: u64) -> u64 {
    derive_seed(DEMO_DOMAIN, &[episode])
}

/// What a cache holds: every setting the recorded episodes depend on, as
/// TOML (the scene, the simulator, how many episodes and the recording's
/// version). Two configurations with the same key record the same
/// demonstrations.
pub fn demo_key(config: &ExperimentConfig) -> Result<String> {
    #[derive(serde::Serialize)]
    struct Key<'a> {
        recording_version: u32,
        episodes: usize,
        failure_threshold: u32,
        /// Periods each action is held and the discount of their rewards
        /// (not written at one period, the recording before them).
        #[serde(skip_serializing_if = "Option::is_none")]
        repeat: Option<(u32, f32)>,
        scene: &'a mm_env::SceneConfig,
        env: &'a mm_env::EnvConfig,
    }
    let (periods, discount) = demo_repeat(config);
    toml::to_string(&Key {
        recording_version: RECORDING_VERSION,
        episodes: config.demos.episodes,
        failure_threshold: config.eval.failure_threshold,
        repeat: (periods > 1).then_some((periods, discount)),
        scene: &config.scene,
        env: &config.env,
    })
    .map_err(|e| invalid(format!("cannot describe the demonstrations: {e}")))
}

/// The control periods each demonstrated action is held
/// (`demos.repeat`) and the discount of their rewards (the agent's, as in
/// its own repeated steps).
fn demo_repeat(config: &ExperimentConfig) -> (u32, f32) {
    (
        config.demos.repeat.periods(&config.env.frame_skip),
        config.sac.gamma,
    )
}

/// The cache file of `config`'s demonstrations under `cache_dir`:
/// `<layout>-<first 16 hex digits of the key's SHA-256>.safetensors`.
pub fn demo_cache_path(config: &ExperimentConfig, cache_dir: &Path) -> Result<PathBuf> {
    let key = demo_key(config)?;
    let hash = Sha256::digest(key.as_bytes());
    let hex: String = hash[..8].iter().map(|b| format!("{b:02x}")).collect();
    Ok(cache_dir.join(format!("{}-{hex}.safetensors", config.scene.layout.name())))
}

fn invalid(message: String) -> ConfigError {
    ConfigError::Invalid {
        source_name: "demonstrations".into(),
        key: "demos".into(),
        message,
    }
}

fn store_config(config: &ExperimentConfig, transitions: usize) -> StoreConfig {
    let side = config.env.map_side;
    StoreConfig {
        capacity: transitions.max(1),
        map_cells: side * side,
        state_dim: config.env.state_dim(),
        action_dim: 2,
        windows: None,
    }
}

/// Records `config.demos.episodes` oracle episodes of the scene (in
/// parallel; the result does not depend on the number of threads), each
/// action held for `demos.repeat`'s periods.
pub fn record_demonstrations(config: &ExperimentConfig) -> Result<Vec<Episode>> {
    let (periods, discount) = demo_repeat(config);
    let make = || {
        let mut env = MmEnv::new(
            config.env.clone(),
            config.scene.clone(),
            config.eval.failure_threshold,
        )
        .map_err(|e| invalid(e.to_string()))?;
        env.set_action_repeat(periods, discount)
            .map_err(|e| invalid(e.to_string()))?;
        Ok::<_, ConfigError>(env)
    };
    make()?;
    (0..config.demos.episodes as u64)
        .into_par_iter()
        .map(|e| {
            let mut env = make()?;
            let mut episode = Episode::start(
                env.reset(demo_episode_seed(e))
                    .map_err(|e| invalid(e.to_string()))?,
            );
            loop {
                let action = env.oracle_action();
                let step = env.step(&action).map_err(|e| invalid(e.to_string()))?;
                let done = step.done();
                episode.push(action.to_vec(), step.reward, step.obs, step.info);
                episode.terminated = step.terminated;
                if done {
                    return Ok(episode);
                }
            }
        })
        .collect()
}

/// The demonstrations of `config` as a replay store: read from its cache
/// under `cache_dir` when there is one, else recorded and cached (written
/// atomically). A cache file whose recorded key differs from `config`'s
/// (another scene or simulator configuration, a file renamed or copied),
/// or that cannot be read, is an error naming it; it is never reused.
///
/// Runs started together share one recording: each holds an exclusive
/// lock on `<cache file>.lock` while it looks for the cache and, when
/// there is none, records it, so the others wait and then read it. The
/// lock is the operating system's (released when its process ends, so a
/// killed run leaves none behind).
pub fn load_or_record(config: &ExperimentConfig, cache_dir: &Path) -> Result<Store> {
    let path = demo_cache_path(config, cache_dir)?;
    std::fs::create_dir_all(cache_dir).map_err(|e| ConfigError::Run {
        dir: cache_dir.to_path_buf(),
        message: format!("cannot create the demonstration cache folder: {e}"),
    })?;
    let lock_path = path.with_extension("safetensors.lock");
    let lock_error = |e: std::io::Error| ConfigError::Run {
        dir: lock_path.clone(),
        message: format!("cannot lock the demonstration cache: {e}"),
    };
    let lock = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)
        .map_err(lock_error)?;
    if lock.try_lock().is_err() {
        tracing::info!(file = %path.display(), "waiting for another run recording the demonstrations");
        lock.lock().map_err(lock_error)?;
    }
    let store = read_or_record(config, &path)?;
    drop(lock);
    Ok(store)
}

/// [`load_or_record`]'s work once it holds the cache's lock.
fn read_or_record(config: &ExperimentConfig, path: &Path) -> Result<Store> {
    let path = path.to_path_buf();
    let key = demo_key(config)?;
    let refuse = |message: String| ConfigError::Run {
        dir: path.clone(),
        message: format!(
            "demonstration cache refused: {message}; delete it to record the demonstrations again"
        ),
    };
    if path.exists() {
        let (state, meta) = mm_nn::state::read(&path).map_err(|e| refuse(e.to_string()))?;
        if meta.get("kind").map(String::as_str) != Some("mm-experiment-demos") {
            return Err(refuse("not a demonstration cache".into()));
        }
        match meta.get("key") {
            Some(k) if *k == key => {}
            Some(k) => {
                let differing = first_difference(k, &key);
                return Err(refuse(format!(
                    "it was recorded for another configuration ({differing})"
                )));
            }
            None => return Err(refuse("it names no configuration".into())),
        }
        let transitions = state
            .u64(&mm_core::state::key("demos", "transitions"))
            .map_err(|e| refuse(e.to_string()))?;
        let mut store = Store::new(store_config(config, transitions as usize))
            .map_err(|e| refuse(e.to_string()))?;
        store
            .load_state("demos", &state)
            .map_err(|e| refuse(e.to_string()))?;
        tracing::info!(file = %path.display(), transitions, "demonstrations read from the cache");
        return Ok(store);
    }
    let started = std::time::Instant::now();
    let episodes = record_demonstrations(config)?;
    let transitions: usize = episodes.iter().map(Episode::len).sum();
    let mut store =
        Store::new(store_config(config, transitions)).map_err(|e| invalid(e.to_string()))?;
    for e in &episodes {
        store.add(e).map_err(|e| invalid(e.to_string()))?;
    }
    let mut state = State::new();
    store
        .save_state("demos", &mut state)
        .map_err(|e| invalid(e.to_string()))?;
    state.put_u64(
        mm_core::state::key("demos", "transitions"),
        transitions as u64,
    );
    let meta = std::collections::BTreeMap::from([
        ("kind".to_owned(), "mm-experiment-demos".to_owned()),
        ("key".to_owned(), key),
    ]);
    mm_nn::state::write(&path, &state, &meta).map_err(|e| ConfigError::Run {
        dir: path.clone(),
        message: format!("cannot write the demonstration cache: {e}"),
    })?;
    let completed = episodes.iter().filter(|e| e.terminated).count();
    tracing::info!(
        file = %path.display(),
        episodes = episodes.len(),
        completed,
        transitions,
        seconds = started.elapsed().as_secs_f64(),
        "demonstrations recorded and cached"
    );
    Ok(store)
}

/// The first line where two keys differ, as `recorded: .., now: ..`.
fn first_difference(recorded: &str, now: &str) -> String {
    let mut a = recorded.lines();
    let mut b = now.lines();
    loop {
        match (a.next(), b.next()) {
            (Some(x), Some(y)) if x == y => {}
            (None, None) => return "the same settings in another order".into(),
            (x, y) => {
                return format!(
                    "recorded `{}`, now `{}`",
                    x.unwrap_or("(nothing)"),
                    y.unwrap_or("(nothing)")
                );
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::DemoRepeat;

    fn small() -> ExperimentConfig {
        let mut c = ExperimentConfig::default();
        c.demos.episodes = 2;
        c.scene.layout = mm_env::Layout::Warehouse;
        c
    }

    #[test]
    fn demonstrations_are_cached_and_a_foreign_cache_is_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let c = small();
        let first = load_or_record(&c, dir.path()).expect("recorded");
        assert!(!first.is_empty() && first.episodes() == 2);
        let path = demo_cache_path(&c, dir.path()).expect("path");
        assert!(path.exists());
        let again = load_or_record(&c, dir.path()).expect("read back");
        assert_eq!(
            (again.len(), again.episodes()),
            (first.len(), first.episodes())
        );
        // Another simulator configuration has another file...
        let mut other = c.clone();
        other.env.subgoal_pause = 1.0;
        let other_path = demo_cache_path(&other, dir.path()).expect("path");
        assert_ne!(other_path, path);
        // ...and a cache copied under its name is refused, naming it and
        // the differing key.
        std::fs::copy(&path, &other_path).expect("copy");
        let err = load_or_record(&other, dir.path())
            .expect_err("refused")
            .to_string();
        assert!(err.contains(&other_path.display().to_string()), "{err}");
        assert!(err.contains("subgoal_pause"), "{err}");
        // A file that is not a cache is refused too.
        std::fs::write(&other_path, b"not safetensors").expect("write");
        assert!(load_or_record(&other, dir.path()).is_err());
    }

    #[test]
    fn demonstrations_hold_their_actions_for_the_training_end_repeat() {
        let mut c = small();
        c.demos.episodes = 1;
        c.env.frame_skip = mm_env::FrameSkip {
            max: 8,
            min: 3,
            anneal_steps: 200_000,
            observe: true,
        };
        let once = record_demonstrations(&c).expect("recorded");
        let key_once = demo_key(&c).expect("key");
        c.demos.repeat = DemoRepeat::TrainingEnd;
        let held = record_demonstrations(&c).expect("recorded");
        // Every step but an episode's last (which may end early) covers
        // three periods, and the state shows the repeat as training does.
        let steps = &held[0].infos;
        assert!(steps.len() > 1);
        assert!(steps[..steps.len() - 1].iter().all(|i| i.periods == 3));
        let shown = *held[0].observations[1].state.last().expect("state");
        assert!((shown - 0.3).abs() < 1e-6, "{shown}");
        assert!(once[0].infos.iter().all(|i| i.periods == 1));
        let shown = *once[0].observations[1].state.last().expect("state");
        assert!((shown - 0.1).abs() < 1e-6, "{shown}");
        // The held recording is another cache.
        let key_held = demo_key(&c).expect("key");
        assert_ne!(key_once, key_held);
        assert!(key_held.contains("repeat"), "{key_held}");
        // Without frame skip the training ends at one period: the same
        // recording and cache as `period`.
        c.env.frame_skip = mm_env::FrameSkip::default();
        let key = demo_key(&c).expect("key");
        c.demos.repeat = DemoRepeat::Period;
        assert_eq!(key, demo_key(&c).expect("key"));
    }

    #[test]
    fn a_run_waits_for_the_one_recording_the_cache() {
        let dir = tempfile::tempdir().expect("tempdir");
        let c = small();
        let path = demo_cache_path(&c, dir.path()).expect("path");
        // Another run holds the lock (it is recording)...
        let held =
            std::fs::File::create(path.with_extension("safetensors.lock")).expect("lock file");
        held.lock().expect("lock");
        let waiting = {
            let (c, dir) = (c.clone(), dir.path().to_path_buf());
            std::thread::spawn(move || load_or_record(&c, &dir).map(|s| s.len()))
        };
        std::thread::sleep(std::time::Duration::from_millis(300));
        // ...so this one neither records nor finishes until it lets go.
        assert!(!waiting.is_finished() && !path.exists());
        drop(held);
        let len = waiting.join().expect("thread").expect("recorded");
        assert!(len > 0 && path.exists());
    }
}
