//! The SAC learner's matrix products and updates: `cargo bench -p felis-core --bench dense`
//! (prints JSON lines). Compares, at the learner's layer shapes, `sac::matmul` (the `gemm` crate
//! behind it) with matrixmultiply's sgemm, against this core's measured f32 multiply-add peak;
//! then times whole updates.
use felis_core::internals::{matmul, Op, Phase, Rng, Sac, SacSettings, Writer};
use std::hint::black_box;
use std::time::Instant;

#[path = "common/timing.rs"]
mod timing;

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

/// `matrixmultiply`'s sgemm (an earlier backend of the products; it packs both operands on every call):
/// `c = op(a) op(b)`, row-major.
#[allow(clippy::too_many_arguments)]
fn sgemm(m: usize, k: usize, n: usize, a: &[f32], op_a: Op, b: &[f32], op_b: Op, c: &mut [f32]) {
    assert!(a.len() >= m * k && b.len() >= k * n && c.len() >= m * n);
    let ((ars, acs), (brs, bcs)) = (strides(op_a, m, k), strides(op_b, k, n));
    // SAFETY: the slices hold the matrices the strides describe (checked above).
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            ars,
            acs,
            b.as_ptr(),
            brs,
            bcs,
            0.0,
            c.as_mut_ptr(),
            n as isize,
            1,
        )
    }
}

