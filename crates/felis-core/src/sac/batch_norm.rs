//! Batch renormalisation (Ioffe 2017, "Batch Renormalization: Towards Reducing Minibatch
//! Dependence in Batch-Normalized Models") as CrossQ uses it (Bhatt et al. 2024, "CrossQ: Batch
//! Normalization in Deep Reinforcement Learning for Greater Sample Efficiency and Simplicity"),
//! in SBX's arrangement: plain batch normalisation for the first `warmup` training passes, then
//! the batch statistics corrected toward the running ones by `r` and `d` (held fixed in the
//! gradient, as the paper says), clipped to `[1/3, 3]` and `[-5, 5]`.
//!
//! Values are batch-major (`batch x n`); each of the `n` features is normalised over the batch.
//! The running mean and variance are state, not parameters: they move by an exponential average
//! in training passes and normalise alone in evaluation passes.

/// The variance floor (SBX's BatchRenorm, flax's BatchNorm).
pub const EPS: f32 = 1e-3;
/// The bounds of the renormalisation's scale `r` (`[1/R_MAX, R_MAX]`) and shift `d`.
pub const R_MAX: f32 = 3.0;
pub const D_MAX: f32 = 5.0;
/// The running statistics' decay per training pass, and the training passes of plain batch
/// normalisation before the renormalisation starts (SBX's CrossQ defaults).
pub const MOMENTUM: f32 = 0.99;
pub const WARMUP: u64 = 100_000;

/// How a pass normalises: with the batch's statistics (training, updating the running ones) or
/// with the running ones alone (evaluation).
#[derive(Debug)]
pub enum Mode<'a> {
    /// Batch statistics; the running ones move by `running = momentum running + (1 - momentum)
    /// batch`, and after `warmup` such passes the statistics are renormalised. Counts the pass.
    Train {
        stats: &'a mut Stats,
        momentum: f32,
        warmup: u64,
    },
    /// The running statistics.
    Eval(&'a Stats),
}

impl<'a> Mode<'a> {
    /// Training with CrossQ's momentum and warm-up ([`MOMENTUM`], [`WARMUP`]).
    pub fn training(stats: &'a mut Stats) -> Self {
        Mode::Train {
            stats,
            momentum: MOMENTUM,
            warmup: WARMUP,
        }
    }
}

/// The running statistics of every batch-normalised layer of one network, end to end, and the
/// training passes so far (which switch the renormalisation on).
#[derive(Clone, Debug, PartialEq)]
pub struct Stats {
    pub mean: Vec<f32>,
    pub var: Vec<f32>,
    pub passes: u64,
}

impl Stats {
    /// Mean 0 and variance 1 for `n` features (flax's initial running statistics).
    pub fn new(n: usize) -> Self {
        Stats {
            mean: vec![0.0; n],
            var: vec![1.0; n],
            passes: 0,
        }
    }
}

/// What one layer's forward pass keeps for its backward pass. Per feature: the normaliser `s`
/// (`xhat = (x - m) / s`), `q = m - mean_batch`, `c` (see [`backward`]) and `r`; all of a pass
/// in evaluation mode have `q = c = 0`, `r = 1` and `train = false`.
#[derive(Clone, Debug, Default)]
pub struct Cache {
    pub xhat: Vec<f32>,
    s: Vec<f32>,
    q: Vec<f32>,
    c: Vec<f32>,
    r: Vec<f32>,
    train: bool,
}

/// A layer's running statistics as a pass uses them: training reads and moves them (with the
/// momentum, and renormalising once past the warm-up), evaluation only reads them.
pub enum Running<'a> {
    Train {
        mean: &'a mut [f32],
        var: &'a mut [f32],
        momentum: f32,
        renorm: bool,
    },
    Eval {
        mean: &'a [f32],
        var: &'a [f32],
    },
}

