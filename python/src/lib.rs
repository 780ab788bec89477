//! `sgmm._sgmm`: the `mm-env` simulator for Python, a thin layer under the
//! `sgmm` package's gymnasium environments (`python/sgmm/`). The simulation,
//! the configuration checks and the oracle are the Rust crates'; this module
//! converts configurations, observations and errors, and steps vectors of
//! environments in parallel with the interpreter's lock released.
//!
//! Seeding follows gymnasium: `reset(seed=s)` starts episode 0 of seed `s`
//! and every later `reset()` the next episode (the simulator's episode seed
//! is `derive_seed(s, [episode])`); environment `i` of a vector reset with
//! seed `s` is seeded `s + i`, so it matches a single environment reset with
//! `s + i`.

use mm_core::Env as _;
use mm_env::{EnvConfig, MmEnv, SceneConfig};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use rayon::prelude::*;

/// The scene files of `configs/scenes/`, compiled in.
const SCENES: [(&str, &str); 4] = [
    (
        "cross-room",
        include_str!("../../configs/scenes/cross-room.toml"),
    ),
    (
        "warehouse",
        include_str!("../../configs/scenes/warehouse.toml"),
    ),
    (
        "home-scene",
        include_str!("../../configs/scenes/home-scene.toml"),
    ),
    (
        "dynamic-scene",
        include_str!("../../configs/scenes/dynamic-scene.toml"),
    ),
];

/// One observation: the map `(side, side)` and the state vector.
type ObsArrays<'py> = (Bound<'py, PyArray2<u8>>, Bound<'py, PyArray1<f32>>);

/// A batch of observations: maps `(n, side, side)` and states `(n, dim)`.
type BatchArrays<'py> = (Bound<'py, PyArray3<u8>>, Bound<'py, PyArray2<f32>>);

fn value_error(message: impl Into<String>) -> PyErr {
    PyValueError::new_err(message.into())
}

/// A simulator error as the Python exception a caller expects: bad input
/// (actions, shapes, configuration values) is a `ValueError`, stepping a
/// finished episode a `RuntimeError`.
fn core_error(e: mm_core::Error) -> PyErr {
    use mm_core::Error as E;
    match e {
        E::InvalidAction { .. } | E::Shape { .. } | E::OutOfRange { .. } => {
            PyValueError::new_err(e.to_string())
        }
        _ => PyRuntimeError::new_err(e.to_string()),
    }
}

fn env_error(e: mm_env::Error) -> PyErr {
    match e {
        mm_env::Error::Config { .. } => PyValueError::new_err(e.to_string()),
        other => PyRuntimeError::new_err(other.to_string()),
    }
}

/// A Python value of an override as TOML (`bool`, `int`, `float`, `str` and
/// lists of them).
fn to_toml(key: &str, v: &Bound<'_, PyAny>) -> PyResult<toml::Value> {
    if v.is_instance_of::<PyBool>() {
        Ok(toml::Value::Boolean(v.extract()?))
    } else if v.is_instance_of::<PyInt>() {
        Ok(toml::Value::Integer(v.extract()?))
    } else if v.is_instance_of::<PyFloat>() {
        Ok(toml::Value::Float(v.extract()?))
    } else if v.is_instance_of::<PyString>() {
        Ok(toml::Value::String(v.extract()?))
    } else if let Ok(list) = v.cast::<PyList>() {
        list.iter()
            .map(|x| to_toml(key, &x))
            .collect::<PyResult<Vec<_>>>()
            .map(toml::Value::Array)
    } else if let Ok(tuple) = v.cast::<PyTuple>() {
        tuple
            .iter()
            .map(|x| to_toml(key, &x))
            .collect::<PyResult<Vec<_>>>()
            .map(toml::Value::Array)
    } else {
        Err(PyTypeError::new_err(format!(
            "override `{key}`: a {} is not a configuration value (bool, int, float, str or a list)",
            v.get_type().name()?
        )))
    }
}

