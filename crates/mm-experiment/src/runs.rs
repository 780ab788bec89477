//! Runs and run plans.
//!
//! A *run* is one method for one seed on one scene (trained and evaluated,
//! or only evaluated for the scripted references), or, for transfer,
//! checkpoints trained on one scene evaluated on another. Each run has its
//! own folder, `<out>/<scene>/<method>/seed-<n>/` (transfer:
//! `<out>/transfer/<from>/<scene>/<method>/seed-<n>/`), holding:
//!
//! - `run.json`: the [`RunRecord`]: what the run is, the hash of its
//!   resolved configuration and whether it is `running` or `done`. It is
//!   written (atomically) at the start and again, as the done marker, after
//!   every other file;
//! - `config.toml`: the resolved configuration;
//! - `episodes.jsonl`: the final evaluation, one line per episode;
//! - for trained methods `curve.jsonl` (the evaluations during training,
//!   every episode's metrics), `curves.csv` (the same in long format:
//!   `step,episode,metric,value,seed,scene,method`), `metrics.jsonl` (one
//!   line of scalars per evaluation, DreamerV3's layout), `timing.csv` and
//!   the checkpoints (`sac.safetensors`, for `ours` also `rssm.safetensors`).
//!
//! A *plan* ([`Plan`], `runs.jsonl`) is the fixed, ordered list of the runs a
//! command asked for, with the configuration hash each had when planned.
//! Executing a planned run skips it when its folder is marked done with the
//! same hash, and refuses, touching nothing, when the folder was made with
//! another hash.

use std::path::{Path, PathBuf};

use mm_core::{EpisodeMetrics, TcrCriterion};
use serde::{Deserialize, Serialize};
use sha2::{Digest as _, Sha256};

use crate::train::{CurvePoint, TrainingEpisode};
use crate::{ConfigError, ResolvedConfig, Result, Selection, resolve};

/// One run: a method, a seed and the scene it is evaluated on; `from` names
/// the scene its checkpoints were trained on when that is another one
/// (transfer, paper Table 3).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSpec {
    /// The scene evaluated on (and trained on, without `from`).
    pub scene: String,
    /// `configs/methods/<method>.toml`.
    pub method: String,
    /// `configs/profiles/<profile>.toml`.
    pub profile: String,
    /// `--set` overrides, applied after the files.
    #[serde(default)]
    pub overrides: Vec<String>,
    /// The run seed.
    pub seed: u64,
    /// Transfer: the scene the checkpoints were trained on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub from: Option<String>,
    /// An evaluation variant (`method.evaluates` of its method file): the
    /// method whose checkpoints it evaluates.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evaluates: Option<String>,
}

impl RunSpec {
    /// The configuration layers of this run on `scene`: the files, the
    /// overrides, then this run's seed (one seed per run).
    fn selection_on(&self, scene: &str) -> Selection {
        let mut overrides = self.overrides.clone();
        overrides.push(format!("run.first_seed={}", self.seed));
        overrides.push("run.seeds=1".to_owned());
        Selection {
            scene: scene.to_owned(),
            method: self.method.clone(),
            profile: self.profile.clone(),
            overrides,
        }
    }

    /// Resolves and validates this run's configuration under `configs`.
    pub fn resolve(&self, configs: &Path) -> Result<ResolvedConfig> {
        resolve(configs, &self.selection_on(&self.scene))
    }

    /// The run whose checkpoints this one evaluates instead of training:
    /// for a transfer run the same method, profile, overrides and seed on
    /// the `from` scene; for an evaluation variant the method it evaluates
    /// (on the `from` scene for a transferred variant).
    pub fn source(&self) -> Option<RunSpec> {
        if self.from.is_none() && self.evaluates.is_none() {
            return None;
        }
        Some(RunSpec {
            scene: self.source_scene(),
            method: self
                .evaluates
                .clone()
                .unwrap_or_else(|| self.method.clone()),
            from: None,
            evaluates: None,
            ..self.clone()
        })
    }

    /// For an evaluation variant, its own configuration on the scene its
    /// source trained on (what [`check_evaluation_variant`] compares with
    /// the source's).
    pub fn variant_on_source_scene(&self) -> Option<RunSpec> {
        self.evaluates.as_ref().map(|_| RunSpec {
            scene: self.source_scene(),
            from: None,
            ..self.clone()
        })
    }

    /// The scene the networks this run uses are trained on.
    fn source_scene(&self) -> String {
        self.from.clone().unwrap_or_else(|| self.scene.clone())
    }

    /// The run's folder under `out`.
    pub fn dir(&self, out: &Path) -> PathBuf {
        let base = match &self.from {
            Some(from) => out.join("transfer").join(from).join(&self.scene),
            None => out.join(&self.scene),
        };
        base.join(&self.method).join(format!("seed-{}", self.seed))
    }

    /// `cross-room / ours / seed 0`, `cross-room -> home-scene / ours / seed 0`.
    pub fn label(&self) -> String {
        match &self.from {
            Some(from) => format!(
                "{from} -> {} / {} / seed {}",
                self.scene, self.method, self.seed
            ),
            None => format!("{} / {} / seed {}", self.scene, self.method, self.seed),
        }
    }
}

