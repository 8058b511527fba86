//! The Gaussian policy a ~ N(mu(s; theta), sigma^2 I): its sampling, log-density and score.
use crate::rng::Rng;

const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gaussian {
    pub sigma: f64,
}

impl Gaussian {
    /// ln N(a; mu, sigma^2 I).
    pub fn log_density(&self, a: &[f64], mu: &[f64]) -> f64 {
        let sq: f64 = a.iter().zip(mu).map(|(a, m)| (a - m) * (a - m)).sum();
        -0.5 * sq / (self.sigma * self.sigma) - self.log_normaliser(a.len())
    }

    /// ln of the density's normalising constant, (2 pi sigma^2)^(d/2).
    pub fn log_normaliser(&self, dim: usize) -> f64 {
        dim as f64 * (self.sigma.ln() + LN_SQRT_2PI)
    }

    /// Draws `a = mu + sigma eps` into `a`, returning its log-density.
    pub fn sample(&self, mu: &[f64], rng: &mut Rng, a: &mut [f64]) -> f64 {
        for (a_i, m) in a.iter_mut().zip(mu) {
            *a_i = m + self.sigma * rng.normal();
        }
        self.log_density(a, mu)
    }

    /// d ln pi / d mu = (a - mu) / sigma^2: the output deltas whose back-propagation through mu
    /// gives grad_theta ln pi = J_mu^T (a - mu) / sigma^2.
    pub fn score_wrt_mean(&self, a: &[f64], mu: &[f64], out: &mut [f64]) {
        let inv_var = 1.0 / (self.sigma * self.sigma);
        for ((o, a), m) in out.iter_mut().zip(a).zip(mu) {
            *o = (a - m) * inv_var;
        }
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // index loops read best beside the formulas
mod tests {
    use super::*;
    use crate::kernels::Simd;
    use crate::network::{Forward, Mlp};

    #[test]
    fn log_density_is_the_normal_one() {
        let p = Gaussian { sigma: 2.0 };
        // 1-D: ln(1/(2 sqrt(2 pi))) - (1.5)^2 / 8
        let want = -(2.0f64).ln() - 0.5 * (2.0 * std::f64::consts::PI).ln() - 2.25 / 8.0;
        assert!((p.log_density(&[1.5], &[0.0]) - want).abs() < 1e-14);
    }

    #[test]
    fn score_through_the_network_matches_finite_differences() {
        let simd = Simd::detect();
        let mut rng = Rng::new(8, 0);
        let mut actor = Mlp::new(4, 7, 3, &mut rng).unwrap();
        for p in actor.params.iter_mut() {
            *p += 0.2 * rng.normal();
        }
        let policy = Gaussian { sigma: 0.7 };
        let s = [0.3, -0.2, 0.9, 0.1];
        let a = [0.5, -1.0, 0.2];
        let logp = |net: &Mlp| {
            let mut f = Forward::default();
            net.forward(simd, &s, &mut f);
            policy.log_density(&a, &f.y[..3])
        };
        let mut fwd = Forward::default();
        actor.forward(simd, &s, &mut fwd);
        let mut delta = [0.0; 3];
        policy.score_wrt_mean(&a, &fwd.y, &mut delta);
        let mut grad = vec![0.0; actor.params.len()];
        actor.accumulate_gradient(simd, &s, &fwd, 0, &delta, 1.0, &mut Vec::new(), &mut grad);
        for k in 0..grad.len() {
            let (mut plus, mut minus) = (actor.clone(), actor.clone());
            plus.params[k] += 1e-6;
            minus.params[k] -= 1e-6;
            let numeric = (logp(&plus) - logp(&minus)) / 2e-6;
            assert!(
                (numeric - grad[k]).abs() < 1e-6 * (1.0 + numeric.abs()),
                "param {k}"
            );
        }
    }

    #[test]
    fn samples_have_the_policys_spread() {
        let p = Gaussian { sigma: 5.0 };
        let mut rng = Rng::new(1, 1);
        let mut a = [0.0; 2];
        let n = 50_000;
        let mut sq = 0.0;
        for _ in 0..n {
            p.sample(&[1.0, -1.0], &mut rng, &mut a);
            sq += (a[0] - 1.0).powi(2) + (a[1] + 1.0).powi(2);
        }
        let var = sq / (2 * n) as f64;
        assert!((var - 25.0).abs() < 0.6, "variance {var}");
    }
}
