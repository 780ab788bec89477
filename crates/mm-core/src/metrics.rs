//! The paper's evaluation metrics (section 5.1): AIKF, ABC, TCR and PSR.
//!
//! - AIKF: average number of IK failures per episode.
//! - ABC: average number of base collisions per episode.
//! - TCR: share of episodes in which the task was completed with at most
//!   `failure_threshold` (20) IK failures and at most as many base collisions.
//! - PSR: share of episodes completed with no IK failure and no collision.
//!
//! Beside them (not in the paper's tables): the share of the task's goals
//! reached (pick, door handle, door open, place), a finer measure of
//! progress while TCR is still 0 early in training.
//!
//! Each seed's metrics are means over its episodes; a results row reports the
//! mean and the population standard deviation (`ddof = 0`, as `numpy.std`)
//! of those per-seed values across seeds.

use serde::{Deserialize, Serialize};

/// What one episode achieved.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    /// Steps on which IK failed.
    pub ik_failures: u32,
    /// Steps on which the base collided.
    pub base_collisions: u32,
    /// Whether the last goal was reached.
    pub completed: bool,
    /// Steps taken.
    pub steps: u32,
    /// Undiscounted return.
    pub episode_return: f64,
    /// Steps whose joint motion exceeded the arm's velocity limit.
    pub joint_speed_violations: u32,
    /// Goals of the task reached (the last one completes it).
    #[serde(default)]
    pub goals_reached: u32,
    /// Goals the task has (0 for environments without goals).
    #[serde(default)]
    pub goals: u32,
    /// IK failures counted before the goal pursued last (the one the
    /// episode ended on, or the last) became the pursued one: the failure
    /// budget the episode carried into its last phase (0 while on the
    /// first goal).
    #[serde(default)]
    pub ik_failures_before_goal: u32,
}

impl EpisodeMetrics {
    /// The share of the task's goals reached, in [0, 1] (0 without goals).
    pub fn goal_share(&self) -> f64 {
        if self.goals == 0 {
            0.0
        } else {
            f64::from(self.goals_reached.min(self.goals)) / f64::from(self.goals)
        }
    }

    /// Completed with no IK failure and no collision (counts towards PSR).
    pub fn perfect(&self) -> bool {
        self.completed && self.ik_failures == 0 && self.base_collisions == 0
    }

    /// Completed within the failure allowance (counts towards TCR).
    pub fn task_completed(&self, criterion: TcrCriterion) -> bool {
        self.completed
            && self.ik_failures <= criterion.failure_threshold
            && self.base_collisions <= criterion.failure_threshold
    }
}

/// The allowance of failures under which a completed task counts for TCR.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TcrCriterion {
    /// Maximum number of IK failures, and separately of base collisions.
    pub failure_threshold: u32,
}

impl Default for TcrCriterion {
    /// The paper's threshold of 20.
    fn default() -> Self {
        Self {
            failure_threshold: 20,
        }
    }
}

/// Means over the episodes of one seed. TCR and PSR are in percent.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct SeedMetrics {
    /// Number of episodes.
    pub episodes: usize,
    /// Mean IK failures per episode.
    pub aikf: f64,
    /// Mean base collisions per episode.
    pub abc: f64,
    /// Task completion rate, percent.
    pub tcr: f64,
    /// Perfect success rate, percent.
    pub psr: f64,
    /// Mean undiscounted return.
    pub mean_return: f64,
    /// Mean share of the task's goals reached, percent.
    #[serde(default)]
    pub goal_rate: f64,
}

impl SeedMetrics {
    /// Summarises the episodes of one seed (all zeros for no episode).
    pub fn from_episodes(episodes: &[EpisodeMetrics], criterion: TcrCriterion) -> Self {
        let n = episodes.len();
        if n == 0 {
            return Self::default();
        }
        let mean =
            |f: &dyn Fn(&EpisodeMetrics) -> f64| episodes.iter().map(f).sum::<f64>() / n as f64;
        Self {
            episodes: n,
            aikf: mean(&|e| f64::from(e.ik_failures)),
            abc: mean(&|e| f64::from(e.base_collisions)),
            tcr: 100.0 * mean(&|e| f64::from(u8::from(e.task_completed(criterion)))),
            psr: 100.0 * mean(&|e| f64::from(u8::from(e.perfect()))),
            mean_return: mean(&|e| e.episode_return),
            goal_rate: 100.0 * mean(&|e| e.goal_share()),
        }
    }
}

/// A mean and a population standard deviation.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MeanStd {
    /// Mean.
    pub mean: f64,
    /// Population standard deviation (`ddof = 0`).
    pub std: f64,
}