/// Checks that an evaluation variant's configuration (`variant`, resolved
/// on its source's scene) differs from that of the method it evaluates
/// (`source`) only in evaluation settings, `eval.*` and the planner's
/// evaluation keys, so that evaluating the source's networks is what
/// training the variant would have given. Anything else that differs is
/// an error naming the keys.
pub fn check_evaluation_variant(variant: &ResolvedConfig, source: &ResolvedConfig) -> Result<()> {
    let bad = |message: String| ConfigError::Invalid {
        source_name: format!("configs/methods/{}.toml", variant.method),
        key: "method.evaluates".into(),
        message,
    };
    if variant.config.method.kind != source.config.method.kind {
        return Err(bad(format!(
            "`{}` is a {:?} method and `{}` a {:?} one: a variant evaluates networks of its own kind",
            variant.method, variant.config.method.kind, source.method, source.config.method.kind
        )));
    }
    if source.config.method.evaluates.is_some() {
        return Err(bad(format!(
            "`{}` is itself an evaluation variant: name the method that trains",
            source.method
        )));
    }
    let flat = |r: &ResolvedConfig| -> Result<std::collections::BTreeMap<String, toml::Value>> {
        let value = toml::Value::try_from(&r.config)
            .map_err(|e| bad(format!("cannot compare configurations: {e}")))?;
        let mut out = std::collections::BTreeMap::new();
        flatten("", &value, &mut out);
        Ok(out)
    };
    let (v, s) = (flat(variant)?, flat(source)?);
    let differing: Vec<&str> = v
        .keys()
        .chain(s.keys())
        .map(String::as_str)
        // How the source's last networks were tested is its evaluation
        // setting, not its training.
        .filter(|k| !matches!(*k, "method.evaluates" | "train.last_test") && v.get(*k) != s.get(*k))
        .filter(|k| !crate::reevaluate::evaluation_setting(k))
        .collect::<std::collections::BTreeSet<_>>()
        .into_iter()
        .collect();
    if differing.is_empty() {
        Ok(())
    } else {
        Err(bad(format!(
            "`{}` evaluates `{}`'s networks, so its configuration may differ from `{}`'s only in evaluation settings (eval.*, train.last_test and the planner's {}); it also differs in {}",
            variant.method,
            source.method,
            source.method,
            crate::reevaluate::EVAL_PLANNER_KEYS.join(", "),
            differing.join(", ")
        )))
    }
}

/// `value`'s leaves under dotted keys (`planner.eval`); arrays are leaves.
fn flatten(
    prefix: &str,
    value: &toml::Value,
    out: &mut std::collections::BTreeMap<String, toml::Value>,
) {
    match value {
        toml::Value::Table(t) => {
            for (k, v) in t {
                let key = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(&key, v, out);
            }
        }
        other => {
            out.insert(prefix.to_owned(), other.clone());
        }
    }
}

/// The hash of a resolved configuration: SHA-256 of the scene and method
/// names and the configuration as TOML, first 16 hex digits. It does not
/// depend on where the config files are (the layer paths are left out), so a
/// plan made on one machine runs on another.
pub fn config_hash(resolved: &ResolvedConfig) -> String {
    let toml = toml::to_string(&resolved.config).unwrap_or_default();
    let mut h = Sha256::new();
    h.update(resolved.scene.as_bytes());
    h.update([0]);
    h.update(resolved.method.as_bytes());
    h.update([0]);
    h.update(toml.as_bytes());
    let digest = h.finalize();
    digest[..8].iter().map(|b| format!("{b:02x}")).collect()
}

/// Where a run is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RunStatus {
    /// Started and not finished (or interrupted).
    Running,
    /// Every file written.
    Done,
}

/// `run.json`: what a run is and where it is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunRecord {
    /// The run.
    pub run: RunSpec,
    /// [`config_hash`] of its resolved configuration.
    pub config_hash: String,
    /// Running or done.
    pub status: RunStatus,
    /// The failure threshold of its TCR criterion (`eval.failure_threshold`).
    pub failure_threshold: u32,
    /// The git revision of the code that ran it, when known.
    #[serde(default)]
    pub git_rev: Option<String>,
    /// Wall time of the whole run, seconds (when done); for a resumed run,
    /// with the interrupted invocations' time up to the checkpoint it
    /// resumed from.
    #[serde(default)]
    pub wall_s: Option<f64>,
    /// CPU time of the whole run, seconds (user and system, every thread
    /// of its process; when done), with the interrupted invocations' as
    /// `wall_s`; absent where it is unknown (a platform without the clock,
    /// a run resumed from a file that kept none, a run before 2026-12-24).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu_s: Option<f64>,
    /// With `train.select = "best"`: the environment steps of the
    /// checkpoint selected as the run's result.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selected_env_steps: Option<u64>,
}

/// Writes `bytes` to `path` atomically: a temporary file beside it, then a
/// rename, so a reader (or a resumed run) sees the old file or the new one,
/// never half of one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let io = |source| ConfigError::Read {
        path: path.to_owned(),
        source,
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

/// The file that marks a run folder as taken by a running process.
pub const LOCK_FILE: &str = "run.lock";

/// A lock not refreshed for this long is stale: its process is gone (a
/// held lock is touched every [`LOCK_HEARTBEAT`]).
pub const LOCK_STALE: std::time::Duration = std::time::Duration::from_secs(300);
/// How often a held lock is touched.
const LOCK_HEARTBEAT: std::time::Duration = std::time::Duration::from_secs(30);

