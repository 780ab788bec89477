//! The process's CPU time beside the wall time.
//!
//! On this kind of machine (a few cores shared by several runs and
//! builds) a run's wall time says as much about its neighbours as about
//! the run; the CPU time it used (user and system, every thread of the
//! process) is what it cost. A run executes in a process of its own
//! (`xtask experiment` starts one child per run), so the process's clock
//! is the run's.

use std::time::Duration;

/// The curve points' `training` statistic of the wall seconds a run had
/// spent training (not evaluating its curve) when the point was taken,
/// across resumes.
pub const TRAINING_WALL: &str = "training_wall_s";

/// The same in CPU seconds (absent where the run keeps no CPU time).
pub const TRAINING_CPU: &str = "training_cpu_s";

/// Both clocks, in the order `curves.csv` writes them.
pub const CLOCKS: [&str; 2] = [TRAINING_WALL, TRAINING_CPU];

/// Whether a curve point's statistic is one of the [`CLOCKS`].
pub fn is_clock(name: &str) -> bool {
    CLOCKS.contains(&name)
}

/// The CPU time this process has used so far, `None` where the platform
/// has no such clock.
pub fn process_cpu() -> Option<Duration> {
    cpu_time::ProcessTime::try_now()
        .ok()
        .map(|t| t.as_duration())
}

/// The CPU time used since `start` (a [`process_cpu`] reading), `None`
/// when either reading is missing.
pub fn cpu_since(start: Option<Duration>) -> Option<Duration> {
    Some(process_cpu()?.saturating_sub(start?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_process_clock_counts_work() {
        let start = process_cpu().expect("a CPU clock on this platform");
        let mut x = 0u64;
        let busy = std::time::Instant::now();
        // Work until the clock shows 100 ms of it: on a loaded machine the
        // core is taken away for part of the wall time, so the bound is on
        // the wall time the clock may take to get there (other test
        // threads only add to the process's clock).
        let mut worked = Duration::ZERO;
        while worked < Duration::from_millis(100) && busy.elapsed() < Duration::from_secs(60) {
            for _ in 0..100_000 {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                std::hint::black_box(x);
            }
            worked = cpu_since(Some(start)).expect("a second reading");
        }
        assert!(
            worked >= Duration::from_millis(100),
            "worked: {worked:?} in {:?}",
            busy.elapsed()
        );
        assert_eq!(cpu_since(None), None);
    }
}
