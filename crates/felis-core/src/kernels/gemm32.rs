//! f32 matrix products for the SAC networks' dense layers: `c = [c +] op(a) b` with `b` row-major
//! (`k x n`, read in place: no packing), register-blocked like the hidden layer (`forward`).
//!
//! Every element of `c` is one chain of multiply-adds over `p = 0..k` in order, whatever block
//! computes it: so the bits depend only on the variant (fused or not), never on the shape's split.
use super::*;
use std::cell::RefCell;

thread_local! {
    /// The zero-padded copy of `b`'s last columns (see `gemm_rows`), kept across calls.
    static TAIL: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// Where a tile reads `b`: `b` itself (`k x ld`, from column `j`), or a zero-padded copy of its
/// last columns (`ld` = the tile's width, `j` = 0).
#[derive(Clone, Copy)]
struct Panel<'a> {
    b: &'a [f32],
    ld: usize,
    j: usize,
}

/// Where a tile's accumulators start: at zero, at `c`'s old values, or at one row (`n` values, a
/// layer's bias) for every row.
#[derive(Clone, Copy)]
enum Start<'a> {
    Zero,
    C,
    Row(&'a [f32]),
}

/// Columns `j..j + cols` (`cols <= C`) of rows `i..i + R` of `c` (`n` columns), from `C` columns of
/// `panel`. `TA`: `a` is stored transposed (`k x m`, so `op(a)`'s column `p` is the contiguous
/// `a[p m + i ..]`), else `m x k` (its rows contiguous).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn tile<M: MulAdd, const TA: bool, const R: usize, const C: usize>(
    (m, k, n): (usize, usize, usize),
    a: &[f32],
    panel: Panel,
    start: Start,
    c: &mut [f32],
    (i, j, cols): (usize, usize, usize),
) {
    // The accumulators start from (and end in) a buffer of whole rows: a copy of `cols` values
    // straight into them had them kept in memory, value by value (measured: 20x slower).
    let mut buf = [[0.0f32; C]; R];
    match start {
        Start::Zero => {}
        Start::C => {
            for (r, buf_r) in buf.iter_mut().enumerate() {
                buf_r[..cols].copy_from_slice(&c[(i + r) * n + j..][..cols]);
            }
        }
        Start::Row(row) => {
            buf[0][..cols].copy_from_slice(&row[j..][..cols]);
            buf = [buf[0]; R];
        }
    }
    let mut acc = buf;
    let rows: [&[f32]; R] =
        std::array::from_fn(|r| if TA { &[][..] } else { &a[(i + r) * k..][..k] });
    for p in 0..k {
        let b_p: &[f32; C] = panel.b[p * panel.ld + panel.j..][..C].try_into().unwrap();
        let a_col: &[f32] = if TA { &a[p * m + i..][..R] } else { &[] };
        for (r, acc_r) in acc.iter_mut().enumerate() {
            // Read at the point of use: broadcast from memory, not from a register.
            let x = if TA { a_col[r] } else { rows[r][p] };
            for l in 0..C {
                acc_r[l] = M::madd32(x, b_p[l], acc_r[l]);
            }
        }
    }
    buf = acc;
    // (A copy of fixed length `C` for whole tiles, instead of `cols`, measured 2x slower updates.)
    for (r, buf_r) in buf.iter().enumerate() {
        c[(i + r) * n + j..][..cols].copy_from_slice(&buf_r[..cols]);
    }
}

/// Width of the narrowest tile, and of the padded panel that holds `b`'s last `n % tail` columns:
/// 32 with AVX-512 (its 16-column tiles were compiled to scalar code, measured 20x slower), else 16.
fn tail_width<M: MulAdd>() -> usize {
    if M::COLS >= 32 {
        32
    } else {
        16
    }
}

