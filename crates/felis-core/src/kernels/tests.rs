//! The kernels against their definitions and against each other, at every level this CPU runs.
#![allow(clippy::needless_range_loop)] // index loops read best beside the formulas

use super::arctan::{TAN_3PI_8, TAN_PI_8};
use super::output::output_layer_portable;
use super::*;
use crate::rng::Rng;

fn variants() -> Vec<Simd> {
    Simd::available()
}

fn ulp_distance(a: f64, b: f64) -> u64 {
    let (ia, ib) = (a.to_bits() as i64, b.to_bits() as i64);
    (ia - ib).unsigned_abs()
}

#[test]
fn atan_is_accurate_everywhere() {
    let mut rng = Rng::new(3, 0);
    let mut xs: Vec<f64> = vec![
        0.0,
        -0.0,
        TAN_PI_8,
        0.4142135624,
        TAN_3PI_8,
        1.0,
        -1.0,
        1e300,
        -1e-300,
    ];
    xs.extend((0..200_000).map(|_| {
        let mag = 10f64.powf(rng.uniform() * 16.0 - 8.0);
        if rng.uniform() < 0.5 {
            -mag
        } else {
            mag
        }
    }));
    xs.extend((0..100_000).map(|_| rng.uniform() * 8.0 - 4.0));
    // Densely where the reduced argument is largest, so the polynomial's error peaks: just
    // above tan(pi/8) and just above tan(3 pi/8). (A polynomial one degree lower passed
    // the samples above but failed here, at 3 ulp.)
    xs.extend((0..4_000_000).map(|_| TAN_PI_8 + rng.uniform() * 0.2));
    xs.extend((0..1_000_000).map(|_| TAN_3PI_8 + rng.uniform() * 0.8));
    for simd in variants() {
        let mut out = vec![0.0; xs.len()];
        atan_slice(simd, &xs, &mut out);
        let worst = xs
            .iter()
            .zip(&out)
            .map(|(x, y)| ulp_distance(x.atan(), *y))
            .max();
        assert!(
            worst.unwrap() <= 2,
            "{}: worst error {worst:?} ulp",
            simd.name()
        );
    }
    let mut out = [0.0; 3];
    atan_slice(
        Simd::detect(),
        &[f64::INFINITY, f64::NEG_INFINITY, f64::NAN],
        &mut out,
    );
    assert_eq!(out[0], std::f64::consts::FRAC_PI_2);
    assert_eq!(out[1], -std::f64::consts::FRAC_PI_2);
    assert!(out[2].is_nan());
}

fn random(rng: &mut Rng, n: usize) -> Vec<f64> {
    (0..n).map(|_| rng.normal()).collect()
}

