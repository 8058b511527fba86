//! The SAC learner's matrix products and updates: `cargo bench -p felis-core --bench dense`
//! (prints JSON lines). Compares, at the learner's shapes (batch x width x width), the GEMM behind
//! `sac::matmul` (matrixmultiply's sgemm) with the `gemm` crate and a simple hand-written blocked
//! kernel, against this core's measured f32 multiply-add peak; then times whole updates.
use felis_core::rng::Rng;
use felis_core::sac::learner::Sac;
use felis_core::sac::matmul::{matmul, Op};
use felis_core::sac::settings::SacSettings;
use std::hint::black_box;
use std::time::Instant;

/// Best time per call in nanoseconds over a few rounds of `reps` calls.
fn time_ns(mut f: impl FnMut(), reps: u32) -> f64 {
    for _ in 0..reps / 10 + 1 {
        f();
    }
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let t = Instant::now();
        for _ in 0..reps {
            f();
        }
        best = best.min(t.elapsed().as_nanos() as f64 / reps as f64);
    }
    best
}

// ---------------------------------------------------------------------------------------------
// The f32 peak: independent chains of vector multiply-adds, enough to cover FMA latency on two
// ports. Intrinsics (and so `unsafe`) only here, where the instruction is what is measured.

#[cfg(target_arch = "x86_64")]
mod peak {
    use std::arch::x86_64::*;

    /// 12 chains x 16 lanes of multiply-adds, `n` times.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn chains_512(n: u64) -> f32 {
        let (m, c) = (_mm512_set1_ps(0.999_999), _mm512_set1_ps(1e-7));
        let mut acc = [_mm512_set1_ps(1.0); 12];
        for (j, a) in acc.iter_mut().enumerate() {
            *a = _mm512_set1_ps(1.0 + j as f32 * 1e-3);
        }
        for _ in 0..n {
            for a in acc.iter_mut() {
                *a = _mm512_fmadd_ps(*a, m, c);
            }
        }
        acc.iter().map(|a| _mm512_reduce_add_ps(*a)).sum()
    }

    /// 10 chains x 8 lanes of multiply-adds, `n` times.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn chains_256(n: u64) -> f32 {
        let (m, c) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(1e-7));
        let mut acc = [_mm256_set1_ps(1.0); 10];
        for (j, a) in acc.iter_mut().enumerate() {
            *a = _mm256_set1_ps(1.0 + j as f32 * 1e-3);
        }
        for _ in 0..n {
            for a in acc.iter_mut() {
                *a = _mm256_fmadd_ps(*a, m, c);
            }
        }
        let mut out = [0.0f32; 8];
        for a in acc {
            let mut lanes = [0.0f32; 8];
            _mm256_storeu_ps(lanes.as_mut_ptr(), a);
            for (o, l) in out.iter_mut().zip(lanes) {
                *o += l;
            }
        }
        out.iter().sum()
    }

    /// The f32 peak in GFLOP/s of the widest vectors this CPU has, and their name.
    pub fn gflops() -> (f64, &'static str) {
        let n = 2_000_000u64;
        let mut best = 0.0f64;
        let avx512 = is_x86_feature_detected!("avx512f");
        let fma = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
        if !avx512 && !fma {
            return (f64::NAN, "none");
        }
        for _ in 0..5 {
            let t = std::time::Instant::now();
            // SAFETY: the features these functions enable were detected just above.
            let (r, madds) = unsafe {
                if avx512 {
                    (chains_512(std::hint::black_box(n)), 12.0 * 16.0)
                } else {
                    (chains_256(std::hint::black_box(n)), 10.0 * 8.0)
                }
            };
            std::hint::black_box(r);
            best = best.max(n as f64 * madds * 2.0 / t.elapsed().as_secs_f64() / 1e9);
        }
        (best, if avx512 { "avx512f" } else { "avx2+fma" })
    }
}

#[cfg(not(target_arch = "x86_64"))]
mod peak {
    pub fn gflops() -> (f64, &'static str) {
        (f64::NAN, "unmeasured")
    }
}

// ---------------------------------------------------------------------------------------------
// A simple hand-written blocked kernel: `c = a b` (row-major, `m x k` times `k x n`), 4 rows by
// 32 columns of accumulators held in registers while k runs; compiled for the detected vector
// width (the compiler vectorises the 32-column rows).