/// A run folder held by this process (`run.lock`: its pid and host): two
/// processes on one folder would interleave their checkpoints and records.
/// While held, a thread touches the file every 30 s; it is removed when the
/// lock is dropped, also on a panic. A lock left by a killed process is
/// taken over when that process is provably gone (same host, no such pid)
/// or the file has not been touched for [`LOCK_STALE`] (another machine,
/// a new container); a live one is refused with a message naming the file.
#[derive(Debug)]
pub(crate) struct RunLock {
    path: PathBuf,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    heartbeat: Option<std::thread::JoinHandle<()>>,
}

/// This machine's host name, for a lock's owner.
fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|h| h.trim().to_owned())
        .filter(|h| !h.is_empty())
        .unwrap_or_else(|| "unknown".to_owned())
}

/// Whether process `pid` runs on this machine (where `/proc` says so;
/// elsewhere assumed alive, so a lock is never taken from a live run).
fn process_alive(pid: u32) -> bool {
    let proc = Path::new("/proc");
    !proc.is_dir() || proc.join(pid.to_string()).exists()
}

impl RunLock {
    /// Takes `dir`'s lock, creating the folder if needed.
    pub(crate) fn acquire(dir: &Path) -> Result<Self> {
        let path = dir.join(LOCK_FILE);
        let refuse = |message: String| ConfigError::Run {
            dir: dir.to_owned(),
            message,
        };
        std::fs::create_dir_all(dir)
            .map_err(|e| refuse(format!("cannot create the run folder: {e}")))?;
        let host = host_name();
        let me = format!("{} {host}\n", std::process::id());
        for _ in 0..2 {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    use std::io::Write as _;
                    f.write_all(me.as_bytes())
                        .map_err(|e| refuse(format!("cannot write {LOCK_FILE}: {e}")))?;
                    return Ok(Self::held(path));
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let text = std::fs::read_to_string(&path).unwrap_or_default();
                    let mut words = text.split_whitespace();
                    let owner = words.next().and_then(|w| w.parse::<u32>().ok());
                    let owner_host = words.next().unwrap_or_default().to_owned();
                    let idle = std::fs::metadata(&path)
                        .and_then(|m| m.modified())
                        .ok()
                        .and_then(|t| t.elapsed().ok())
                        .unwrap_or_default();
                    let gone = owner.is_some_and(|pid| owner_host == host && !process_alive(pid));
                    if gone || idle >= LOCK_STALE {
                        tracing::warn!(lock = %path.display(), owner = %text.trim(), idle_s = idle.as_secs(), "taking over the lock of a process that is gone");
                        std::fs::remove_file(&path).map_err(|e| {
                            refuse(format!("cannot remove the stale {LOCK_FILE}: {e}"))
                        })?;
                        continue;
                    }
                    let who = match owner {
                        Some(pid) => format!("pid {pid} on {owner_host}"),
                        None => format!("`{}`", text.trim()),
                    };
                    return Err(refuse(format!(
                        "another process ({who}) is running this run: {} was touched {} s ago; wait for it to end (a lock untouched for {} s is taken over), or delete the file if no process runs this run",
                        path.display(),
                        idle.as_secs(),
                        LOCK_STALE.as_secs()
                    )));
                }
                Err(e) => return Err(refuse(format!("cannot create {LOCK_FILE}: {e}"))),
            }
        }
        Err(refuse(format!(
            "{} came back while it was being taken over: another process is starting this run",
            path.display()
        )))
    }

    /// The lock at `path`, just created, with its heartbeat running.
    fn held(path: PathBuf) -> Self {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (flag, file) = (stop.clone(), path.clone());
        let heartbeat = std::thread::Builder::new()
            .name("run-lock".into())
            .spawn(move || {
                // Woken early (unparked) by the drop that stops it.
                loop {
                    std::thread::park_timeout(LOCK_HEARTBEAT);
                    if flag.load(std::sync::atomic::Ordering::Acquire) {
                        break;
                    }
                    if let Ok(f) = std::fs::OpenOptions::new().write(true).open(&file) {
                        let _ = f.set_modified(std::time::SystemTime::now());
                    }
                }
            })
            .ok();
        Self {
            path,
            stop,
            heartbeat,
        }
    }
}

impl Drop for RunLock {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Release);
        if let Some(h) = self.heartbeat.take() {
            h.thread().unpark();
            let _ = h.join();
        }
        let _ = std::fs::remove_file(&self.path);
    }
}

/// A running run's progress, `<run folder>/progress.json`: written by the
/// process executing the run (at most about once a second), read by
/// whoever watches it (`experiment --jobs N` draws a bar per child from
/// it; on a cluster, `cat` it). Not written for a run that is skipped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunProgress {
    /// Units done so far (environment steps, or evaluation episodes for a
    /// run that only evaluates).
    pub position: u64,
    /// Units in the whole run.
    pub total: u64,
    /// What the units are ("steps" or "episodes").
    pub unit: String,
    /// A short status line (episodes so far, the latest TCR).
    pub message: String,
}

/// The name of the progress file in a run folder.
pub const PROGRESS_FILE: &str = "progress.json";

