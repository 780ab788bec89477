//! Results built from finished runs only: the paper's tables, the learning
//! curves and the plots, per method folder and for a whole runs folder
//! (`cargo xtask report`). Nothing here trains or evaluates.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use mm_core::{
    AggregateMetrics, EpisodeMetrics, ResultsTable, SeedMetrics, TcrCriterion, aggregate,
};

use crate::plot::{self, BarGroup, CurveSeries};
use crate::runs::{CURVES_HEADER, FinishedRun, curves_csv, write_atomic};
use crate::{Result, TrainedSeed};

/// The order of methods in tables and legends (the paper's: the full
/// method, its ablations, the baselines, the references); other methods
/// follow by name.
const METHOD_ORDER: &[&str] = &[
    "ours-demos-bc",
    "ours-demos",
    "ours",
    "ours-no-aes",
    "ours-no-ptc",
    "ours-no-pies",
    "ours-no-pper",
    "ours-no-mpfp-train",
    "ours-no-mpfp-eval",
    "n2m2-demos-bc-js",
    "n2m2-demos-bc",
    "n2m2-demos",
    "n2m2-js",
    "n2m2",
    "dreamerv3",
    "tdmpc2",
    "bhyrl",
    "auxdistill",
    "end-to-end",
    "oracle",
    "random",
];

/// The paper's order of scenes.
const SCENE_ORDER: &[&str] = &["cross-room", "warehouse", "home-scene", "dynamic-scene"];

/// A method's colour in every plot: its place in the paper's order, or
/// after it for other methods.
fn method_color(method: &str) -> usize {
    METHOD_ORDER
        .iter()
        .position(|m| *m == method)
        .unwrap_or_else(|| METHOD_ORDER.len() + method.len())
}

fn rank(order: &[&str], name: &str) -> (usize, String) {
    (
        order.iter().position(|m| *m == name).unwrap_or(order.len()),
        name.to_owned(),
    )
}

/// The seeds of one method on one scene (and, for transfer, trained on
/// one other scene), sorted by seed.
#[derive(Debug, Clone, PartialEq)]
pub struct Group {
    /// The scene trained on, for transfer.
    pub from: Option<String>,
    /// The scene evaluated on.
    pub scene: String,
    /// The method.
    pub method: String,
    /// One finished run per seed.
    pub runs: Vec<FinishedRun>,
}

impl Group {
    /// The TCR criterion (the first run's; a group mixes none).
    pub fn criterion(&self) -> TcrCriterion {
        self.runs
            .first()
            .map(FinishedRun::criterion)
            .unwrap_or_default()
    }

    /// Mean and spread across seeds of the final evaluation.
    pub fn aggregate(&self) -> AggregateMetrics {
        let per_seed: Vec<Vec<EpisodeMetrics>> =
            self.runs.iter().map(|r| r.episodes.clone()).collect();
        aggregate(&per_seed, self.criterion())
    }

    /// Where the final evaluation's episodes end, over every seed (goals
    /// named after the scene's layout).
    pub fn ends(&self) -> mm_core::EndTable {
        let episodes: Vec<EpisodeMetrics> = self
            .runs
            .iter()
            .flat_map(|r| r.episodes.iter().copied())
            .collect();
        let names = mm_env::Layout::from_name(&self.scene).map_or(&[][..], |l| l.goal_names());
        mm_core::EndTable::new(&episodes, self.criterion(), names)
    }

    /// The method's folder (the seeds' parent).
    pub fn dir(&self) -> Option<PathBuf> {
        self.runs
            .first()
            .and_then(|r| r.dir.parent().map(Path::to_owned))
    }
}

