//! SAC's tanh-squashed Gaussian policy (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and
//! Applications", Appendix C): `u ~ N(mu, sigma^2)`, `a = tanh(u)`, and
//! `log pi(a|s) = sum_i [log N(u_i; mu_i, sigma_i) - log(1 - tanh(u_i)^2)]` (the change of
//! variables).
//!
//! The actor's output row is `[mu (act_dim) | log sigma (act_dim)]`; the log-std is clamped to
//! [`LOG_STD_MIN`, `LOG_STD_MAX`] (SB3's bounds), with no gradient where the clamp acts.
//! Samples are reparameterised, `u = mu + sigma * eps` with `eps ~ N(0, 1)` given by the caller.

/// SB3's clamp of the log standard deviation.
pub const LOG_STD_MIN: f32 = -20.0;
pub const LOG_STD_MAX: f32 = 2.0;

const HALF_LN_TAU: f32 = 0.918_938_5; // ln(2 pi) / 2

/// `log(1 - tanh(u)^2) = 2 (ln 2 - u - softplus(-2u))`: finite where `1 - tanh^2` rounds to 0.
pub fn log1m_tanh2(u: f32) -> f32 {
    let x = -2.0 * u;
    let softplus = x.max(0.0) + (-x.abs()).exp().ln_1p();
    2.0 * (std::f32::consts::LN_2 - u - softplus)
}

fn log_std(raw: f32) -> f32 {
    raw.clamp(LOG_STD_MIN, LOG_STD_MAX)
}

/// Samples `a = tanh(mu + sigma * eps)` for each row of `out` (`batch x 2 act_dim`) into `a`
/// (`batch x act_dim`) and `log pi(a|s)` of each row into `log_pi`.
pub fn sample(out: &[f32], eps: &[f32], act_dim: usize, a: &mut [f32], log_pi: &mut [f32]) {
    let rows = out.chunks_exact(2 * act_dim).zip(eps.chunks_exact(act_dim));
    for ((row, e), (a, lp)) in rows.zip(a.chunks_exact_mut(act_dim).zip(log_pi.iter_mut())) {
        let (mu, raw) = row.split_at(act_dim);
        *lp = 0.0;
        for i in 0..act_dim {
            let ls = log_std(raw[i]);
            let u = mu[i] + ls.exp() * e[i];
            a[i] = u.tanh();
            // log N(u; mu, sigma) with (u - mu) / sigma = eps, minus the tanh's log-Jacobian.
            *lp += -0.5 * e[i] * e[i] - ls - HALF_LN_TAU - log1m_tanh2(u);
        }
    }
}

/// The deterministic action `tanh(mu)` of each row.
pub fn mean_action(out: &[f32], act_dim: usize, a: &mut [f32]) {
    for (row, a) in out
        .chunks_exact(2 * act_dim)
        .zip(a.chunks_exact_mut(act_dim))
    {
        for (a, mu) in a.iter_mut().zip(&row[..act_dim]) {
            *a = mu.tanh();
        }
    }
}