/// Writes `progress` to `dir`'s progress file, atomically.
pub fn write_progress(dir: &Path, progress: &RunProgress) -> Result<()> {
    let bytes = serde_json::to_vec(progress).map_err(|e| ConfigError::Run {
        dir: dir.to_owned(),
        message: format!("cannot encode the progress: {e}"),
    })?;
    write_atomic(&dir.join(PROGRESS_FILE), &bytes)
}

/// Reads `dir`'s progress file: `None` when there is none yet or it does
/// not parse (a watcher then shows nothing new; the run is not affected).
pub fn read_progress(dir: &Path) -> Option<RunProgress> {
    let text = std::fs::read_to_string(dir.join(PROGRESS_FILE)).ok()?;
    serde_json::from_str(&text).ok()
}

/// What a run folder holds, before a planned run executes in it.
#[derive(Debug, Clone, PartialEq)]
pub enum RunState {
    /// No `run.json`: the run has not started (any other file is stale).
    Fresh,
    /// Started with the same configuration and not finished.
    Interrupted(RunRecord),
    /// Finished with the same configuration.
    Done(RunRecord),
}

/// Reads the `run.json` of `dir`, if there is one; a file that is not a
/// run record is an error naming it.
pub fn read_record(dir: &Path) -> Result<Option<RunRecord>> {
    let path = dir.join("run.json");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(source) => return Err(ConfigError::Read { path, source }),
    };
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| ConfigError::Run {
            dir: path,
            message: format!(
                "not a run record ({e}); the folder is left as it is: remove it to run again"
            ),
        })
}

/// The state of run folder `dir` for a run whose configuration hashes to
/// `hash`; a folder made with another configuration is an error (nothing is
/// touched).
pub fn run_state(dir: &Path, hash: &str) -> Result<RunState> {
    match read_record(dir)? {
        None => Ok(RunState::Fresh),
        Some(r) if r.config_hash != hash => Err(ConfigError::Run {
            dir: dir.to_owned(),
            message: format!(
                "made with config hash {} but the plan's is {hash} (a config file or override changed since): move the folder away or choose another --out; nothing was touched",
                r.config_hash
            ),
        }),
        Some(r) if r.status == RunStatus::Done => Ok(RunState::Done(r)),
        Some(r) => Ok(RunState::Interrupted(r)),
    }
}

/// One line of `episodes.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct EpisodeLine {
    seed: u64,
    episode: usize,
    #[serde(flatten)]
    metrics: EpisodeMetrics,
    perfect: bool,
}

/// One line of `curve.jsonl`: an evaluation during training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct CurveLine {
    env_steps: u64,
    episodes: u64,
    metrics: Vec<EpisodeMetrics>,
    /// The learner's update statistics since the previous point.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    training: Vec<(String, f64)>,
}

/// The episodes of one evaluation as `episodes.jsonl` text.
pub(crate) fn episodes_jsonl(seed: u64, episodes: &[EpisodeMetrics]) -> String {
    to_jsonl(episodes.iter().enumerate().map(|(e, m)| EpisodeLine {
        seed,
        episode: e,
        metrics: *m,
        perfect: m.perfect(),
    }))
}

/// One JSON object per line (the run files' format; the lines are plain
/// data, which always serialises).
pub(crate) fn to_jsonl<T: Serialize>(lines: impl IntoIterator<Item = T>) -> String {
    let mut out = String::new();
    for line in lines {
        out.push_str(&serde_json::to_string(&line).unwrap_or_default());
        out.push('\n');
    }
    out
}

fn read_jsonl<T: serde::de::DeserializeOwned>(path: &Path) -> Result<Vec<T>> {
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: path.to_owned(),
        source,
    })?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l).map_err(|e| ConfigError::Run {
                dir: path.to_owned(),
                message: format!("line {}: {e}", i + 1),
            })
        })
        .collect()
}

/// A finished run read back from its folder.
#[derive(Debug, Clone, PartialEq)]
pub struct FinishedRun {
    /// Its folder.
    pub dir: PathBuf,
    /// Its `run.json`.
    pub record: RunRecord,
    /// The final evaluation's episodes.
    pub episodes: Vec<EpisodeMetrics>,
    /// The evaluations during training (empty for evaluated-only runs).
    pub curve: Vec<CurvePoint>,
}

impl FinishedRun {
    /// The TCR criterion the run was evaluated with.
    pub fn criterion(&self) -> TcrCriterion {
        TcrCriterion {
            failure_threshold: self.record.failure_threshold,
        }
    }
}

/// Reads the finished run in `dir`; a run not marked done, or a missing or
/// malformed file, is an error naming it.
pub fn load_run(dir: &Path) -> Result<FinishedRun> {
    let Some(record) = read_record(dir)? else {
        return Err(ConfigError::Run {
            dir: dir.to_owned(),
            message: "no run.json: not a run folder".into(),
        });
    };
    if record.status != RunStatus::Done {
        return Err(ConfigError::Run {
            dir: dir.to_owned(),
            message: "the run has not finished (run.json says running)".into(),
        });
    }
    let episodes: Vec<EpisodeLine> = read_jsonl(&dir.join("episodes.jsonl"))?;
    let curve_path = dir.join("curve.jsonl");
    let curve: Vec<CurveLine> = if curve_path.exists() {
        read_jsonl(&curve_path)?
    } else {
        Vec::new()
    };
    Ok(FinishedRun {
        dir: dir.to_owned(),
        record,
        episodes: episodes.into_iter().map(|l| l.metrics).collect(),
        curve: curve
            .into_iter()
            .map(|c| CurvePoint {
                env_steps: c.env_steps,
                episodes: c.episodes,
                metrics: c.metrics,
                training: c.training,
            })
            .collect(),
    })
}

