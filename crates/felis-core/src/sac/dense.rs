//! Batched f32 multilayer perceptrons for SAC's actor and critics.
//!
//! A hidden layer is `Linear -> [Dropout] -> [LayerNorm] -> ReLU`, the order of DroQ (Hiraoka et
//! al. 2022, "Dropout Q-Functions for Doubly Efficient Reinforcement Learning"); the output layer
//! is linear. With batch normalisation (CrossQ's networks, Bhatt et al. 2024) every linear
//! layer's input is batch-renormalised first ([`batch_norm`]): the network's input, and each hidden
//! layer's output after its ReLU. Values are batch-major (`batch x width`, row-major); the
//! parameters of a network are one flat vector, so Adam, the Polyak average and checkpoints treat
//! them as one array; the running statistics of batch normalisation are kept apart
//! ([`batch_norm::Stats`]). Every matrix product goes through [`matmul`].
use super::batch_norm::{self, Mode, Running, Stats};
use super::matmul::{dot, matmul, matmul_bias, Op};
use crate::learner::{ActorLayer, InputNorm};
use crate::rng::Rng;

/// LayerNorm's variance floor (PyTorch's default).
pub const LAYER_NORM_EPS: f32 = 1e-5;

// ---------------------------------------------------------------------------------------------
// The layers, each a forward and a backward function over a batch.

/// `y = x W + b`: `x` is `batch x n_in`, `w` is `n_in x n_out` (input-major), `y` is
/// `batch x n_out`.
pub fn linear_forward(w: &[f32], b: &[f32], x: &[f32], batch: usize, y: &mut [f32]) {
    let (n_out, n_in) = (b.len(), w.len() / b.len());
    matmul_bias(batch, n_in, n_out, x, w, b, y);
}

/// Gradients of a linear layer from `dy = dL/dy`: `dw = x^T dy`, `db = sum over rows of dy`
/// (when `dw_db` is given) and `dx = dy W^T` (when `dx` is given). Both are overwritten.
pub fn linear_backward(
    w: &[f32],
    x: &[f32],
    dy: &[f32],
    batch: usize,
    n_out: usize,
    dw_db: Option<(&mut [f32], &mut [f32])>,
    dx: Option<&mut [f32]>,
) {
    let n_in = w.len() / n_out;
    if let Some((dw, db)) = dw_db {
        matmul(n_in, batch, n_out, x, Op::T, dy, Op::N, 0.0, dw);
        db.fill(0.0);
        for row in dy[..batch * n_out].chunks_exact(n_out) {
            for (d, g) in db.iter_mut().zip(row) {
                *d += g;
            }
        }
    }
    if let Some(dx) = dx {
        matmul(batch, n_out, n_in, dy, Op::N, w, Op::T, 0.0, dx);
    }
}

/// ReLU in place.
pub fn relu_forward(v: &mut [f32]) {
    for x in v {
        *x = x.max(0.0);
    }
}

/// ReLU's backward pass in place: `dv` passes where the ReLU's output `a` is positive.
pub fn relu_backward(a: &[f32], dv: &mut [f32]) {
    for (d, &x) in dv.iter_mut().zip(a) {
        // A select, not a branch: the compiler vectorises it.
        *d = if x > 0.0 { *d } else { 0.0 };
    }
}

/// Inverted dropout in place: each value is zeroed with probability `p` or scaled by
/// `1 / (1 - p)`; `mask` keeps the factor for the backward pass. Two 32-bit draws per `u64`.
pub fn dropout_forward(rng: &mut Rng, p: f32, v: &mut [f32], mask: &mut [f32]) {
    let threshold = (p as f64 * 4_294_967_296.0) as u64;
    let keep = 1.0 / (1.0 - p);
    let factor = |u: u32| if (u as u64) < threshold { 0.0 } else { keep };
    let mut pairs = mask.chunks_exact_mut(2);
    for pair in &mut pairs {
        let r = rng.next_u64();
        pair[0] = factor(r as u32);
        pair[1] = factor((r >> 32) as u32);
    }
    if let [last] = pairs.into_remainder() {
        *last = factor(rng.next_u64() as u32);
    }
    for (x, m) in v.iter_mut().zip(mask.iter()) {
        *x *= m;
    }
}

