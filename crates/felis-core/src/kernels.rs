//! The hot kernels of the arctan perceptrons, with runtime CPU-feature dispatch.
//!
//! These few loops are where felis spends nearly all of its time, and the one place where
//! hand-written code beats a library at these sizes (measured while designing felis: input-major
//! weights with register blocking ran 5-8x faster than dot products, and a plain SSE2 build
//! 2.5-3.8x slower than AVX2+FMA). Every kernel is written once, generic over how a multiply-add
//! is done and how wide its register blocks are ([`MulAdd`]), and compiled three times: for the
//! baseline target, with AVX2+FMA, and with AVX-512. [`Simd`] picks the widest the CPU has. The
//! output layer alone is also written in x86-64 intrinsics (the compiler did not vectorise its
//! dot products well), with the portable version's arithmetic to the bit. `reference` beside
//! them holds naive versions the tests compare against.
//!
//! Parameter layout of one perceptron with `n_in` inputs, `h` hidden units and `n_out` outputs,
//! as one flat vector: first the hidden layer, input-major, `(n_in + 1) x h` (row `n_in` is the
//! bias input), then the output layer, output-major, `n_out x (h + 1)` (column `h` is the bias).

/// How a kernel computes `a * b + c`, and how wide its register blocks are. Rust never
/// contracts `a * b + c` into an FMA on its own, and `f64::mul_add` without hardware FMA is a
/// slow library call: so each compiled variant of a kernel chooses explicitly.
pub trait MulAdd {
    /// Columns of the widest register block of a layer (8, 16 or 32; narrower blocks take the
    /// rest): by default two AVX2 registers per state (four SSE2 or NEON ones).
    const COLS: usize = 8;
    /// States per register block: by default `ROWS x COLS` accumulators fill most of the 16
    /// AVX2 (or NEON) registers and leave room for the weights.
    const ROWS: usize = 6;
    fn madd(a: f64, b: f64, c: f64) -> f64;
}

/// One fused multiply-add instruction (x86-64 with FMA, aarch64).
pub struct Fused;
/// Fused, on 512-bit registers (x86-64 with AVX-512): blocks of four registers per state.
pub struct FusedWide;

impl MulAdd for FusedWide {
    // 4 states x 32 columns: 16 of the 32 registers accumulate, and per input 4 weight loads
    // and 4 broadcasts feed 16 multiply-adds. Measured at the paper's sizes: 65-90% of the
    // peak for batches of 4-26 states, where 10 x 16 ran at 55-65% (its ten row pointers did
    // not fit the registers).
    const COLS: usize = 32;
    const ROWS: usize = 4;
    #[inline(always)]
    fn madd(a: f64, b: f64, c: f64) -> f64 {
        a.mul_add(b, c)
    }
}
/// A multiply then an add (the x86-64 baseline, which has no FMA).
pub struct Separate;

impl MulAdd for Fused {
    #[inline(always)]
    fn madd(a: f64, b: f64, c: f64) -> f64 {
        a.mul_add(b, c)
    }
}

impl MulAdd for Separate {
    const ROWS: usize = 3; // SSE2: 16 registers of 2 values
    #[inline(always)]
    fn madd(a: f64, b: f64, c: f64) -> f64 {
        a * b + c
    }
}

