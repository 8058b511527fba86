//! The output layer of a forward pass: dot products, in portable code and in x86-64 intrinsics.
use super::*;

/// `sum_j x_j y_j` in one chain, in order: the tail of a dot product. (A loop, not a fold:
/// a closure called from a function with target features may be compiled without them.)
#[inline(always)]
fn dot_tail<M: MulAdd>(x: &[f64], y: &[f64]) -> f64 {
    let mut t = 0.0;
    for (&a, &b) in x.iter().zip(y) {
        t = M::madd(a, b, t);
    }
    t
}

/// Dot product in four chains of four lanes (Rust will not reassociate a plain sum into vector
/// lanes by itself, and one chain would wait on the multiply-add latency), reduced in a fixed
/// order so that results do not depend on the batch. Lane `4k + l` of `acc` is lane `l` of
/// chain `k`: one flat array, which the compiler keeps in whole vector registers.
#[inline(always)]
fn dot<M: MulAdd>(x: &[f64], y: &[f64]) -> f64 {
    debug_assert_eq!(x.len(), y.len(), "a dot product of equal lengths");
    let (xc, x_tail) = x.as_chunks::<16>();
    let (yc, y_tail) = y.as_chunks::<16>();
    let mut acc = [0.0f64; 16];
    for (xa, ya) in xc.iter().zip(yc) {
        for j in 0..16 {
            acc[j] = M::madd(xa[j], ya[j], acc[j]);
        }
    }
    let tail = dot_tail::<M>(x_tail, y_tail);
    let v: [f64; 4] = std::array::from_fn(|l| (acc[l] + acc[4 + l]) + (acc[8 + l] + acc[12 + l]));
    ((v[0] + v[2]) + (v[1] + v[3])) + tail
}

#[inline(always)]
fn output_layer_generic<M: MulAdd>(
    params: &[f64],
    n_in: usize,
    h: usize,
    n_out: usize,
    a: &[f64],
    y: &mut [f64],
) {
    let w2 = &params[(n_in + 1) * h..];
    for (a_row, y_row) in a.chunks_exact(h).zip(y.chunks_exact_mut(n_out)) {
        for (y_o, w_o) in y_row.iter_mut().zip(w2.chunks_exact(h + 1)) {
            *y_o = dot::<M>(a_row, &w_o[..h]) + w_o[h];
        }
    }
}

dispatched! {
    /// [`output_layer`] in portable code: what the baseline level runs, and the reference for
    /// the intrinsics of x86-64's AVX2 and AVX-512 levels.
    pub fn output_layer_portable(params: &[f64], n_in: usize, h: usize, n_out: usize, a: &[f64], y: &mut [f64]) => narrow output_layer_generic
}

/// Linear output layer over a batch: `y = [a 1] W2^T`, `n_out` values per row of `a`.
pub fn output_layer(
    simd: Simd,
    params: &[f64],
    n_in: usize,
    h: usize,
    n_out: usize,
    a: &[f64],
    y: &mut [f64],
) {
    // One contract for every level (the portable code and the intrinsics fail differently).
    assert_eq!(y.len(), a.len() / h * n_out, "n_out outputs per row of a");
    if n_out == 0 {
        return;
    }
    match simd.0 {
        // SAFETY (both arms): as in `dispatched!`, a `Simd` holds these levels only when the
        // CPU reported the instructions they use.
        #[cfg(target_arch = "x86_64")]
        Level::Avx512 => unsafe { avx512_output::output_layer(params, n_in, h, n_out, a, y) },
        #[cfg(target_arch = "x86_64")]
        Level::Avx2Fma => unsafe { avx2_output::output_layer(params, n_in, h, n_out, a, y) },
        Level::Baseline => output_layer_portable(simd, params, n_in, h, n_out, a, y),
    }
}

