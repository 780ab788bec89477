//! The process's CPU time beside the wall time.
//!
//! On this kind of machine (a few cores shared by several runs and
//! builds) a run's wall time says as much about its neighbours as about
//! the run; the CPU time it used (user and system, every thread of the
//! process) is what it cost. A run executes in a process of its own
//! (`xtask experiment` starts one child per run), so the process's clock
//! is the run's.

use std::time::Duration;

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
        while busy.elapsed() < Duration::from_millis(300) {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
            std::hint::black_box(x);
        }
        // At least part of the 300 ms of work (a loaded machine can take
        // the core away for some of it; other test threads only add).
        let worked = cpu_since(Some(start)).expect("a second reading");
        assert!(worked > Duration::from_millis(60), "worked: {worked:?}");
        assert_eq!(cpu_since(None), None);
    }
}