/// Normalises `x` (`batch x n`) into `y`: `y = gain (x - m) / s + bias`. Training: with the batch
/// mean `mu` and population variance `v`, `r = clip(sqrt(v + eps) / sqrt(var + eps))`, `d =
/// clip((mu - mean) / sqrt(var + eps))` once renormalising (else 1 and 0), `m = mu - d sqrt(v) / r`
/// and `s^2 = v / r^2 + eps`; evaluation: `m = mean`, `s^2 = var + eps`. `mean`, `var` are this
/// layer's running statistics (`running`).
pub fn forward(
    gain: &[f32],
    bias: &[f32],
    x: &[f32],
    running: Running<'_>,
    y: &mut [f32],
    cache: &mut Cache,
) {
    let n = gain.len();
    let batch = x.len() / n;
    for v in [&mut cache.s, &mut cache.q, &mut cache.c, &mut cache.r] {
        v.clear();
    }
    cache.train = matches!(running, Running::Train { .. });
    match running {
        Running::Train {
            mean,
            var,
            momentum,
            renorm,
        } => {
            let mut mu = vec![0.0f32; n];
            for row in x.chunks_exact(n) {
                for (m, v) in mu.iter_mut().zip(row) {
                    *m += v;
                }
            }
            mu.iter_mut().for_each(|m| *m /= batch as f32);
            let mut v = vec![0.0f32; n];
            for row in x.chunks_exact(n) {
                for ((acc, x), m) in v.iter_mut().zip(row).zip(&mu) {
                    *acc += (x - m) * (x - m);
                }
            }
            v.iter_mut().for_each(|acc| *acc /= batch as f32);
            for j in 0..n {
                let (r, d) = if renorm {
                    let running_std = (var[j] + EPS).sqrt();
                    let r = ((v[j] + EPS).sqrt() / running_std).clamp(1.0 / R_MAX, R_MAX);
                    (r, ((mu[j] - mean[j]) / running_std).clamp(-D_MAX, D_MAX))
                } else {
                    (1.0, 0.0)
                };
                let std = v[j].sqrt();
                cache.s.push((v[j] / (r * r) + EPS).sqrt());
                cache.q.push(-d * std / r);
                // [ours] A feature constant over the batch (a ReLU dead on all of it) has no
                // gradient through sqrt(v); SBX's formula would give 0 * inf there.
                cache.c.push(if std > 0.0 { d / (r * std) } else { 0.0 });
                cache.r.push(r);
                mean[j] = momentum * mean[j] + (1.0 - momentum) * mu[j];
                var[j] = momentum * var[j] + (1.0 - momentum) * v[j];
            }
            normalise(gain, bias, x, &mu, cache, y);
        }
        Running::Eval { mean, var } => {
            cache.s.extend(var.iter().map(|v| (v + EPS).sqrt()));
            cache.q.resize(n, 0.0);
            cache.c.resize(n, 0.0);
            cache.r.resize(n, 1.0);
            normalise(gain, bias, x, mean, cache, y);
        }
    }
}

/// `xhat = (x - centre - q) / s`, `y = gain xhat + bias`, row by row.
fn normalise(
    gain: &[f32],
    bias: &[f32],
    x: &[f32],
    centre: &[f32],
    cache: &mut Cache,
    y: &mut [f32],
) {
    let n = gain.len();
    cache.xhat.resize(x.len(), 0.0);
    let inv_s: Vec<f32> = cache.s.iter().map(|s| 1.0 / s).collect();
    for ((row, xh), out) in x
        .chunks_exact(n)
        .zip(cache.xhat.chunks_exact_mut(n))
        .zip(y.chunks_exact_mut(n))
    {
        for j in 0..n {
            xh[j] = (row[j] - centre[j] - cache.q[j]) * inv_s[j];
            out[j] = gain[j] * xh[j] + bias[j];
        }
    }
}