/// Every column of rows `i..i + R`: tiles of the variant's widest width, then narrower ones, then
/// the last `n % tail_width` columns from `tail` (a zero-padded copy).
#[inline(always)]
fn row_block<M: MulAdd, const TA: bool, const R: usize>(
    mkn: (usize, usize, usize),
    a: &[f32],
    b: &[f32],
    tail: &[f32],
    start: Start,
    c: &mut [f32],
    i: usize,
) {
    let n = mkn.2;
    let mut j = 0;
    macro_rules! columns {
        ($w:literal) => {
            while j + $w <= n {
                let panel = Panel { b, ld: n, j };
                tile::<M, TA, R, $w>(mkn, a, panel, start, c, (i, j, $w));
                j += $w;
            }
        };
    }
    // f32 lanes are twice f64's: `2 COLS` f32 columns fill the registers `COLS` f64 ones do.
    let tail_panel = Panel {
        b: tail,
        ld: tail_width::<M>(),
        j: 0,
    };
    if M::COLS >= 32 {
        columns!(64);
        columns!(32);
        if j < n {
            tile::<M, TA, R, 32>(mkn, a, tail_panel, start, c, (i, j, n - j));
        }
    } else {
        columns!(16);
        if j < n {
            tile::<M, TA, R, 16>(mkn, a, tail_panel, start, c, (i, j, n - j));
        }
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn gemm_rows<M: MulAdd, const TA: bool>(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    b: &[f32],
    start: Start,
    c: &mut [f32],
) {
    const { assert!(M::ROWS <= 6, "the match below covers blocks of 1 to 6 rows") };
    // The last `n % tw` columns, padded with zeros to a whole tile (which then computes each of
    // them by the same chain of multiply-adds as a full tile would).
    let tw = tail_width::<M>();
    let (cut, width) = (n - n % tw, n % tw);
    // Taken from (and given back to) a scratch kept across calls, so that no call allocates; not
    // borrowed in a closure, which would not inherit this variant's target features.
    let mut tail = TAIL.take();
    tail.clear();
    tail.resize(if width > 0 { k * tw } else { 0 }, 0.0);
    for (t, b_row) in tail.chunks_exact_mut(tw).zip(b.chunks_exact(n)) {
        t[..width].copy_from_slice(&b_row[cut..]);
    }
    let mkn = (m, k, n);
    for (i, rows) in blocks(m, M::ROWS) {
        // 1 <= rows <= ROWS always; the clamp tells the compiler so, and it drops the other arms.
        match rows.clamp(1, M::ROWS) {
            1 => row_block::<M, TA, 1>(mkn, a, b, &tail, start, c, i),
            2 => row_block::<M, TA, 2>(mkn, a, b, &tail, start, c, i),
            3 => row_block::<M, TA, 3>(mkn, a, b, &tail, start, c, i),
            4 => row_block::<M, TA, 4>(mkn, a, b, &tail, start, c, i),
            5 => row_block::<M, TA, 5>(mkn, a, b, &tail, start, c, i),
            _ => row_block::<M, TA, 6>(mkn, a, b, &tail, start, c, i),
        }
    }
    TAIL.set(tail);
}

/// The one body of both public products: checks the operands, then computes from `start`.
#[inline(always)]
fn gemm_start<M: MulAdd>(
    (m, k, n): (usize, usize, usize),
    (a, a_transposed): (&[f32], bool),
    b: &[f32],
    start: Start,
    c: &mut [f32],
) {
    assert!(
        a.len() >= m * k && b.len() >= k * n && c.len() >= m * n,
        "gemm_f32: operands shorter than {m}x{k}x{n}"
    );
    if let Start::Row(row) = start {
        assert!(
            row.len() >= n,
            "gemm_f32_from_row: a row of {} values, needs {n}",
            row.len()
        );
    }
    if a_transposed {
        gemm_rows::<M, true>(m, k, n, a, b, start, c)
    } else {
        gemm_rows::<M, false>(m, k, n, a, b, start, c)
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn gemm_f32_generic<M: MulAdd>(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    a_transposed: bool,
    b: &[f32],
    accumulate: bool,
    c: &mut [f32],
) {
    let start = if accumulate { Start::C } else { Start::Zero };
    gemm_start::<M>((m, k, n), (a, a_transposed), b, start, c)
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn gemm_f32_from_row_generic<M: MulAdd>(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    b: &[f32],
    row: &[f32],
    c: &mut [f32],
) {
    gemm_start::<M>((m, k, n), (a, false), b, Start::Row(row), c)
}

dispatched! {
    /// `c = op(a) b` (`c += op(a) b` when `accumulate`): `op(a)` is `m x k`, stored as `a` (`m x k`
    /// row-major) or, when `a_transposed`, as its transpose (`k x m`); `b` is `k x n` and `c`
    /// `m x n`, row-major. Without `accumulate` the old `c` is ignored (NaN included).
    pub fn gemm_f32(m: usize, k: usize, n: usize, a: &[f32], a_transposed: bool, b: &[f32], accumulate: bool, c: &mut [f32]) => gemm_f32_generic
}

dispatched! {
    /// `c = a b + row` added to every row (`a` `m x k`, `b` `k x n`, `row` `n` values): a linear
    /// layer with its bias, the same bits as `gemm_f32` accumulating onto rows filled with `row`
    /// (each value's chain of multiply-adds starts at its bias), without the pass that fills them.
    pub fn gemm_f32_from_row(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], row: &[f32], c: &mut [f32]) => gemm_f32_from_row_generic
}