/// Sets the dotted `key` (`env.*` or `scene.*`, as `--set` takes them) in
/// `root`; a key outside the configuration's tables is an error naming it.
fn set_key(root: &mut toml::Table, key: &str, value: toml::Value) -> PyResult<()> {
    let unknown = || {
        value_error(format!(
            "unknown key `{key}`: overrides are the `env.*` and `scene.*` keys of a run's configuration (docs/ARCHITECTURE.md)"
        ))
    };
    let parts: Vec<&str> = key.split('.').collect();
    if parts.len() < 2 || !matches!(parts[0], "env" | "scene") {
        return Err(unknown());
    }
    let mut table = root;
    for part in &parts[..parts.len() - 1] {
        table = table
            .get_mut(*part)
            .and_then(toml::Value::as_table_mut)
            .ok_or_else(unknown)?;
    }
    table.insert(parts[parts.len() - 1].to_owned(), value);
    Ok(())
}

/// The configurations of `scene` with `overrides` applied, validated.
fn configs(
    scene: &str,
    overrides: Option<&Bound<'_, PyDict>>,
) -> PyResult<(EnvConfig, SceneConfig)> {
    let names: Vec<&str> = SCENES.iter().map(|(n, _)| *n).collect();
    let text = SCENES
        .iter()
        .find(|(n, _)| *n == scene)
        .map(|(_, t)| *t)
        .ok_or_else(|| {
            value_error(format!(
                "unknown scene `{scene}`: one of {}",
                names.join(", ")
            ))
        })?;
    let internal = |e: String| PyRuntimeError::new_err(format!("scene file {scene}: {e}"));
    let file: toml::Table = toml::from_str(text).map_err(|e| internal(e.to_string()))?;
    let scene_config: SceneConfig = file
        .get("scene")
        .cloned()
        .unwrap_or_else(|| toml::Value::Table(toml::Table::new()))
        .try_into()
        .map_err(|e: toml::de::Error| internal(e.to_string()))?;
    let mut root = toml::Table::new();
    root.insert(
        "scene".into(),
        toml::Value::try_from(&scene_config).map_err(|e| internal(e.to_string()))?,
    );
    root.insert(
        "env".into(),
        toml::Value::try_from(EnvConfig::default()).map_err(|e| internal(e.to_string()))?,
    );
    if let Some(overrides) = overrides {
        for (k, v) in overrides.iter() {
            let key: String = k.extract().map_err(|_| {
                PyTypeError::new_err("override keys are strings such as \"env.dt\"")
            })?;
            let value = to_toml(&key, &v)?;
            set_key(&mut root, &key, value)?;
        }
    }
    let section = |name: &str| {
        root.get(name)
            .cloned()
            .unwrap_or_else(|| toml::Value::Table(toml::Table::new()))
    };
    let scene_config: SceneConfig = section("scene")
        .try_into()
        .map_err(|e: toml::de::Error| value_error(format!("[scene]: {}", e.message())))?;
    let env_config: EnvConfig = section("env")
        .try_into()
        .map_err(|e: toml::de::Error| value_error(format!("[env]: {}", e.message())))?;
    scene_config.validate().map_err(env_error)?;
    env_config.validate().map_err(env_error)?;
    Ok((env_config, scene_config))
}

/// One environment and its gymnasium-style seeding.
#[derive(Debug, Clone)]
struct Core {
    env: MmEnv,
    threshold: u32,
    /// The seed of the last `reset(seed=...)` and the episode index since.
    seed: Option<(u64, u64)>,
    /// An episode is under way.
    running: bool,
}

impl Core {
    fn new(
        scene: &str,
        overrides: Option<&Bound<'_, PyDict>>,
        threshold: u32,
        training: bool,
    ) -> PyResult<Self> {
        let (mut env_config, scene_config) = configs(scene, overrides)?;
        let env = if training {
            env_config.train_failure_threshold = threshold;
            MmEnv::training(env_config, scene_config)
        } else {
            MmEnv::new(env_config, scene_config, threshold)
        }
        .map_err(env_error)?;
        Ok(Self {
            env,
            threshold,
            seed: None,
            running: false,
        })
    }

