//! The one timing helper of the benchmarks (each includes this file with `#[path]`).
use std::time::Instant;

/// Best time per call in nanoseconds over `rounds` rounds of `reps` calls, after a warm-up of
/// `reps / 10` calls (at least one): on a shared CPU some rounds get the core to themselves.
pub fn time_ns(mut f: impl FnMut(), reps: u32, rounds: u32) -> f64 {
    for _ in 0..(reps / 10).max(1) {
        f();
    }
    let mut best = f64::INFINITY;
    for _ in 0..rounds {
        let t = Instant::now();
        for _ in 0..reps {
            f();
        }
        best = best.min(t.elapsed().as_nanos() as f64 / reps as f64);
    }
    best
}