/// Every finished run under `root` (any depth), in path order; folders whose
/// run is still `running` are counted, not read.
pub fn find_runs(root: &Path) -> Result<(Vec<FinishedRun>, usize)> {
    let mut done = Vec::new();
    let mut unfinished = 0;
    let mut stack = vec![root.to_owned()];
    let mut dirs = Vec::new();
    while let Some(dir) = stack.pop() {
        let entries = std::fs::read_dir(&dir).map_err(|source| ConfigError::Read {
            path: dir.clone(),
            source,
        })?;
        for entry in entries {
            let entry = entry.map_err(|source| ConfigError::Read {
                path: dir.clone(),
                source,
            })?;
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.file_name().is_some_and(|n| n == "run.json") {
                dirs.push(dir.clone());
            }
        }
    }
    dirs.sort();
    for dir in dirs {
        match read_record(&dir)? {
            Some(r) if r.status == RunStatus::Done => done.push(load_run(&dir)?),
            _ => unfinished += 1,
        }
    }
    Ok((done, unfinished))
}

/// The files of a finished run other than `run.json` and the checkpoints.
pub(crate) struct RunFiles<'a> {
    pub resolved: &'a ResolvedConfig,
    pub seed: u64,
    pub episodes: &'a [EpisodeMetrics],
    pub curve: &'a [CurvePoint],
    pub training_episodes: &'a [TrainingEpisode],
    pub timing_csv: Option<String>,
}

/// One line of `training-episodes.jsonl`.
#[derive(Serialize)]
struct TrainingLine<'a> {
    env_steps: u64,
    env: usize,
    #[serde(flatten)]
    metrics: &'a EpisodeMetrics,
}

/// Writes a finished run's files into `dir`, then `record` (status done) as
/// the last file.
pub(crate) fn write_finished(dir: &Path, files: &RunFiles<'_>, record: &RunRecord) -> Result<()> {
    let criterion = TcrCriterion {
        failure_threshold: record.failure_threshold,
    };
    write_atomic(
        &dir.join("config.toml"),
        files.resolved.to_toml().as_bytes(),
    )?;
    write_atomic(
        &dir.join("episodes.jsonl"),
        episodes_jsonl(files.seed, files.episodes).as_bytes(),
    )?;
    if !files.curve.is_empty() {
        let mut jsonl = String::new();
        let mut scalars = String::new();
        for p in files.curve {
            let line = CurveLine {
                env_steps: p.env_steps,
                episodes: p.episodes,
                metrics: p.metrics.clone(),
                training: p.training.clone(),
            };
            jsonl.push_str(&serde_json::to_string(&line).unwrap_or_default());
            jsonl.push('\n');
            let mut m = serde_json::Map::new();
            m.insert("step".into(), p.env_steps.into());
            m.insert("episode".into(), p.episodes.into());
            for (name, value) in crate::curve_metrics(&p.metrics, criterion) {
                m.insert(format!("eval/{name}"), value.into());
            }
            for (name, value) in &p.training {
                m.insert(format!("train/{name}"), (*value).into());
            }
            scalars.push_str(&serde_json::Value::Object(m).to_string());
            scalars.push('\n');
        }
        write_atomic(&dir.join("curve.jsonl"), jsonl.as_bytes())?;
        write_atomic(&dir.join("metrics.jsonl"), scalars.as_bytes())?;
        let run = &record.run;
        write_atomic(
            &dir.join("curves.csv"),
            curves_csv(files.curve, criterion, run.seed, &run.scene, &run.method).as_bytes(),
        )?;
    }
    if !files.training_episodes.is_empty() {
        let jsonl = to_jsonl(files.training_episodes.iter().map(|e| TrainingLine {
            env_steps: e.env_steps,
            env: e.env,
            metrics: &e.metrics,
        }));
        write_atomic(&dir.join("training-episodes.jsonl"), jsonl.as_bytes())?;
    }
    if let Some(t) = &files.timing_csv {
        write_atomic(&dir.join("timing.csv"), t.as_bytes())?;
    }
    write_record(dir, record)
}

/// Writes `record` as `<dir>/run.json` (atomically).
pub(crate) fn write_record(dir: &Path, record: &RunRecord) -> Result<()> {
    let text = serde_json::to_string_pretty(record).unwrap_or_default();
    write_atomic(&dir.join("run.json"), text.as_bytes())
}

/// The header of every `curves.csv`.
pub const CURVES_HEADER: &str = "step,episode,metric,value,seed,scene,method\n";

/// A learning curve in long format, with its header: per point the
/// evaluation's metrics, then the training clocks where the run kept them
/// (`training_wall_s`, `training_cpu_s`: seconds of training, not counting
/// the curve's evaluations, when the point was taken).
pub fn curves_csv(
    curve: &[CurvePoint],
    criterion: TcrCriterion,
    seed: u64,
    scene: &str,
    method: &str,
) -> String {
    let mut csv = String::from(CURVES_HEADER);
    for p in curve {
        let metrics = crate::curve_metrics(&p.metrics, criterion).into_iter();
        let times = crate::clock::CLOCKS
            .iter()
            .filter_map(|&c| Some((c, p.stat(c)?)));
        for (metric, value) in metrics.chain(times) {
            csv.push_str(&format!(
                "{},{},{metric},{value},{seed},{scene},{method}\n",
                p.env_steps, p.episodes
            ));
        }
    }
    csv
}

