//! The one results format of the project: the paper's tables.
//!
//! Methods are rows; each scene contributes the columns AIKF, ABC, TCR, PSR;
//! cells are `mean ± std` across seeds (AIKF and ABC per episode, TCR and PSR
//! in percent). A one-scene table has the header
//! `| method | AIKF | ABC | TCR | PSR |`.

use std::fmt::Write as _;

use crate::{AggregateMetrics, MeanStd};

/// One method's results, one entry per scene column (`None`: not run).
#[derive(Debug, Clone, PartialEq)]
pub struct ResultsRow {
    /// Method name as it appears in configs (`ours`, `n2m2`, ...).
    pub method: String,
    /// One entry per scene of the table.
    pub cells: Vec<Option<AggregateMetrics>>,
}

/// A results table in the paper's layout.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ResultsTable {
    /// Scene names, one group of four columns each.
    pub scenes: Vec<String>,
    /// Rows, in display order.
    pub rows: Vec<ResultsRow>,
}

const METRICS: [&str; 4] = ["AIKF", "ABC", "TCR", "PSR"];

fn cell(m: MeanStd) -> String {
    format!("{:.1} ± {:.1}", m.mean, m.std)
}

impl ResultsTable {
    /// A table over `scenes`.
    pub fn new(scenes: impl IntoIterator<Item = impl Into<String>>) -> Self {
        Self {
            scenes: scenes.into_iter().map(Into::into).collect(),
            rows: Vec::new(),
        }
    }

    /// Adds (or replaces) `method`'s result for `scene`; an unknown scene adds
    /// a column group.
    pub fn insert(&mut self, method: &str, scene: &str, metrics: AggregateMetrics) {
        let col = match self.scenes.iter().position(|s| s == scene) {
            Some(c) => c,
            None => {
                self.scenes.push(scene.to_owned());
                for row in &mut self.rows {
                    row.cells.push(None);
                }
                self.scenes.len() - 1
            }
        };
        let n = self.scenes.len();
        let row = match self.rows.iter().position(|r| r.method == method) {
            Some(r) => &mut self.rows[r],
            None => {
                self.rows.push(ResultsRow {
                    method: method.to_owned(),
                    cells: vec![None; n],
                });
                self.rows.last_mut().expect("just pushed")
            }
        };
        row.cells[col] = Some(metrics);
    }

    /// The table as Markdown. With one scene the header is exactly
    /// `| method | AIKF | ABC | TCR | PSR |`; with several, each metric is
    /// prefixed by its scene.
    pub fn to_markdown(&self) -> String {
        let mut out = String::from("| method |");
        let multi = self.scenes.len() > 1;
        for scene in &self.scenes {
            for m in METRICS {
                if multi {
                    let _ = write!(out, " {scene} {m} |");
                } else {
                    let _ = write!(out, " {m} |");
                }
            }
        }
        out.push_str("\n|---|");
        for _ in 0..self.scenes.len() * METRICS.len() {
            out.push_str("---|");
        }
        out.push('\n');
        for row in &self.rows {
            let _ = write!(out, "| {} |", row.method);
            for c in &row.cells {
                match c {
                    Some(a) => {
                        for m in [a.aikf, a.abc, a.tcr, a.psr] {
                            let _ = write!(out, " {} |", cell(m));
                        }
                    }
                    None => out.push_str(" - | - | - | - |"),
                }
            }
            out.push('\n');
        }
        out
    }

    /// The table as CSV in long-ish form: one line per (method, scene) with
    /// mean and std of each metric, seeds and episodes.
    pub fn to_csv(&self) -> String {
        let mut out = String::from(
            "method,scene,aikf_mean,aikf_std,abc_mean,abc_std,tcr_mean,tcr_std,psr_mean,psr_std,seeds,episodes\n",
        );
        for row in &self.rows {
            for (scene, c) in self.scenes.iter().zip(&row.cells) {
                if let Some(a) = c {
                    let _ = writeln!(
                        out,
                        "{},{},{},{},{},{},{},{},{},{},{},{}",
                        row.method,
                        scene,
                        a.aikf.mean,
                        a.aikf.std,
                        a.abc.mean,
                        a.abc.std,
                        a.tcr.mean,
                        a.tcr.std,
                        a.psr.mean,
                        a.psr.std,
                        a.seeds,
                        a.episodes
                    );
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn metrics(tcr: f64) -> AggregateMetrics {
        AggregateMetrics {
            seeds: 3,
            episodes: 300,
            aikf: MeanStd {
                mean: 4.1,
                std: 1.1,
            },
            abc: MeanStd {
                mean: 2.0,
                std: 0.2,
            },
            tcr: MeanStd {
                mean: tcr,
                std: 3.0,
            },
            psr: MeanStd {
                mean: 54.0,
                std: 2.0,
            },
            mean_return: MeanStd::default(),
        }
    }

    #[test]
    fn one_scene_uses_the_paper_header() {
        let mut t = ResultsTable::new(["cross-room"]);
        t.insert("ours", "cross-room", metrics(81.0));
        t.insert("n2m2", "cross-room", metrics(29.0));
        assert_eq!(
            t.to_markdown(),
            "| method | AIKF | ABC | TCR | PSR |\n\
             |---|---|---|---|---|\n\
             | ours | 4.1 ± 1.1 | 2.0 ± 0.2 | 81.0 ± 3.0 | 54.0 ± 2.0 |\n\
             | n2m2 | 4.1 ± 1.1 | 2.0 ± 0.2 | 29.0 ± 3.0 | 54.0 ± 2.0 |\n"
        );
        assert_eq!(t.to_csv().lines().count(), 3);
    }

    #[test]
    fn several_scenes_prefix_columns_and_mark_gaps() {
        let mut t = ResultsTable::new(Vec::<String>::new());
        t.insert("ours", "home-scene", metrics(61.0));
        t.insert("n2m2", "warehouse", metrics(19.0));
        let md = t.to_markdown();
        assert!(md.starts_with("| method | home-scene AIKF |"), "{md}");
        assert!(md.contains("| n2m2 | - | - | - | - | 4.1 ± 1.1 |"), "{md}");
        assert!(
            md.contains("| ours | 4.1 ± 1.1 | 2.0 ± 0.2 | 61.0 ± 3.0 | 54.0 ± 2.0 | - |"),
            "{md}"
        );
    }
}