/// Groups finished runs by (source scene, scene, method), in the paper's
/// order of scenes and methods; a seed that appears twice (two copies of a
/// folder) keeps the first.
pub fn group_runs(runs: Vec<FinishedRun>) -> Vec<Group> {
    let mut groups: Vec<Group> = Vec::new();
    for r in runs {
        let spec = &r.record.run;
        let found = groups
            .iter_mut()
            .find(|g| g.from == spec.from && g.scene == spec.scene && g.method == spec.method);
        match found {
            Some(g) => {
                if !g.runs.iter().any(|o| o.record.run.seed == spec.seed) {
                    g.runs.push(r);
                }
            }
            None => groups.push(Group {
                from: spec.from.clone(),
                scene: spec.scene.clone(),
                method: spec.method.clone(),
                runs: vec![r],
            }),
        }
    }
    for g in &mut groups {
        g.runs.sort_by_key(|r| r.record.run.seed);
    }
    groups.sort_by_key(|g| {
        (
            g.from.as_deref().map(|f| rank(SCENE_ORDER, f)),
            rank(SCENE_ORDER, &g.scene),
            rank(METHOD_ORDER, &g.method),
        )
    });
    groups
}

/// A titled table of the paper's layout.
#[derive(Debug, Clone, PartialEq)]
pub struct TitledTable {
    /// `Trained and evaluated on each scene` or `Trained on cross-room,
    /// evaluated without retraining`.
    pub title: String,
    /// The table: methods as rows, scenes as column groups.
    pub table: ResultsTable,
}

/// The tables of some groups: one for runs trained and evaluated on the
/// same scene (paper Tables 1, 2 and 4), one per source scene for transfer
/// (Table 3).
pub fn tables(groups: &[Group]) -> Vec<TitledTable> {
    let mut out: Vec<TitledTable> = Vec::new();
    for g in groups {
        let title = match &g.from {
            None => "Trained and evaluated on each scene".to_owned(),
            Some(f) => format!("Trained on {f}, evaluated without retraining"),
        };
        let t = match out.iter_mut().find(|t| t.title == title) {
            Some(t) => t,
            None => {
                out.push(TitledTable {
                    title,
                    table: ResultsTable::default(),
                });
                out.last_mut().expect("just pushed")
            }
        };
        t.table.insert(&g.method, &g.scene, g.aggregate());
    }
    out
}

/// Writes a method folder's aggregate files: `results.md` and
/// `results.csv` (its row, mean ± std over its seeds), `episodes.jsonl`,
/// `curves.csv` and `timing.csv` of every seed together. Returns the folder.
pub fn write_group(g: &Group) -> Result<Option<PathBuf>> {
    let Some(dir) = g.dir() else {
        return Ok(None);
    };
    let mut table = ResultsTable::new([g.scene.as_str()]);
    table.insert(&g.method, &g.scene, g.aggregate());
    let md = format!(
        "{}\nWhere the final evaluation's episodes end ({} episodes):\n\n{}",
        table.to_markdown(),
        g.runs.iter().map(|r| r.episodes.len()).sum::<usize>(),
        g.ends().to_markdown()
    );
    write_atomic(&dir.join("results.md"), md.as_bytes())?;
    write_atomic(&dir.join("results.csv"), table.to_csv().as_bytes())?;
    let mut episodes = String::new();
    let mut curves = String::from(CURVES_HEADER);
    let mut timing = String::new();
    for r in &g.runs {
        let seed = r.record.run.seed;
        episodes.push_str(&crate::runs::episodes_jsonl(seed, &r.episodes));
        let c = curves_csv(&r.curve, r.criterion(), seed, &g.scene, &g.method);
        curves.push_str(c.strip_prefix(CURVES_HEADER).unwrap_or(&c));
        if let Ok(t) = std::fs::read_to_string(r.dir.join("timing.csv")) {
            let body = t.strip_prefix(TIMING_HEADER).unwrap_or(&t);
            if timing.is_empty() {
                timing.push_str(TIMING_HEADER);
            }
            timing.push_str(body);
        }
    }
    write_atomic(&dir.join("episodes.jsonl"), episodes.as_bytes())?;
    if g.runs.iter().any(|r| !r.curve.is_empty()) {
        write_atomic(&dir.join("curves.csv"), curves.as_bytes())?;
    }
    if !timing.is_empty() {
        write_atomic(&dir.join("timing.csv"), timing.as_bytes())?;
    }
    Ok(Some(dir))
}

