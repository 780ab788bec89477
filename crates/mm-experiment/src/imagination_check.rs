//! The world model's imagination check (`cargo xtask verify
//! rssm-imagination`): the world model, trained on recorded simulator
//! episodes with AES or uniform windows, imagines 8 steps open loop (given
//! the true actions) on held-out episodes better than copying the last
//! observed map and state. [`rssm_imagination`] records, trains and scores
//! and returns one [`ConfigReport`] per configuration; the caller shows
//! progress through [`Progress`] and decides what a failure means.

use std::path::Path;
use std::time::Instant;

use mm_core::{Env as _, Episode, ObsBatch};
use mm_env::MmEnv;

use crate::{Selection, resolve};
use mm_replay::aes::AesConfig;
use mm_replay::{Store, StoreConfig, WindowConfig};
use mm_rssm::{Actions, Belief, ImaginationMode, RssmConfig, WorldModel};
use rand::SeedableRng as _;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

/// Training episodes per scene by default (seeds 1000..), held-out ones
/// (2000..).
pub const TRAIN_EPISODES: u64 = 768;
/// Held-out episodes per scene by default.
pub const TEST_EPISODES: u64 = 6;
/// World-model training steps per scene and window kind by default (the
/// default profile's run takes about 5,000: 250,000 environment steps at
/// `rssm.updates_per_step` 0.02).
pub const TRAIN_STEPS: u64 = 4_800;
/// The profile whose world model the check trains by default.
pub const PROFILE: &str = "default";
/// Imagined rollouts per start by default. A rollout draws its latents
/// from the prior, so one rollout is one sample of the model's prediction;
/// the mean over rollouts is the predictive distribution the cross-entropy
/// and the thresholded accuracy score (docs/PAPER-READINGS.md).
pub const SAMPLES: usize = 8;
const SCENES: [&str; 2] = ["cross-room", "dynamic-scene"];
const WINDOWS: [&str; 2] = ["aes", "uniform"];

/// The check's budget and which of its four configurations to run.
#[derive(Debug, Clone)]
pub struct Budget {
    /// World-model training steps per configuration.
    pub steps: u64,
    /// Recorded training episodes per scene.
    pub episodes: u64,
    /// Recorded held-out episodes per scene (scored, and as many training
    /// episodes scored beside them).
    pub test_episodes: u64,
    /// Scenes (default: cross-room and dynamic-scene).
    pub scenes: Vec<String>,
    /// Window kinds, `aes` and/or `uniform` (default: both).
    pub windows: Vec<String>,
    /// Imagined rollouts per start; their mean is the prediction.
    pub samples: usize,
    /// The profile whose world model is trained (`configs/profiles/`):
    /// its `[rssm]` sizes, map decoder, loss weights, learning rate,
    /// windows per batch, window length and training engine, and `ours`'s
    /// `[aes]` settings for the AES windows.
    pub profile: String,
    /// `section.key=value` overrides on top of the profile (as
    /// `experiment --set` takes them), for example `rssm.state_scale=50`.
    pub overrides: Vec<String>,
}

impl Budget {
    /// Fills the defaults and refuses unknown window kinds and an empty
    /// budget (an unknown scene is refused when its config is resolved).
    pub fn resolved(mut self) -> Result<Self, String> {
        if self.scenes.is_empty() {
            self.scenes = SCENES.map(str::to_owned).to_vec();
        }
        if self.windows.is_empty() {
            self.windows = WINDOWS.map(str::to_owned).to_vec();
        }
        if let Some(w) = self.windows.iter().find(|w| !WINDOWS.contains(&w.as_str())) {
            return Err(format!("unknown window kind `{w}` (known: aes, uniform)"));
        }
        if self.samples == 0 {
            return Err(
                "the world-model check needs at least one imagined rollout per start".into(),
            );
        }
        if self.steps == 0 || self.episodes == 0 || self.test_episodes == 0 {
            return Err(
                "the world-model check needs at least one step, one training and one held-out episode"
                    .into(),
            );
        }
        Ok(self)
    }

