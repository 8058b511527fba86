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
//! By concern: `arctan`, the forward pass (`forward`: the hidden layer; `output`: the output
//! layer, with its intrinsics), `backward` (back-propagation and the updates), [`reference`](mod@reference)
//! (the naive versions), and [`peak`] (the machine's peak throughput, which only
//! the benchmarks measure). This file holds the dispatch: [`MulAdd`], [`Simd`], `dispatched!`.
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
// Constructed by the x86-64 dispatch only (an aarch64 build dispatches to `Fused`).
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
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
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))] // built by the x86-64 dispatch only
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
    /// What a user may choose: `"auto"` (the fastest this CPU runs), then the levels to cap the
    /// kernels at, widest first.
    pub const CHOICES: [&'static str; 4] = ["auto", "avx512", "avx2+fma", "baseline"];

    /// The levels of [`Simd::CHOICES`], narrowest first.
    fn levels() -> impl Iterator<Item = &'static str> {
        Self::CHOICES[1..].iter().rev().copied()
    }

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
    /// [`Simd::CHOICES`] but `"auto"`); `None` for another name.
    pub fn at_most(name: &str) -> Option<Self> {
        let rank = Self::levels().position(|n| n == name)?;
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
        let mut v: Vec<Simd> = Self::levels()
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

mod arctan;
mod backward;
mod forward;
mod output;
pub(crate) mod peak;
#[cfg(test)]
pub(crate) mod reference;
#[cfg(test)]
mod tests;

pub use arctan::atan_slice;
pub use backward::{add_gradient, all_finite, hidden_deltas, trace_step};
pub use forward::{hidden_layer, linear_layer};
pub use output::output_layer;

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
