//! The paper's two-layer perceptron: arctan hidden units, linear outputs, a bias input in each
//! layer; hidden weights start N(0, 1) and output weights 0 (section 4).
use crate::aligned::AlignedVec;
use crate::error::Result;
use crate::kernels::{self, Simd};
use crate::rng::Rng;

/// A two-layer arctan perceptron; `params` has the layout of the kernels' (`kernels/mod.rs`).
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    pub n_in: usize,
    pub n_hidden: usize,
    pub n_out: usize,
    pub params: AlignedVec,
}

/// The intermediate values of a forward pass over a batch, kept for the backward pass. The
/// buffers only grow (replayed windows vary in length every replay), so only the rows of the last
/// pass are meaningful: `rows` of them.
#[derive(Clone, Debug, Default)]
pub struct Forward {
    pub rows: usize,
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
    /// Allocates fallibly: a network too large for the memory is an error.
    pub fn new(n_in: usize, n_hidden: usize, n_out: usize, rng: &mut Rng) -> Result<Self> {
        let hidden = (n_in + 1) * n_hidden;
        let n = Self::n_params(n_in, n_hidden, n_out);
        let mut params = AlignedVec::zeros(n, "a network's parameters")?;
        for w in &mut params[..hidden] {
            *w = rng.normal();
        }
        Ok(Mlp {
            n_in,
            n_hidden,
            n_out,
            params,
        })
    }

    /// Forward pass over the states in `x` (`n_in` values each).
    /// The Euclidean norms of the hidden layer's and of the output layer's weights (biases
    /// included).
    pub fn layer_norms(&self) -> (f64, f64) {
        let split = (self.n_in + 1) * self.n_hidden;
        let norm = |w: &[f64]| w.iter().map(|x| x * x).sum::<f64>().sqrt();
        (norm(&self.params[..split]), norm(&self.params[split..]))
    }

    pub fn forward(&self, simd: Simd, x: &[f64], out: &mut Forward) {
        let batch = x.len() / self.n_in;
        let (hidden, outputs) = (batch * self.n_hidden, batch * self.n_out);
        for (buf, len) in [
            (&mut out.z, hidden),
            (&mut out.a, hidden),
            (&mut out.y, outputs),
        ] {
            if buf.len() < len {
                buf.resize(len, 0.0);
            }
        }
        out.rows = batch;
        kernels::hidden_layer(
            simd,
            &self.params,
            self.n_in,
            self.n_hidden,
            x,
            &mut out.z[..hidden],
            &mut out.a[..hidden],
        );
        kernels::output_layer(
            simd,
            &self.params,
            self.n_in,
            self.n_hidden,
            self.n_out,
            &out.a[..hidden],
            &mut out.y[..outputs],
        );
    }

