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

/// Best time per call in nanoseconds over 20 short rounds of `reps` calls (after one warm-up
/// round): on a shared CPU some rounds get the core to themselves.
fn time_ns(mut f: impl FnMut(), reps: u32) -> f64 {
    for _ in 0..reps {
        f();
    }
    let mut best = f64::INFINITY;
    for _ in 0..20 {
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
        // Many short rounds: on a shared CPU some of them get the core to themselves.
        let n = 200_000u64;
        let mut best = 0.0f64;
        let avx512 = is_x86_feature_detected!("avx512f");
        let fma = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
        if !avx512 && !fma {
            return (f64::NAN, "none");
        }
        for _ in 0..40 {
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

/// The `gemm` crate on one thread: `c = op(a) op(b)`, row-major (`matmul`'s contract, beta 0).
#[allow(clippy::too_many_arguments)]
fn gemm_crate(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    op_a: Op,
    b: &[f32],
    op_b: Op,
    c: &mut [f32],
) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n);
    // (row stride, column stride) of op(x), a rows x cols matrix, in x's row-major storage.
    let strides = |op: Op, rows: usize, cols: usize| match op {
        Op::N => (cols as isize, 1),
        Op::T => (1, rows as isize),
    };
    let ((ars, acs), (brs, bcs)) = (strides(op_a, m, k), strides(op_b, k, n));
    // SAFETY: the slices hold the matrices the strides describe (checked above).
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
            acs,
            ars,
            b.as_ptr(),
            bcs,
            brs,
            0.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

/// Best GFLOP/s of each of `fs` on one product of `flop` FLOPs, over rounds that take turns, so
/// that a shared CPU's load falls on all alike.
fn rates(flop: f64, fs: &mut [&mut dyn FnMut()]) -> Vec<f64> {
    let reps = (2e7 / flop).clamp(5.0, 2_000.0) as u32;
    let mut best = vec![f64::INFINITY; fs.len()];
    for _ in 0..7 {
        for (f, b) in fs.iter_mut().zip(&mut best) {
            let t = Instant::now();
            for _ in 0..reps {
                f();
            }
            *b = b.min(t.elapsed().as_nanos() as f64 / reps as f64);
        }
    }
    best.iter().map(|ns| flop / ns).collect()
}

/// GFLOP/s of matrixmultiply, the gemm crate and the hand-written kernel (forward shape only) for
/// each layer shape (batch x n_in x n_out) and product.
fn gemm_comparison() -> Vec<(String, &'static str, Vec<f64>)> {
    let mut rows = Vec::new();
    let mut rng = Rng::new(0, 0);
    let mut randn = |n: usize| (0..n).map(|_| rng.normal() as f32).collect::<Vec<f32>>();
    for batch in [64usize, 128, 256] {
        for (n_in, n_out) in [
            (23usize, 64usize),
            (32, 32),
            (64, 64),
            (128, 128),
            (256, 256),
        ] {
            // A layer's three products: forward x W, the weights' gradient x^T dy, dy W^T.
            let (x, w, dy) = (
                randn(batch * n_in),
                randn(n_in * n_out),
                randn(batch * n_out),
            );
            let size = batch.max(n_in) * n_in.max(n_out);
            let flop = 2.0 * (batch * n_in * n_out) as f64;
            let products = [
                ("forward", batch, n_in, n_out, &x, Op::N, &w, Op::N),
                ("weights", n_in, batch, n_out, &x, Op::T, &dy, Op::N),
                ("inputs", batch, n_out, n_in, &dy, Op::N, &w, Op::T),
            ];
            for (name, m, k, n, a, op_a, b, op_b) in products {
                let (mut out, mut out2, mut out3) =
                    (vec![0.0; size], vec![0.0; size], vec![0.0; size]);
                let mut mm = || matmul(m, k, n, a, op_a, b, op_b, 0.0, black_box(&mut out));
                let mut gm = || gemm_crate(m, k, n, a, op_a, b, op_b, black_box(&mut out2));
                let mut hand = || blocked(m, k, n, a, b, black_box(&mut out3));
                let r = if op_a == Op::N && op_b == Op::N {
                    rates(flop, &mut [&mut mm, &mut gm, &mut hand])
                } else {
                    let mut r = rates(flop, &mut [&mut mm, &mut gm]);
                    r.push(f64::NAN);
                    r
                };
                // The others agree with matmul.
                let mut want = vec![0.0f32; m * n];
                matmul(m, k, n, a, op_a, b, op_b, 0.0, &mut want);
                let mut got = vec![0.0f32; m * n];
                gemm_crate(m, k, n, a, op_a, b, op_b, &mut got);
                if op_a == Op::N && op_b == Op::N {
                    let mut hand_out = vec![0.0f32; m * n];
                    blocked(m, k, n, a, b, &mut hand_out);
                    let err = hand_out
                        .iter()
                        .zip(&want)
                        .map(|(x, y)| (x - y).abs())
                        .fold(0.0, f32::max);
                    assert!(err < 1e-3, "hand-written kernel off by {err}");
                }
                let err = got
                    .iter()
                    .zip(&want)
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0, f32::max);
                assert!(err < 1e-3, "gemm crate off by {err}");
                rows.push((format!("{batch}x{n_in}x{n_out}"), name, r));
            }
        }
    }
    rows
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
            // Rounds of about 20 ms.
            let reps = (10.0 * (64 * 64 * 128) as f64 / (width * width * batch) as f64)
                .clamp(1.0, 50.0) as u32;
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
    let before = peak::gflops();
    let rows = gemm_comparison();
    // The peak measured before and after the products: the best of both (the load varies).
    let (peak, isa) = (before.0.max(peak::gflops().0), before.1);
    println!("{{\"f32_peak_gflops\":{peak:.1},\"vectors\":\"{isa}\"}}");
    for (shape, product, r) in rows {
        let hand = if r[2].is_nan() {
            "null".to_string()
        } else {
            format!("{:.1}", r[2])
        };
        println!(
            "{{\"gemm\":\"{shape}\",\"product\":\"{product}\",\"matrixmultiply_gflops\":{:.1},\"gemm_crate_gflops\":{:.1},\"blocked_gflops\":{hand},\"matrixmultiply_of_peak\":{:.2},\"gemm_crate_of_peak\":{:.2}}}",
            r[0], r[1], r[0] / peak, r[1] / peak
        );
    }
    update_timing();
}