/// (row stride, column stride) of `op(x)`, a `rows x cols` matrix, in `x`'s row-major storage.
fn strides(op: Op, rows: usize, cols: usize) -> (isize, isize) {
    match op {
        Op::N => (cols as isize, 1),
        Op::T => (1, rows as isize),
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

/// GFLOP/s of `sac::matmul` and matrixmultiply for each layer
/// shape (batch x n_in x n_out: a critic's first layer, 37 = 31 observations + 6 actions, and the
/// hidden layers; 256 x 128: crossq-small's critics on their joint batch of 2 x 128 rows) and
/// product.
fn gemm_comparison() -> Vec<(String, &'static str, [f64; 2])> {
    let mut rows = Vec::new();
    let mut rng = Rng::new(0, 0);
    let mut randn = |n: usize| (0..n).map(|_| rng.normal() as f32).collect::<Vec<f32>>();
    for (batch, width) in [(128usize, 64usize), (128, 128), (256, 128), (256, 256)] {
        for (n_in, n_out) in [(37usize, width), (width, width)] {
            // A layer's three products: forward x W, the weights' gradient x^T dy, dy W^T.
            let (x, w, dy) = (
                randn(batch * n_in),
                randn(n_in * n_out),
                randn(batch * n_out),
            );
            let flop = 2.0 * (batch * n_in * n_out) as f64;
            let products = [
                ("forward", batch, n_in, n_out, &x, Op::N, &w, Op::N),
                ("weights", n_in, batch, n_out, &x, Op::T, &dy, Op::N),
                ("inputs", batch, n_out, n_in, &dy, Op::N, &w, Op::T),
            ];
            for (name, m, k, n, a, op_a, b, op_b) in products {
                let mut outs = [vec![0.0; m * n], vec![0.0; m * n]];
                let [o0, o1] = &mut outs;
                let mut ours = || matmul(m, k, n, a, op_a, b, op_b, 0.0, black_box(o0));
                let mut mm = || sgemm(m, k, n, a, op_a, b, op_b, black_box(o1));
                let r = rates(flop, &mut [&mut ours, &mut mm]);
                // The two agree.
                for other in &outs[1..] {
                    let err = other
                        .iter()
                        .zip(&outs[0])
                        .map(|(x, y)| (x - y).abs())
                        .fold(0.0, f32::max);
                    assert!(err < 1e-3, "{name} {m}x{k}x{n}: products differ by {err}");
                }
                rows.push((format!("{batch}x{n_in}x{n_out}"), name, [r[0], r[1]]));
            }
        }
    }
    rows
}

/// The learners timed: SAC, DroQ (dropout and LayerNorm in the critics) and CrossQ (batch
/// renormalisation, a joint batch of twice the rows through the critics, no target critics).
#[derive(Clone, Copy, Debug)]
enum Variant {
    Sac,
    Droq,
    CrossQ,
}

const VARIANTS: [Variant; 3] = [Variant::Sac, Variant::Droq, Variant::CrossQ];

/// A learner for felis/HalfCheetah-v0's shapes (31 observations, 6 actions) with `width x width`
/// hidden layers, the actor updating on every update, its buffer filled with 2000 random steps.
fn cheetah_learner(width: usize, batch: usize, variant: Variant, rng: &mut Rng) -> Sac {
    let (obs_dim, act_dim) = (31, 6);
    let base = match variant {
        Variant::Sac => SacSettings::default(),
        // the `droq` preset's settings
        Variant::Droq => SacSettings {
            updates_per_step: 20,
            actor_every: 20,
            learning_starts: 5_000,
            dropout: 0.01,
            layer_norm: true,
            ..SacSettings::default()
        },
        Variant::CrossQ => SacSettings {
            batch_norm: true,
            adam_beta1: 0.5,
            ..SacSettings::default()
        },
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
    sac
}

/// Updates of about 20 ms per round at these sizes.
fn reps_per_round(width: usize, batch: usize) -> u32 {
    (10.0 * (64 * 64 * 128) as f64 / (width * width * batch) as f64).clamp(1.0, 50.0) as u32
}

/// The whole update's best time at each shape, or (`updates WIDTH BATCH`) at one shape in 200
/// short rounds, whose best is a run the load did not interrupt: for comparing two builds,
/// interleaved.
fn update_timing() {
    let numbers: Vec<usize> = std::env::args().filter_map(|a| a.parse().ok()).collect();
    let (shapes, rounds) = match numbers[..] {
        [width, batch] => (vec![(width, batch)], 200),
        _ => (vec![(64usize, 128usize), (128, 128), (256, 256)], 20),
    };
    let mut rng = Rng::new(1, 0);
    for (width, batch) in shapes {
        for variant in VARIANTS {
            let mut sac = cheetah_learner(width, batch, variant, &mut rng);
            let reps = if rounds > 20 {
                2
            } else {
                reps_per_round(width, batch)
            };
            let us = timing::time_ns(
                || {
                    sac.update().unwrap();
                },
                reps,
                rounds,
            ) / 1e3;
            println!(
                "{{\"sac_update\":\"{width}x{width} batch {batch}\",\"variant\":\"{variant:?}\",\"us_per_update_with_actor\":{us:.0}}}"
            );
        }
    }
}

/// Where an update's time goes: each [`Phase`]'s microseconds per update (the best of 15 rounds,
/// phase by phase, so that a round the load slowed counts for none) and its share of their sum.
fn update_profile() {
    let mut rng = Rng::new(1, 0);
    for width in [64usize, 256] {
        for batch in [64usize, 128, 256] {
            for variant in VARIANTS {
                let mut sac = cheetah_learner(width, batch, variant, &mut rng);
                let reps = reps_per_round(width, batch);
                let mut best = [f64::INFINITY; Phase::ALL.len()];
                for round in 0..16 {
                    let mut sums = [0.0f64; Phase::ALL.len()];
                    for _ in 0..reps {
                        let mut last = Instant::now();
                        sac.update_marked(|phase| {
                            let now = Instant::now();
                            sums[phase as usize] += (now - last).as_nanos() as f64;
                            last = now;
                        })
                        .unwrap();
                    }
                    // Round 0 warms up.
                    for (b, s) in best.iter_mut().zip(sums).filter(|_| round > 0) {
                        *b = b.min(s / reps as f64 / 1e3);
                    }
                }
                let total: f64 = best.iter().sum();
                let shares: Vec<String> = Phase::ALL
                    .iter()
                    .map(|&p| {
                        let us = best[p as usize];
                        format!("\"{p:?}\":[{us:.0},{:.3}]", us / total)
                    })
                    .collect();
                println!(
                    "{{\"sac_profile\":\"{width}x{width} batch {batch}\",\"variant\":\"{variant:?}\",\"us_per_update\":{total:.0},\"us_and_share\":{{{}}}}}",
                    shares.join(",")
                );
            }
        }
    }
}

/// A 64-bit FNV-1a digest of each learner's whole state after 50 updates (actions 6 and 1, each
/// variant): two builds that print the same digests compute the same bits, so a speed-up can be
/// checked to leave the results alone.
fn update_digests() {
    let cases = [
        (6usize, Variant::Sac),
        (6, Variant::Droq),
        (6, Variant::CrossQ),
        (1, Variant::Sac),
    ];
    for (act_dim, variant) in cases {
        let mut rng = Rng::new(2, 0);
        let mut sac = cheetah_learner(64, 64, variant, &mut rng);
        if act_dim != 6 {
            let settings = sac.settings().clone();
            sac = Sac::new(31, act_dim, settings, 0).unwrap();
            for _ in 0..200 {
                let s: Vec<f64> = (0..31).map(|_| rng.normal()).collect();
                let a = sac.act(&s, true).unwrap();
                sac.observe(&s, &a, rng.normal(), &s, false, false).unwrap();
            }
        }
        for _ in 0..50 {
            sac.update().unwrap();
        }
        let mut w = Writer::new();
        sac.encode(&mut w);
        let digest = w
            .finish()
            .unwrap()
            .iter()
            .fold(0xcbf29ce484222325u64, |h, &b| {
                (h ^ b as u64).wrapping_mul(0x100000001b3)
            });
        println!("{{\"sac_digest\":\"actions {act_dim}\",\"variant\":\"{variant:?}\",\"fnv1a\":\"{digest:016x}\"}}");
    }
}

/// `cargo bench -p felis-core --bench dense [-- updates | profile | digest]`: the products and the
/// updates, or (with `updates`) only the updates, e.g. to profile them, or (with `profile`) the
/// share of each part of an update, or (with `digest`) digests of the learners' state.
fn main() {
    if std::env::args().any(|a| a == "updates") {
        return update_timing();
    }
    if std::env::args().any(|a| a == "profile") {
        return update_profile();
    }
    if std::env::args().any(|a| a == "digest") {
        return update_digests();
    }
    let before = peak::gflops();
    let rows = gemm_comparison();
    // The peak measured before and after the products: the best of both (the load varies).
    let (peak, isa) = (before.0.max(peak::gflops().0), before.1);
    println!("{{\"f32_peak_gflops\":{peak:.1},\"vectors\":\"{isa}\"}}");
    for (shape, product, [ours, mm]) in rows {
        println!(
            "{{\"gemm\":\"{shape}\",\"product\":\"{product}\",\"felis_gflops\":{ours:.1},\"felis_of_peak\":{:.2},\"matrixmultiply_gflops\":{mm:.1},\"matrixmultiply_of_peak\":{:.2}}}",
            ours / peak, mm / peak
        );
    }
    update_timing();
}