/// One line of `runs.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannedRun {
    /// Position in the plan (0-based; the array index of a cluster job).
    pub index: usize,
    /// The config root the run resolves against.
    pub configs: PathBuf,
    /// The output root its folder is under.
    pub out: PathBuf,
    /// [`config_hash`] when planned.
    pub config_hash: String,
    /// The run.
    pub run: RunSpec,
}

impl PlannedRun {
    /// The run's folder.
    pub fn dir(&self) -> PathBuf {
        self.run.dir(&self.out)
    }

    /// Whether the run's folder is marked done with the planned
    /// configuration (nothing to execute; an unreadable folder is not done,
    /// so executing it reports why).
    pub fn is_done(&self) -> bool {
        matches!(
            run_state(&self.dir(), &self.config_hash),
            Ok(RunState::Done(_))
        )
    }

    /// Resolves the run again and checks that its configuration still has
    /// the planned hash (the config files may have changed since).
    pub fn resolve_checked(&self) -> Result<ResolvedConfig> {
        let r = self.run.resolve(&self.configs)?;
        let hash = config_hash(&r);
        if hash != self.config_hash {
            return Err(ConfigError::Run {
                dir: self.dir(),
                message: format!(
                    "planned with config hash {} but {} now resolves to {hash} (a config file changed since the plan was made): make the plan again",
                    self.config_hash,
                    self.run.label()
                ),
            });
        }
        Ok(r)
    }
}

/// A run plan: the fixed, ordered list of runs of one command.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The runs, `runs[i].index == i`.
    pub runs: Vec<PlannedRun>,
}