#[inline(always)]
fn blocked_generic(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], c: &mut [f32]) {
    const R: usize = 4;
    const C: usize = 32;
    for i0 in (0..m).step_by(R) {
        let rows = R.min(m - i0);
        for j0 in (0..n).step_by(C) {
            let cols = C.min(n - j0);
            let mut acc = [[0.0f32; C]; R];
            if rows == R && cols == C {
                for p in 0..k {
                    let brow: &[f32; C] = b[p * n + j0..p * n + j0 + C].try_into().unwrap();
                    for (r, acc_r) in acc.iter_mut().enumerate() {
                        let av = a[(i0 + r) * k + p];
                        for (x, bv) in acc_r.iter_mut().zip(brow) {
                            *x = av.mul_add(*bv, *x);
                        }
                    }
                }
            } else {
                for p in 0..k {
                    for (r, acc_r) in acc.iter_mut().enumerate().take(rows) {
                        let av = a[(i0 + r) * k + p];
                        for (j, x) in acc_r.iter_mut().enumerate().take(cols) {
                            *x = av.mul_add(b[p * n + j0 + j], *x);
                        }
                    }
                }
            }
            for (r, acc_r) in acc.iter().enumerate().take(rows) {
                c[(i0 + r) * n + j0..(i0 + r) * n + j0 + cols].copy_from_slice(&acc_r[..cols]);
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2,fma")]
unsafe fn blocked_avx512(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], c: &mut [f32]) {
    blocked_generic(m, k, n, a, b, c)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn blocked_avx2(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], c: &mut [f32]) {
    blocked_generic(m, k, n, a, b, c)
}

fn blocked(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], c: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: each variant runs only where its features were detected.
        if is_x86_feature_detected!("avx512f") {
            return unsafe { blocked_avx512(m, k, n, a, b, c) };
        }
        if is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma") {
            return unsafe { blocked_avx2(m, k, n, a, b, c) };
        }
    }
    blocked_generic(m, k, n, a, b, c)
}

/// The `gemm` crate on one thread: `c = a b`, row-major.
fn gemm_crate(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], c: &mut [f32]) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n);
    // SAFETY: the slices hold the row-major matrices the strides describe (checked above).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            false,
            a.as_ptr(),
            1,
            k as isize,
            b.as_ptr(),
            1,
            n as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

fn gemm_comparison(peak: f64) {
    let mut rng = Rng::new(0, 0);
    for batch in [64usize, 128, 256] {
        for (k, n) in [
            (23usize, 64usize),
            (32, 32),
            (64, 64),
            (128, 128),
            (256, 256),
        ] {
            let a: Vec<f32> = (0..batch * k).map(|_| rng.normal() as f32).collect();
            let b: Vec<f32> = (0..k * n).map(|_| rng.normal() as f32).collect();
            let mut c = vec![0.0f32; batch * n];
            let flop = 2.0 * (batch * k * n) as f64;
            let reps = (2e8 / flop).clamp(20.0, 20_000.0) as u32;
            let rate = |f: &mut dyn FnMut(&mut [f32])| {
                let mut out = vec![0.0f32; batch * n];
                let ns = time_ns(|| f(black_box(&mut out)), reps);
                flop / ns
            };
            let mm = rate(&mut |c| matmul(batch, k, n, &a, Op::N, &b, Op::N, 0.0, c));
            let gm = rate(&mut |c| gemm_crate(batch, k, n, &a, &b, c));
            let hand = rate(&mut |c| blocked(batch, k, n, &a, &b, c));
            // The three agree (the hand kernel is checked against matmul).
            let mut want = vec![0.0f32; batch * n];
            matmul(batch, k, n, &a, Op::N, &b, Op::N, 0.0, &mut want);
            blocked(batch, k, n, &a, &b, &mut c);
            let err = c
                .iter()
                .zip(&want)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f32::max);
            assert!(err < 1e-3, "hand-written kernel off by {err}");
            println!(
                "{{\"gemm\":\"{batch}x{k}x{n}\",\"matrixmultiply_gflops\":{mm:.1},\"gemm_crate_gflops\":{gm:.1},\"blocked_gflops\":{hand:.1},\"matrixmultiply_of_peak\":{:.2}}}",
                mm / peak
            );
        }
    }
}

fn update_timing() {
    let (obs_dim, act_dim) = (17, 6); // HalfCheetah's
    let mut rng = Rng::new(1, 0);
    for (width, batch) in [(64usize, 128usize), (128, 128), (256, 256)] {
        for droq in [false, true] {
            let base = if droq {
                SacSettings::droq()
            } else {
                SacSettings::default()
            };
            let settings = SacSettings {
                actor_hidden: vec![width, width],
                critic_hidden: vec![width, width],
                batch_size: batch,
                learning_starts: 0,
                actor_every: 1,
                ..base
            };
            let mut sac = Sac::new(obs_dim, act_dim, settings, 0).unwrap();
            let mut s: Vec<f64> = (0..obs_dim).map(|_| rng.normal()).collect();
            for _ in 0..2_000 {
                let a = sac.act(&s, true).unwrap();
                let next: Vec<f64> = (0..obs_dim).map(|_| rng.normal()).collect();
                sac.observe(&s, &a, rng.normal(), &next, false, false)
                    .unwrap();
                s = next;
            }
            let reps = (2e6 / (width * width * batch) as f64 * 50.0).clamp(10.0, 500.0) as u32;
            let us = time_ns(
                || {
                    sac.update().unwrap();
                },
                reps,
            ) / 1e3;
            println!(
                "{{\"sac_update\":\"{width}x{width} batch {batch}\",\"dropout_layer_norm\":{droq},\"us_per_update_with_actor\":{us:.0}}}"
            );
        }
    }
}

fn main() {
    let (peak, isa) = peak::gflops();
    println!("{{\"f32_peak_gflops\":{peak:.1},\"vectors\":\"{isa}\"}}");
    gemm_comparison(peak);
    update_timing();
}