/// What [`write_report`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportFiles {
    /// `results.md`: every table, titled.
    pub markdown: PathBuf,
    /// The tables' Markdown, as written.
    pub tables_markdown: String,
    /// `results.csv`, `curves.csv` and the plots (PNG and SVG).
    pub files: Vec<PathBuf>,
}

/// Writes the report of some groups into `out`: `results.md` (the tables
/// in the paper's layout, titled), `results.csv` (one row per table,
/// method, scene and metric: mean, std, seeds), `curves.csv` (every
/// learning curve, long format), and the plots: per training scene the
/// TCR and goals-reached curves against training episodes with a band over
/// seeds (`curves-<scene>.png|svg`, paper Fig. 4) and TCR against the
/// training wall and CPU time where the runs kept their clocks
/// (`curves-time-<scene>.png|svg`), per table and scene a
/// bar chart of the four metrics (`metrics-<scene>.png|svg`,
/// `transfer-<from>-<scene>.png|svg`).
pub fn write_report(out: &Path, groups: &[Group]) -> Result<ReportFiles> {
    let titled = tables(groups);
    let mut md = String::new();
    let mut csv = String::from("table,method,scene,metric,mean,std,seeds\n");
    for t in &titled {
        let _ = writeln!(md, "## {}\n\n{}", t.title, t.table.to_markdown());
        for row in &t.table.rows {
            for (scene, cell) in t.table.scenes.iter().zip(&row.cells) {
                let Some(a) = cell else { continue };
                for (name, m) in [
                    ("AIKF", a.aikf),
                    ("ABC", a.abc),
                    ("TCR", a.tcr),
                    ("PSR", a.psr),
                ] {
                    let _ = writeln!(
                        csv,
                        "{},{},{scene},{name},{},{},{}",
                        t.title, row.method, m.mean, m.std, a.seeds
                    );
                }
            }
        }
    }
    md.push_str(&time_markdown(groups));
    let _ = writeln!(md, "## Where the final evaluation's episodes end\n");
    for g in groups {
        let on = match &g.from {
            None => g.scene.clone(),
            Some(f) => format!("{} (trained on {f})", g.scene),
        };
        let _ = writeln!(md, "### {} on {on}\n\n{}", g.method, g.ends().to_markdown());
    }
    let markdown = out.join("results.md");
    write_atomic(&markdown, md.as_bytes())?;
    let mut files = vec![out.join("results.csv"), out.join("curves.csv")];
    write_atomic(&files[0], csv.as_bytes())?;
    let mut curves = String::from(CURVES_HEADER);
    for g in groups.iter().filter(|g| g.from.is_none()) {
        for r in &g.runs {
            let c = curves_csv(
                &r.curve,
                r.criterion(),
                r.record.run.seed,
                &g.scene,
                &g.method,
            );
            curves.push_str(c.strip_prefix(CURVES_HEADER).unwrap_or(&c));
        }
    }
    write_atomic(&files[1], curves.as_bytes())?;
    files.extend(write_plots(out, groups)?);
    Ok(ReportFiles {
        markdown,
        tables_markdown: md,
        files,
    })
}

