//! Helpers shared by the benchmarks.
#![allow(dead_code)]

use std::time::Duration;

/// A size from the environment (`1_000_000` style underscores allowed), or `default`.
pub fn env_usize(name: &str, default: usize) -> usize {
    std::env::var(name)
        .ok()
        .and_then(|v| v.replace('_', "").parse().ok())
        .unwrap_or(default)
}

/// CPU time this thread has run, or `None` where the kernel does not say. Benchmarks time
/// with it by default: on a shared machine it counts the work, not the waiting.
pub fn thread_cpu_time() -> Option<Duration> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace()
        .next()?
        .parse()
        .ok()
        .map(Duration::from_nanos)
}