#[test]
fn blocked_forward_matches_the_definition() {
    let mut rng = Rng::new(1, 0);
    // sizes with and without tails: hidden not a multiple of 8, batches across the block sizes
    for &(n_in, h, n_out) in &[
        (31, 80, 6),
        (31, 160, 1),
        (3, 13, 2),
        (1, 1, 1),
        (5, 9, 3),
        (4, 25, 2),
        (2, 40, 1),
    ] {
        let n_params = (n_in + 1) * h + n_out * (h + 1);
        let params = random(&mut rng, n_params);
        for batch in 0..=26 {
            let x = random(&mut rng, batch * n_in);
            for simd in variants() {
                let (mut z, mut a, mut y) = (
                    vec![0.0; batch * h],
                    vec![0.0; batch * h],
                    vec![0.0; batch * n_out],
                );
                hidden_layer(simd, &params, n_in, h, &x, &mut z, &mut a);
                output_layer(simd, &params, n_in, h, n_out, &a, &mut y);
                for s in 0..batch {
                    let want = reference::forward(&params, n_in, h, n_out, &x[s * n_in..]);
                    for o in 0..n_out {
                        let got = y[s * n_out + o];
                        let tol = 1e-12 * (1.0 + want[o].abs());
                        assert!(
                            (got - want[o]).abs() < tol,
                            "{} sizes {n_in},{h},{n_out} batch {batch}: {got} vs {}",
                            simd.name(),
                            want[o]
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn dot_products_sum_in_their_stated_order() {
    // The order is part of the results (a checkpoint continues bit for bit): lane l of
    // chain k takes j = 16 m + 4 k + l, chains are added (0 + 1) + (2 + 3), then lanes
    // (0 + 2) + (1 + 3), then the tail of fewer than 16 values.
    let mut rng = Rng::new(5, 0);
    for simd in variants() {
        let fused = !matches!(simd.name(), "sse2" | "baseline");
        let madd = |a: f64, b: f64, c: f64| if fused { a.mul_add(b, c) } else { a * b + c };
        for h in [1, 15, 16, 17, 80, 160, 37] {
            let n_in = 2;
            let params = random(&mut rng, (n_in + 1) * h + 3 * (h + 1));
            // batches 1-9: every block size of every level
            for batch in 1..=9 {
                let a = random(&mut rng, batch * h);
                let mut y = vec![0.0; batch * 3];
                output_layer(simd, &params, n_in, h, 3, &a, &mut y);
                let mut portable = vec![0.0; batch * 3];
                output_layer_portable(simd, &params, n_in, h, 3, &a, &mut portable);
                assert_eq!(
                    y,
                    portable,
                    "{} h {h} batch {batch}: intrinsics",
                    simd.name()
                );
                let w2 = &params[(n_in + 1) * h..];
                for s in 0..batch {
                    for o in 0..3 {
                        let (x, w) = (&a[s * h..(s + 1) * h], &w2[o * (h + 1)..(o + 1) * (h + 1)]);
                        let full = h / 16 * 16;
                        let mut acc = [[0.0; 4]; 4];
                        for m in (0..full).step_by(16) {
                            for k in 0..4 {
                                for l in 0..4 {
                                    let j = m + 4 * k + l;
                                    acc[k][l] = madd(x[j], w[j], acc[k][l]);
                                }
                            }
                        }
                        let mut tail = 0.0;
                        for j in full..h {
                            tail = madd(x[j], w[j], tail);
                        }
                        let v: Vec<f64> = (0..4)
                            .map(|l| (acc[0][l] + acc[1][l]) + (acc[2][l] + acc[3][l]))
                            .collect();
                        let want = (((v[0] + v[2]) + (v[1] + v[3])) + tail) + w[h];
                        assert_eq!(
                            y[s * 3 + o],
                            want,
                            "{} h {h} state {s} output {o}",
                            simd.name()
                        );
                    }
                }
            }
        }
    }
}

#[test]
fn a_row_does_not_depend_on_its_batch() {
    // Bit-identical results whatever block a state lands in: replays and act() agree exactly.
    // Across the variants too where they all fuse multiply-adds: AVX2 and AVX-512 block the
    // states and columns differently, and both must give the same bits.
    let mut rng = Rng::new(2, 0);
    let n_in = 31;
    for h in [80, 25, 7] {
        let params = random(&mut rng, (n_in + 1) * h + 6 * (h + 1));
        let x = random(&mut rng, 26 * n_in);
        let layer = |simd: Simd, x: &[f64]| {
            let rows = x.len() / n_in;
            let (mut z, mut a) = (vec![0.0; rows * h], vec![0.0; rows * h]);
            hidden_layer(simd, &params, n_in, h, x, &mut z, &mut a);
            (z, a)
        };
        let singles: Vec<Vec<(Vec<f64>, Vec<f64>)>> = variants()
            .into_iter()
            .map(|simd| {
                (0..26)
                    .map(|s| layer(simd, &x[s * n_in..(s + 1) * n_in]))
                    .collect()
            })
            .collect();
        for (simd, single) in variants().into_iter().zip(&singles) {
            for batch in 1..=26 {
                let (z, a) = layer(simd, &x[..batch * n_in]);
                for (s, (z1, a1)) in single.iter().enumerate().take(batch) {
                    let what = format!("{} h {h} batch {batch} state {s}", simd.name());
                    assert_eq!(&z[s * h..(s + 1) * h], &z1[..], "{what}");
                    assert_eq!(&a[s * h..(s + 1) * h], &a1[..], "{what}");
                }
            }
        }
        #[cfg(target_arch = "x86_64")]
        if let (Some(avx2), Some(avx512)) = (
            Simd::at_most("avx2+fma").filter(|s| s.name() == "avx2+fma"),
            Simd::at_most("avx512").filter(|s| s.name() == "avx512"),
        ) {
            assert_eq!(
                layer(avx2, &x),
                layer(avx512, &x),
                "avx2+fma vs avx512, h {h}"
            );
        }
    }
}

#[test]
fn every_choice_selects_a_level_and_auto_the_widest() {
    assert_eq!(Simd::CHOICES[0], "auto");
    for choice in Simd::CHOICES {
        assert!(Simd::choose(choice).is_some(), "{choice}");
    }
    assert_eq!(Simd::choose("auto"), Some(Simd::detect()));
    assert_eq!(Simd::choose("baseline"), Some(Simd::baseline()));
    assert_eq!(Simd::choose("avx1024"), None);
    assert_eq!(Simd::at_most("auto"), None, "auto is not a level");
}
