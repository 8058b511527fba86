//! Back-propagation through one state, the gradient and trace updates, and the check that
//! the parameters they produce are finite.
use super::*;

#[inline(always)]
fn hidden_deltas_generic<M: MulAdd>(
    params: &[f64],
    n_in: usize,
    h: usize,
    z: &[f64],
    delta_out: &[f64],
    g: &mut [f64],
) {
    let w2 = &params[(n_in + 1) * h..];
    g.fill(0.0);
    for (&d, w_o) in delta_out.iter().zip(w2.chunks_exact(h + 1)) {
        for (g_j, &w) in g.iter_mut().zip(&w_o[..h]) {
            *g_j = M::madd(d, w, *g_j);
        }
    }
    // atan'(z) = 1 / (1 + z^2)
    for (g_j, &z_j) in g.iter_mut().zip(z) {
        *g_j /= M::madd(z_j, z_j, 1.0);
    }
}

dispatched! {
    /// Back-propagates output deltas of one state to its hidden units:
    /// `g_j = atan'(z_j) sum_o W2[o][j] delta_o`.
    pub fn hidden_deltas(params: &[f64], n_in: usize, h: usize, z: &[f64], delta_out: &[f64], g: &mut [f64]) => narrow hidden_deltas_generic
}

#[inline(always)]
fn axpy<M: MulAdd>(y: &mut [f64], c: f64, x: &[f64]) {
    for (y_i, &x_i) in y.iter_mut().zip(x) {
        *y_i = M::madd(c, x_i, *y_i);
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn add_gradient_generic<M: MulAdd>(
    target: &mut [f64],
    n_in: usize,
    h: usize,
    x: &[f64],
    a: &[f64],
    delta_out: &[f64],
    g: &[f64],
    scale: f64,
) {
    let (w1, w2) = target.split_at_mut((n_in + 1) * h);
    for (i, row) in w1.chunks_exact_mut(h).enumerate() {
        let x_i = if i < n_in { x[i] } else { 1.0 };
        axpy::<M>(row, scale * x_i, g);
    }
    for (&d, row) in delta_out.iter().zip(w2.chunks_exact_mut(h + 1)) {
        let c = scale * d;
        axpy::<M>(&mut row[..h], c, a);
        row[h] += c;
    }
}

dispatched! {
    /// `target += scale * gradient`, where the gradient (of `sum_o delta_o y_o` at one state with
    /// input `x`, hidden activations `a` and hidden deltas `g`) has the parameter layout.
    pub fn add_gradient(target: &mut [f64], n_in: usize, h: usize, x: &[f64], a: &[f64], delta_out: &[f64], g: &[f64], scale: f64) => narrow add_gradient_generic
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn trace_step_generic<M: MulAdd>(
    params: &mut [f64],
    trace: &mut [f64],
    n_in: usize,
    h: usize,
    x: &[f64],
    a: &[f64],
    delta_out: &[f64],
    g: &[f64],
    decay: f64,
    beta: f64,
    d: f64,
) {
    let (w1, w2) = params.split_at_mut((n_in + 1) * h);
    let (y1, y2) = trace.split_at_mut((n_in + 1) * h);
    for (i, (p_row, y_row)) in w1
        .chunks_exact_mut(h)
        .zip(y1.chunks_exact_mut(h))
        .enumerate()
    {
        let c = beta * if i < n_in { x[i] } else { 1.0 };
        for ((p, y), &g_j) in p_row.iter_mut().zip(y_row.iter_mut()).zip(g) {
            *y = M::madd(decay, *y, c * g_j);
            *p = M::madd(d, *y, *p);
        }
    }
    for ((&delta, p_row), y_row) in delta_out
        .iter()
        .zip(w2.chunks_exact_mut(h + 1))
        .zip(y2.chunks_exact_mut(h + 1))
    {
        let c = beta * delta;
        for ((p, y), &a_j) in p_row[..h].iter_mut().zip(y_row[..h].iter_mut()).zip(a) {
            *y = M::madd(decay, *y, c * a_j);
            *p = M::madd(d, *y, *p);
        }
        y_row[h] = M::madd(decay, y_row[h], c);
        p_row[h] = M::madd(d, y_row[h], p_row[h]);
    }
}

dispatched! {
    /// One step of an eligibility trace and its parameters, in one pass over both:
    /// `trace := decay trace + beta gradient`, then `params += d trace` (the gradient as in
    /// [`add_gradient`]). Three passes (scale, add, axpy) cost three times the memory traffic.
    pub fn trace_step(params: &mut [f64], trace: &mut [f64], n_in: usize, h: usize, x: &[f64], a: &[f64], delta_out: &[f64], g: &[f64], decay: f64, beta: f64, d: f64) => narrow trace_step_generic
}

#[inline(always)]
#[allow(clippy::extra_unused_type_parameters)] // M picks the compiled variant only
fn all_finite_generic<M: MulAdd>(x: &[f64]) -> bool {
    // p * 0 is NaN exactly for an infinite or NaN p; lane-wise sums of it vectorise, where a
    // short-circuiting search does not.
    // Four chains of eight lanes, so that the adds do not wait on each other.
    let (chunks, tail) = x.as_chunks::<32>();
    let mut acc = [0.0f64; 32];
    for c in chunks {
        for l in 0..32 {
            acc[l] += c[l] * 0.0;
        }
    }
    let tail = tail.iter().fold(0.0, |a, p| a + p * 0.0);
    (acc.iter().sum::<f64>() + tail).is_finite()
}

dispatched! {
    /// Whether every value is finite.
    pub fn all_finite(x: &[f64]) -> bool => all_finite_generic
}
