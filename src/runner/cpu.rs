//! The process's CPU time, for the figures a run prints (a frame pass's CPU milliseconds a
//! frame) and the benches' ratios. Every thread of the process counts, so on two cores a pass
//! that keeps both busy shows about twice its wall time.

use std::time::Duration;

/// CPU time the process has used so far, all threads together (user and system); `None` where
/// the platform has no process clock.
pub fn process_cpu_time() -> Option<Duration> {
    #[cfg(unix)]
    {
        let t = rustix::time::clock_gettime(rustix::time::ClockId::ProcessCPUTime);
        let secs = u64::try_from(t.tv_sec).ok()?;
        let nanos = u32::try_from(t.tv_nsec).ok()?;
        Some(Duration::new(secs, nanos))
    }
    #[cfg(not(unix))]
    {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_time_grows_with_work() {
        let Some(before) = process_cpu_time() else {
            return;
        };
        let mut x = 0u64;
        for i in 0..20_000_000u64 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(i);
        }
        std::hint::black_box(x);
        let after = process_cpu_time().expect("the clock answered once");
        assert!(after > before, "{before:?} → {after:?}");
    }
}