    /// The configuration of `ours` on `scene` under the budget's profile
    /// and overrides.
    fn resolve(&self, configs: &Path, scene: &str) -> Result<crate::ResolvedConfig, String> {
        let selection = Selection {
            scene: scene.to_owned(),
            method: "ours".into(),
            profile: self.profile.clone(),
            overrides: self.overrides.clone(),
        };
        resolve(configs, &selection).map_err(|e| e.to_string())
    }
}

const HORIZON: usize = 8;
/// Imagination starts every this many steps of a held-out episode.
const START_EVERY: usize = 12;
/// Observations filtered before each start, from `h = 0` (a training
/// window's length: the model never saw a longer filtered history).
const CONTEXT: usize = 32;

fn record(env: &mut MmEnv, seed: u64) -> Result<Episode, String> {
    mm_env::record_oracle_with_bursts(env, seed, seed ^ 0x5eed).map_err(|e| e.to_string())
}

/// Per horizon step: sums over the evaluated starts.
#[derive(Debug, Clone, Default)]
struct Scores {
    cells: usize,
    /// Model: summed BCE over cells, occupied cells predicted occupied.
    bce: f64,
    occupied_hit: usize,
    occupied: usize,
    /// Copy of the last observed map: cells that differ, occupied cells
    /// that stayed occupied.
    copy_wrong: usize,
    copy_hit: usize,
    /// Squared errors of the state vector (model, copy).
    state_se: f64,
    copy_state_se: f64,
    state_values: usize,
    /// The same per part of the state (`mm_env::STATE_LAYOUT`).
    part_se: [f64; PARTS],
    copy_part_se: [f64; PARTS],
    part_values: [usize; PARTS],
}

const PARTS: usize = mm_env::STATE_LAYOUT.len();

/// The part of the state vector index `i` belongs to.
fn part_of(i: usize) -> usize {
    mm_env::STATE_LAYOUT
        .iter()
        .position(|(_, r)| r.contains(&i))
        .unwrap_or(PARTS - 1)
}

impl Scores {
    fn model_bce(&self) -> f64 {
        self.bce / self.cells.max(1) as f64
    }

    /// The copy baseline's BCE with its best smoothing: a binary guess that
    /// is wrong on a share `e` of the cells scores at best `H(e)` (predict
    /// the copied value with probability `1 - e`).
    fn copy_bce(&self) -> f64 {
        let e = (self.copy_wrong as f64 / self.cells.max(1) as f64).clamp(1e-12, 1.0 - 1e-12);
        -(e * e.ln() + (1.0 - e) * (1.0 - e).ln())
    }

    fn model_acc(&self) -> f64 {
        self.occupied_hit as f64 / self.occupied.max(1) as f64
    }

    fn copy_acc(&self) -> f64 {
        self.copy_hit as f64 / self.occupied.max(1) as f64
    }

    fn model_mse(&self) -> f64 {
        self.state_se / self.state_values.max(1) as f64
    }

    fn copy_mse(&self) -> f64 {
        self.copy_state_se / self.state_values.max(1) as f64
    }
}

/// Scores `pred` against `truth`, the copy baseline being `last`.
fn score(
    s: &mut Scores,
    pred: &mm_core::Observation,
    truth: &mm_core::Observation,
    last: &mm_core::Observation,
) {
    for ((&p, &y), &c) in pred.map.iter().zip(&truth.map).zip(&last.map) {
        let p = f64::from(p).clamp(1e-7, 1.0 - 1e-7);
        s.bce -= if y > 0.5 { p.ln() } else { (1.0 - p).ln() };
        s.cells += 1;
        if y > 0.5 {
            s.occupied += 1;
            s.occupied_hit += usize::from(p > 0.5);
            s.copy_hit += usize::from(c > 0.5);
        }
        s.copy_wrong += usize::from((c > 0.5) != (y > 0.5));
    }
    for (i, ((&p, &y), &c)) in pred
        .state
        .iter()
        .zip(&truth.state)
        .zip(&last.state)
        .enumerate()
    {
        let (se, copy_se) = (f64::from(p - y).powi(2), f64::from(c - y).powi(2));
        s.state_se += se;
        s.copy_state_se += copy_se;
        s.state_values += 1;
        let k = part_of(i);
        s.part_se[k] += se;
        s.copy_part_se[k] += copy_se;
        s.part_values[k] += 1;
    }
}