impl MeanStd {
    /// Mean and population standard deviation of `values` (zeros if empty).
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let values: Vec<f64> = values.into_iter().collect();
        if values.is_empty() {
            return Self::default();
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        Self {
            mean,
            std: var.sqrt(),
        }
    }
}

/// The four metrics across seeds: one results-table row.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct AggregateMetrics {
    /// Number of seeds.
    pub seeds: usize,
    /// Total number of episodes over all seeds.
    pub episodes: usize,
    /// AIKF across seeds.
    pub aikf: MeanStd,
    /// ABC across seeds.
    pub abc: MeanStd,
    /// TCR (percent) across seeds.
    pub tcr: MeanStd,
    /// PSR (percent) across seeds.
    pub psr: MeanStd,
    /// Mean return across seeds.
    pub mean_return: MeanStd,
}

/// Aggregates per-seed episode lists into mean and standard deviation across
/// seeds of each seed's AIKF, ABC, TCR and PSR.
pub fn aggregate(per_seed: &[Vec<EpisodeMetrics>], criterion: TcrCriterion) -> AggregateMetrics {
    let seeds: Vec<SeedMetrics> = per_seed
        .iter()
        .map(|eps| SeedMetrics::from_episodes(eps, criterion))
        .collect();
    AggregateMetrics {
        seeds: seeds.len(),
        episodes: seeds.iter().map(|s| s.episodes).sum(),
        aikf: MeanStd::of(seeds.iter().map(|s| s.aikf)),
        abc: MeanStd::of(seeds.iter().map(|s| s.abc)),
        tcr: MeanStd::of(seeds.iter().map(|s| s.tcr)),
        psr: MeanStd::of(seeds.iter().map(|s| s.psr)),
        mean_return: MeanStd::of(seeds.iter().map(|s| s.mean_return)),
    }
}

/// Why an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum EndReason {
    /// The last goal was reached.
    Completed,
    /// IK failures exceeded the threshold.
    IkFailures,
    /// Base collisions exceeded the threshold.
    Collisions,
    /// The step limit (neither count exceeded the threshold).
    StepLimit,
}

impl EndReason {
    /// The three ways an episode ends unfinished, in table order.
    pub const FAILURES: [EndReason; 3] = [
        EndReason::IkFailures,
        EndReason::Collisions,
        EndReason::StepLimit,
    ];

    /// A column heading.
    pub fn name(self) -> &'static str {
        match self {
            EndReason::Completed => "completed",
            EndReason::IkFailures => "IK failures",
            EndReason::Collisions => "collisions",
            EndReason::StepLimit => "step limit",
        }
    }
}

impl EpisodeMetrics {
    /// Why the episode ended, for episodes truncated when a count exceeds
    /// `criterion.failure_threshold` (the IK count first when both do).
    pub fn end_reason(&self, criterion: TcrCriterion) -> EndReason {
        if self.completed {
            EndReason::Completed
        } else if self.ik_failures > criterion.failure_threshold {
            EndReason::IkFailures
        } else if self.base_collisions > criterion.failure_threshold {
            EndReason::Collisions
        } else {
            EndReason::StepLimit
        }
    }
}

/// Where episodes end: per goal of the task (the one being pursued when
/// the episode ended) and per [`EndReason`], the number of episodes.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct EndTable {
    /// The goals' names, in task order.
    pub phases: Vec<String>,
    /// Per phase, episodes ended by each of [`EndReason::FAILURES`].
    pub ended: Vec<[usize; 3]>,
    /// Episodes completed.
    pub completed: usize,
    /// Episodes counted.
    pub episodes: usize,
    /// Per phase, over the episodes that ended unfinished in it: the IK
    /// failures they carried into the phase and those they made in it.
    #[serde(default)]
    pub ik_split: Vec<[u64; 2]>,
}

