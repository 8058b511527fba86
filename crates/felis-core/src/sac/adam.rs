//! Adam (Kingma and Ba 2015, "Adam: A Method for Stochastic Optimization", Algorithm 1) with its
//! bias correction, in PyTorch's arrangement:
//! `theta -= lr / (1 - beta1^t) * m / (sqrt(v) / sqrt(1 - beta2^t) + eps)`. beta1 may be set
//! (CrossQ's is 0.5); it is a setting of the learner, not state of the optimiser.
use super::f32_codec;
use crate::codec::{Reader, Writer};
use crate::error::Result;

/// The paper's (and PyTorch's) defaults.
pub const BETA1: f64 = 0.9;
pub const BETA2: f64 = 0.999;
pub const EPS: f64 = 1e-8;

/// The moments of one parameter vector and the step count.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    m: Vec<f32>,
    v: Vec<f32>,
    t: u64,
    beta1: f64,
}

impl Adam {
    pub fn new(n: usize) -> Self {
        Adam {
            m: vec![0.0; n],
            v: vec![0.0; n],
            t: 0,
            beta1: BETA1,
        }
    }

    /// The same optimiser with the first moment's decay `beta1`.
    pub fn with_beta1(self, beta1: f64) -> Self {
        Adam { beta1, ..self }
    }

    /// One descent step of `params` along `grad` with learning rate `lr`.
    pub fn step(&mut self, params: &mut [f32], grad: &[f32], lr: f64) {
        assert!(
            params.len() == self.m.len() && grad.len() == self.m.len(),
            "Adam of another vector"
        );
        self.t += 1;
        // Alg. 1: bias corrections of the first and second moment estimates (in f64, then cast).
        let c1 = 1.0 - self.beta1.powf(self.t as f64);
        let c2 = 1.0 - BETA2.powf(self.t as f64);
        let step = (lr / c1) as f32;
        let inv_sqrt_c2 = (1.0 / c2.sqrt()) as f32;
        let (b1, b2, eps) = (self.beta1 as f32, BETA2 as f32, EPS as f32);
        for (((p, g), m), v) in params
            .iter_mut()
            .zip(grad)
            .zip(&mut self.m)
            .zip(&mut self.v)
        {
            *m = b1 * *m + (1.0 - b1) * g;
            *v = b2 * *v + (1.0 - b2) * g * g;
            *p -= step * *m / (v.sqrt() * inv_sqrt_c2 + eps);
        }
    }

    #[cfg(test)]
    pub fn steps(&self) -> u64 {
        self.t
    }

    pub fn encode(&self, w: &mut Writer) {
        w.u64(self.t);
        f32_codec::write(w, &self.m);
        f32_codec::write(w, &self.v);
    }

    /// The state of an optimiser of `n` parameters.
    pub fn decode(r: &mut Reader, n: usize, what: &str) -> Result<Self> {
        let t = r.u64()?;
        let m = f32_codec::read(r, n, &format!("{what}'s Adam first moments"))?;
        let v = f32_codec::read(r, n, &format!("{what}'s Adam second moments"))?;
        Ok(Adam {
            m,
            v,
            t,
            beta1: BETA1,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_match_the_formula_computed_in_f64() {
        let grads = [[0.5f32, -2.0, 1e-3], [0.1, -1.0, -4.0], [-0.3, 0.0, 2.0]];
        let lr = 1e-2;
        let mut adam = Adam::new(3);
        let mut p = [1.0f32, -1.0, 0.5];
        let (mut pe, mut m, mut v) = ([1.0f64, -1.0, 0.5], [0.0f64; 3], [0.0f64; 3]);
        for (t, g) in grads.iter().enumerate() {
            adam.step(&mut p, g, lr);
            let t = (t + 1) as i32;
            for i in 0..3 {
                let gi = g[i] as f64;
                m[i] = BETA1 * m[i] + (1.0 - BETA1) * gi;
                v[i] = BETA2 * v[i] + (1.0 - BETA2) * gi * gi;
                let m_hat = m[i] / (1.0 - BETA1.powi(t));
                let v_hat = v[i] / (1.0 - BETA2.powi(t));
                pe[i] -= lr * m_hat / (v_hat.sqrt() + EPS);
            }
            for i in 0..3 {
                assert!(
                    (p[i] as f64 - pe[i]).abs() < 1e-6,
                    "step {t}: {p:?} vs {pe:?}"
                );
            }
        }
        // The first step moves each parameter by the learning rate against its gradient's sign.
        let mut p = [0.0f32; 2];
        Adam::new(2).step(&mut p, &[3.0, -1e-4], 0.1);
        assert!(
            (p[0] + 0.1).abs() < 1e-6 && (p[1] - 0.1).abs() < 1e-4,
            "{p:?}"
        );
        assert_eq!(adam.steps(), 3);
    }

    #[test]
    fn another_beta1_is_the_formula_with_it() {
        let (b1, lr, g) = (0.5f64, 1e-2, [[0.5f32], [-1.5], [2.0]]);
        let mut adam = Adam::new(1).with_beta1(b1);
        let (mut p, mut pe, mut m, mut v) = ([1.0f32], 1.0f64, 0.0f64, 0.0f64);
        for (t, g) in g.iter().enumerate() {
            adam.step(&mut p, g, lr);
            let (gi, t) = (g[0] as f64, (t + 1) as i32);
            m = b1 * m + (1.0 - b1) * gi;
            v = BETA2 * v + (1.0 - BETA2) * gi * gi;
            pe -= lr * (m / (1.0 - b1.powi(t))) / ((v / (1.0 - BETA2.powi(t))).sqrt() + EPS);
            assert!((p[0] as f64 - pe).abs() < 1e-6, "step {t}: {p:?} vs {pe}");
        }
        let mut default = Adam::new(1);
        let mut q = [1.0f32];
        for g in &g {
            default.step(&mut q, g, lr);
        }
        assert_ne!(p, q);
    }

    #[test]
    fn minimises_a_quadratic_and_round_trips() {
        let mut adam = Adam::new(2);
        let mut p = [3.0f32, -2.0];
        for _ in 0..2000 {
            let g = [2.0 * (p[0] - 1.0), 8.0 * (p[1] + 0.5)];
            adam.step(&mut p, &g, 1e-2);
        }
        assert!(
            (p[0] - 1.0).abs() < 1e-2 && (p[1] + 0.5).abs() < 1e-2,
            "{p:?}"
        );

        let mut w = Writer::new();
        adam.encode(&mut w);
        let bytes = w.finish().unwrap();
        let mut r = Reader::open(&bytes).unwrap();
        assert_eq!(Adam::decode(&mut r, 2, "test").unwrap(), adam);
        let mut r = Reader::open(&bytes).unwrap();
        assert!(Adam::decode(&mut r, 3, "test").is_err());
    }
}