    fn reset(&mut self, seed: Option<u64>) -> PyResult<mm_core::Observation> {
        let (base, episode) = match (seed, self.seed) {
            (Some(s), _) => (s, 0),
            (None, Some((s, e))) => (s, e + 1),
            (None, None) => {
                return Err(PyRuntimeError::new_err(
                    "the first reset needs a seed (the gymnasium wrapper draws one)",
                ));
            }
        };
        self.seed = Some((base, episode));
        let obs = self
            .env
            .reset(mm_core::derive_seed(base, &[episode]))
            .map_err(core_error)?;
        self.running = true;
        Ok(obs)
    }

    /// Starts the simulator's episode `episode_seed` itself (the seeds
    /// `cargo xtask` evaluates on); later unseeded resets continue the last
    /// `reset(seed=...)`'s sequence.
    fn reset_episode(&mut self, episode_seed: u64) -> PyResult<mm_core::Observation> {
        let obs = self.env.reset(episode_seed).map_err(core_error)?;
        if self.seed.is_none() {
            self.seed = Some((episode_seed, 0));
        }
        self.running = true;
        Ok(obs)
    }

    fn step(&mut self, action: &[f32]) -> mm_core::Result<mm_core::Step> {
        let step = self.env.step(action)?;
        if step.done() {
            self.running = false;
        }
        Ok(step)
    }

    /// The finished episode's terms of the paper's metrics.
    fn episode_dict<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let m = self.env.episode_metrics();
        let criterion = mm_core::TcrCriterion {
            failure_threshold: self.threshold,
        };
        let d = PyDict::new(py);
        d.set_item("ik_failures", m.ik_failures)?;
        d.set_item("base_collisions", m.base_collisions)?;
        d.set_item("completed", m.completed)?;
        d.set_item("task_completed", m.task_completed(criterion))?;
        d.set_item("perfect", m.perfect())?;
        d.set_item("steps", m.steps)?;
        d.set_item("return", m.episode_return)?;
        d.set_item("goals_reached", m.goals_reached)?;
        d.set_item("goals", m.goals)?;
        d.set_item("ik_failures_before_goal", m.ik_failures_before_goal)?;
        d.set_item("joint_speed_violations", m.joint_speed_violations)?;
        Ok(d)
    }
}

fn map_bytes(map: &[f32]) -> impl Iterator<Item = u8> + '_ {
    map.iter().map(|&v| u8::from(v >= 0.5))
}

fn check_action_len(len: usize) -> PyResult<()> {
    if len == 2 {
        Ok(())
    } else {
        Err(value_error(format!(
            "an action has 2 values (linear and angular velocity in [-1, 1]), got {len}"
        )))
    }
}

/// One simulator: the `mm-env` environment of one scene.
#[pyclass(module = "sgmm._sgmm")]
#[derive(Debug)]
struct Simulator {
    core: Core,
}

#[pymethods]
impl Simulator {
    #[new]
    #[pyo3(signature = (scene, overrides = None, failure_threshold = 20, training = false))]
    fn new(
        scene: &str,
        overrides: Option<&Bound<'_, PyDict>>,
        failure_threshold: u32,
        training: bool,
    ) -> PyResult<Self> {
        Ok(Self {
            core: Core::new(scene, overrides, failure_threshold, training)?,
        })
    }

    /// Cells per side of the local map.
    #[getter]
    fn map_side(&self) -> usize {
        self.core.env.spec().obs.map_side
    }

    /// Length of the state vector.
    #[getter]
    fn state_dim(&self) -> usize {
        self.core.env.spec().obs.state_dim
    }

    /// The episode's failure threshold.
    #[getter]
    fn failure_threshold(&self) -> u32 {
        self.core.threshold
    }