/// Dropout's backward pass in place: the same factors as forward.
pub fn dropout_backward(mask: &[f32], dv: &mut [f32]) {
    for (d, m) in dv.iter_mut().zip(mask) {
        *d *= m;
    }
}

/// LayerNorm over each row of `v` (`batch x n`), in place: `y = gain * (x - mean) / sqrt(var + eps)
/// + bias` with the population variance; keeps the normalised `xhat` and each row's `1 / std`.
pub fn layer_norm_forward(
    gain: &[f32],
    bias: &[f32],
    v: &mut [f32],
    xhat: &mut [f32],
    inv_std: &mut [f32],
) {
    let n = gain.len();
    for ((row, xh), r) in v
        .chunks_exact_mut(n)
        .zip(xhat.chunks_exact_mut(n))
        .zip(inv_std)
    {
        let mean = lane_sum(row, |x| x) / n as f32;
        let var = lane_sum(row, |x| (x - mean) * (x - mean)) / n as f32;
        *r = 1.0 / (var + LAYER_NORM_EPS).sqrt();
        for (((x, h), g), b) in row.iter_mut().zip(xh.iter_mut()).zip(gain).zip(bias) {
            *h = (*x - mean) * *r;
            *x = g * *h + b;
        }
    }
}

/// LayerNorm's backward pass in place (`dv`: `dL/dy` in, `dL/dx` out), with
/// `dx = r (dxhat - mean(dxhat) - xhat mean(dxhat xhat))`, `dxhat = dy gain`; the gain's and bias's
/// gradients are overwritten when given.
pub fn layer_norm_backward(
    gain: &[f32],
    xhat: &[f32],
    inv_std: &[f32],
    dv: &mut [f32],
    dgain_dbias: Option<(&mut [f32], &mut [f32])>,
) {
    let n = gain.len();
    if let Some((dg, db)) = dgain_dbias {
        dg.fill(0.0);
        db.fill(0.0);
        for (dy, xh) in dv.chunks_exact(n).zip(xhat.chunks_exact(n)) {
            for j in 0..n {
                dg[j] += dy[j] * xh[j];
                db[j] += dy[j];
            }
        }
    }
    for ((dy, xh), r) in dv
        .chunks_exact_mut(n)
        .zip(xhat.chunks_exact(n))
        .zip(inv_std)
    {
        let mean_d = dot(dy, gain) / n as f32;
        let mean_dx = lane_sum3(dy, gain, xh) / n as f32;
        for j in 0..n {
            dy[j] = r * (dy[j] * gain[j] - mean_d - xh[j] * mean_dx);
        }
    }
}