/// The wall and CPU seconds of some groups' runs, as a Markdown section:
/// per method and scene the mean per seed and the sum, then the sums over
/// every run. Wall time on a shared machine depends on what ran beside;
/// the CPU time is what a run cost, and on `n` free cores a plan of
/// single-threaded runs needs at least its CPU sum over `n`. A run without
/// a recorded CPU time (before 2026-12-24, or resumed from a file that kept
/// none) is left out of the CPU columns, which say over how many runs they
/// are.
pub fn time_markdown(groups: &[Group]) -> String {
    let mut md = String::from(
        "## Time per run\n\n| method | scene | runs | wall per run (s) | CPU per run (s) | wall in all (s) | CPU in all (s) |\n|---|---|---|---|---|---|---|\n",
    );
    let (mut wall_all, mut cpu_all, mut runs_all, mut cpu_runs_all) = (0.0, 0.0, 0, 0);
    for g in groups {
        let walls: Vec<f64> = g.runs.iter().filter_map(|r| r.record.wall_s).collect();
        let cpus: Vec<f64> = g.runs.iter().filter_map(|r| r.record.cpu_s).collect();
        let (wall, cpu) = (walls.iter().sum::<f64>(), cpus.iter().sum::<f64>());
        let per = |sum: f64, n: usize, of: usize| match n {
            0 => "-".to_owned(),
            n if n == of => format!("{:.0}", sum / n as f64),
            n => format!("{:.0} ({n} of {of})", sum / n as f64),
        };
        let on = match &g.from {
            None => g.scene.clone(),
            Some(f) => format!("{} (from {f})", g.scene),
        };
        let _ = writeln!(
            md,
            "| {} | {on} | {} | {} | {} | {wall:.0} | {} |",
            g.method,
            g.runs.len(),
            per(wall, walls.len(), g.runs.len()),
            per(cpu, cpus.len(), g.runs.len()),
            if cpus.is_empty() {
                "-".to_owned()
            } else {
                format!("{cpu:.0}")
            }
        );
        wall_all += wall;
        cpu_all += cpu;
        runs_all += g.runs.len();
        cpu_runs_all += cpus.len();
    }
    let _ = writeln!(
        md,
        "| all | | {runs_all} | | | {wall_all:.0} | {} |\n",
        if cpu_runs_all == 0 {
            "-".to_owned()
        } else if cpu_runs_all == runs_all {
            format!("{cpu_all:.0}")
        } else {
            format!("{cpu_all:.0} ({cpu_runs_all} of {runs_all} runs)")
        }
    );
    md
}

/// The plots of [`write_report`].
pub fn write_plots(out: &Path, groups: &[Group]) -> Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    // Curves: one figure per training scene, one series per method.
    let mut scenes: Vec<&str> = Vec::new();
    for g in groups.iter().filter(|g| g.from.is_none()) {
        if !scenes.contains(&g.scene.as_str()) {
            scenes.push(&g.scene);
        }
    }
    for scene in &scenes {
        let series: Vec<CurveSeries> = groups
            .iter()
            .filter(|g| g.from.is_none() && g.scene == *scene)
            .filter_map(curve_series)
            .collect();
        if !series.is_empty() {
            let stem = out.join(format!("curves-{scene}"));
            written.extend(plot::curves(&stem, scene, &series)?);
            let stem = out.join(format!("curves-time-{scene}"));
            written.extend(plot::curves_in_time(&stem, scene, &series)?.unwrap_or_default());
        }
        let bars: Vec<BarGroup> = groups
            .iter()
            .filter(|g| g.from.is_none() && g.scene == *scene)
            .map(|g| BarGroup {
                method: g.method.clone(),
                color: method_color(&g.method),
                metrics: g.aggregate(),
            })
            .collect();
        let stem = out.join(format!("metrics-{scene}"));
        written.extend(plot::bars(
            &stem,
            &format!("{scene}: final evaluation"),
            &bars,
        )?);
    }
    let mut pairs: Vec<(&str, &str)> = Vec::new();
    for g in groups {
        if let Some(f) = &g.from
            && !pairs.contains(&(f.as_str(), g.scene.as_str()))
        {
            pairs.push((f, &g.scene));
        }
    }
    for (from, scene) in pairs {
        let bars: Vec<BarGroup> = groups
            .iter()
            .filter(|g| g.from.as_deref() == Some(from) && g.scene == scene)
            .map(|g| BarGroup {
                method: g.method.clone(),
                color: method_color(&g.method),
                metrics: g.aggregate(),
            })
            .collect();
        let stem = out.join(format!("transfer-{from}-{scene}"));
        written.extend(plot::bars(
            &stem,
            &format!("trained on {from}, evaluated on {scene}"),
            &bars,
        )?);
    }
    Ok(written)
}

