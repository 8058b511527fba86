//! The paper's two-layer perceptron: arctan hidden units, linear outputs, a bias input in each
//! layer; hidden weights start N(0, 1) and output weights 0 (section 4).
use crate::kernels::{self, Simd};
use crate::rng::Rng;

/// A two-layer arctan perceptron; `params` has the layout of [`crate::kernels`].
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    pub n_in: usize,
    pub n_hidden: usize,
    pub n_out: usize,
    pub params: Vec<f64>,
}

/// The intermediate values of a forward pass over a batch, kept for the backward pass.
#[derive(Clone, Debug, Default)]
pub struct Forward {
    /// hidden pre-activations, `n_hidden` per state
    pub z: Vec<f64>,
    /// hidden activations atan(z)
    pub a: Vec<f64>,
    /// outputs, `n_out` per state
    pub y: Vec<f64>,
}

impl Mlp {
    pub fn n_params(n_in: usize, n_hidden: usize, n_out: usize) -> usize {
        (n_in + 1) * n_hidden + n_out * (n_hidden + 1)
    }

    /// The paper's initialisation: hidden-layer weights (bias included) N(0, 1), output layer 0.
    pub fn new(n_in: usize, n_hidden: usize, n_out: usize, rng: &mut Rng) -> Self {
        let hidden = (n_in + 1) * n_hidden;
        let mut params = vec![0.0; Self::n_params(n_in, n_hidden, n_out)];
        for w in &mut params[..hidden] {
            *w = rng.normal();
        }
        Mlp {
            n_in,
            n_hidden,
            n_out,
            params,
        }
    }

    /// Forward pass over the states in `x` (`n_in` values each).
    pub fn forward(&self, simd: Simd, x: &[f64], out: &mut Forward) {
        let batch = x.len() / self.n_in;
        out.z.resize(batch * self.n_hidden, 0.0);
        out.a.resize(batch * self.n_hidden, 0.0);
        out.y.resize(batch * self.n_out, 0.0);
        kernels::hidden_layer(
            simd,
            &self.params,
            self.n_in,
            self.n_hidden,
            x,
            &mut out.z,
            &mut out.a,
        );
        kernels::output_layer(
            simd,
            &self.params,
            self.n_in,
            self.n_hidden,
            self.n_out,
            &out.a,
            &mut out.y,
        );
    }

    /// `target += scale * d(sum_o delta_out[o] y_o)/d params` at state `x`, row `row` of the
    /// forward pass `fwd` (made with these parameters). `g` is scratch of `n_hidden` values.
    /// `target` may be a trace vector of the same layout.
    #[allow(clippy::too_many_arguments)]
    pub fn accumulate_gradient(
        &self,
        simd: Simd,
        x: &[f64],
        fwd: &Forward,
        row: usize,
        delta_out: &[f64],
        scale: f64,
        g: &mut Vec<f64>,
        target: &mut [f64],
    ) {
        let h = self.n_hidden;
        g.resize(h, 0.0);
        let z = &fwd.z[row * h..(row + 1) * h];
        kernels::hidden_deltas(simd, &self.params, self.n_in, h, z, delta_out, g);
        let a = &fwd.a[row * h..(row + 1) * h];
        kernels::add_gradient(simd, target, self.n_in, h, x, a, delta_out, g, scale);
    }

    /// The same step applied to the parameters themselves: `params += scale * gradient`.
    #[allow(clippy::too_many_arguments)]
    pub fn step_along_gradient(
        &mut self,
        simd: Simd,
        x: &[f64],
        fwd: &Forward,
        row: usize,
        delta_out: &[f64],
        scale: f64,
        g: &mut Vec<f64>,
    ) {
        let h = self.n_hidden;
        g.resize(h, 0.0);
        let z = &fwd.z[row * h..(row + 1) * h];
        // All of the gradient is read (through g and fwd) before any parameter is written.
        kernels::hidden_deltas(simd, &self.params, self.n_in, h, z, delta_out, g);
        let a = &fwd.a[row * h..(row + 1) * h];
        kernels::add_gradient(
            simd,
            &mut self.params,
            self.n_in,
            h,
            x,
            a,
            delta_out,
            g,
            scale,
        );
    }