/// The mean observation of a batch's rows (occupancy probabilities and
/// states averaged).
fn mean_row(batch: &ObsBatch) -> mm_core::Observation {
    let mut mean = batch.get(0);
    for i in 1..batch.len() {
        let o = batch.get(i);
        for (m, v) in mean.map.iter_mut().zip(&o.map) {
            *m += v;
        }
        for (m, v) in mean.state.iter_mut().zip(&o.state) {
            *m += v;
        }
    }
    let n = batch.len().max(1) as f32;
    for v in mean.map.iter_mut().chain(mean.state.iter_mut()) {
        *v /= n;
    }
    mean
}

/// Open-loop imagination from every `START_EVERY`-th step of each held-out
/// episode after `CONTEXT` filtered observations, scored per horizon step;
/// and the reconstruction of the last filtered observation (the posterior
/// decoded), which separates what the encoder and decoders keep from what
/// the dynamics predict.
fn evaluate(
    model: &mut WorldModel,
    test: &[Episode],
    spec: mm_core::ObsSpec,
    samples: usize,
) -> Result<Evaluation, String> {
    let err = |e: mm_rssm::Error| e.to_string();
    let mut recon = Scores::default();
    let mut scores = vec![Scores::default(); HORIZON];
    let mut single = vec![Scores::default(); HORIZON];
    for ep in test {
        let len = ep.len();
        // Starts with a full context before them and a horizon after.
        let mut t = CONTEXT.max(START_EVERY);
        while t + HORIZON <= len {
            // Filter the context as the model was trained: from h = 0 at
            // the context's first observation through o_t.
            let mut belief: Belief = model.initial_belief(1);
            for s in t - CONTEXT..=t {
                let first = s == t - CONTEXT;
                let prev = if first {
                    vec![0.0; 2]
                } else {
                    ep.actions[s - 1].clone()
                };
                let batch = ObsBatch::from_observations(spec, [&ep.observations[s]])
                    .map_err(|e| e.to_string())?;
                model
                    .observe(&mut belief, &batch, &prev, &[first])
                    .map_err(err)?;
            }
            let decoded = model.decode(&belief).map_err(err)?;
            let last = &ep.observations[t];
            score(&mut recon, &decoded.get(0), last, last);
            let actions: Vec<f32> = ep.actions[t..t + HORIZON].concat().repeat(samples);
            let im = model
                .imagine(
                    &belief.repeat_rows(samples),
                    HORIZON,
                    ImaginationMode::Latent,
                    Actions::Given(&actions),
                    true,
                )
                .map_err(err)?;
            for (k, s) in scores.iter_mut().enumerate() {
                score(
                    s,
                    &mean_row(&im.steps[k]),
                    &ep.observations[t + k + 1],
                    last,
                );
            }
            for (k, s) in single.iter_mut().enumerate() {
                score(s, &im.steps[k].get(0), &ep.observations[t + k + 1], last);
            }
            t += START_EVERY;
        }
    }
    Ok(Evaluation {
        recon,
        scores,
        single,
    })
}

/// Where the check shows its progress: a bar per recording and per
/// training run (each on its own thread), and lines of text.
pub trait Progress: Sync {
    /// A bar of `total` `unit`s labelled `label`.
    fn bar(&self, total: u64, label: &str, unit: &str) -> Box<dyn Bar>;
    /// A line (or lines) of text above the bars.
    fn print(&self, text: &str);
}

/// One progress bar of [`Progress`].
pub trait Bar: Send {
    /// Advances by `n`.
    fn inc(&self, n: u64);
    /// The text beside the bar.
    fn set_message(&self, message: String);
    /// Done: the bar goes away.
    fn finish(&self);
}

/// [`Progress`] that shows nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct Quiet;

impl Progress for Quiet {
    fn bar(&self, _: u64, _: &str, _: &str) -> Box<dyn Bar> {
        Box::new(Quiet)
    }
    fn print(&self, _: &str) {}
}

impl Bar for Quiet {
    fn inc(&self, _: u64) {}
    fn set_message(&self, _: String) {}
    fn finish(&self) {}
}