/// Defines, in a module of x86-64 intrinsics, the output layer compiled with `$features`:
/// `dots::<SB>`, output `o` of `SB` states at once (each load of the weights shared by the
/// block), in [`dot`]'s arithmetic to the bit, with its four chains of four lanes held in
/// `$per16` registers of type `$vec` per state (`$load` fills one from a slice, `$zero` clears
/// one, `$fmadd` is the multiply-add, `$reduce` adds one state's registers in `dot`'s order);
/// then `output_layer`, for each output the batch in blocks of at most the last of the block
/// sizes `$sb`. (A macro, as the block size must be a constant and the calls must stay within
/// the target features.)
#[cfg(target_arch = "x86_64")]
macro_rules! output_layer_in_blocks {
    (
        $features:literal,
        $vec:ty,
        $per16:literal,
        $load:ident,
        $zero:ident,
        $fmadd:ident,
        $reduce:ident,
        $($sb:literal),+
    ) => {
        /// Output `o` of the `SB` states of `a` from state `s`.
        #[target_feature(enable = $features)]
        #[allow(clippy::too_many_arguments)]
        fn dots<const SB: usize>(
            a: &[f64],
            h: usize,
            s: usize,
            w_o: &[f64],
            n_out: usize,
            o: usize,
            y: &mut [f64],
        ) {
            const LANES: usize = 16 / $per16;
            let rows = super::state_rows::<SB>(a, h, s);
            let (chunks, w_tail) = w_o[..h].as_chunks::<16>();
            let mut acc: [[$vec; $per16]; SB] = [[$zero(); $per16]; SB];
            for (k, w) in chunks.iter().enumerate() {
                let mut wc: [$vec; $per16] = [$zero(); $per16];
                for c in 0..$per16 {
                    wc[c] = $load(&w[LANES * c..]);
                }
                for r in 0..SB {
                    let x = &rows[r][16 * k..];
                    for c in 0..$per16 {
                        acc[r][c] = $fmadd($load(&x[LANES * c..]), wc[c], acc[r][c]);
                    }
                }
            }
            let full = chunks.len() * 16;
            for r in 0..SB {
                let tail = super::dot_tail::<super::Fused>(&rows[r][full..], w_tail);
                y[(s + r) * n_out + o] = ($reduce(acc[r]) + tail) + w_o[h];
            }
        }

        #[target_feature(enable = $features)]
        pub(super) fn output_layer(
            params: &[f64],
            n_in: usize,
            h: usize,
            n_out: usize,
            a: &[f64],
            y: &mut [f64],
        ) {
            const MAX: usize = [$($sb),+][[$($sb),+].len() - 1];
            let batch = a.len() / h;
            let w2 = &params[(n_in + 1) * h..];
            for (o, w_o) in w2.chunks_exact(h + 1).take(n_out).enumerate() {
                for (s, sb) in super::blocks(batch, MAX) {
                    // 1 <= sb <= MAX: the clamp tells the compiler so, and `_` is never taken.
                    match sb.clamp(1, MAX) {
                        $($sb => dots::<$sb>(a, h, s, w_o, n_out, o, y),)+
                        _ => unreachable!(),
                    }
                }
            }
        }
    };
}

/// The output layer on AVX-512 (and below, on AVX2), in intrinsics: [`dot`]'s arithmetic to the
/// bit (its four chains of four lanes are two 512-bit registers per state, or four 256-bit
/// ones), for blocks of states that share each load of the weights. Written as plain Rust, the
/// compiler kept these dot products in 128-bit registers, bound by their loads (25 ns for one
/// of 160 values). Measured over a replay's window (10 states, 6 outputs of 80; 11 states, 1
/// output of 160): 875 and 311 ns in plain Rust with AVX2, 562 and 181 ns in AVX2 intrinsics,
/// 410 and 118 ns in AVX-512 ones.
#[cfg(target_arch = "x86_64")]
mod avx512_output {
    use std::arch::x86_64::*;

    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
    fn load8(x: &[f64]) -> __m512d {
        let x: &[f64; 8] = x[..8].try_into().unwrap();
        _mm512_set_pd(x[7], x[6], x[5], x[4], x[3], x[2], x[1], x[0])
    }

    /// One state's sum: lanes 0-7 are chains 0 and 1 of `dot`, lanes 8-15 chains 2 and 3;
    /// `v[l] = (chain 0 + chain 1) + (chain 2 + chain 3)`, lane by lane, then the lanes.
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
    fn reduce([lo, hi]: [__m512d; 2]) -> f64 {
        let c01 = _mm256_add_pd(_mm512_castpd512_pd256(lo), _mm512_extractf64x4_pd::<1>(lo));
        let c23 = _mm256_add_pd(_mm512_castpd512_pd256(hi), _mm512_extractf64x4_pd::<1>(hi));
        super::avx2_output::lanes_sum(_mm256_add_pd(c01, c23))
    }

    output_layer_in_blocks!(
        "avx512f,avx512vl,avx512dq,avx2,fma",
        __m512d,
        2,
        load8,
        _mm512_setzero_pd,
        _mm512_fmadd_pd,
        reduce,
        1,
        2,
        3,
        4
    );
}

/// [`avx512_output`] on AVX2: four 256-bit registers per state, blocks of two states.
#[cfg(target_arch = "x86_64")]
mod avx2_output {
    use std::arch::x86_64::*;

    /// `(v0 + v2) + (v1 + v3)`: `dot`'s last reduction.
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn lanes_sum(v: __m256d) -> f64 {
        let v02_13 = _mm_add_pd(_mm256_castpd256_pd128(v), _mm256_extractf128_pd::<1>(v));
        _mm_cvtsd_f64(v02_13) + _mm_cvtsd_f64(_mm_unpackhi_pd(v02_13, v02_13))
    }

    #[target_feature(enable = "avx2,fma")]
    fn load4(x: &[f64]) -> __m256d {
        let x: &[f64; 4] = x[..4].try_into().unwrap();
        _mm256_set_pd(x[3], x[2], x[1], x[0])
    }

    /// One state's sum: the four chains of `dot`, `(c0 + c1) + (c2 + c3)`, then the lanes.
    #[target_feature(enable = "avx2,fma")]
    fn reduce([c0, c1, c2, c3]: [__m256d; 4]) -> f64 {
        lanes_sum(_mm256_add_pd(_mm256_add_pd(c0, c1), _mm256_add_pd(c2, c3)))
    }

    output_layer_in_blocks!(
        "avx2,fma",
        __m256d,
        4,
        load4,
        _mm256_setzero_pd,
        _mm256_fmadd_pd,
        reduce,
        1,
        2
    );
}
