//! A vector of f64 whose first value sits on a cache-line boundary.
//!
//! The kernels load a network's weights in 64-byte vectors; from an allocator's 16-byte
//! alignment every such load may straddle two cache lines. Measured on an AVX-512 Xeon with
//! `cargo bench -p felis-core`: replays ran 3-5% faster with the critic's weights aligned than
//! 32 bytes off. Plain safe code: the buffer holds up to 7 spare values in front, and the
//! offset to the first aligned one is computed from the buffer's address.
use crate::error::Result;
use crate::memory;
use std::ops::{Deref, DerefMut};

/// Bytes of alignment: one cache line, one AVX-512 vector.
const ALIGN: usize = 64;
const SPARE: usize = ALIGN / std::mem::size_of::<f64>() - 1;

/// `len` values, the first at a 64-byte boundary; reads and writes as a `[f64]`.
pub struct AlignedVec {
    buf: Vec<f64>,
    start: usize,
    len: usize,
}

impl AlignedVec {
    /// `len` zeros, allocated fallibly (`what` names them in the error).
    pub fn zeros(len: usize, what: &str) -> Result<Self> {
        let buf = memory::filled(len.saturating_add(SPARE), 0.0, what)?;
        Ok(Self::aligned(buf, len))
    }

    /// A copy of `values`.
    pub fn from_slice(values: &[f64]) -> Self {
        let mut v = Self::aligned(vec![0.0; values.len() + SPARE], values.len());
        v.copy_from_slice(values);
        v
    }

    fn aligned(buf: Vec<f64>, len: usize) -> Self {
        let misalign = buf.as_ptr() as usize % ALIGN;
        let start = ((ALIGN - misalign) % ALIGN) / std::mem::size_of::<f64>();
        AlignedVec { buf, start, len }
    }
}

impl From<Vec<f64>> for AlignedVec {
    fn from(values: Vec<f64>) -> Self {
        Self::from_slice(&values)
    }
}

impl Deref for AlignedVec {
    type Target = [f64];
    fn deref(&self) -> &[f64] {
        &self.buf[self.start..self.start + self.len]
    }
}

impl DerefMut for AlignedVec {
    fn deref_mut(&mut self) -> &mut [f64] {
        &mut self.buf[self.start..self.start + self.len]
    }
}

impl Clone for AlignedVec {
    /// A new buffer, aligned in its own place.
    fn clone(&self) -> Self {
        Self::from_slice(self)
    }
}

impl PartialEq for AlignedVec {
    fn eq(&self, other: &Self) -> bool {
        **self == **other
    }
}

impl std::fmt::Debug for AlignedVec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        (**self).fmt(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_start_on_a_cache_line_and_survive_clones() {
        for len in [0, 1, 7, 8, 9, 1000] {
            let values: Vec<f64> = (0..len).map(|i| i as f64 * 0.5).collect();
            let mut keep = Vec::new(); // other allocations in between move the next buffers
            for _ in 0..8 {
                let v = AlignedVec::from_slice(&values);
                let c = v.clone();
                let f = AlignedVec::from(values.clone());
                let mut z = AlignedVec::zeros(len, "test").unwrap();
                z.copy_from_slice(&values);
                for w in [&v, &c, &f, &z] {
                    assert_eq!(w.as_ptr() as usize % ALIGN, 0, "len {len}");
                    assert_eq!(&w[..], &values[..]);
                }
                keep.push(vec![0u8; 24]);
            }
        }
    }
}