    /// Back-propagates `delta_out` at row `row` of `fwd` to the hidden deltas `g`, before any
    /// parameter changes, and returns that row's hidden activations.
    fn hidden_row<'f>(
        &self,
        simd: Simd,
        fwd: &'f Forward,
        row: usize,
        delta_out: &[f64],
        g: &mut Vec<f64>,
    ) -> &'f [f64] {
        let h = self.n_hidden;
        g.resize(h, 0.0);
        let z = &fwd.z[row * h..(row + 1) * h];
        kernels::hidden_deltas(simd, &self.params, self.n_in, h, z, delta_out, g);
        &fwd.a[row * h..(row + 1) * h]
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
        let a = self.hidden_row(simd, fwd, row, delta_out, g);
        let (n_in, h) = (self.n_in, self.n_hidden);
        kernels::add_gradient(simd, target, n_in, h, x, a, delta_out, g, scale);
    }

    /// Alg. 1's trace step at state `x`: `trace := decay trace + beta grad`, then
    /// `params += d trace`, where grad is that of `sum_o delta_out[o] y_o` at row `row` of `fwd`.
    #[allow(clippy::too_many_arguments)]
    pub fn trace_step(
        &mut self,
        simd: Simd,
        x: &[f64],
        fwd: &Forward,
        row: usize,
        delta_out: &[f64],
        trace: &mut [f64],
        (decay, beta, d): (f64, f64, f64),
        g: &mut Vec<f64>,
    ) {
        let a = self.hidden_row(simd, fwd, row, delta_out, g);
        let (n_in, h) = (self.n_in, self.n_hidden);
        let p = &mut self.params;
        kernels::trace_step(simd, p, trace, n_in, h, x, a, delta_out, g, decay, beta, d);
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
        let a = self.hidden_row(simd, fwd, row, delta_out, g);
        let (n_in, h) = (self.n_in, self.n_hidden);
        kernels::add_gradient(simd, &mut self.params, n_in, h, x, a, delta_out, g, scale);
    }

    pub fn is_finite(&self, simd: Simd) -> bool {
        kernels::all_finite(simd, &self.params)
    }

    /// Every parameter times `factor` (weight decay's shrink).
    pub fn scale(&mut self, factor: f64) {
        self.params.iter_mut().for_each(|p| *p *= factor);
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // index loops read best beside the formulas
mod tests {
    use super::*;

    /// Every parameter's gradient of `sum_o c_o y_o` against central finite differences.
    fn check_gradient(n_in: usize, h: usize, n_out: usize, simd: Simd) {
        let mut rng = Rng::new(4, 0);
        let mut net = Mlp::new(n_in, h, n_out, &mut rng).unwrap();
        for p in net.params.iter_mut() {
            *p += 0.3 * rng.normal(); // output weights too, so every path is exercised
        }
        let x: Vec<f64> = (0..n_in).map(|_| rng.normal()).collect();
        let c: Vec<f64> = (0..n_out).map(|_| rng.normal()).collect();
        let objective = |net: &Mlp| -> f64 {
            let mut f = Forward::default();
            net.forward(simd, &x, &mut f);
            f.y[..n_out].iter().zip(&c).map(|(y, c)| y * c).sum()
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
    fn weights_start_on_a_cache_line_through_clones() {
        let mut rng = Rng::new(7, 0);
        let net = Mlp::new(31, 160, 1, &mut rng).unwrap();
        let mut copies = vec![net.clone()];
        let mut others = Vec::new(); // allocations in between move the next buffers
        for _ in 0..8 {
            copies.push(copies.last().unwrap().clone());
            others.push(vec![0u8; 40]);
        }
        for c in &copies {
            assert_eq!(c.params.as_ptr() as usize % 64, 0);
            assert_eq!(c, &net);
        }
    }

    #[test]
    fn forward_matches_the_definition_for_any_number_of_outputs() {
        // Any number of outputs, h not a multiple of 16 (the dot products' tails).
        let mut rng = Rng::new(6, 0);
        for n_out in [1, 2, 6, 8, 9] {
            let mut net = Mlp::new(5, 19, n_out, &mut rng).unwrap();
            for p in net.params.iter_mut() {
                *p += 0.3 * rng.normal();
            }
            for batch in 1..=26 {
                let x: Vec<f64> = (0..5 * batch).map(|_| rng.normal()).collect();
                for simd in Simd::available() {
                    let mut f = Forward::default();
                    net.forward(simd, &x, &mut f);
                    for s in 0..batch {
                        // the same bits as the state alone (act() and replays agree)
                        let mut one = Forward::default();
                        net.forward(simd, &x[s * 5..(s + 1) * 5], &mut one);
                        assert_eq!(&f.y[s * n_out..(s + 1) * n_out], &one.y[..n_out]);
                        let want = crate::kernels::reference::forward(
                            &net.params,
                            5,
                            19,
                            n_out,
                            &x[s * 5..],
                        );
                        for o in 0..n_out {
                            let got = f.y[s * n_out + o];
                            assert!((got - want[o]).abs() < 1e-12 * (1.0 + want[o].abs()));
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn fused_variants_give_the_same_forward_bits() {
        // A checkpoint continues identically on an AVX2 machine and an AVX-512 one: their
        // blocks split batches and columns differently, the arithmetic of each value is one.
        let fused: Vec<Simd> = Simd::available()
            .into_iter()
            .filter(|s| !matches!(s.name(), "sse2" | "baseline"))
            .collect();
        let mut rng = Rng::new(8, 0);
        for (h, n_out) in [(80, 6), (160, 1), (19, 9)] {
            let mut net = Mlp::new(31, h, n_out, &mut rng).unwrap();
            for p in net.params.iter_mut() {
                *p += 0.3 * rng.normal();
            }
            for batch in 1..=26 {
                let x: Vec<f64> = (0..31 * batch).map(|_| rng.normal()).collect();
                let outputs: Vec<Vec<f64>> = fused
                    .iter()
                    .map(|&simd| {
                        let mut f = Forward::default();
                        net.forward(simd, &x, &mut f);
                        f.y[..batch * n_out].to_vec()
                    })
                    .collect();
                for (simd, y) in fused.iter().zip(&outputs) {
                    assert_eq!(y, &outputs[0], "{} h {h} batch {batch}", simd.name());
                }
            }
        }
    }

    #[test]
    fn trace_step_is_decay_add_then_step() {
        let mut rng = Rng::new(12, 0);
        for simd in Simd::available() {
            let mut net = Mlp::new(4, 9, 3, &mut rng).unwrap();
            for p in net.params.iter_mut() {
                *p += 0.3 * rng.normal();
            }
            let x: Vec<f64> = (0..4).map(|_| rng.normal()).collect();
            let delta = [0.3, -0.2, 0.5];
            let trace: Vec<f64> = (0..net.params.len()).map(|_| rng.normal()).collect();
            let (decay, beta, d) = (0.891, 0.01, -0.7);
            let mut fwd = Forward::default();
            net.forward(simd, &x, &mut fwd);
            // by the definition: trace = decay trace + beta grad; params += d trace
            let mut want_trace: Vec<f64> = trace.iter().map(|y| decay * y).collect();
            net.accumulate_gradient(
                simd,
                &x,
                &fwd,
                0,
                &delta,
                beta,
                &mut Vec::new(),
                &mut want_trace,
            );
            let want: Vec<f64> = net
                .params
                .iter()
                .zip(&want_trace)
                .map(|(p, y)| p + d * y)
                .collect();
            let mut got_trace = trace.clone();
            let mut stepped = net.clone();
            stepped.trace_step(
                simd,
                &x,
                &fwd,
                0,
                &delta,
                &mut got_trace,
                (decay, beta, d),
                &mut Vec::new(),
            );
            for k in 0..want.len() {
                assert!((got_trace[k] - want_trace[k]).abs() < 1e-12, "trace {k}");
                assert!((stepped.params[k] - want[k]).abs() < 1e-12, "param {k}");
            }
        }
    }

    #[test]
    fn initialisation_is_the_papers() {
        let mut rng = Rng::new(0, 0);
        let net = Mlp::new(31, 160, 1, &mut rng).unwrap();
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