/// The backward pass of [`sample`] for an objective `J(a, log pi)`: from `d_a = dJ/da` (per value)
/// and `d_log_pi = dJ/d(log pi)` (per row), writes `dJ/d(out)`:
/// `dJ/du = d_a (1 - a^2) + d_log_pi 2 a`, `dJ/dmu = dJ/du`,
/// `dJ/d(log sigma) = dJ/du sigma eps - d_log_pi` (0 where the clamp acts).
pub fn backward(
    out: &[f32],
    eps: &[f32],
    a: &[f32],
    act_dim: usize,
    d_a: &[f32],
    d_log_pi: &[f32],
    d_out: &mut [f32],
) {
    let rows = out
        .chunks_exact(2 * act_dim)
        .zip(d_out.chunks_exact_mut(2 * act_dim));
    let per_value = eps
        .chunks_exact(act_dim)
        .zip(a.chunks_exact(act_dim))
        .zip(d_a.chunks_exact(act_dim));
    for (((row, d_row), ((e, a), da)), &dlp) in rows.zip(per_value).zip(d_log_pi) {
        let (_, raw) = row.split_at(act_dim);
        let (d_mu, d_ls) = d_row.split_at_mut(act_dim);
        for i in 0..act_dim {
            // d(-log(1 - tanh(u)^2))/du = 2 tanh(u)
            let du = da[i] * (1.0 - a[i] * a[i]) + dlp * 2.0 * a[i];
            d_mu[i] = du;
            let clamped = !(LOG_STD_MIN..=LOG_STD_MAX).contains(&raw[i]);
            d_ls[i] = if clamped {
                0.0
            } else {
                du * log_std(raw[i]).exp() * e[i] - dlp
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn log_density_matches_the_change_of_variables_in_f64() {
        let mut rng = Rng::new(1, 0);
        let act_dim = 3;
        for _ in 0..200 {
            // Log-stds past the upper clamp included; u within f64's reach of atanh(tanh(u)).
            let out: Vec<f32> = (0..2 * act_dim)
                .map(|_| 1.2 * rng.normal() as f32)
                .collect();
            let eps: Vec<f32> = (0..act_dim).map(|_| rng.normal() as f32).collect();
            let (mut a, mut lp) = (vec![0.0; act_dim], [0.0f32]);
            sample(&out, &eps, act_dim, &mut a, &mut lp);
            // The density of a = tanh(u), u ~ N(mu, sigma): N(atanh(a); mu, sigma) / (1 - a^2).
            let mut direct = 0.0f64;
            for i in 0..act_dim {
                let (mu, sigma) = (
                    out[i] as f64,
                    (out[act_dim + i].min(LOG_STD_MAX) as f64).exp(),
                );
                let u = mu + sigma * eps[i] as f64;
                let a = u.tanh();
                let z = (a.atanh() - mu) / sigma;
                direct += -0.5 * z * z
                    - sigma.ln()
                    - 0.5 * (std::f64::consts::TAU).ln()
                    - (1.0 - a * a).ln();
            }
            let tol = 1e-4 * (1.0 + direct.abs());
            assert!(
                (lp[0] as f64 - direct).abs() < tol,
                "{} vs {direct} at {out:?} {eps:?}",
                lp[0]
            );
        }
        // Far in the tails, where 1 - tanh^2 is 0 in f32, the log-Jacobian stays exact.
        let exact = |u: f64| 2.0 * (2f64.ln() - u - (-2.0 * u).exp().ln_1p());
        for u in [-30.0f32, -9.0, 0.0, 0.3, 9.0, 30.0] {
            assert!(
                (log1m_tanh2(u) as f64 - exact(u as f64)).abs() < 1e-5 * (1.0 + u.abs() as f64)
            );
        }
        assert!(log1m_tanh2(30.0).is_finite() && (1.0 - 30f32.tanh().powi(2)) == 0.0);
    }

    #[test]
    fn backward_matches_finite_differences_and_the_clamp_stops_gradients() {
        let act_dim = 2;
        let mut rng = Rng::new(2, 0);
        let batch = 4;
        let mut out: Vec<f32> = (0..batch * 2 * act_dim)
            .map(|_| 0.5 * rng.normal() as f32)
            .collect();
        out[2 * act_dim + act_dim] = 3.0; // row 1's first log-std: above LOG_STD_MAX
        let eps: Vec<f32> = (0..batch * act_dim).map(|_| rng.normal() as f32).collect();
        let w: Vec<f32> = (0..batch * act_dim).map(|_| rng.normal() as f32).collect();
        let c: Vec<f32> = (0..batch).map(|_| rng.normal() as f32).collect();
        // J = sum(w * a) + sum(c * log pi)
        let j = |out: &[f32]| {
            let (mut a, mut lp) = (vec![0.0; batch * act_dim], vec![0.0; batch]);
            sample(out, &eps, act_dim, &mut a, &mut lp);
            let ja: f64 = w.iter().zip(&a).map(|(x, y)| (*x * *y) as f64).sum();
            ja + c
                .iter()
                .zip(&lp)
                .map(|(x, y)| (*x * *y) as f64)
                .sum::<f64>()
        };
        let (mut a, mut lp) = (vec![0.0; batch * act_dim], vec![0.0; batch]);
        sample(&out, &eps, act_dim, &mut a, &mut lp);
        let mut d_out = vec![0.0; out.len()];
        backward(&out, &eps, &a, act_dim, &w, &c, &mut d_out);
        for k in 0..out.len() {
            let h = 1e-3;
            let (mut up, mut down) = (out.clone(), out.clone());
            up[k] += h;
            down[k] -= h;
            let fd = (j(&up) - j(&down)) / (2.0 * h as f64);
            assert!(
                (d_out[k] as f64 - fd).abs() < 2e-3 * (1.0 + fd.abs()),
                "{k}: {} vs {fd}",
                d_out[k]
            );
        }
        assert_eq!(d_out[2 * act_dim + act_dim], 0.0);
        let mut m = vec![0.0; batch * act_dim];
        mean_action(&out, act_dim, &mut m);
        assert_eq!(m[0], out[0].tanh());
    }
}