/// The baseline variant's multiply-add: aarch64 always has FMA; x86-64's baseline has none.
#[cfg(target_arch = "aarch64")]
type Baseline = Fused;
#[cfg(not(target_arch = "aarch64"))]
type Baseline = Separate;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Level {
    Baseline,
    #[cfg(target_arch = "x86_64")]
    Avx2Fma,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

/// Which compiled variant of the kernels to run. Only [`Simd::at_most`] (and so
/// [`Simd::detect`]) chooses a variant beyond the baseline, and only after the CPU said it has
/// the instructions: that is what makes the dispatch sound.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Simd(Level);

impl Simd {
    /// The names of the levels a caller may cap the kernels at, narrowest first.
    pub const LEVELS: [&'static str; 3] = ["baseline", "avx2+fma", "avx512"];

    /// What a user may choose: `"auto"` (the fastest this CPU runs), then each level, widest
    /// first.
    pub const CHOICES: [&'static str; 4] = ["auto", "avx512", "avx2+fma", "baseline"];

    /// The fastest variant this CPU runs.
    pub fn detect() -> Self {
        Self::at_most("avx512").expect("a known name")
    }

    /// The variant a user's choice (one of [`Simd::CHOICES`]) selects on this CPU.
    pub fn choose(choice: &str) -> Option<Self> {
        if choice == "auto" {
            Some(Self::detect())
        } else {
            Self::at_most(choice)
        }
    }

    /// The fastest variant this CPU runs that is no wider than `name` (one of
    /// [`Simd::LEVELS`]); `None` for another name.
    pub fn at_most(name: &str) -> Option<Self> {
        let rank = Self::LEVELS.iter().position(|n| *n == name)?;
        #[cfg(target_arch = "x86_64")]
        {
            use std::is_x86_feature_detected as has;
            let avx2 = has!("avx2") && has!("fma");
            if rank >= 2 && avx2 && has!("avx512f") && has!("avx512vl") && has!("avx512dq") {
                return Some(Simd(Level::Avx512));
            }
            if rank >= 1 && avx2 {
                return Some(Simd(Level::Avx2Fma));
            }
        }
        let _ = rank;
        Some(Simd(Level::Baseline))
    }

    /// Every variant this CPU runs, narrowest first.
    pub fn available() -> Vec<Simd> {
        let mut v: Vec<Simd> = Self::LEVELS
            .iter()
            .map(|n| Simd::at_most(n).expect("a known name"))
            .collect();
        v.dedup();
        v
    }

    /// The variant compiled for the baseline target (SSE2 on x86-64, NEON on aarch64).
    pub fn baseline() -> Self {
        Simd(Level::Baseline)
    }

    /// A short name: `"avx512"`, `"avx2+fma"`, `"sse2"`, `"neon"` or `"baseline"`.
    pub fn name(self) -> &'static str {
        match self.0 {
            #[cfg(target_arch = "x86_64")]
            Level::Avx512 => "avx512",
            #[cfg(target_arch = "x86_64")]
            Level::Avx2Fma => "avx2+fma",
            Level::Baseline if cfg!(target_arch = "x86_64") => "sse2",
            Level::Baseline if cfg!(target_arch = "aarch64") => "neon",
            Level::Baseline => "baseline",
        }
    }

    /// f64 lanes of the widest vector unit this variant uses.
    pub fn f64_lanes(self) -> usize {
        match self.0 {
            #[cfg(target_arch = "x86_64")]
            Level::Avx512 => 8,
            #[cfg(target_arch = "x86_64")]
            Level::Avx2Fma => 4,
            Level::Baseline => 2,
        }
    }
}

/// Defines `pub fn $name(simd, args...)` that runs `$generic` compiled for the variant `simd`
/// names: with AVX-512, with AVX2+FMA, or for the baseline target. A kernel marked `narrow` runs
/// its AVX2 code on the AVX-512 level too: its short vector loops (axpy over 80 values)
/// measured slower on 512-bit registers than on 256-bit ones.
macro_rules! dispatched {
    ($(#[$meta:meta])* pub fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? => narrow $generic:ident) => {
        dispatched!(@ true, $(#[$meta])* pub fn $name($($arg: $ty),*) $(-> $ret)? => $generic);
    };
    ($(#[$meta:meta])* pub fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? => $generic:ident) => {
        dispatched!(@ false, $(#[$meta])* pub fn $name($($arg: $ty),*) $(-> $ret)? => $generic);
    };
    (@ $narrow:expr, $(#[$meta:meta])* pub fn $name:ident($($arg:ident: $ty:ty),* $(,)?) $(-> $ret:ty)? => $generic:ident) => {
        $(#[$meta])*
        #[allow(clippy::too_many_arguments)]
        pub fn $name(simd: Simd, $($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2,fma")]
            fn avx2_fma($($arg: $ty),*) $(-> $ret)? {
                $generic::<Fused>($($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
            fn avx512($($arg: $ty),*) $(-> $ret)? {
                $generic::<FusedWide>($($arg),*)
            }
            match simd.0 {
                // SAFETY (both arms): a `Simd` holds `Level::Avx2Fma` or `Level::Avx512` only when
                // `Simd::at_most` saw the CPU report the instructions that level's code uses
                // (AVX2 and FMA; AVX-512 F, VL and DQ besides).
                #[cfg(target_arch = "x86_64")]
                Level::Avx2Fma => unsafe { avx2_fma($($arg),*) },
                #[cfg(target_arch = "x86_64")]
                Level::Avx512 if $narrow => unsafe { avx2_fma($($arg),*) },
                #[cfg(target_arch = "x86_64")]
                Level::Avx512 => unsafe { avx512($($arg),*) },
                Level::Baseline => $generic::<Baseline>($($arg),*),
            }
        }
    };
}

// ---------------------------------------------------------------------------------------------
// arctan

const TAN_3PI_8: f64 = 2.414_213_562_373_095;
const TAN_PI_8: f64 = 0.414_213_562_373_095_03;
/// pi/2 - (pi/2 rounded to f64): added back so the offsets lose no accuracy.
const PI_2_TAIL: f64 = 6.123_233_995_736_766e-17;
/// atan(t) = t + t z R(z), z = t^2, on |t| <= tan(pi/8): R's coefficients, lowest degree first,
/// from `tools/atan_coefficients.py` (weighted least squares in 50-digit arithmetic).
const ATAN_R: [f64; 11] = [
    -0.333_333_333_333_331_87,
    0.199_999_999_999_509_4,
    -0.142_857_142_799_591_3,
    0.111_111_107_726_676_18,
    -0.090_908_974_719_081_12,
    0.076_920_554_905_882_58,
    -0.066_630_538_141_615_33,
    0.058_475_455_697_872_096,
    -0.050_378_420_221_120_136,
    0.038_029_343_584_793_096,
    -0.017_870_555_997_701_647,
];

/// arctan with the accuracy of the standard library's (within 2 ulp) and no branches, so that a
/// loop over it vectorises. The argument is reduced by selects, not jumps, to |t| <= tan(pi/8),
/// where a polynomial suffices: one division per value (the reduction's), which is what bounds
/// the speed of this loop.
#[inline(always)]
pub fn atan_generic<M: MulAdd>(x: f64) -> f64 {
    let ax = x.abs();
    let big = ax > TAN_3PI_8;
    let mid = ax > TAN_PI_8;
    // atan(x) = pi/2 + atan(-1/x) for big x, pi/4 + atan((x-1)/(x+1)) for middling x.
    let num = if big {
        -1.0
    } else if mid {
        ax - 1.0
    } else {
        ax
    };
    let den = if big {
        ax
    } else if mid {
        ax + 1.0
    } else {
        1.0
    };
    let offset = if big {
        std::f64::consts::FRAC_PI_2
    } else if mid {
        std::f64::consts::FRAC_PI_4
    } else {
        0.0
    };
    // pi/2 - (pi/2 in f64), scaled to the offset: a multiply where a select costs two blends.
    let tail = offset * (PI_2_TAIL / std::f64::consts::FRAC_PI_2);
    let t = num / den;
    let z = t * t;
    // Estrin's scheme: a dependency chain of 4 multiply-adds instead of Horner's 10, so that
    // the out-of-order core overlaps many values (the loop is latency-bound otherwise).
    let c = &ATAN_R;
    let (z2, z4) = (z * z, (z * z) * (z * z));
    let q0 = M::madd(M::madd(c[3], z, c[2]), z2, M::madd(c[1], z, c[0]));
    let q1 = M::madd(M::madd(c[7], z, c[6]), z2, M::madd(c[5], z, c[4]));
    let q2 = M::madd(c[10], z2, M::madd(c[9], z, c[8]));
    let p = M::madd(M::madd(q2, z4, q1), z4, q0);
    let r = M::madd(t, z * p, t);
    (offset + (r + tail)).copysign(x)
}

#[inline(always)]
fn atan_slice_generic<M: MulAdd>(z: &[f64], out: &mut [f64]) {
    for (o, &v) in out.iter_mut().zip(z) {
        *o = atan_generic::<M>(v);
    }
}

dispatched! {
    /// `out[i] = atan(z[i])`.
    pub fn atan_slice(z: &[f64], out: &mut [f64]) => atan_slice_generic
}

// ---------------------------------------------------------------------------------------------
// forward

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

/// A batch split into blocks of at most `max` states, of nearly equal sizes (a short last
/// block would leave too few independent accumulators to cover the multiply-add latency):
/// `(first state, states)` of each, every size at least 1.
#[inline(always)]
fn blocks(batch: usize, max: usize) -> impl Iterator<Item = (usize, usize)> {
    let n = batch.div_ceil(max);
    (0..n).map(move |b| (b * batch / n, (b + 1) * batch / n - b * batch / n))
}

/// The rows of `SB` states from state `s`, `len` values each (so the compiler knows each
/// row's length, and drops most bounds checks).
#[inline(always)]
fn state_rows<const SB: usize>(x: &[f64], len: usize, s: usize) -> [&[f64]; SB] {
    let mut rows: [&[f64]; SB] = [&[]; SB];
    for (r, row) in rows.iter_mut().enumerate() {
        *row = &x[(s + r) * len..][..len];
    }
    rows
}

#[inline(always)]
fn linear_layer_generic<M: MulAdd>(w: &[f64], n_in: usize, h: usize, x: &[f64], z: &mut [f64]) {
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

/// Defines, in a module with a `dots::<SB>` kernel, `output_layer` compiled with `$features`: for
/// each output, the batch in blocks of at most the last of the block sizes `$sb`. (A macro, as
/// the block size must be a constant and the call must stay within the target features.)
#[cfg(target_arch = "x86_64")]
macro_rules! output_layer_in_blocks {
    ($features:literal, $($sb:literal),+) => {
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

    /// Output `o` of the `SB` states of `a` from state `s`.
    #[target_feature(enable = "avx512f,avx512vl,avx512dq,avx2,fma")]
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
        let rows = super::state_rows::<SB>(a, h, s);
        let (chunks, w_tail) = w_o[..h].as_chunks::<16>();
        // lanes 0-7: chains 0 and 1 of `dot`; lanes 8-15: chains 2 and 3
        let mut lo = [_mm512_setzero_pd(); SB];
        let mut hi = [_mm512_setzero_pd(); SB];
        for (k, w) in chunks.iter().enumerate() {
            let (w_lo, w_hi) = (load8(&w[..8]), load8(&w[8..]));
            for r in 0..SB {
                let x = &rows[r][16 * k..];
                lo[r] = _mm512_fmadd_pd(load8(x), w_lo, lo[r]);
                hi[r] = _mm512_fmadd_pd(load8(&x[8..]), w_hi, hi[r]);
            }
        }
        let full = chunks.len() * 16;
        for r in 0..SB {
            let tail = super::dot_tail::<super::Fused>(&rows[r][full..], w_tail);
            // v[l] = (chain 0 + chain 1) + (chain 2 + chain 3), lane by lane
            let c01 = _mm256_add_pd(
                _mm512_castpd512_pd256(lo[r]),
                _mm512_extractf64x4_pd::<1>(lo[r]),
            );
            let c23 = _mm256_add_pd(
                _mm512_castpd512_pd256(hi[r]),
                _mm512_extractf64x4_pd::<1>(hi[r]),
            );
            let sum = super::avx2_output::lanes_sum(_mm256_add_pd(c01, c23));
            y[(s + r) * n_out + o] = (sum + tail) + w_o[h];
        }
    }

    output_layer_in_blocks!("avx512f,avx512vl,avx512dq,avx2,fma", 1, 2, 3, 4);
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

    /// Output `o` of the `SB` states of `a` from state `s`.
    #[target_feature(enable = "avx2,fma")]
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
        let rows = super::state_rows::<SB>(a, h, s);
        let (chunks, w_tail) = w_o[..h].as_chunks::<16>();
        let mut acc = [[_mm256_setzero_pd(); 4]; SB]; // the four chains of `dot`
        for (k, w) in chunks.iter().enumerate() {
            let wc = [load4(w), load4(&w[4..]), load4(&w[8..]), load4(&w[12..])];
            for r in 0..SB {
                let x = &rows[r][16 * k..];
                for c in 0..4 {
                    acc[r][c] = _mm256_fmadd_pd(load4(&x[4 * c..]), wc[c], acc[r][c]);
                }
            }
        }
        let full = chunks.len() * 16;
        for r in 0..SB {
            let tail = super::dot_tail::<super::Fused>(&rows[r][full..], w_tail);
            let [c0, c1, c2, c3] = acc[r];
            let sum = lanes_sum(_mm256_add_pd(_mm256_add_pd(c0, c1), _mm256_add_pd(c2, c3)));
            y[(s + r) * n_out + o] = (sum + tail) + w_o[h];
        }
    }

    output_layer_in_blocks!("avx2,fma", 1, 2);
}

// ---------------------------------------------------------------------------------------------
// backward (one state) and updates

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

// ---------------------------------------------------------------------------------------------
// peak

/// `CHAINS` independent chains of `L` lanes of multiply-adds: enough to cover FMA latency on two
/// ports. The starting values are opaque and distinct, or the compiler folds identical chains.
#[inline(always)]
fn fma_chains<M: MulAdd, const L: usize, const CHAINS: usize>(n: u64, m: f64, c: f64) -> f64 {
    let mut acc: [[f64; L]; CHAINS] = std::hint::black_box(std::array::from_fn(|j| {
        std::array::from_fn(|l| 1.0 + (L * j + l) as f64 * 1e-3)
    }));
    for _ in 0..n {
        for chain in acc.iter_mut() {
            for v in chain.iter_mut() {
                *v = M::madd(*v, m, c);
            }
        }
    }
    acc.iter().flatten().sum()
}

#[inline(always)]
fn fma_chains_256<M: MulAdd>(n: u64, m: f64, c: f64) -> f64 {
    fma_chains::<M, 4, 10>(n, m, c)
}

#[inline(always)]
fn fma_chains_512<M: MulAdd>(n: u64, m: f64, c: f64) -> f64 {
    fma_chains::<M, 8, 12>(n, m, c)
}

dispatched! {
    /// `n x 40` multiply-adds in 4-lane chains (registers of 256 bits or less).
    pub fn fma_chains_4(n: u64, m: f64, c: f64) -> f64 => fma_chains_256
}

dispatched! {
    /// `n x 96` multiply-adds in 8-lane chains (512-bit registers).
    pub fn fma_chains_8(n: u64, m: f64, c: f64) -> f64 => fma_chains_512
}

/// Peak multiply-add throughput of this variant in GFLOP/s (2 FLOPs per multiply-add), on chains
/// as wide as its widest registers: the best of a few short timed runs.
pub fn peak_gflops(simd: Simd) -> f64 {
    let n = 2_000_000u64;
    let mut best = 0.0f64;
    for _ in 0..5 {
        let (m, c) = (
            std::hint::black_box(0.999_999_9),
            std::hint::black_box(1e-9),
        );
        let start = std::time::Instant::now();
        let (r, madds) = if simd.f64_lanes() == 8 {
            (fma_chains_8(simd, n, m, c), 96.0)
        } else {
            (fma_chains_4(simd, n, m, c), 40.0)
        };
        std::hint::black_box(r);
        let secs = start.elapsed().as_secs_f64();
        best = best.max(n as f64 * madds * 2.0 / secs / 1e9);
    }
    best
}

/// Naive implementations the tests compare the kernels against.
pub mod reference {
    /// Forward pass of one state, straight from the definition, with the standard library's atan.
    pub fn forward(params: &[f64], n_in: usize, h: usize, n_out: usize, x: &[f64]) -> Vec<f64> {
        let hidden: Vec<f64> = (0..h)
            .map(|j| {
                let mut z = params[n_in * h + j];
                for i in 0..n_in {
                    z += x[i] * params[i * h + j];
                }
                z.atan()
            })
            .collect();
        let w2 = &params[(n_in + 1) * h..];
        (0..n_out)
            .map(|o| {
                let mut y = w2[o * (h + 1) + h];
                for j in 0..h {
                    y += hidden[j] * w2[o * (h + 1) + j];
                }
                y
            })
            .collect()
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)] // index loops read best beside the formulas
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn variants() -> Vec<Simd> {
        Simd::available()
    }

    fn ulp_distance(a: f64, b: f64) -> u64 {
        let (ia, ib) = (a.to_bits() as i64, b.to_bits() as i64);
        (ia - ib).unsigned_abs()
    }

    #[test]
    fn atan_is_accurate_everywhere() {
        let mut rng = Rng::new(3, 0);
        let mut xs: Vec<f64> = vec![
            0.0,
            -0.0,
            TAN_PI_8,
            0.4142135624,
            TAN_3PI_8,
            1.0,
            -1.0,
            1e300,
            -1e-300,
        ];
        xs.extend((0..200_000).map(|_| {
            let mag = 10f64.powf(rng.uniform() * 16.0 - 8.0);
            if rng.uniform() < 0.5 {
                -mag
            } else {
                mag
            }
        }));
        xs.extend((0..100_000).map(|_| rng.uniform() * 8.0 - 4.0));
        // Densely where the reduced argument is largest, so the polynomial's error peaks: just
        // above tan(pi/8) and just above tan(3 pi/8). (A polynomial one degree lower passed
        // the samples above but failed here, at 3 ulp.)
        xs.extend((0..4_000_000).map(|_| TAN_PI_8 + rng.uniform() * 0.2));
        xs.extend((0..1_000_000).map(|_| TAN_3PI_8 + rng.uniform() * 0.8));
        for simd in variants() {
            let mut out = vec![0.0; xs.len()];
            atan_slice(simd, &xs, &mut out);
            let worst = xs
                .iter()
                .zip(&out)
                .map(|(x, y)| ulp_distance(x.atan(), *y))
                .max();
            assert!(
                worst.unwrap() <= 2,
                "{}: worst error {worst:?} ulp",
                simd.name()
            );
        }
        let mut out = [0.0; 3];
        atan_slice(
            Simd::detect(),
            &[f64::INFINITY, f64::NEG_INFINITY, f64::NAN],
            &mut out,
        );
        assert_eq!(out[0], std::f64::consts::FRAC_PI_2);
        assert_eq!(out[1], -std::f64::consts::FRAC_PI_2);
        assert!(out[2].is_nan());
    }

    fn random(rng: &mut Rng, n: usize) -> Vec<f64> {
        (0..n).map(|_| rng.normal()).collect()
    }

    #[test]
    fn blocked_forward_matches_the_definition() {
        let mut rng = Rng::new(1, 0);
        // sizes with and without tails: hidden not a multiple of 8, batches across the block sizes
        for &(n_in, h, n_out) in &[
            (31, 80, 6),
            (31, 160, 1),
            (3, 13, 2),
            (1, 1, 1),
            (5, 9, 3),
            (4, 25, 2),
            (2, 40, 1),
        ] {
            let n_params = (n_in + 1) * h + n_out * (h + 1);
            let params = random(&mut rng, n_params);
            for batch in 0..=26 {
                let x = random(&mut rng, batch * n_in);
                for simd in variants() {
                    let (mut z, mut a, mut y) = (
                        vec![0.0; batch * h],
                        vec![0.0; batch * h],
                        vec![0.0; batch * n_out],
                    );
                    hidden_layer(simd, &params, n_in, h, &x, &mut z, &mut a);
                    output_layer(simd, &params, n_in, h, n_out, &a, &mut y);
                    for s in 0..batch {
                        let want = reference::forward(&params, n_in, h, n_out, &x[s * n_in..]);
                        for o in 0..n_out {
                            let got = y[s * n_out + o];
                            let tol = 1e-12 * (1.0 + want[o].abs());
                            assert!(
                                (got - want[o]).abs() < tol,
                                "{} sizes {n_in},{h},{n_out} batch {batch}: {got} vs {}",
                                simd.name(),
                                want[o]
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn dot_products_sum_in_their_stated_order() {
        // The order is part of the results (a checkpoint continues bit for bit): lane l of
        // chain k takes j = 16 m + 4 k + l, chains are added (0 + 1) + (2 + 3), then lanes
        // (0 + 2) + (1 + 3), then the tail of fewer than 16 values.
        let mut rng = Rng::new(5, 0);
        for simd in variants() {
            let fused = !matches!(simd.name(), "sse2" | "baseline");
            let madd = |a: f64, b: f64, c: f64| if fused { a.mul_add(b, c) } else { a * b + c };
            for h in [1, 15, 16, 17, 80, 160, 37] {
                let n_in = 2;
                let params = random(&mut rng, (n_in + 1) * h + 3 * (h + 1));
                // batches 1-9: every block size of every level
                for batch in 1..=9 {
                    let a = random(&mut rng, batch * h);
                    let mut y = vec![0.0; batch * 3];
                    output_layer(simd, &params, n_in, h, 3, &a, &mut y);
                    let mut portable = vec![0.0; batch * 3];
                    output_layer_portable(simd, &params, n_in, h, 3, &a, &mut portable);
                    assert_eq!(
                        y,
                        portable,
                        "{} h {h} batch {batch}: intrinsics",
                        simd.name()
                    );
                    let w2 = &params[(n_in + 1) * h..];
                    for s in 0..batch {
                        for o in 0..3 {
                            let (x, w) =
                                (&a[s * h..(s + 1) * h], &w2[o * (h + 1)..(o + 1) * (h + 1)]);
                            let full = h / 16 * 16;
                            let mut acc = [[0.0; 4]; 4];
                            for m in (0..full).step_by(16) {
                                for k in 0..4 {
                                    for l in 0..4 {
                                        let j = m + 4 * k + l;
                                        acc[k][l] = madd(x[j], w[j], acc[k][l]);
                                    }
                                }
                            }
                            let mut tail = 0.0;
                            for j in full..h {
                                tail = madd(x[j], w[j], tail);
                            }
                            let v: Vec<f64> = (0..4)
                                .map(|l| (acc[0][l] + acc[1][l]) + (acc[2][l] + acc[3][l]))
                                .collect();
                            let want = (((v[0] + v[2]) + (v[1] + v[3])) + tail) + w[h];
                            assert_eq!(
                                y[s * 3 + o],
                                want,
                                "{} h {h} state {s} output {o}",
                                simd.name()
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn a_row_does_not_depend_on_its_batch() {
        // Bit-identical results whatever block a state lands in: replays and act() agree exactly.
        // Across the variants too where they all fuse multiply-adds: AVX2 and AVX-512 block the
        // states and columns differently, and both must give the same bits.
        let mut rng = Rng::new(2, 0);
        let n_in = 31;
        for h in [80, 25, 7] {
            let params = random(&mut rng, (n_in + 1) * h + 6 * (h + 1));
            let x = random(&mut rng, 26 * n_in);
            let layer = |simd: Simd, x: &[f64]| {
                let rows = x.len() / n_in;
                let (mut z, mut a) = (vec![0.0; rows * h], vec![0.0; rows * h]);
                hidden_layer(simd, &params, n_in, h, x, &mut z, &mut a);
                (z, a)
            };
            let singles: Vec<Vec<(Vec<f64>, Vec<f64>)>> = variants()
                .into_iter()
                .map(|simd| {
                    (0..26)
                        .map(|s| layer(simd, &x[s * n_in..(s + 1) * n_in]))
                        .collect()
                })
                .collect();
            for (simd, single) in variants().into_iter().zip(&singles) {
                for batch in 1..=26 {
                    let (z, a) = layer(simd, &x[..batch * n_in]);
                    for (s, (z1, a1)) in single.iter().enumerate().take(batch) {
                        let what = format!("{} h {h} batch {batch} state {s}", simd.name());
                        assert_eq!(&z[s * h..(s + 1) * h], &z1[..], "{what}");
                        assert_eq!(&a[s * h..(s + 1) * h], &a1[..], "{what}");
                    }
                }
            }
            #[cfg(target_arch = "x86_64")]
            if let (Some(avx2), Some(avx512)) = (
                Simd::at_most("avx2+fma").filter(|s| s.name() == "avx2+fma"),
                Simd::at_most("avx512").filter(|s| s.name() == "avx512"),
            ) {
                assert_eq!(
                    layer(avx2, &x),
                    layer(avx512, &x),
                    "avx2+fma vs avx512, h {h}"
                );
            }
        }
    }
}