/// A method's learning curves over its seeds, evaluation point by point
/// (points a seed lacks are dropped for all).
fn curve_series(g: &Group) -> Option<CurveSeries> {
    let points = g.runs.iter().map(|r| r.curve.len()).min()?;
    if points == 0 {
        return None;
    }
    let criterion = g.criterion();
    // Seconds of a clock at each point, mean over seeds, where every
    // seed's every point has it.
    let seconds = |name: &str| -> Option<Vec<f64>> {
        (0..points)
            .map(|i| {
                let sum: f64 = g
                    .runs
                    .iter()
                    .map(|r| r.curve[i].stat(name))
                    .sum::<Option<f64>>()?;
                Some(sum / g.runs.len() as f64)
            })
            .collect()
    };
    let mut s = CurveSeries {
        method: g.method.clone(),
        color: method_color(&g.method),
        wall_s: seconds(crate::clock::TRAINING_WALL),
        cpu_s: seconds(crate::clock::TRAINING_CPU),
        episodes: Vec::with_capacity(points),
        tcr: Vec::with_capacity(points),
        goals: Vec::with_capacity(points),
    };
    for i in 0..points {
        let (mut eps, mut tcr, mut goals) = (0.0, Vec::new(), Vec::new());
        for r in &g.runs {
            let p = &r.curve[i];
            eps += p.episodes as f64;
            let m = SeedMetrics::from_episodes(&p.metrics, criterion);
            tcr.push(m.tcr);
            goals.push(m.goal_rate);
        }
        s.episodes.push(eps / g.runs.len() as f64);
        s.tcr.push(tcr);
        s.goals.push(goals);
    }
    Some(s)
}

/// The header of `timing.csv`.
const TIMING_HEADER: &str = "seed,quantity,value\n";

/// Where each seed's time went, as `timing.csv` text (`seed,quantity,value`:
/// the training, curve-evaluation and final-evaluation wall times, and
/// within them the time in planning (training and evaluation), filtering
/// and world-model training, plus the `plans`, `wm_steps`,
/// `plan_fallbacks`, `plan_declines` and `plan_stand_ins` counts; then, where the CPU time is
/// known, `training_cpu_s`, `curve_evaluation_cpu_s` and
/// `final_evaluation_cpu_s`).
pub fn timing_csv(seeds: &[TrainedSeed]) -> String {
    let mut csv = String::from(TIMING_HEADER);
    for s in seeds {
        let (w, t) = (&s.wall, &s.timing);
        let cpu = s.cpu.iter().flat_map(|c| {
            [
                ("training_cpu_s", c.training.as_secs_f64()),
                ("curve_evaluation_cpu_s", c.curve_evaluation.as_secs_f64()),
                ("final_evaluation_cpu_s", c.final_evaluation.as_secs_f64()),
            ]
        });
        for (name, value) in [
            ("training_s", w.training.as_secs_f64()),
            ("curve_evaluation_s", w.curve_evaluation.as_secs_f64()),
            ("final_evaluation_s", w.final_evaluation.as_secs_f64()),
            ("planning_train_s", t.planning_train.as_secs_f64()),
            ("planning_eval_s", t.planning_eval.as_secs_f64()),
            ("filtering_s", t.filtering.as_secs_f64()),
            ("wm_training_s", t.wm_training.as_secs_f64()),
            ("behaviour_training_s", t.behaviour_training.as_secs_f64()),
            ("plans", t.plans as f64),
            ("wm_steps", t.wm_steps as f64),
            ("plan_fallbacks", t.plan_fallbacks as f64),
            ("plan_declines", t.plan_declines as f64),
            ("plan_stand_ins", t.stand_ins as f64),
        ]
        .into_iter()
        .chain(cpu)
        {
            let _ = writeln!(csv, "{},{name},{value}", s.seed);
        }
    }
    csv
}

