//! Console output shared by the commands: progress bars, lines above
//! them, and the per-seed timing line.

use std::io::IsTerminal as _;

use indicatif::{ProgressBar, ProgressStyle};
use mm_experiment::TrainedSeed;

/// A progress bar on a terminal (position, rate, ETA, message); elsewhere
/// plain log lines at every tenth of the total.
pub(crate) fn progress_bar(total: u64, label: &str, unit: &str) -> ProgressBar {
    if std::io::stderr().is_terminal() {
        let bar = ProgressBar::new(total);
        bar.set_style(
            ProgressStyle::with_template(&format!(
                "{{prefix}} [{{bar:30}}] {{pos}}/{{len}} {unit}, {{per_sec}}, eta {{eta}} {{msg}}"
            ))
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar.set_prefix(label.to_owned());
        bar
    } else {
        let bar = ProgressBar::hidden();
        bar.set_length(total);
        let label = label.to_owned();
        let unit = unit.to_owned();
        let step = (total / 10).max(1);
        let bar2 = bar.clone();
        std::thread::spawn(move || {
            let mut last = 0;
            while !bar2.is_finished() {
                let pos = bar2.position();
                if pos / step > last / step || (pos == total && last != total) {
                    eprintln!(
                        "{label}: {pos}/{total} {unit} ({:.0}/s) {}",
                        bar2.per_sec(),
                        bar2.message()
                    );
                    last = pos;
                }
                std::thread::sleep(std::time::Duration::from_millis(200));
            }
        });
        bar
    }
}

/// A line above the progress bar, or on stderr when the bar is hidden (not
/// a terminal).
pub(crate) fn say(bar: &ProgressBar, line: String) {
    if bar.is_hidden() {
        eprintln!("{line}");
    } else {
        bar.println(line);
    }
}

/// Where one seed's time went, as a log line.
pub(crate) fn timing_line(method: &str, t: &TrainedSeed) -> String {
    let w = &t.wall;
    let train = w.training.as_secs_f64();
    let mut line = format!(
        "{method} seed {}: training {:.0} s, curve evaluations {:.0} s, final evaluation {:.0} s",
        t.seed,
        train,
        w.curve_evaluation.as_secs_f64(),
        w.final_evaluation.as_secs_f64()
    );
    if let Some(c) = &t.cpu {
        line.push_str(&format!(
            " (CPU: {:.0} s, {:.0} s, {:.0} s)",
            c.training.as_secs_f64(),
            c.curve_evaluation.as_secs_f64(),
            c.final_evaluation.as_secs_f64()
        ));
    }
    let tm = &t.timing;
    if tm.plans > 0 || tm.wm_steps > 0 {
        let share = |d: std::time::Duration| 100.0 * d.as_secs_f64() / train.max(1e-9);
        line.push_str(&format!(
            "; in training: planning {:.0}% ({:.0} s), world model {:.0}% ({} steps, {:.0} s), filtering {:.0} s; planning in evaluation {:.0} s ({} plans in all)",
            share(tm.planning_train),
            tm.planning_train.as_secs_f64(),
            share(tm.wm_training),
            tm.wm_steps,
            tm.wm_training.as_secs_f64(),
            tm.filtering.as_secs_f64(),
            tm.planning_eval.as_secs_f64(),
            tm.plans
        ));
        if tm.plan_fallbacks > 0 {
            line.push_str(&format!(
                "; {} plans with non-finite imagined returns, where the actor acted",
                tm.plan_fallbacks
            ));
        }
        if tm.stand_ins > 0 {
            line.push_str(&format!(
                "; on {} training steps drawn to plan the actor's mode acted instead (planner.train_acts)",
                tm.stand_ins
            ));
        }
        if tm.plan_declines > 0 {
            line.push_str(&format!(
                "; {} plans declined (the elites did not clear the trust margin over the actor's sequence), where the actor acted",
                tm.plan_declines
            ));
        }
    }
    line
}

/// Several progress bars drawn together on a terminal (the imagination
/// check's recordings and trainings, `--jobs N`'s children), text printed
/// above them. Off a terminal each bar stays its own log lines.
pub(crate) struct Bars(indicatif::MultiProgress);

impl Bars {
    pub(crate) fn new() -> Self {
        Self(indicatif::MultiProgress::new())
    }

    /// Draws `bar` with the others (a hidden one stays hidden: adding it
    /// would give it the group's terminal target).
    pub(crate) fn add(&self, bar: ProgressBar) -> ProgressBar {
        if bar.is_hidden() {
            bar
        } else {
            self.0.add(bar)
        }
    }

    /// Stops drawing `bar`.
    pub(crate) fn remove(&self, bar: &ProgressBar) {
        if !bar.is_hidden() {
            self.0.remove(bar);
        }
    }
}

impl mm_experiment::imagination_check::Progress for Bars {
    fn bar(
        &self,
        total: u64,
        label: &str,
        unit: &str,
    ) -> Box<dyn mm_experiment::imagination_check::Bar> {
        Box::new(Bar(self.add(progress_bar(total, label, unit))))
    }
    fn print(&self, text: &str) {
        self.0.suspend(|| println!("{}", text.trim_end()));
    }
}

/// One bar of [`Bars`].
struct Bar(ProgressBar);

impl mm_experiment::imagination_check::Bar for Bar {
    fn inc(&self, n: u64) {
        self.0.inc(n);
    }
    fn set_message(&self, message: String) {
        self.0.set_message(message);
    }
    fn finish(&self) {
        self.0.finish_and_clear();
    }
}