    /// The names of the task's goals in order.
    #[getter]
    fn goal_names(&self) -> Vec<&'static str> {
        self.core.env.scene().layout.goal_names().to_vec()
    }

    /// Starts an episode: `(map, state)`, the map `uint8` of shape
    /// `(side, side)`, the state `float32`.
    /// With `episode_seed`, the simulator's episode of that seed itself
    /// (as `cargo xtask` evaluates), instead of `seed`'s sequence.
    #[pyo3(signature = (seed = None, episode_seed = None))]
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        seed: Option<u64>,
        episode_seed: Option<u64>,
    ) -> PyResult<ObsArrays<'py>> {
        let obs = match episode_seed {
            Some(e) => self.core.reset_episode(e)?,
            None => self.core.reset(seed)?,
        };
        self.arrays(py, obs)
    }

    /// One step: `(map, state, reward, terminated, truncated, info)`.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: PyReadonlyArray1<'py, f32>,
    ) -> PyResult<(
        Bound<'py, PyArray2<u8>>,
        Bound<'py, PyArray1<f32>>,
        f32,
        bool,
        bool,
        Bound<'py, PyDict>,
    )> {
        let a = action.as_slice().map_err(|e| value_error(e.to_string()))?;
        check_action_len(a.len())?;
        if !self.core.running {
            return Err(PyRuntimeError::new_err(
                "step called after the episode ended (or before the first reset); call reset first",
            ));
        }
        let step = self.core.step(a).map_err(core_error)?;
        let info = PyDict::new(py);
        info.set_item("ik_failure", step.info.ik_failure)?;
        info.set_item("collision", step.info.collision)?;
        info.set_item("subgoal", step.info.subgoal)?;
        info.set_item("success", step.info.success)?;
        info.set_item("joint_speed_violation", step.info.joint_speed_violation)?;
        if step.done() {
            info.set_item("episode", self.core.episode_dict(py)?)?;
        }
        let (map, state) = self.arrays(py, step.obs)?;
        Ok((
            map,
            state,
            step.reward,
            step.terminated,
            step.truncated,
            info,
        ))
    }

    /// The scripted oracle's action for the current state (`float32`, 2).
    fn oracle_action<'py>(&mut self, py: Python<'py>) -> Bound<'py, PyArray1<f32>> {
        Array1::from(self.core.env.oracle_action().to_vec()).into_pyarray(py)
    }

    /// Records the steps of the next episodes, for `render_rgb`.
    fn record_trace(&mut self, on: bool) {
        self.core.env.record_trace(on);
    }

    /// The top-down image of the scene and the episode so far (`uint8`,
    /// `(height, width, 3)`; the path shows when recording).
    fn render_rgb<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let env = &self.core.env;
        let (w, h, px) = mm_env::render_episode_rgb(
            env.scene(),
            &env.scene().world,
            env.footprint(),
            env.trace(),
        );
        Array3::from_shape_vec((h as usize, w as usize, 3), px)
            .map(|a| a.into_pyarray(py))
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// The current episode's metrics so far (at its end: the paper's terms).
    fn episode_metrics<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        self.core.episode_dict(py)
    }
}

impl Simulator {
    /// `obs` as numpy arrays: the map `uint8` `(side, side)`, the state.
    fn arrays<'py>(&self, py: Python<'py>, obs: mm_core::Observation) -> PyResult<ObsArrays<'py>> {
        let side = self.map_side();
        let map = Array2::from_shape_vec((side, side), map_bytes(&obs.map).collect())
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok((
            map.into_pyarray(py),
            Array1::from(obs.state).into_pyarray(py),
        ))
    }
}

/// `n` simulators of one scene stepped together on a thread pool, with the
/// interpreter's lock released; an environment whose episode ended is reset
/// on the next step (gymnasium's `NEXT_STEP` autoreset: that step ignores
/// its action and returns the new episode's first observation, reward 0).
#[pyclass(module = "sgmm._sgmm")]
#[derive(Debug)]
struct VectorSimulator {
    cores: Vec<Core>,
    pool: rayon::ThreadPool,
    side: usize,
    dim: usize,
}

/// One environment's outcome in a vector step.
#[derive(Debug, Default)]
struct Slot {
    map: Vec<f32>,
    state: Vec<f32>,
    reward: f32,
    terminated: bool,
    truncated: bool,
    /// The step was a reset (autoreset), not a simulated step.
    reset: bool,
    info: mm_core::StepInfo,
    episode: Option<mm_core::EpisodeMetrics>,
}