impl EndTable {
    /// Counts `episodes` by where and why they ended; `phases` names the
    /// task's goals (an episode pursuing a goal beyond the names counts
    /// under the last; an empty list counts every episode under one
    /// phase `task`).
    pub fn new<S: AsRef<str>>(
        episodes: &[EpisodeMetrics],
        criterion: TcrCriterion,
        phases: &[S],
    ) -> Self {
        let mut phases: Vec<String> = phases.iter().map(|p| p.as_ref().to_owned()).collect();
        if phases.is_empty() {
            phases.push("task".into());
        }
        let mut ended = vec![[0; 3]; phases.len()];
        let mut ik_split = vec![[0u64; 2]; phases.len()];
        let mut completed = 0;
        for e in episodes {
            let reason = e.end_reason(criterion);
            let Some(col) = EndReason::FAILURES.iter().position(|r| *r == reason) else {
                completed += 1;
                continue;
            };
            let phase = (e.goals_reached as usize).min(phases.len() - 1);
            ended[phase][col] += 1;
            let before = e.ik_failures_before_goal.min(e.ik_failures);
            ik_split[phase][0] += u64::from(before);
            ik_split[phase][1] += u64::from(e.ik_failures - before);
        }
        Self {
            phases,
            ended,
            completed,
            episodes: episodes.len(),
            ik_split,
        }
    }

    /// Mean IK failures carried into and made in `phase`, over the episodes
    /// that ended unfinished there (zeros without any).
    pub fn ik_means(&self, phase: usize) -> [f64; 2] {
        let n: usize = self.ended.get(phase).map_or(0, |r| r.iter().sum());
        match self.ik_split.get(phase) {
            Some(split) if n > 0 => split.map(|v| v as f64 / n as f64),
            _ => [0.0; 2],
        }
    }

    fn percent(&self, n: usize) -> f64 {
        if self.episodes == 0 {
            0.0
        } else {
            100.0 * n as f64 / self.episodes as f64
        }
    }

    /// A Markdown table: one row per goal (`ends while pursuing`), shares
    /// of all episodes in percent by reason, and a `completed` row.
    pub fn to_markdown(&self) -> String {
        use std::fmt::Write as _;
        let mut out = String::from(
            "| ends while pursuing | IK failures (%) | collisions (%) | step limit (%) | all (%) | IK failures carried in (mean) | IK failures in the phase (mean) |\n|---|---|---|---|---|---|---|\n",
        );
        for (i, (phase, row)) in self.phases.iter().zip(&self.ended).enumerate() {
            let [before, during] = self.ik_means(i);
            let _ = writeln!(
                out,
                "| {phase} | {:.1} | {:.1} | {:.1} | {:.1} | {before:.1} | {during:.1} |",
                self.percent(row[0]),
                self.percent(row[1]),
                self.percent(row[2]),
                self.percent(row.iter().sum())
            );
        }
        let _ = writeln!(
            out,
            "| completed | - | - | - | {:.1} | - | - |",
            self.percent(self.completed)
        );
        out
    }