/// One configuration's result (scene and window kind).
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigReport {
    /// `<scene> / <window kind>`.
    pub name: String,
    /// The tables, as Markdown.
    pub text: String,
    /// Whether the model beat the copy on every measure at the last step.
    pub passed: bool,
}

/// What [`evaluate`] measures.
struct Evaluation {
    /// The decoded posterior of the last filtered observation.
    recon: Scores,
    /// Per horizon step, the mean of the sampled rollouts.
    scores: Vec<Scores>,
    /// Per horizon step, the first rollout alone.
    single: Vec<Scores>,
}

/// Records, trains and scores every configuration of `budget` (scenes
/// from the configs under `configs`), the reports in the order of the
/// configurations. An error is a configuration that could not run (a bad
/// budget or config, a failed training step), not one that did not pass.
pub fn rssm_imagination(
    configs: &Path,
    budget: Budget,
    bars: &dyn Progress,
) -> Result<Vec<ConfigReport>, String> {
    let budget = budget.resolved()?;
    let (steps, episodes) = (budget.steps, budget.episodes);
    let started = Instant::now();
    bars.print(&format!(
        "World model of the `{}` profile{}, {steps} training steps on {episodes} recorded episodes per scene; open-loop {HORIZON}-step imagination (latent, true actions; the mean of {} sampled rollouts) from every {START_EVERY}th step of {} held-out episodes, each after {CONTEXT} filtered observations.",
        budget.profile,
        if budget.overrides.is_empty() {
            String::new()
        } else {
            format!(" with {}", budget.overrides.join(", "))
        },
        budget.samples,
        budget.test_episodes
    ));
    // Each scene is recorded once, in its own thread; then every
    // configuration trains in its own thread (the model is single-threaded
    // on the CPU backend, so the configurations share the cores). Each
    // configuration is seeded on its own, so its figures do not depend on
    // what runs beside it, and its report is printed as soon as it ends.
    let recorded: Vec<Recorded> = std::thread::scope(|s| {
        let handles: Vec<_> = budget
            .scenes
            .iter()
            .map(|scene| s.spawn(|| record_scene(configs, scene, &budget, bars)))
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err("a recording thread panicked".into()))
            })
            .collect::<Result<_, String>>()
    })?;
    let (sender, receiver) = std::sync::mpsc::channel();
    let mut results = std::thread::scope(|s| {
        let mut index = 0;
        for r in &recorded {
            for (label, aes) in [("AES", r.aes), ("uniform", None)] {
                if !budget.windows.iter().any(|w| w.eq_ignore_ascii_case(label)) {
                    continue;
                }
                let (sender, budget) = (sender.clone(), &budget);
                s.spawn(move || {
                    let result = train_and_score(r, label, aes, budget, bars);
                    // The receiver outlives every sender.
                    let _ = sender.send((index, format!("{} / {label}", r.scene), result));
                });
                index += 1;
            }
        }
        drop(sender);
        let mut results = Vec::new();
        for (index, name, result) in receiver {
            if let Ok((text, _)) = &result {
                bars.print(text);
            }
            results.push((index, name, result));
        }
        results
    });
    bars.print(&format!(
        "\n{:.0} s in all",
        started.elapsed().as_secs_f64()
    ));
    // In the order of the configurations, not of their ends.
    results.sort_by_key(|(index, _, _)| *index);
    let mut reports = Vec::new();
    let mut errors = Vec::new();
    for (_, name, result) in results {
        match result {
            Ok((text, passed)) => reports.push(ConfigReport { name, text, passed }),
            Err(e) => errors.push(e),
        }
    }
    if errors.is_empty() {
        Ok(reports)
    } else {
        Err(errors.join("; "))
    }
}

/// The failure of a report that did not pass, for a check's verdict.
pub fn failure(report: &ConfigReport) -> String {
    format!(
        "{}: at step {HORIZON} the model does not beat the copy on every measure",
        report.name
    )
}

/// Appends one formatted line to a report.
macro_rules! report {
    ($out:expr, $($arg:tt)*) => {{
        $out.push_str(&format!($($arg)*));
        $out.push('\n');
    }};
}