#[pymethods]
impl VectorSimulator {
    #[new]
    #[pyo3(signature = (scene, num_envs, overrides = None, failure_threshold = 20, training = false, threads = 0))]
    fn new(
        scene: &str,
        num_envs: usize,
        overrides: Option<&Bound<'_, PyDict>>,
        failure_threshold: u32,
        training: bool,
        threads: usize,
    ) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(value_error("num_envs must be >= 1"));
        }
        let first = Core::new(scene, overrides, failure_threshold, training)?;
        let spec = first.env.spec();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Ok(Self {
            cores: vec![first; num_envs],
            pool,
            side: spec.obs.map_side,
            dim: spec.obs.state_dim,
        })
    }

    /// Number of environments.
    #[getter]
    fn num_envs(&self) -> usize {
        self.cores.len()
    }

    /// Cells per side of each environment's local map.
    #[getter]
    fn map_side(&self) -> usize {
        self.side
    }

    /// Length of each environment's state vector.
    #[getter]
    fn state_dim(&self) -> usize {
        self.dim
    }

    /// Resets every environment (environment `i` with `seed + i`, or each
    /// on its next episode without a seed): `(maps, states)` of shapes
    /// `(n, side, side)` and `(n, state_dim)`.
    #[pyo3(signature = (seed = None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> PyResult<BatchArrays<'py>> {
        let pool = &self.pool;
        let cores = &mut self.cores;
        let obs: Vec<PyResult<mm_core::Observation>> = py.detach(|| {
            pool.install(|| {
                cores
                    .par_iter_mut()
                    .enumerate()
                    .map(|(i, c)| c.reset(seed.map(|s| s.wrapping_add(i as u64))))
                    .collect()
            })
        });
        let n = obs.len();
        let mut maps = Vec::with_capacity(n * self.side * self.side);
        let mut states = Vec::with_capacity(n * self.dim);
        for o in obs {
            let o = o?;
            maps.extend(map_bytes(&o.map));
            states.extend_from_slice(&o.state);
        }
        self.arrays(py, maps, states)
    }

    /// Steps every environment with its row of `actions` (`float32`,
    /// `(n, 2)`): a dict of arrays `map`, `state`, `reward`, `terminated`,
    /// `truncated`, `reset` (the step was an autoreset), the step flags
    /// `ik_failure`, `collision`, `subgoal`, `success`,
    /// `joint_speed_violation`, and `ended` with the finished episodes'
    /// terms `ep_*` (valid where `ended`).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let n = self.cores.len();
        let shape = actions.shape().to_vec();
        if shape != [n, 2] {
            return Err(value_error(format!(
                "actions have shape {shape:?}, expected [{n}, 2] (one row of linear and angular velocity per environment)"
            )));
        }
        let flat: Vec<f32> = actions.as_array().iter().copied().collect();
        let pool = &self.pool;
        let cores = &mut self.cores;
        let slots: Vec<mm_core::Result<Slot>> = py.detach(|| {
            pool.install(|| {
                cores
                    .par_iter_mut()
                    .zip(flat.par_chunks(2))
                    .map(|(c, a)| vector_step(c, a))
                    .collect()
            })
        });
        let slots = slots
            .into_iter()
            .collect::<mm_core::Result<Vec<_>>>()
            .map_err(core_error)?;
        self.outcome(py, slots)
    }

    /// The oracle's actions for every environment (`float32`, `(n, 2)`).
    fn oracle_actions<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let flat: Vec<f32> = self
            .cores
            .iter_mut()
            .flat_map(|c| c.env.oracle_action())
            .collect();
        Array2::from_shape_vec((self.cores.len(), 2), flat)
            .map(|a| a.into_pyarray(py))
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }
}

/// One environment's part of a vector step (autoreset if its episode ended).
fn vector_step(c: &mut Core, action: &[f32]) -> mm_core::Result<Slot> {
    if !c.running {
        let obs = match c.reset(None) {
            Ok(o) => o,
            Err(_) => return Err(mm_core::Error::EpisodeOver),
        };
        return Ok(Slot {
            map: obs.map,
            state: obs.state,
            reset: true,
            ..Slot::default()
        });
    }
    let step = c.step(action)?;
    let episode = step.done().then(|| c.env.episode_metrics());
    Ok(Slot {
        map: step.obs.map,
        state: step.obs.state,
        reward: step.reward,
        terminated: step.terminated,
        truncated: step.truncated,
        reset: false,
        info: step.info,
        episode,
    })
}