/// The backward pass in place (`dv`: `dL/dy` in, `dL/dx` out); the gain's and bias's gradients
/// (`sum dy xhat`, `sum dy`) are overwritten when given. Evaluation: `dx = g / s` with `g = dy
/// gain`. Training, through the batch's mean and variance (with `x - mu = s xhat + q`, `S1 = sum
/// g`, `T = sum g xhat` over the batch, N rows, `c = d / (r sqrt(v))`):
/// `dx = (g - S1 / N + (S1 c - T / (r^2 s)) (x - mu) / N) / s`.
pub fn backward(
    gain: &[f32],
    cache: &Cache,
    dv: &mut [f32],
    dgain_dbias: Option<(&mut [f32], &mut [f32])>,
) {
    let n = gain.len();
    let batch = dv.len() / n;
    if let Some((dg, db)) = dgain_dbias {
        dg.fill(0.0);
        db.fill(0.0);
        for (dy, xh) in dv.chunks_exact(n).zip(cache.xhat.chunks_exact(n)) {
            for j in 0..n {
                dg[j] += dy[j] * xh[j];
                db[j] += dy[j];
            }
        }
    }
    if !cache.train {
        for row in dv.chunks_exact_mut(n) {
            for j in 0..n {
                row[j] *= gain[j] / cache.s[j];
            }
        }
        return;
    }
    let (mut s1, mut t) = (vec![0.0f32; n], vec![0.0f32; n]);
    for (dy, xh) in dv.chunks_exact(n).zip(cache.xhat.chunks_exact(n)) {
        for j in 0..n {
            let g = dy[j] * gain[j];
            s1[j] += g;
            t[j] += g * xh[j];
        }
    }
    let nb = batch as f32;
    let coef: Vec<f32> = (0..n)
        .map(|j| {
            let (r, s) = (cache.r[j], cache.s[j]);
            (s1[j] * cache.c[j] - t[j] / (r * r * s)) / nb
        })
        .collect();
    for (dy, xh) in dv.chunks_exact_mut(n).zip(cache.xhat.chunks_exact(n)) {
        for j in 0..n {
            let centred = cache.s[j] * xh[j] + cache.q[j];
            let g = dy[j] * gain[j];
            dy[j] = (g - s1[j] / nb + coef[j] * centred) / cache.s[j];
        }
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn randn(rng: &mut Rng, n: usize, scale: f64, shift: f64) -> Vec<f32> {
        (0..n)
            .map(|_| (rng.normal() * scale + shift) as f32)
            .collect()
    }

    /// A pass over `x` from a copy of `stats`: its output, what it kept and the statistics after.
    fn pass(
        (gain, bias): (&[f32], &[f32]),
        x: &[f32],
        stats: &Stats,
        train: Option<(f32, bool)>,
    ) -> (Vec<f32>, Cache, Stats) {
        let (mut after, mut y, mut cache) = (stats.clone(), vec![0.0; x.len()], Cache::default());
        let running = match train {
            Some((momentum, renorm)) => Running::Train {
                mean: &mut after.mean,
                var: &mut after.var,
                momentum,
                renorm,
            },
            None => Running::Eval {
                mean: &stats.mean,
                var: &stats.var,
            },
        };
        forward(gain, bias, x, running, &mut y, &mut cache);
        (y, cache, after)
    }

    /// The mean and population variance of column `j` of `x` (`batch x n`), in f64.
    fn column_stats(x: &[f32], n: usize, j: usize) -> (f64, f64) {
        let col: Vec<f64> = x.iter().skip(j).step_by(n).map(|&v| v as f64).collect();
        let mu = col.iter().sum::<f64>() / col.len() as f64;
        (
            mu,
            col.iter().map(|c| (c - mu).powi(2)).sum::<f64>() / col.len() as f64,
        )
    }

    /// `(r, d)` per feature of a training pass over `x` with running statistics `stats`, in f64.
    fn renorm_factors(x: &[f32], n: usize, stats: &Stats, renorm: bool) -> Vec<(f64, f64)> {
        (0..n)
            .map(|j| {
                if !renorm {
                    return (1.0, 0.0);
                }
                let (mu, v) = column_stats(x, n, j);
                let run_std = (stats.var[j] as f64 + EPS as f64).sqrt();
                let r = ((v + EPS as f64).sqrt() / run_std).clamp(1.0 / 3.0, 3.0);
                (r, ((mu - stats.mean[j] as f64) / run_std).clamp(-5.0, 5.0))
            })
            .collect()
    }

    /// A training pass's `sum(w * y)` with `r` and `d` held at `rd`, in f64: `y = gain (x - m) / s
    /// + bias`, `m = mu - d sqrt(v) / r`, `s^2 = v / r^2 + eps`.
    fn frozen_rd_loss(gain: &[f32], bias: &[f32], x: &[f32], rd: &[(f64, f64)], w: &[f32]) -> f64 {
        let n = gain.len();
        let mut total = 0.0;
        for (j, &(r, d)) in rd.iter().enumerate() {
            let (mu, v) = column_stats(x, n, j);
            let (m, s) = (mu - d * v.sqrt() / r, (v / (r * r) + EPS as f64).sqrt());
            for (i, xi) in x.iter().skip(j).step_by(n).enumerate() {
                let y = gain[j] as f64 * (*xi as f64 - m) / s + bias[j] as f64;
                total += y * w[i * n + j] as f64;
            }
        }
        total
    }

    #[test]
    fn training_normalises_over_the_batch_and_moves_the_running_statistics() {
        let mut rng = Rng::new(3, 0);
        let (batch, n) = (64, 3);
        let x = randn(&mut rng, batch * n, 2.0, 5.0);
        let (gain, bias) = (vec![1.0; n], vec![0.0; n]);
        let (y, _, stats) = pass((&gain, &bias), &x, &Stats::new(n), Some((0.9, false)));
        for j in 0..n {
            let (mean, var) = column_stats(&y, n, j);
            assert!(mean.abs() < 1e-5, "{mean}");
            // v / (v + eps) for a column of variance about 4
            assert!((var - 1.0).abs() < 1e-3, "{var}");
            let (mu, v) = column_stats(&x, n, j);
            assert!((stats.mean[j] as f64 - 0.1 * mu).abs() < 1e-5);
            assert!((stats.var[j] as f64 - (0.9 + 0.1 * v)).abs() < 1e-4);
        }
        // Evaluation uses the running statistics alone: y = (x - mean) / sqrt(var + eps).
        let (out, _, same) = pass((&gain, &bias), &x, &stats, None);
        assert_eq!(same, stats);
        let expect = (x[0] - stats.mean[0]) / (stats.var[0] + EPS).sqrt();
        assert!((out[0] - expect).abs() < 1e-5);
    }

    #[test]
    fn renormalisation_corrects_toward_the_running_statistics_within_the_clips() {
        // A batch far from the running statistics of its first feature: r and d clip there.
        let mut rng = Rng::new(4, 0);
        let (batch, n) = (32, 2);
        let x = randn(&mut rng, batch * n, 1.0, 0.0);
        let stats = Stats {
            mean: vec![10.0, 0.1],
            var: vec![0.01, 2.0],
            passes: 0,
        };
        let (gain, bias) = (vec![1.0; n], vec![0.0; n]);
        let (y, _, _) = pass((&gain, &bias), &x, &stats, Some((0.99, true)));
        let rd = renorm_factors(&x, n, &stats, true);
        assert_eq!(rd[0], (3.0, -5.0));
        // The output is ((x - mu) / sigma) r + d per feature, up to eps.
        for (j, &(r, d)) in rd.iter().enumerate() {
            let (mu, v) = column_stats(&x, n, j);
            let sigma = (v + EPS as f64).sqrt();
            for i in 0..batch {
                let expect = (x[i * n + j] as f64 - mu) / sigma * r + d;
                let got = y[i * n + j] as f64;
                assert!(
                    (got - expect).abs() < 2e-2 * (1.0 + expect.abs()),
                    "{j} {i}"
                );
            }
        }
    }

    #[test]
    fn gradients_match_finite_differences_in_every_mode() {
        let mut rng = Rng::new(5, 0);
        let (batch, n) = (6, 4);
        let x = randn(&mut rng, batch * n, 1.5, 0.3);
        let gain = randn(&mut rng, n, 0.5, 1.0);
        let bias = randn(&mut rng, n, 0.5, 0.0);
        let w = randn(&mut rng, batch * n, 1.0, 0.0);
        let stats = |mean: [f32; 4], var: [f32; 4]| Stats {
            mean: mean.to_vec(),
            var: var.to_vec(),
            passes: 0,
        };
        // Plain batch normalisation; renormalisation near the batch's statistics (r and d
        // unclipped: the finite differences hold them at this batch's values, as the gradient
        // does by design); and far from them (clipped).
        for (stats, renorm) in [
            (Stats::new(n), false),
            (stats([0.2, 0.5, 0.0, 0.4], [1.5, 3.0, 2.0, 2.5]), true),
            (stats([9.0, -9.0, 0.0, 0.4], [0.01, 90.0, 2.0, 2.5]), true),
        ] {
            let (_, cache, _) = pass((&gain, &bias), &x, &stats, Some((0.99, renorm)));
            let mut dx = w.clone();
            let (mut dg, mut db) = (vec![0.0; n], vec![0.0; n]);
            backward(&gain, &cache, &mut dx, Some((&mut dg, &mut db)));
            let rd = renorm_factors(&x, n, &stats, renorm);
            let h = 1e-2f32;
            let central = |i: usize, f: &dyn Fn(&[f32]) -> f64, at: &[f32]| {
                let (mut plus, mut minus) = (at.to_vec(), at.to_vec());
                plus[i] += h;
                minus[i] -= h;
                (f(&plus) - f(&minus)) / (2.0 * h as f64)
            };
            for i in 0..x.len() {
                let numeric = central(i, &|x| frozen_rd_loss(&gain, &bias, x, &rd, &w), &x);
                let err = (dx[i] as f64 - numeric).abs();
                assert!(
                    err < 2e-3 * (1.0 + numeric.abs()),
                    "x[{i}]: {} vs {numeric}",
                    dx[i]
                );
            }
            for j in 0..n {
                let numeric = central(j, &|g| frozen_rd_loss(g, &bias, &x, &rd, &w), &gain);
                assert!((dg[j] as f64 - numeric).abs() < 1e-3 * (1.0 + numeric.abs()));
                let sum: f64 = w.iter().skip(j).step_by(n).map(|&v| v as f64).sum();
                assert!((db[j] as f64 - sum).abs() < 1e-4);
            }
        }
        // Evaluation: an affine map per feature.
        let (_, cache, _) = pass((&gain, &bias), &x, &stats([0.5; 4], [2.0; 4]), None);
        let mut dx = w.clone();
        backward(&gain, &cache, &mut dx, None);
        for i in 0..x.len() {
            let j = i % n;
            assert!((dx[i] - w[i] * gain[j] / (2.0f32 + EPS).sqrt()).abs() < 1e-6);
        }
    }
}