/// `sum f(x_i)` in 8 independent lanes (which the compiler vectorises), in a fixed order.
fn lane_sum(x: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut acc = [0.0f32; 8];
    let chunks = x.chunks_exact(8);
    let tail: f32 = chunks.remainder().iter().map(|&v| f(v)).sum();
    for c in chunks {
        for l in 0..8 {
            acc[l] += f(c[l]);
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// `sum x_i y_i z_i` in 8 lanes.
fn lane_sum3(x: &[f32], y: &[f32], z: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (xc, yc, zc) = (x.chunks_exact(8), y.chunks_exact(8), z.chunks_exact(8));
    let tail: f32 = (xc
        .remainder()
        .iter()
        .zip(yc.remainder())
        .zip(zc.remainder()))
    .map(|((a, b), c)| a * b * c)
    .sum();
    for ((a, b), c) in xc.zip(yc).zip(zc) {
        for l in 0..8 {
            acc[l] += a[l] * b[l] * c[l];
        }
    }
    acc.iter().sum::<f32>() + tail
}

// ---------------------------------------------------------------------------------------------
// The network.

/// Where one linear layer's parameters sit in the flat vector: `W` (`n_in x n_out`), `b`, for
/// a hidden layer with LayerNorm its gain and bias (`n_out` each, from `norm`), and with batch
/// normalisation the gain and bias of its input's (`n_in` each, from `bn`; its running
/// statistics from `stat` in [`Stats`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Slots {
    n_in: usize,
    n_out: usize,
    w: usize,
    b: usize,
    norm: Option<usize>,
    bn: Option<usize>,
    stat: usize,
}

/// The shape of a multilayer perceptron; its parameters live in a separate flat `Vec<f32>`.
#[derive(Clone, Debug, PartialEq)]
pub struct Mlp {
    layer_norm: bool,
    dropout: f32,
    batch_norm: bool,
    slots: Vec<Slots>,
    n_params: usize,
    n_stats: usize,
}

/// What a forward pass keeps for the backward pass, and its scratch; reused across calls.
#[derive(Clone, Debug, Default)]
pub struct Tape {
    batch: usize,
    /// The input of each linear layer (the network's input first), `batch x n_in`.
    inputs: Vec<Vec<f32>>,
    /// With batch normalisation: each linear layer's input before it (the network's input, then
    /// the ReLUs' outputs), and what its pass keeps.
    pre_bn: Vec<Vec<f32>>,
    bn: Vec<batch_norm::Cache>,
    /// Per hidden layer: the dropout factors (empty without dropout).
    masks: Vec<Vec<f32>>,
    /// Per hidden layer: LayerNorm's normalised values and each row's `1 / std` (empty without).
    xhat: Vec<Vec<f32>>,
    inv_std: Vec<Vec<f32>>,
    /// The network's output, `batch x n_out`.
    pub out: Vec<f32>,
    delta: Vec<f32>,
    delta_prev: Vec<f32>,
}

impl Mlp {
    /// `sizes` = `[n_in, hidden..., n_out]`, at least two entries, all positive; `dropout` in
    /// [0, 1). No batch normalisation.
    #[cfg(test)]
    pub fn new(sizes: &[usize], layer_norm: bool, dropout: f32) -> Self {
        Mlp::build(sizes, layer_norm, dropout, false)
    }

    /// [`new`](Self::new), with batch normalisation of every linear layer's input when
    /// `batch_norm`.
    pub fn build(sizes: &[usize], layer_norm: bool, dropout: f32, batch_norm: bool) -> Self {
        assert!(
            sizes.len() >= 2 && sizes.iter().all(|&s| s > 0),
            "bad sizes {sizes:?}"
        );
        let mut slots = Vec::new();
        let (mut at, mut stat) = (0, 0);
        for (l, pair) in sizes.windows(2).enumerate() {
            let (n_in, n_out) = (pair[0], pair[1]);
            let hidden = l + 2 < sizes.len();
            let (w, b) = (at, at + n_in * n_out);
            at = b + n_out;
            let norm = (hidden && layer_norm).then(|| {
                at += 2 * n_out;
                at - 2 * n_out
            });
            let bn = batch_norm.then(|| {
                at += 2 * n_in;
                at - 2 * n_in
            });
            slots.push(Slots {
                n_in,
                n_out,
                w,
                b,
                norm,
                bn,
                stat,
            });
            if batch_norm {
                stat += n_in;
            }
        }
        Mlp {
            layer_norm,
            dropout,
            batch_norm,
            slots,
            n_params: at,
            n_stats: stat,
        }
    }

    /// Running statistics for this network's batch normalisation (none without it).
    pub fn new_stats(&self) -> Stats {
        Stats::new(self.n_stats)
    }

    pub fn n_in(&self) -> usize {
        self.slots[0].n_in
    }
    pub fn n_out(&self) -> usize {
        self.slots[self.slots.len() - 1].n_out
    }
    pub fn n_params(&self) -> usize {
        self.n_params
    }

    /// The linear layers of the network of parameters `params` and batch normalisation's
    /// running statistics `stats` (unused without it), input first; a ReLU follows each hidden
    /// one. For networks without LayerNorm (the actor): it would not be among the layers.
    pub fn layers(&self, params: &[f32], stats: &Stats) -> Vec<ActorLayer> {
        assert!(
            !self.layer_norm,
            "a network with LayerNorm has more than its layers"
        );
        assert_eq!(
            params.len(),
            self.n_params,
            "parameter vector of another network"
        );
        self.slots
            .iter()
            .map(|s| ActorLayer {
                n_in: s.n_in,
                n_out: s.n_out,
                weight: params[s.w..s.b].to_vec(),
                bias: params[s.b..s.b + s.n_out].to_vec(),
                input_norm: s.bn.map(|g| {
                    let at = s.stat..s.stat + s.n_in;
                    InputNorm {
                        gain: params[g..g + s.n_in].to_vec(),
                        bias: params[g + s.n_in..g + 2 * s.n_in].to_vec(),
                        mean: stats.mean[at.clone()].to_vec(),
                        var: stats.var[at].to_vec(),
                    }
                }),
            })
            .collect()
    }

    /// PyTorch's default initialisation: weights and biases uniform in `+-1 / sqrt(n_in)`;
    /// LayerNorm's and batch normalisation's gain 1, bias 0.
    pub fn init(&self, rng: &mut Rng) -> Vec<f32> {
        let mut p = vec![0.0f32; self.n_params];
        for s in &self.slots {
            let bound = 1.0 / (s.n_in as f64).sqrt();
            for x in &mut p[s.w..s.b + s.n_out] {
                *x = ((2.0 * rng.uniform() - 1.0) * bound) as f32;
            }
            if let Some(g) = s.norm {
                p[g..g + s.n_out].fill(1.0);
            }
            if let Some(g) = s.bn {
                p[g..g + s.n_in].fill(1.0);
            }
        }
        p
    }

    /// The outputs for a batch of inputs (`batch x n_in`) of a network without batch
    /// normalisation. Dropout acts only when `dropout_rng` is given (training mode), drawing its
    /// masks from it.
    pub fn forward<'t>(
        &self,
        params: &[f32],
        x: &[f32],
        batch: usize,
        dropout_rng: Option<&mut Rng>,
        tape: &'t mut Tape,
    ) -> &'t [f32] {
        self.forward_with(params, x, batch, dropout_rng, None, tape)
    }

    /// [`forward`](Self::forward) of any network: `bn` says how batch normalisation normalises
    /// (required with it, ignored without it).
    pub fn forward_with<'t>(
        &self,
        params: &[f32],
        x: &[f32],
        batch: usize,
        mut dropout_rng: Option<&mut Rng>,
        bn: Option<Mode<'_>>,
        tape: &'t mut Tape,
    ) -> &'t [f32] {
        assert_eq!(
            params.len(),
            self.n_params,
            "parameter vector of another network"
        );
        assert_eq!(x.len(), batch * self.n_in(), "input of another shape");
        let n_layers = self.slots.len();
        tape.batch = batch;
        tape.inputs.resize(n_layers, Vec::new());
        for v in [&mut tape.masks, &mut tape.xhat, &mut tape.inv_std] {
            v.resize(n_layers - 1, Vec::new());
        }
        // With batch normalisation: the statistics to normalise by, and whether (and how) they
        // move; renormalising once `warmup` training passes are done.
        let mut bn = if self.batch_norm {
            let bn = bn.expect("a batch-normalised network needs a batch_norm::Mode");
            tape.pre_bn.resize(n_layers, Vec::new());
            tape.bn.resize(n_layers, batch_norm::Cache::default());
            Some(bn)
        } else {
            None
        };
        tape.inputs[0].clear();
        tape.inputs[0].extend_from_slice(x);
        for (l, s) in self.slots.iter().enumerate() {
            if let (Some(mode), Some(g)) = (bn.as_mut(), s.bn) {
                // The linear layer's input, batch-normalised in place of itself.
                std::mem::swap(&mut tape.pre_bn[l], &mut tape.inputs[l]);
                tape.inputs[l].resize(batch * s.n_in, 0.0);
                let (gain, bias) = (&params[g..g + s.n_in], &params[g + s.n_in..g + 2 * s.n_in]);
                let at = s.stat..s.stat + s.n_in;
                let (pre, out, cache) = (&tape.pre_bn[l], &mut tape.inputs[l], &mut tape.bn[l]);
                // Training moves this layer's running statistics in place; evaluation reads them.
                let running = match mode {
                    Mode::Train {
                        stats,
                        momentum,
                        warmup,
                    } => Running::Train {
                        renorm: stats.passes >= *warmup,
                        momentum: *momentum,
                        mean: &mut stats.mean[at.clone()],
                        var: &mut stats.var[at],
                    },
                    Mode::Eval(stats) => Running::Eval {
                        mean: &stats.mean[at.clone()],
                        var: &stats.var[at],
                    },
                };
                batch_norm::forward(gain, bias, pre, running, out, cache);
            }
            let (w, b) = (&params[s.w..s.b], &params[s.b..s.b + s.n_out]);
            let (done, rest) = tape.inputs.split_at_mut(l + 1);
            let y = match rest.first_mut() {
                Some(next) => next,
                None => &mut tape.out,
            };
            y.resize(batch * s.n_out, 0.0);
            linear_forward(w, b, &done[l], batch, y);
            if l + 1 == n_layers {
                break;
            }
            if let (Some(rng), true) = (dropout_rng.as_deref_mut(), self.dropout > 0.0) {
                tape.masks[l].resize(batch * s.n_out, 0.0);
                dropout_forward(rng, self.dropout, y, &mut tape.masks[l]);
            } else {
                tape.masks[l].clear();
            }
            if let Some(g) = s.norm {
                tape.xhat[l].resize(batch * s.n_out, 0.0);
                tape.inv_std[l].resize(batch, 0.0);
                let (gain, bias) = (
                    &params[g..g + s.n_out],
                    &params[g + s.n_out..g + 2 * s.n_out],
                );
                layer_norm_forward(gain, bias, y, &mut tape.xhat[l], &mut tape.inv_std[l]);
            }
            relu_forward(y);
        }
        if let Some(Mode::Train { stats, .. }) = bn {
            stats.passes += 1;
        }
        &tape.out
    }

    /// Backward pass of the last [`forward`](Self::forward) from `dy = dL/d(output)`: writes
    /// `dL/d(params)` into `grad` and `dL/d(input)` into `dx`, each when given.
    pub fn backward(
        &self,
        params: &[f32],
        tape: &mut Tape,
        dy: &[f32],
        grad: Option<&mut [f32]>,
        dx: Option<&mut [f32]>,
    ) {
        self.backward_to_inputs_from(params, tape, dy, grad, 0, dx)
    }

    /// [`backward`](Self::backward) with `dx` only the input gradient's columns `from..`
    /// (`batch x (n_in - from)`): SAC's actor needs dQ/da, not dQ/ds, and the state's columns
    /// were most of the first layer's input gradient.
    pub fn backward_to_inputs_from(
        &self,
        params: &[f32],
        tape: &mut Tape,
        dy: &[f32],
        mut grad: Option<&mut [f32]>,
        from: usize,
        dx: Option<&mut [f32]>,
    ) {
        let batch = tape.batch;
        assert_eq!(
            dy.len(),
            batch * self.n_out(),
            "output gradient of another shape"
        );
        if let Some(g) = grad.as_deref() {
            assert_eq!(g.len(), self.n_params, "gradient vector of another network");
        }
        if let Some(d) = dx.as_deref() {
            assert!(
                from < self.n_in(),
                "input columns from {from} of {}",
                self.n_in()
            );
            assert_eq!(
                d.len(),
                batch * (self.n_in() - from),
                "input gradient of another shape"
            );
        }
        tape.delta.clear();
        tape.delta.extend_from_slice(dy);
        for (l, s) in self.slots.iter().enumerate().rev() {
            let w = &params[s.w..s.b];
            let dw_db = grad.as_deref_mut().map(|g| {
                let (dw, rest) = g[s.w..s.b + s.n_out].split_at_mut(s.n_in * s.n_out);
                (dw, rest)
            });
            if l == 0 && s.bn.is_none() {
                linear_backward(w, &tape.inputs[0], &tape.delta, batch, s.n_out, dw_db, None);
                if let Some(dx) = dx {
                    // W's rows are its inputs: rows `from..` give those columns of `dy W^T`.
                    let w_from = &w[from * s.n_out..];
                    linear_backward(w_from, &[], &tape.delta, batch, s.n_out, None, Some(dx));
                }
                break;
            }
            if l == 0 {
                // Through the input's batch normalisation: its gain and bias, and dx.
                let g = s.bn.expect("batch-normalised");
                tape.delta_prev.resize(batch * s.n_in, 0.0);
                let dprev = &mut tape.delta_prev;
                linear_backward(
                    w,
                    &tape.inputs[0],
                    &tape.delta,
                    batch,
                    s.n_out,
                    dw_db,
                    Some(dprev),
                );
                let gain = &params[g..g + s.n_in];
                let dg_db = grad
                    .as_deref_mut()
                    .map(|gr| gr[g..g + 2 * s.n_in].split_at_mut(s.n_in));
                batch_norm::backward(gain, &tape.bn[0], dprev, dg_db);
                if let Some(dx) = dx {
                    let cols = s.n_in - from;
                    for (out, row) in dx.chunks_exact_mut(cols).zip(dprev.chunks_exact(s.n_in)) {
                        out.copy_from_slice(&row[from..]);
                    }
                }
                break;
            }
            tape.delta_prev.resize(batch * s.n_in, 0.0);
            let dprev = &mut tape.delta_prev;
            linear_backward(
                w,
                &tape.inputs[l],
                &tape.delta,
                batch,
                s.n_out,
                dw_db,
                Some(dprev),
            );
            if l > 0 {
                // Back through layer l's input batch normalisation, then hidden layer l - 1's
                // ReLU, LayerNorm and dropout.
                let h = l - 1;
                let relu_out = match s.bn {
                    Some(g) => {
                        let gain = &params[g..g + s.n_in];
                        let dg_db = grad
                            .as_deref_mut()
                            .map(|gr| gr[g..g + 2 * s.n_in].split_at_mut(s.n_in));
                        batch_norm::backward(gain, &tape.bn[l], dprev, dg_db);
                        &tape.pre_bn[l]
                    }
                    None => &tape.inputs[l],
                };
                relu_backward(relu_out, dprev);
                if let Some(g) = self.slots[h].norm {
                    let n = self.slots[h].n_out;
                    let dg_db = grad
                        .as_deref_mut()
                        .map(|gr| gr[g..g + 2 * n].split_at_mut(n));
                    let gain = &params[g..g + n];
                    layer_norm_backward(gain, &tape.xhat[h], &tape.inv_std[h], dprev, dg_db);
                }
                if !tape.masks[h].is_empty() {
                    dropout_backward(&tape.masks[h], dprev);
                }
            }
            std::mem::swap(&mut tape.delta, &mut tape.delta_prev);
        }
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
#[path = "dense_tests.rs"]
mod tests;