impl VectorSimulator {
    fn arrays<'py>(
        &self,
        py: Python<'py>,
        maps: Vec<u8>,
        states: Vec<f32>,
    ) -> PyResult<BatchArrays<'py>> {
        let n = self.cores.len();
        let internal = |e: numpy::ndarray::ShapeError| PyRuntimeError::new_err(e.to_string());
        Ok((
            Array3::from_shape_vec((n, self.side, self.side), maps)
                .map_err(internal)?
                .into_pyarray(py),
            Array2::from_shape_vec((n, self.dim), states)
                .map_err(internal)?
                .into_pyarray(py),
        ))
    }

    fn outcome<'py>(&self, py: Python<'py>, slots: Vec<Slot>) -> PyResult<Bound<'py, PyDict>> {
        let n = slots.len();
        let mut maps = Vec::with_capacity(n * self.side * self.side);
        let mut states = Vec::with_capacity(n * self.dim);
        for s in &slots {
            maps.extend(map_bytes(&s.map));
            states.extend_from_slice(&s.state);
        }
        let (maps, states) = self.arrays(py, maps, states)?;
        let d = PyDict::new(py);
        d.set_item("map", maps)?;
        d.set_item("state", states)?;
        let floats = |f: &dyn Fn(&Slot) -> f32| -> Bound<'py, PyArray1<f32>> {
            Array1::from_iter(slots.iter().map(f)).into_pyarray(py)
        };
        let flags = |f: &dyn Fn(&Slot) -> bool| -> Bound<'py, PyArray1<bool>> {
            Array1::from_iter(slots.iter().map(f)).into_pyarray(py)
        };
        let ints = |f: &dyn Fn(&Slot) -> i64| -> Bound<'py, PyArray1<i64>> {
            Array1::from_iter(slots.iter().map(f)).into_pyarray(py)
        };
        d.set_item("reward", floats(&|s| s.reward))?;
        d.set_item("terminated", flags(&|s| s.terminated))?;
        d.set_item("truncated", flags(&|s| s.truncated))?;
        d.set_item("reset", flags(&|s| s.reset))?;
        d.set_item("ik_failure", flags(&|s| s.info.ik_failure))?;
        d.set_item("collision", flags(&|s| s.info.collision))?;
        d.set_item("subgoal", ints(&|s| s.info.subgoal as i64))?;
        d.set_item("success", flags(&|s| s.info.success))?;
        d.set_item(
            "joint_speed_violation",
            flags(&|s| s.info.joint_speed_violation),
        )?;
        d.set_item("ended", flags(&|s| s.episode.is_some()))?;
        let threshold = self.cores.first().map_or(20, |c| c.threshold);
        let criterion = mm_core::TcrCriterion {
            failure_threshold: threshold,
        };
        let ep = |f: &dyn Fn(&mm_core::EpisodeMetrics) -> i64| {
            ints(&|s: &Slot| s.episode.as_ref().map_or(0, f))
        };
        d.set_item("ep_ik_failures", ep(&|m| i64::from(m.ik_failures)))?;
        d.set_item("ep_base_collisions", ep(&|m| i64::from(m.base_collisions)))?;
        d.set_item("ep_steps", ep(&|m| i64::from(m.steps)))?;
        d.set_item("ep_goals_reached", ep(&|m| i64::from(m.goals_reached)))?;
        d.set_item("ep_goals", ep(&|m| i64::from(m.goals)))?;
        d.set_item(
            "ep_return",
            Array1::from_iter(
                slots
                    .iter()
                    .map(|s| s.episode.as_ref().map_or(0.0, |m| m.episode_return)),
            )
            .into_pyarray(py),
        )?;
        d.set_item(
            "ep_completed",
            flags(&|s| s.episode.is_some_and(|m| m.completed)),
        )?;
        d.set_item(
            "ep_task_completed",
            flags(&|s| s.episode.is_some_and(|m| m.task_completed(criterion))),
        )?;
        d.set_item(
            "ep_perfect",
            flags(&|s| s.episode.is_some_and(|m| m.perfect())),
        )?;
        Ok(d)
    }
}