/// One scene's recorded episodes and the world model they train.
struct Recorded {
    scene: String,
    spec: mm_core::ObsSpec,
    model_config: RssmConfig,
    /// Windows per training batch and transitions per window.
    batch: usize,
    length: usize,
    /// The AES settings of the AES windows.
    aes: Option<AesConfig>,
    train: Vec<Episode>,
    test: Vec<Episode>,
}

/// Records `scene`'s training and held-out episodes.
fn record_scene(
    configs: &Path,
    scene: &str,
    budget: &Budget,
    bars: &dyn Progress,
) -> Result<Recorded, String> {
    let r = budget.resolve(configs, scene)?;
    let c = &r.config;
    let env = MmEnv::new(c.env.clone(), c.scene.clone(), c.eval.failure_threshold)
        .map_err(|e| e.to_string())?;
    let spec = env.spec().obs;
    // The model's sizes are checked before minutes of recording.
    let model_config = crate::method::rssm_net_config(c, spec, 2);
    model_config.validate().map_err(|e| e.to_string())?;
    let windows = crate::method::window_config(c);
    let Some(aes) = windows.aes else {
        return Err(format!(
            "the AES windows need `aes.enabled = true` (profile `{}`{})",
            budget.profile,
            if budget.overrides.is_empty() {
                ""
            } else {
                " with its overrides"
            }
        ));
    };
    let m = &model_config;
    bars.print(&format!(
        "{scene}: deterministic {}, stochastic {} x {}, hidden {}, encoder {:?}, {:?} map decoder, state loss weight {}, learning rate {}, {} x {} windows, {:?} engine",
        m.deter,
        m.stoch,
        m.classes,
        m.hidden,
        m.encoder.channels,
        m.map_decoder,
        m.loss.state,
        m.lr.start,
        c.rssm.batch,
        windows.length,
        m.train_engine
    ));
    let bar = bars.bar(
        budget.episodes + budget.test_episodes,
        &format!("{scene}: recording"),
        "episodes",
    );
    // Each episode on a fresh simulator, in parallel: an episode depends
    // on its seed alone, not on the number of threads.
    let bar = std::sync::Mutex::new(bar);
    let one = |seed: u64| {
        let mut env = MmEnv::new(c.env.clone(), c.scene.clone(), c.eval.failure_threshold)
            .map_err(|e| e.to_string())?;
        let episode = record(&mut env, seed);
        bar.lock()
            .map_err(|_| "a recording thread panicked".to_owned())?
            .inc(1);
        episode
    };
    let seeds = |first: u64, n: u64| (first..first + n).into_par_iter();
    let train: Vec<Episode> = seeds(1000, budget.episodes)
        .map(one)
        .collect::<Result<_, _>>()?;
    let test: Vec<Episode> = seeds(2000, budget.test_episodes)
        .map(one)
        .collect::<Result<_, _>>()?;
    bar.into_inner()
        .map_err(|_| "a recording thread panicked".to_owned())?
        .finish();
    let transitions: usize = train.iter().map(Episode::len).sum();
    bars.print(&format!(
        "\n## {scene}: {transitions} training transitions, {} held out",
        test.iter().map(Episode::len).sum::<usize>()
    ));
    Ok(Recorded {
        scene: scene.to_owned(),
        spec,
        model_config,
        batch: c.rssm.batch,
        length: windows.length,
        aes: Some(aes),
        train,
        test,
    })
}

