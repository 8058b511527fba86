//! The hidden layer of a forward pass over a batch: register-blocked, input-major weights.
use super::arctan::atan_slice_generic;
use super::*;

/// Pre-activations of columns `c..c + CH` of `SB` states into rows of `h` values of `z`;
/// `states` are the states' rows, each of all `n_in` inputs (so `n_in` is their length).
#[inline(always)]
fn linear_block<M: MulAdd, const SB: usize, const CH: usize>(
    w: &[f64],
    h: usize,
    states: &[&[f64]; SB],
    c: usize,
    z: &mut [f64],
) {
    let n_in = states[0].len();
    let bias: &[f64; CH] = w[n_in * h + c..n_in * h + c + CH].try_into().unwrap();
    let mut acc = [*bias; SB];
    for (i, row) in w.chunks_exact(h).take(n_in).enumerate() {
        let w_c: &[f64; CH] = row[c..c + CH].try_into().unwrap();
        // In groups of four states: a loop over all of them, when as long as a vector, was
        // vectorised across the states (with gathers and scatters) instead of the columns.
        for (acc4, x4) in acc.chunks_mut(4).zip(states.chunks(4)) {
            for (acc_s, x) in acc4.iter_mut().zip(x4) {
                // Read at the point of use, so that it is broadcast from memory (a load)
                // rather than loaded and then broadcast from a register (an instruction on
                // a port the multiply-adds need): the first layer ran 10-25% faster with
                // AVX-512 and AVX2 at the paper's sizes. (NEON was not measured.)
                let x_s = x[i];
                for l in 0..CH {
                    acc_s[l] = M::madd(x_s, w_c[l], acc_s[l]);
                }
            }
        }
    }
    for (s, acc_s) in acc.iter().enumerate() {
        z[s * h + c..s * h + c + CH].copy_from_slice(acc_s);
    }
}

/// Columns from `*c` on, in blocks of `CH`, for as many whole blocks as fit in `h`.
#[inline(always)]
fn linear_blocks<M: MulAdd, const SB: usize, const CH: usize>(
    w: &[f64],
    h: usize,
    states: &[&[f64]; SB],
    c: &mut usize,
    z: &mut [f64],
) {
    while *c + CH <= h {
        linear_block::<M, SB, CH>(w, h, states, *c, z);
        *c += CH;
    }
}

/// Every column for the `SB` states of `x` from state `s`: the weights stream through once,
/// each multiplied by the inputs of all the block's states (`SB x CH` accumulators).
#[inline(always)]
fn linear_states<M: MulAdd, const SB: usize>(
    w: &[f64],
    n_in: usize,
    h: usize,
    x: &[f64],
    s: usize,
    z: &mut [f64],
) {
    const {
        assert!(
            matches!(M::COLS, 8 | 16 | 32),
            "blocks of 8, 16 or 32 columns"
        )
    };
    let states = state_rows::<SB>(x, n_in, s);
    let z = &mut z[s * h..];
    let mut c = 0;
    if M::COLS >= 32 {
        linear_blocks::<M, SB, 32>(w, h, &states, &mut c, z);
    }
    if M::COLS >= 16 {
        linear_blocks::<M, SB, 16>(w, h, &states, &mut c, z);
    }
    linear_blocks::<M, SB, 8>(w, h, &states, &mut c, z);
    linear_blocks::<M, SB, 1>(w, h, &states, &mut c, z);
}

#[inline(always)]
pub(super) fn linear_layer_generic<M: MulAdd>(
    w: &[f64],
    n_in: usize,
    h: usize,
    x: &[f64],
    z: &mut [f64],
) {
    let batch = x.len() / n_in;
    if batch == 0 {
        return;
    }
    const {
        assert!(
            M::ROWS <= 10,
            "the match below covers blocks of 1 to 10 states"
        )
    };
    for (s, sb) in blocks(batch, M::ROWS) {
        // 1 <= sb <= ROWS always; the clamp tells the compiler so, and it drops the other arms.
        match sb.clamp(1, M::ROWS) {
            1 => linear_states::<M, 1>(w, n_in, h, x, s, z),
            2 => linear_states::<M, 2>(w, n_in, h, x, s, z),
            3 => linear_states::<M, 3>(w, n_in, h, x, s, z),
            4 => linear_states::<M, 4>(w, n_in, h, x, s, z),
            5 => linear_states::<M, 5>(w, n_in, h, x, s, z),
            6 => linear_states::<M, 6>(w, n_in, h, x, s, z),
            7 => linear_states::<M, 7>(w, n_in, h, x, s, z),
            8 => linear_states::<M, 8>(w, n_in, h, x, s, z),
            9 => linear_states::<M, 9>(w, n_in, h, x, s, z),
            _ => linear_states::<M, 10>(w, n_in, h, x, s, z),
        }
    }
}

dispatched! {
    /// A linear layer over a batch: `z = [x 1] W` for input-major `W` of `(n_in + 1) x h` (row
    /// `n_in` the bias), `n_in` values per row of `x` and `h` per row of `z`.
    pub fn linear_layer(w: &[f64], n_in: usize, h: usize, x: &[f64], z: &mut [f64]) => linear_layer_generic
}

#[inline(always)]
fn hidden_layer_generic<M: MulAdd>(
    params: &[f64],
    n_in: usize,
    h: usize,
    x: &[f64],
    z: &mut [f64],
    a: &mut [f64],
) {
    let batch = x.len() / n_in;
    linear_layer_generic::<M>(&params[..(n_in + 1) * h], n_in, h, x, z);
    atan_slice_generic::<M>(&z[..batch * h], &mut a[..batch * h]);
}

dispatched! {
    /// Hidden layer over a batch: `z = [x 1] W1` and `a = atan(z)`, for the rows of `x`
    /// (`n_in` values each); `z` and `a` get `h` values per row.
    pub fn hidden_layer(params: &[f64], n_in: usize, h: usize, x: &[f64], z: &mut [f64], a: &mut [f64]) => hidden_layer_generic
}
