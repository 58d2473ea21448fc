//! Helpers shared by the benchmarks.
#![allow(dead_code)]

use std::hint::black_box;
use std::time::{Duration, Instant};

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

/// Runs `f` `iters` times and returns the time it took: this thread's CPU time, or wall time
/// when `wall_clock` is set or the kernel gives no CPU time (criterion's `iter_custom`).
pub fn time<O>(iters: u64, wall_clock: bool, mut f: impl FnMut() -> O) -> Duration {
    let (wall, cpu) = (Instant::now(), thread_cpu_time());
    for _ in 0..iters {
        black_box(f());
    }
    match (wall_clock, cpu) {
        (false, Some(c)) => thread_cpu_time().unwrap_or_default().saturating_sub(c),
        _ => wall.elapsed(),
    }
}