/// Trains one configuration's world model and scores its imagination:
/// the report, and whether the model beat the copy at the last step.
fn train_and_score(
    recorded: &Recorded,
    label: &str,
    aes: Option<AesConfig>,
    budget: &Budget,
    bars: &dyn Progress,
) -> Result<(String, bool), String> {
    let Recorded {
        scene,
        spec,
        model_config,
        batch,
        length,
        aes: _,
        train,
        test,
    } = recorded;
    let (spec, steps) = (*spec, budget.steps);
    let mut out = String::new();
    let mut store = Store::new(StoreConfig {
        capacity: 1_000_000,
        map_cells: spec.map_len(),
        state_dim: spec.state_dim,
        action_dim: 2,
        windows: Some(WindowConfig {
            length: *length,
            aes,
        }),
    })
    .map_err(|e| e.to_string())?;
    for e in train {
        store.add(e).map_err(|e| e.to_string())?;
    }
    let mut model = WorldModel::new(model_config.clone(), 0).map_err(|e| e.to_string())?;
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let bar = bars.bar(steps, &format!("{scene} / {label}"), "steps");
    let t = Instant::now();
    let mut last = None;
    for step in 0..steps {
        let stats = model
            .train_on(&mut store, *batch, &mut rng)
            .map_err(|e| format!("{scene} / {label}, step {step}: {e}"))?;
        bar.inc(1);
        if step % 25 == 0 {
            bar.set_message(format!(
                "loss {:.1} (map {:.1}, kl {:.2})",
                stats.loss, stats.map, stats.kl
            ));
        }
        last = Some(stats);
    }
    bar.finish();
    let train_s = t.elapsed().as_secs_f64();
    let Evaluation {
        recon,
        scores,
        single,
    } = evaluate(&mut model, test, spec, budget.samples)?;
    if let Some(s) = last {
        report!(
            out,
            "\n## {scene} / {label} windows: final training loss {:.2} (map {:.2}, state {:.3}, reward {:.3}, cont {:.3}, KL {:.2}), {train_s:.0} s ({:.2} steps/s)",
            s.loss,
            s.map,
            s.state,
            s.reward,
            s.cont,
            s.kl,
            steps as f64 / train_s
        );
    }
    report!(
        out,
        "| step | map BCE model / copy | occupied-cell acc. model / copy | state MSE model / copy |"
    );
    report!(out, "|---|---|---|---|");
    report!(
        out,
        "| 0 (reconstruction) | {:.4} / - | {:.3} / - | {:.4} / - |",
        recon.model_bce(),
        recon.model_acc(),
        recon.model_mse()
    );
    for (k, s) in scores.iter().enumerate() {
        report!(
            out,
            "| {} | {:.4} / {:.4} | {:.3} / {:.3} | {:.4} / {:.4} |",
            k + 1,
            s.model_bce(),
            s.copy_bce(),
            s.model_acc(),
            s.copy_acc(),
            s.model_mse(),
            s.copy_mse()
        );
    }
    let one = &single[HORIZON - 1];
    report!(
        out,
        "One sampled rollout instead of the mean, step {HORIZON}: BCE {:.4}, occupied acc. {:.3}, state MSE {:.4}",
        one.model_bce(),
        one.model_acc(),
        one.model_mse()
    );
    report!(
        out,
        "\nState MSE per part, model / copy (reconstruction, step 1, step {HORIZON}):"
    );
    report!(out, "| part | reconstruction | step 1 | step {HORIZON} |");
    report!(out, "|---|---|---|---|");
    for (k, (name, _)) in mm_env::STATE_LAYOUT.iter().enumerate() {
        let mse = |s: &Scores| s.part_se[k] / s.part_values[k].max(1) as f64;
        let copy = |s: &Scores| s.copy_part_se[k] / s.part_values[k].max(1) as f64;
        report!(
            out,
            "| {name} | {:.4} | {:.4} / {:.4} | {:.4} / {:.4} |",
            mse(&recon),
            mse(&scores[0]),
            copy(&scores[0]),
            mse(&scores[HORIZON - 1]),
            copy(&scores[HORIZON - 1])
        );
    }
    // The same on episodes it trained on: a gap to the held-out
    // figures is overfitting, not a model that cannot fit.
    let seen = &train[..train.len().min(budget.test_episodes as usize)];
    let Evaluation {
        recon: seen_recon,
        scores: seen_scores,
        ..
    } = evaluate(&mut model, seen, spec, budget.samples)?;
    let line = |what: &str, s: &Scores| {
        format!(
            "{what} BCE {:.4}, occupied acc. {:.3}, state MSE {:.4}",
            s.model_bce(),
            s.model_acc(),
            s.model_mse()
        )
    };
    report!(
        out,
        "On {} training episodes: {}; {}; {}",
        seen.len(),
        line("reconstruction", &seen_recon),
        line("step 1", &seen_scores[0]),
        line(&format!("step {HORIZON}"), &seen_scores[HORIZON - 1])
    );
    let end = &scores[HORIZON - 1];
    let passed = end.model_bce() < end.copy_bce()
        && end.model_acc() > end.copy_acc()
        && end.model_mse() < end.copy_mse();
    Ok((out, passed))
}