/// TCR, PSR (percent), AIKF, ABC, the mean return and the share of the
/// task's goals reached (percent) of some episodes.
pub fn curve_metrics(
    metrics: &[EpisodeMetrics],
    criterion: TcrCriterion,
) -> [(&'static str, f64); 6] {
    let s = SeedMetrics::from_episodes(metrics, criterion);
    [
        ("TCR", s.tcr),
        ("PSR", s.psr),
        ("AIKF", s.aikf),
        ("ABC", s.abc),
        ("return", s.mean_return),
        ("goals", s.goal_rate),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runs::{RunRecord, RunSpec, RunStatus};

    fn finished(method: &str, seed: u64, wall_s: f64, cpu_s: Option<f64>) -> FinishedRun {
        FinishedRun {
            dir: PathBuf::from(format!("runs/cross-room/{method}/seed-{seed}")),
            record: RunRecord {
                run: RunSpec {
                    scene: "cross-room".into(),
                    method: method.into(),
                    profile: "default".into(),
                    overrides: vec![],
                    seed,
                    from: None,
                    evaluates: None,
                },
                config_hash: "abc".into(),
                status: RunStatus::Done,
                failure_threshold: 20,
                git_rev: None,
                wall_s: Some(wall_s),
                cpu_s,
                selected_env_steps: None,
            },
            episodes: vec![],
            curve: vec![],
        }
    }

    #[test]
    fn the_time_section_sums_wall_and_cpu_and_says_which_runs_lack_cpu() {
        let groups = group_runs(vec![
            finished("n2m2", 0, 1000.0, Some(900.0)),
            finished("n2m2", 1, 1200.0, Some(1100.0)),
            finished("ours", 0, 3000.0, None),
            finished("ours", 1, 2000.0, Some(1800.0)),
        ]);
        let md = time_markdown(&groups);
        assert!(
            md.contains("| n2m2 | cross-room | 2 | 1100 | 1000 | 2200 | 2000 |"),
            "{md}"
        );
        assert!(
            md.contains("| ours | cross-room | 2 | 2500 | 1800 (1 of 2) | 5000 | 1800 |"),
            "{md}"
        );
        assert!(
            md.contains("| all | | 4 | | | 7200 | 3800 (3 of 4 runs) |"),
            "{md}"
        );
    }

    #[test]
    fn curves_in_time_average_the_clocks_and_need_them_on_every_seed() {
        let point = |steps: u64, clocks: &[(&str, f64)]| crate::train::CurvePoint {
            env_steps: steps,
            episodes: steps / 100,
            metrics: vec![],
            training: clocks.iter().map(|(n, v)| ((*n).to_owned(), *v)).collect(),
        };
        let (wall, cpu) = (crate::clock::TRAINING_WALL, crate::clock::TRAINING_CPU);
        let mut a = finished("ours", 0, 1.0, None);
        a.curve = vec![
            point(1000, &[("q_mean", -1.0), (wall, 3600.0), (cpu, 1800.0)]),
            point(2000, &[(wall, 7200.0), (cpu, 3600.0)]),
        ];
        let mut b = finished("ours", 1, 1.0, None);
        b.curve = vec![
            point(1000, &[(wall, 10800.0)]),
            point(2000, &[(wall, 14400.0)]),
        ];
        let groups = group_runs(vec![a, b]);
        let s = curve_series(&groups[0]).expect("a series");
        assert_eq!(s.wall_s, Some(vec![7200.0, 10800.0]));
        // Seed 1 kept no CPU clock: no CPU axis rather than half of one.
        assert_eq!(s.cpu_s, None);
        let csv = crate::runs::curves_csv(
            &groups[0].runs[0].curve,
            groups[0].criterion(),
            0,
            "cross-room",
            "ours",
        );
        assert!(
            csv.contains("1000,10,training_wall_s,3600,0,cross-room,ours"),
            "{csv}"
        );
        assert!(
            csv.contains("2000,20,training_cpu_s,3600,0,cross-room,ours"),
            "{csv}"
        );
        // Points that measured the same learning are equal whatever their
        // clocks read; any other statistic tells them apart.
        assert_eq!(
            point(1000, &[(wall, 1.0)]),
            point(1000, &[(wall, 2.0), (cpu, 1.0)])
        );
        assert_ne!(
            point(1000, &[("q_mean", 1.0)]),
            point(1000, &[("q_mean", 2.0)])
        );
    }
}