    /// One line: `pick 12% (ik 10, col 2, limit 0) | ... | completed 30%`.
    pub fn summary(&self) -> String {
        let mut parts: Vec<String> = self
            .phases
            .iter()
            .zip(&self.ended)
            .map(|(p, r)| {
                format!(
                    "{p} {:.0}% (ik {:.0}, col {:.0}, limit {:.0})",
                    self.percent(r.iter().sum()),
                    self.percent(r[0]),
                    self.percent(r[1]),
                    self.percent(r[2])
                )
            })
            .collect();
        parts.push(format!("completed {:.0}%", self.percent(self.completed)));
        parts.join(" | ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ep(ik: u32, coll: u32, completed: bool) -> EpisodeMetrics {
        EpisodeMetrics {
            ik_failures: ik,
            base_collisions: coll,
            completed,
            steps: 100,
            episode_return: -f64::from(ik + coll),
            joint_speed_violations: 0,
            goals_reached: if completed { 4 } else { 1 },
            goals: 4,
            ik_failures_before_goal: 0,
        }
    }

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-12, "{a} != {b}");
    }

    #[test]
    fn single_seed_by_hand() {
        // 4 episodes: perfect; completed with 3 IK failures; completed but
        // 21 collisions (over the threshold); not completed.
        let eps = [
            ep(0, 0, true),
            ep(3, 0, true),
            ep(1, 21, true),
            ep(20, 0, false),
        ];
        let s = SeedMetrics::from_episodes(&eps, TcrCriterion::default());
        close(s.aikf, (0.0 + 3.0 + 1.0 + 20.0) / 4.0); // 6
        close(s.abc, 21.0 / 4.0); // 5.25
        close(s.tcr, 50.0); // episodes 1 and 2
        close(s.psr, 25.0); // episode 1
        close(s.mean_return, -(0.0 + 3.0 + 22.0 + 20.0) / 4.0);
        close(s.goal_rate, 100.0 * (1.0 + 1.0 + 1.0 + 0.25) / 4.0);
    }

    #[test]
    fn goal_share_is_bounded_and_zero_without_goals() {
        let mut e = ep(0, 0, false);
        assert_eq!(e.goal_share(), 0.25);
        e.goals_reached = 7;
        assert_eq!(e.goal_share(), 1.0);
        e.goals = 0;
        assert_eq!(e.goal_share(), 0.0);
    }

    #[test]
    fn threshold_is_inclusive() {
        let c = TcrCriterion {
            failure_threshold: 20,
        };
        assert!(ep(20, 20, true).task_completed(c));
        assert!(!ep(21, 0, true).task_completed(c));
        assert!(!ep(0, 21, true).task_completed(c));
        assert!(!ep(0, 0, false).task_completed(c));
        assert!(!ep(0, 1, true).perfect());
    }

    #[test]
    fn across_seeds_by_hand() {
        // Seed A: TCR 100, PSR 50, AIKF 1, ABC 0.
        // Seed B: TCR 50, PSR 0, AIKF 5, ABC 1.
        // Seed C: TCR 0, PSR 0, AIKF 12, ABC 2.
        let per_seed = vec![
            vec![ep(0, 0, true), ep(2, 0, true)],
            vec![ep(4, 1, true), ep(6, 1, false)],
            vec![ep(12, 2, false), ep(12, 2, false)],
        ];
        let a = aggregate(&per_seed, TcrCriterion::default());
        assert_eq!((a.seeds, a.episodes), (3, 6));
        close(a.tcr.mean, 50.0);
        // population std of {100, 50, 0} = sqrt((2500 + 0 + 2500) / 3)
        close(a.tcr.std, (5000.0f64 / 3.0).sqrt());
        close(a.psr.mean, 50.0 / 3.0);
        close(
            a.psr.std,
            ((50.0 - 50.0 / 3.0f64).powi(2) + 2.0 * (50.0 / 3.0f64).powi(2)).sqrt() / 3.0f64.sqrt(),
        );
        close(a.aikf.mean, 6.0);
        close(a.aikf.std, ((25.0 + 1.0 + 36.0) / 3.0f64).sqrt());
        close(a.abc.mean, 1.0);
        close(a.abc.std, (2.0f64 / 3.0).sqrt());
    }

    #[test]
    fn episodes_end_where_and_why_they_stopped() {
        let c = TcrCriterion::default();
        let mut pick_ik = ep(21, 0, false);
        pick_ik.goals_reached = 0;
        let mut door_col = ep(3, 21, false);
        door_col.goals_reached = 2;
        let mut place_limit = ep(3, 2, false);
        place_limit.goals_reached = 3;
        place_limit.ik_failures_before_goal = 2;
        let both = ep(21, 21, false);
        assert_eq!(both.end_reason(c), EndReason::IkFailures);
        let eps = [pick_ik, door_col, place_limit, both, ep(0, 0, true)];
        let t = EndTable::new(&eps, c, &["pick", "handle", "door", "place"]);
        assert_eq!(t.ended, vec![[1, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]);
        assert_eq!((t.completed, t.episodes), (1, 5));
        let md = t.to_markdown();
        assert!(
            md.contains("| pick | 20.0 | 0.0 | 0.0 | 20.0 | 0.0 | 21.0 |"),
            "{md}"
        );
        assert!(
            md.contains("| place | 0.0 | 0.0 | 20.0 | 20.0 | 2.0 | 1.0 |"),
            "{md}"
        );
        assert!(
            md.contains("| completed | - | - | - | 20.0 | - | - |"),
            "{md}"
        );
        // `place_limit` carried 2 of its 3 failures into the place; the
        // others made all theirs in the phase they ended in.
        assert_eq!(t.ik_means(3), [2.0, 1.0]);
        assert_eq!(t.ik_means(2), [0.0, 3.0]);
        assert_eq!(t.ik_means(1), [0.0, 21.0]);
        assert_eq!(t.ik_means(9), [0.0, 0.0]);
        assert!(t.summary().ends_with("completed 20%"), "{}", t.summary());
        // Without names every episode is under one phase; none is lost.
        let t = EndTable::new::<&str>(&eps, c, &[]);
        assert_eq!(t.ended, vec![[2, 1, 1]]);
        assert_eq!(
            EndTable::new::<&str>(&[], c, &[])
                .to_markdown()
                .lines()
                .count(),
            4
        );
    }

    #[test]
    fn empty_inputs_are_zero_not_nan() {
        let a = aggregate(&[], TcrCriterion::default());
        assert_eq!(a, AggregateMetrics::default());
        let s = SeedMetrics::from_episodes(&[], TcrCriterion::default());
        assert!(s.tcr == 0.0 && s.aikf == 0.0);
    }
}
