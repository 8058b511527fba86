//! The peak multiply-add throughput of a kernel level: what the benchmarks compare the
//! kernels' rates against. Learning never calls it.
use super::*;

/// `CHAINS` independent chains of `L` lanes of multiply-adds: enough to cover FMA latency on two
/// ports. The starting values are opaque and distinct, or the compiler folds identical chains.
#[inline(always)]
fn fma_chains<M: MulAdd, const L: usize, const CHAINS: usize>(n: u64, m: f64, c: f64) -> f64 {
    let mut acc: [[f64; L]; CHAINS] = std::hint::black_box(std::array::from_fn(|j| {
        std::array::from_fn(|l| 1.0 + (L * j + l) as f64 * 1e-3)
    }));
    for _ in 0..n {
        for chain in acc.iter_mut() {
            for v in chain.iter_mut() {
                *v = M::madd(*v, m, c);
            }
        }
    }
    acc.iter().flatten().sum()
}

#[inline(always)]
fn fma_chains_256<M: MulAdd>(n: u64, m: f64, c: f64) -> f64 {
    fma_chains::<M, 4, 10>(n, m, c)
}

#[inline(always)]
fn fma_chains_512<M: MulAdd>(n: u64, m: f64, c: f64) -> f64 {
    fma_chains::<M, 8, 12>(n, m, c)
}

dispatched! {
    /// `n x 40` multiply-adds in 4-lane chains (registers of 256 bits or less).
    pub fn fma_chains_4(n: u64, m: f64, c: f64) -> f64 => fma_chains_256
}

dispatched! {
    /// `n x 96` multiply-adds in 8-lane chains (512-bit registers).
    pub fn fma_chains_8(n: u64, m: f64, c: f64) -> f64 => fma_chains_512
}

/// Peak multiply-add throughput of this variant in GFLOP/s (2 FLOPs per multiply-add), on chains
/// as wide as its widest registers: the best of a few short timed runs.
pub fn peak_gflops(simd: Simd) -> f64 {
    let n = 2_000_000u64;
    let mut best = 0.0f64;
    for _ in 0..5 {
        let (m, c) = (
            std::hint::black_box(0.999_999_9),
            std::hint::black_box(1e-9),
        );
        let start = std::time::Instant::now();
        let (r, madds) = if simd.f64_lanes() == 8 {
            (fma_chains_8(simd, n, m, c), 96.0)
        } else {
            (fma_chains_4(simd, n, m, c), 40.0)
        };
        std::hint::black_box(r);
        let secs = start.elapsed().as_secs_f64();
        best = best.max(n as f64 * madds * 2.0 / secs / 1e9);
    }
    best
}