/// A trained SAC actor from a run's `sac.safetensors`: observations in,
/// actions out (numpy), on the CPU.
#[pyclass(module = "sgmm._sgmm", unsendable)]
#[derive(Debug)]
struct SacPolicy {
    sac: mm_sac::Sac,
    spec: mm_core::ObsSpec,
}

#[pymethods]
impl SacPolicy {
    #[new]
    #[pyo3(signature = (path, seed = 0))]
    fn new(path: std::path::PathBuf, seed: u64) -> PyResult<Self> {
        let sac =
            mm_sac::Sac::from_checkpoint(&path, seed).map_err(|e| value_error(e.to_string()))?;
        let enc = &sac.config().encoder;
        let spec = mm_core::ObsSpec {
            map_side: enc.map_side,
            map_resolution: 0.1,
            state_dim: enc.state_dim,
        };
        Ok(Self { sac, spec })
    }

    /// Cells per side of the maps the actor takes.
    #[getter]
    fn map_side(&self) -> usize {
        self.spec.map_side
    }

    /// Length of the state vectors the actor takes.
    #[getter]
    fn state_dim(&self) -> usize {
        self.spec.state_dim
    }

    /// Actions `(n, action_dim)` for maps `(n, side, side)` (0/1) and
    /// states `(n, state_dim)`: `tanh` of the policy's mean, or samples
    /// with `deterministic=False`.
    #[pyo3(signature = (maps, states, deterministic = true))]
    fn act<'py>(
        &mut self,
        py: Python<'py>,
        maps: numpy::PyReadonlyArray3<'py, f32>,
        states: PyReadonlyArray2<'py, f32>,
        deterministic: bool,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let (ms, ss) = (maps.shape().to_vec(), states.shape().to_vec());
        let side = self.spec.map_side;
        let dim = self.spec.state_dim;
        if ms.len() != 3
            || ms[1] != side
            || ms[2] != side
            || ss.len() != 2
            || ss[1] != dim
            || ms[0] != ss[0]
        {
            return Err(value_error(format!(
                "the policy takes maps (n, {side}, {side}) and states (n, {dim}); got {ms:?} and {ss:?}"
            )));
        }
        let n = ms[0];
        let (maps, states) = (maps.as_array(), states.as_array());
        let (maps, states) = (
            maps.as_slice()
                .map(<[f32]>::to_vec)
                .unwrap_or_else(|| maps.iter().copied().collect()),
            states
                .as_slice()
                .map(<[f32]>::to_vec)
                .unwrap_or_else(|| states.iter().copied().collect()),
        );
        let mut batch = mm_core::ObsBatch::with_capacity(self.spec, n);
        for i in 0..n {
            batch
                .push(&mm_core::Observation {
                    map: maps[i * side * side..(i + 1) * side * side].to_vec(),
                    state: states[i * dim..(i + 1) * dim].to_vec(),
                })
                .map_err(core_error)?;
        }
        let ad = self.sac.config().action_dim;
        let mut out = vec![0.0; n * ad];
        let mode = if deterministic {
            mm_core::ActMode::Deterministic
        } else {
            mm_core::ActMode::Stochastic
        };
        let sac = &mut self.sac;
        py.detach(|| sac.act(&batch, mode, &mut out))
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))?;
        Array2::from_shape_vec((n, ad), out)
            .map(|a| a.into_pyarray(py))
            .map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }
}

/// The names and index ranges of the state vector's parts.
#[pyfunction]
fn state_layout() -> Vec<(&'static str, usize, usize)> {
    mm_env::STATE_LAYOUT
        .iter()
        .map(|(name, r)| (*name, r.start, r.end))
        .collect()
}

/// The scene names.
#[pyfunction]
fn scenes() -> Vec<&'static str> {
    SCENES.iter().map(|(n, _)| *n).collect()
}

#[pymodule]
fn _sgmm(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Simulator>()?;
    m.add_class::<VectorSimulator>()?;
    m.add_class::<SacPolicy>()?;
    m.add_function(wrap_pyfunction!(state_layout, m)?)?;
    m.add_function(wrap_pyfunction!(scenes, m)?)?;
    Ok(())
}