impl Plan {
    /// Plans `runs` (resolving each, so a bad name or key fails before any
    /// work) under `configs` and `out` (made absolute, so the plan runs from
    /// any working directory).
    pub fn new(configs: &Path, out: &Path, runs: Vec<RunSpec>) -> Result<Self> {
        let configs = absolute(configs)?;
        let out = absolute(out)?;
        let runs = runs
            .into_iter()
            .enumerate()
            .map(|(index, run)| {
                let r = run.resolve(&configs)?;
                Ok(PlannedRun {
                    index,
                    configs: configs.clone(),
                    out: out.clone(),
                    config_hash: config_hash(&r),
                    run,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { runs })
    }

    /// The order a plan executes in when its runs go in parallel: the
    /// training runs, then the runs that read their checkpoints (transfer
    /// runs and evaluation variants; indices into `runs`, in plan order).
    pub fn waves(&self) -> Vec<Vec<usize>> {
        let (train, transfer): (Vec<usize>, Vec<usize>) =
            (0..self.runs.len()).partition(|&i| self.runs[i].run.source().is_none());
        [train, transfer]
            .into_iter()
            .filter(|w| !w.is_empty())
            .collect()
    }

    /// The planned run at `index`, or an error naming the plan's size.
    pub fn get(&self, index: usize, path: &Path) -> Result<&PlannedRun> {
        self.runs.get(index).ok_or_else(|| ConfigError::Plan {
            path: path.to_owned(),
            message: format!(
                "index {index} is outside the plan (it has {} runs, indices 0 to {})",
                self.runs.len(),
                self.runs.len().saturating_sub(1)
            ),
        })
    }

    /// The plan as `runs.jsonl` text.
    pub fn to_jsonl(&self) -> String {
        to_jsonl(&self.runs)
    }

    /// Writes the plan to `path` (atomically).
    pub fn write(&self, path: &Path) -> Result<()> {
        write_atomic(path, self.to_jsonl().as_bytes())
    }

    /// Reads a plan written by [`Plan::write`]; a malformed line or indices
    /// out of order are errors naming the file and line.
    pub fn read(path: &Path) -> Result<Self> {
        let runs: Vec<PlannedRun> = read_jsonl(path).map_err(|e| match e {
            ConfigError::Run { message, .. } => ConfigError::Plan {
                path: path.to_owned(),
                message,
            },
            other => other,
        })?;
        if let Some((i, r)) = runs.iter().enumerate().find(|(i, r)| r.index != *i) {
            return Err(ConfigError::Plan {
                path: path.to_owned(),
                message: format!("line {} has index {}, expected {i}", i + 1, r.index),
            });
        }
        if runs.is_empty() {
            return Err(ConfigError::Plan {
                path: path.to_owned(),
                message: "the plan has no runs".into(),
            });
        }
        Ok(Self { runs })
    }
}

fn absolute(path: &Path) -> Result<PathBuf> {
    std::path::absolute(path).map_err(|source| ConfigError::Read {
        path: path.to_owned(),
        source,
    })
}

/// The cluster array index of this process, if a scheduler set one:
/// `SLURM_ARRAY_TASK_ID` (SLURM job arrays) or `JOB_COMPLETION_INDEX`
/// (Kubernetes Indexed Jobs). A value that is not a number is an error.
pub fn scheduler_index() -> Result<Option<usize>> {
    for var in ["SLURM_ARRAY_TASK_ID", "JOB_COMPLETION_INDEX"] {
        if let Ok(v) = std::env::var(var) {
            return v
                .trim()
                .parse()
                .map(Some)
                .map_err(|_| ConfigError::Override {
                    text: format!("{var}={v}"),
                    message: "not a run index (a non-negative integer)".into(),
                });
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn configs() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs")
    }

    #[test]
    fn progress_round_trips_and_a_broken_file_reads_as_none() {
        let dir = tempfile::tempdir().expect("tempdir");
        assert_eq!(read_progress(dir.path()), None);
        let p = RunProgress {
            position: 1_250,
            total: 250_000,
            unit: "steps".into(),
            message: "12 episodes, latest TCR -".into(),
        };
        write_progress(dir.path(), &p).expect("write");
        assert_eq!(read_progress(dir.path()), Some(p));
        std::fs::write(dir.path().join(PROGRESS_FILE), "{\"position\": 3").expect("write");
        assert_eq!(read_progress(dir.path()), None);
    }

    fn spec(method: &str, seed: u64) -> RunSpec {
        RunSpec {
            scene: "cross-room".into(),
            method: method.into(),
            profile: "smoke".into(),
            overrides: vec![],
            seed,
            from: None,
            evaluates: None,
        }
    }

    #[test]
    fn folders_and_labels() {
        let s = spec("ours", 2);
        assert_eq!(s.dir(Path::new("r")), Path::new("r/cross-room/ours/seed-2"));
        let t = RunSpec {
            scene: "home-scene".into(),
            from: Some("cross-room".into()),
            ..s.clone()
        };
        assert_eq!(
            t.dir(Path::new("r")),
            Path::new("r/transfer/cross-room/home-scene/ours/seed-2")
        );
        assert_eq!(t.label(), "cross-room -> home-scene / ours / seed 2");
        assert_eq!(t.source(), Some(s));
    }

    #[test]
    fn an_evaluation_variant_reads_its_methods_run_and_may_differ_only_in_evaluation() {
        let v = RunSpec {
            evaluates: Some("ours".into()),
            ..spec("ours-no-mpfp-eval", 1)
        };
        assert_eq!(v.source(), Some(spec("ours", 1)));
        assert_eq!(
            v.dir(Path::new("r")),
            Path::new("r/cross-room/ours-no-mpfp-eval/seed-1")
        );
        let t = RunSpec {
            scene: "home-scene".into(),
            from: Some("cross-room".into()),
            ..v.clone()
        };
        assert_eq!(t.source(), Some(spec("ours", 1)));
        assert_eq!(t.variant_on_source_scene(), Some(v.clone()));
        let resolve = |s: &RunSpec| s.resolve(&configs()).expect("resolve");
        let ours = resolve(&spec("ours", 1));
        check_evaluation_variant(&resolve(&v), &ours).expect("differs in planner.eval only");
        let mut planned_fewer = v.clone();
        planned_fewer.overrides.push("planner.candidates=8".into());
        planned_fewer.overrides.push("eval.episodes=7".into());
        check_evaluation_variant(&resolve(&planned_fewer), &ours).expect("evaluation settings");
        let mut trained_otherwise = v.clone();
        trained_otherwise.overrides.push("rssm.lr=0.001".into());
        trained_otherwise.overrides.push("sac.batch_size=16".into());
        let err = check_evaluation_variant(&resolve(&trained_otherwise), &ours)
            .expect_err("training differs")
            .to_string();
        assert!(err.contains("rssm.lr, sac.batch_size"), "{err}");
        let err = check_evaluation_variant(&resolve(&v), &resolve(&spec("n2m2", 1)))
            .expect_err("another kind")
            .to_string();
        assert!(err.contains("of its own kind"), "{err}");
    }

    #[test]
    fn the_hash_follows_the_config_not_the_files_location() {
        let a = spec("n2m2", 0).resolve(&configs()).expect("resolve");
        let dir = tempfile::tempdir().expect("tempdir");
        for kind in ["scenes", "methods", "profiles"] {
            std::fs::create_dir_all(dir.path().join(kind)).expect("mkdir");
            for e in std::fs::read_dir(configs().join(kind)).expect("ls") {
                let p = e.expect("entry").path();
                std::fs::copy(&p, dir.path().join(kind).join(p.file_name().expect("name")))
                    .expect("copy");
            }
        }
        let b = spec("n2m2", 0).resolve(dir.path()).expect("resolve copy");
        assert_eq!(config_hash(&a), config_hash(&b));
        assert_eq!(config_hash(&a).len(), 16);
        let other_seed = spec("n2m2", 1).resolve(&configs()).expect("resolve");
        assert_ne!(config_hash(&a), config_hash(&other_seed));
        let mut changed = spec("n2m2", 0);
        changed.overrides.push("sac.batch_size=16".into());
        let c = changed.resolve(&configs()).expect("resolve");
        assert_ne!(config_hash(&a), config_hash(&c));
    }

    #[test]
    fn transfers_run_after_the_training_runs_and_fresh_runs_are_not_done() {
        let dir = tempfile::tempdir().expect("tempdir");
        let transfer = RunSpec {
            scene: "home-scene".into(),
            from: Some("cross-room".into()),
            ..spec("n2m2", 0)
        };
        let plan = Plan::new(
            &configs(),
            dir.path(),
            vec![
                transfer.clone(),
                spec("n2m2", 0),
                transfer,
                spec("oracle", 1),
            ],
        )
        .expect("plan");
        assert_eq!(plan.waves(), vec![vec![1, 3], vec![0, 2]]);
        assert!(plan.runs.iter().all(|p| !p.is_done()));
        let only_training =
            Plan::new(&configs(), dir.path(), vec![spec("oracle", 0)]).expect("plan");
        assert_eq!(only_training.waves(), vec![vec![0]]);
    }

    #[test]
    fn plans_round_trip_and_bad_plans_are_named() {
        let dir = tempfile::tempdir().expect("tempdir");
        let plan = Plan::new(
            &configs(),
            dir.path(),
            vec![spec("oracle", 0), spec("random", 1)],
        )
        .expect("plan");
        let path = dir.path().join("plans/p.jsonl");
        plan.write(&path).expect("write");
        assert_eq!(Plan::read(&path).expect("read"), plan);
        let err = plan.get(2, &path).expect_err("outside").to_string();
        assert!(
            err.contains("index 2 is outside the plan (it has 2 runs"),
            "{err}"
        );

        let text = plan.to_jsonl();
        let swapped: Vec<&str> = text.lines().rev().collect();
        std::fs::write(&path, swapped.join("\n")).expect("write");
        let err = Plan::read(&path).expect_err("order").to_string();
        assert!(err.contains("line 1 has index 1, expected 0"), "{err}");
        std::fs::write(&path, "{\"index\": 0}\n").expect("write");
        let err = Plan::read(&path).expect_err("malformed").to_string();
        assert!(err.contains("p.jsonl: line 1: missing field"), "{err}");
        std::fs::write(&path, "").expect("write");
        assert!(Plan::read(&path).is_err());
        // Unknown names fail when planning, before any run.
        assert!(Plan::new(&configs(), dir.path(), vec![spec("nope", 0)]).is_err());
    }

    #[test]
    fn a_run_folder_is_held_by_one_process_and_a_dead_ones_lock_is_taken_over() {
        let dir = tempfile::tempdir().expect("tempdir");
        let run = dir.path().join("cross-room/n2m2/seed-0");
        let lock = RunLock::acquire(&run).expect("first");
        let path = run.join(LOCK_FILE);
        let err = RunLock::acquire(&run).expect_err("held").to_string();
        assert!(
            err.contains(&format!("pid {}", std::process::id()))
                && err.contains("is running this run")
                && err.contains(LOCK_FILE),
            "{err}"
        );
        drop(lock);
        assert!(!path.exists(), "released when dropped");
        // A killed process's lock: no such pid on this host.
        std::fs::write(&path, format!("4294967295 {}\n", host_name())).expect("write");
        let taken = RunLock::acquire(&run).expect("stale lock taken over");
        let text = std::fs::read_to_string(&path).expect("read");
        assert!(text.starts_with(&std::process::id().to_string()), "{text}");
        drop(taken);
        // Another machine's process cannot be checked: refused while its
        // lock is fresh, taken over once it is stale.
        std::fs::write(&path, "4294967295 some-other-node\n").expect("write");
        let err = RunLock::acquire(&run).expect_err("other host").to_string();
        assert!(err.contains("pid 4294967295 on some-other-node"), "{err}");
        let old = std::time::SystemTime::now() - LOCK_STALE - std::time::Duration::from_secs(1);
        let f = std::fs::OpenOptions::new()
            .write(true)
            .open(&path)
            .expect("open");
        f.set_modified(old).expect("age the lock");
        drop(RunLock::acquire(&run).expect("stale lock of another host taken over"));
        std::fs::write(&path, "garbage").expect("write");
        let err = RunLock::acquire(&run).expect_err("unreadable").to_string();
        assert!(
            err.contains("`garbage`") && err.contains("delete the file"),
            "{err}"
        );
    }

    #[test]
    fn run_state_refuses_another_hash_and_a_corrupted_record() {
        let dir = tempfile::tempdir().expect("tempdir");
        assert_eq!(
            run_state(dir.path(), "abc").expect("fresh"),
            RunState::Fresh
        );
        let mut record = RunRecord {
            run: spec("oracle", 0),
            config_hash: "abc".into(),
            status: RunStatus::Running,
            failure_threshold: 20,
            git_rev: None,
            wall_s: None,
            cpu_s: None,
            selected_env_steps: None,
        };
        write_record(dir.path(), &record).expect("write");
        assert!(matches!(
            run_state(dir.path(), "abc").expect("state"),
            RunState::Interrupted(_)
        ));
        record.status = RunStatus::Done;
        write_record(dir.path(), &record).expect("write");
        assert!(matches!(
            run_state(dir.path(), "abc").expect("state"),
            RunState::Done(_)
        ));
        let err = run_state(dir.path(), "def")
            .expect_err("mismatch")
            .to_string();
        assert!(
            err.contains("made with config hash abc but the plan's is def"),
            "{err}"
        );
        // A done record without its files is not a finished run.
        assert!(load_run(dir.path()).is_err());
        std::fs::write(dir.path().join("run.json"), "{ not json").expect("write");
        let err = run_state(dir.path(), "abc")
            .expect_err("corrupt")
            .to_string();
        assert!(err.contains("run.json: not a run record"), "{err}");
        // No temporary file is left by the atomic writes.
        assert!(!dir.path().join("run.json.tmp").exists());
    }
}