#[cfg(test)]
#[expect(clippy::unwrap_used, reason = "tests")]
mod tests {
    use super::*;

    fn budget() -> Budget {
        Budget {
            steps: 2,
            episodes: 2,
            test_episodes: 1,
            scenes: vec!["cross-room".into()],
            windows: vec!["uniform".into()],
            samples: 1,
            profile: "smoke".into(),
            overrides: vec![
                "rssm.encoder_channels=[4, 4, 4]".into(),
                "rssm.stoch=4".into(),
            ],
        }
    }

    #[test]
    fn bad_budgets_are_refused_naming_what_is_wrong() {
        let e = Budget {
            windows: vec!["lof".into()],
            ..budget()
        }
        .resolved()
        .unwrap_err();
        assert!(e.contains("unknown window kind `lof`"), "{e}");
        let e = Budget {
            samples: 0,
            ..budget()
        }
        .resolved()
        .unwrap_err();
        assert!(e.contains("at least one imagined rollout"), "{e}");
        let e = Budget {
            steps: 0,
            ..budget()
        }
        .resolved()
        .unwrap_err();
        assert!(e.contains("at least one step"), "{e}");
        let all = Budget {
            scenes: vec![],
            windows: vec![],
            ..budget()
        }
        .resolved()
        .expect("defaults");
        assert_eq!(all.scenes, SCENES.map(str::to_owned).to_vec());
        assert_eq!(all.windows, WINDOWS.map(str::to_owned).to_vec());
    }

    /// The whole pipeline on a budget of two episodes and two training
    /// steps: one report per configuration, with the tables of every
    /// horizon step (whether so small a model passes is not asserted).
    #[test]
    fn a_tiny_budget_records_trains_and_reports() {
        let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let reports = rssm_imagination(&configs, budget(), &Quiet).expect("the check runs");
        assert_eq!(reports.len(), 1);
        let r = &reports[0];
        assert_eq!(r.name, "cross-room / uniform");
        assert!(r.text.contains("| 0 (reconstruction) |"), "{}", r.text);
        assert!(r.text.contains(&format!("\n| {HORIZON} | ")), "{}", r.text);
        if !r.passed {
            assert!(failure(r).contains("does not beat the copy"));
        }
        let e = rssm_imagination(
            &configs,
            Budget {
                scenes: vec!["moon-base".into()],
                ..budget()
            },
            &Quiet,
        )
        .unwrap_err();
        assert!(e.contains("moon-base"), "{e}");
    }

    /// The model, windows and engine are the profile's, with the
    /// overrides on top; a bad override and a profile without AES are
    /// refused naming them.
    #[test]
    fn the_model_is_the_profiles() {
        let configs = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let default = Budget {
            profile: PROFILE.into(),
            overrides: vec!["rssm.state_scale=50".into()],
            ..budget()
        };
        let r = default.resolve(&configs, "cross-room").unwrap();
        let spec = MmEnv::new(
            r.config.env.clone(),
            r.config.scene.clone(),
            r.config.eval.failure_threshold,
        )
        .unwrap()
        .spec()
        .obs;
        let m = crate::method::rssm_net_config(&r.config, spec, 2);
        assert_eq!(m.map_decoder, mm_rssm::MapDecoderKind::Mlp);
        assert_eq!(m.train_engine, mm_rssm::TrainEngine::Cpu);
        assert_eq!((m.deter, m.classes, m.hidden), (128, 8, 128));
        assert_eq!(m.loss.state, 50.0);
        assert_eq!(r.config.rssm.batch, 8);
        let e = Budget {
            overrides: vec!["rssm.nope=1".into()],
            ..budget()
        }
        .resolve(&configs, "cross-room")
        .unwrap_err();
        assert!(e.contains("nope"), "{e}");
        let e = rssm_imagination(
            &configs,
            Budget {
                overrides: vec!["aes.enabled=false".into()],
                ..budget()
            },
            &Quiet,
        )
        .unwrap_err();
        assert!(e.contains("aes.enabled = true"), "{e}");
    }
}