    /// Whether every parameter is finite: `p * 0` is NaN exactly for infinite or NaN `p`, and
    /// lane-wise sums of it vectorise where a short-circuiting `all` does not.
    pub fn is_finite(&self) -> bool {
        let mut acc = [0.0f64; 8];
        let chunks = self.params.chunks_exact(8);
        let tail = chunks.remainder().iter().fold(0.0, |a, p| a + p * 0.0);
        for c in chunks {
            for l in 0..8 {
                acc[l] += c[l] * 0.0;
            }
        }
        (acc.iter().sum::<f64>() + tail).is_finite()
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // index loops read best beside the formulas
mod tests {
    use super::*;

    /// Every parameter's gradient of `sum_o c_o y_o` against central finite differences.
    fn check_gradient(n_in: usize, h: usize, n_out: usize, simd: Simd) {
        let mut rng = Rng::new(4, 0);
        let mut net = Mlp::new(n_in, h, n_out, &mut rng);
        for p in net.params.iter_mut() {
            *p += 0.3 * rng.normal(); // output weights too, so every path is exercised
        }
        let x: Vec<f64> = (0..n_in).map(|_| rng.normal()).collect();
        let c: Vec<f64> = (0..n_out).map(|_| rng.normal()).collect();
        let objective = |net: &Mlp| -> f64 {
            let mut f = Forward::default();
            net.forward(simd, &x, &mut f);
            f.y.iter().zip(&c).map(|(y, c)| y * c).sum()
        };
        let mut fwd = Forward::default();
        net.forward(simd, &x, &mut fwd);
        let mut grad = vec![0.0; net.params.len()];
        net.accumulate_gradient(simd, &x, &fwd, 0, &c, 1.0, &mut Vec::new(), &mut grad);
        let eps = 1e-6;
        for k in 0..net.params.len() {
            let mut plus = net.clone();
            plus.params[k] += eps;
            let mut minus = net.clone();
            minus.params[k] -= eps;
            let numeric = (objective(&plus) - objective(&minus)) / (2.0 * eps);
            assert!(
                (numeric - grad[k]).abs() < 1e-6 * (1.0 + numeric.abs()),
                "param {k}: analytic {} vs numeric {numeric}",
                grad[k]
            );
        }
        // the in-place step is the same gradient
        let mut stepped = net.clone();
        stepped.step_along_gradient(simd, &x, &fwd, 0, &c, 0.5, &mut Vec::new());
        for k in 0..net.params.len() {
            let want = net.params[k] + 0.5 * grad[k];
            assert!((stepped.params[k] - want).abs() < 1e-12 * (1.0 + want.abs()));
        }
    }

    #[test]
    fn actor_and_critic_gradients_match_finite_differences() {
        for simd in Simd::available() {
            check_gradient(31, 80, 6, simd);
            check_gradient(31, 160, 1, simd);
            check_gradient(3, 5, 2, simd);
        }
    }

    #[test]
    fn initialisation_is_the_papers() {
        let mut rng = Rng::new(0, 0);
        let net = Mlp::new(31, 160, 1, &mut rng);
        let hidden = &net.params[..32 * 160];
        let mean = hidden.iter().sum::<f64>() / hidden.len() as f64;
        let var = hidden.iter().map(|w| (w - mean).powi(2)).sum::<f64>() / hidden.len() as f64;
        assert!(
            mean.abs() < 0.05 && (var - 1.0).abs() < 0.06,
            "N(0,1)? {mean} {var}"
        );
        assert!(net.params[32 * 160..].iter().all(|&w| w == 0.0));
    }
}
