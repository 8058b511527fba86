//! The byte format of checkpoints: little-endian fields after a magic header, closed by an
//! FNV-1a checksum so that a truncated or corrupted file is refused, never half-loaded.
use crate::error::{Error, Result};
use crate::memory;

pub const MAGIC: &[u8; 8] = b"FELISAGT";
/// 5: the SAC learner's record no longer repeats its settings by position: they are the agent's,
/// by name (a record before it still holds them, which must be the agent's). 4: the SAC
/// learner's record adds CrossQ's settings and the batch normalisation's running
/// statistics ([`crate::sac::Sac`]). 3: the replaying learners' record adds the replays done and
/// the target critic ([`crate::replay::Replaying`]). 2: settings by name
/// ([`crate::agent::checkpoint`]). 1: settings by position, in a fixed order.
pub const FORMAT_VERSION: u32 = 5;
/// The oldest format this felis reads: a record of format 2 lacks what format 3 added, which
/// takes the value a run of that felis had (no replays counted, the target the critic itself).
pub const OLDEST_READ: u32 = 2;

pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// Writes fallibly: a record too large for the memory makes `finish` an error.
#[derive(Default)]
pub struct Writer {
    bytes: Vec<u8>,
    out_of_memory: Option<Error>,
}

impl Writer {
    pub fn new() -> Self {
        let mut w = Writer::default();
        w.bytes.extend_from_slice(MAGIC);
        w.u32(FORMAT_VERSION);
        w
    }
    /// Room for `n` more bytes; once refused, the rest of the record is not written.
    fn room(&mut self, n: usize) -> bool {
        if self.out_of_memory.is_none() && self.bytes.capacity() - self.bytes.len() < n {
            // doubling, as Vec would, so that a record of many fields stays linear
            let want = n.max(self.bytes.len());
            if let Err(e) = memory::reserve(&mut self.bytes, want, "the checkpoint's bytes") {
                self.out_of_memory = Some(e);
            }
        }
        self.out_of_memory.is_none()
    }
    fn put(&mut self, b: &[u8]) {
        if self.room(b.len()) {
            self.bytes.extend_from_slice(b);
        }
    }
    pub fn u32(&mut self, v: u32) {
        self.put(&v.to_le_bytes());
    }
    pub fn u64(&mut self, v: u64) {
        self.put(&v.to_le_bytes());
    }
    pub fn f64(&mut self, v: f64) {
        self.put(&v.to_le_bytes());
    }
    pub fn bool(&mut self, v: bool) {
        self.put(&[v as u8]);
    }
    pub fn str(&mut self, s: &str) {
        self.u64(s.len() as u64);
        self.put(s.as_bytes());
    }
    pub fn f64s(&mut self, v: &[f64]) {
        self.u64(v.len() as u64);
        if self.room(v.len().saturating_mul(8)) {
            for x in v {
                self.bytes.extend_from_slice(&x.to_le_bytes());
            }
        }
    }
    pub fn u8s(&mut self, v: &[u8]) {
        self.u64(v.len() as u64);
        self.put(v);
    }
    /// Closes the record with its checksum.
    pub fn finish(mut self) -> Result<Vec<u8>> {
        let sum = fnv1a(&self.bytes);
        self.u64(sum);
        match self.out_of_memory {
            Some(e) => Err(e),
            None => Ok(self.bytes),
        }
    }
}

pub struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
    version: u32,
}

/// The error of a checkpoint whose bytes are damaged; `what` says where.
pub fn corrupt(what: &str) -> Error {
    Error::Checkpoint(format!(
        "corrupt felis checkpoint ({what}); it cannot be loaded: use an earlier checkpoint"
    ))
}

impl<'a> Reader<'a> {
    /// Checks magic, version and checksum before anything is read.
    pub fn open(bytes: &'a [u8]) -> Result<Self> {
        if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
            return Err(Error::Checkpoint(
                "not a felis agent checkpoint (wrong magic bytes): pass a file written by Agent.save"
                    .into(),
            ));
        }
        if bytes.len() < MAGIC.len() + 4 + 8 {
            return Err(corrupt("truncated"));
        }
        let (body, tail) = bytes.split_at(bytes.len() - 8);
        let stored = u64::from_le_bytes(tail.try_into().unwrap());
        if fnv1a(body) != stored {
            return Err(corrupt(
                "checksum mismatch: the file is truncated or damaged",
            ));
        }
        let mut r = Reader {
            bytes: body,
            pos: MAGIC.len(),
            version: 0,
        };
        let version = r.u32()?;
        if version == 1 {
            return Err(Error::Checkpoint(format!(
                "this felis agent checkpoint has format 1, which stores the settings by position (felis 0.1.0 before they were stored by name); this felis reads agent format {OLDEST_READ} up to format {FORMAT_VERSION} only: load it with the felis build that wrote it, or start the run again"
            )));
        }
        if !(OLDEST_READ..=FORMAT_VERSION).contains(&version) {
            return Err(Error::Checkpoint(format!(
                "felis checkpoint format {version} is not supported by this version (it reads format {OLDEST_READ} up to format {FORMAT_VERSION}); load it with the felis that wrote it"
            )));
        }
        r.version = version;
        Ok(r)
    }

    /// The bytes not read yet (the checksum not counted).
    pub fn remaining(&self) -> usize {
        self.bytes.len() - self.pos
    }

    /// The format the record was written in.
    pub fn version(&self) -> u32 {
        self.version
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.bytes.len());
        let end = end.ok_or_else(|| corrupt("a field runs past the end"))?;
        let s = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    pub fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap()))
    }
    pub fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().unwrap()))
    }
    pub fn usize(&mut self) -> Result<usize> {
        usize::try_from(self.u64()?).map_err(|_| corrupt("a size does not fit"))
    }
    /// A size of at most `max` (`what` names it): a larger one is damage, refused before
    /// anything is sized by it.
    pub fn size(&mut self, max: usize, what: &str) -> Result<usize> {
        let n = self.u64()?;
        match usize::try_from(n) {
            Ok(n) if n <= max => Ok(n),
            _ => Err(corrupt(&format!("{what} is {n}, more than {max}"))),
        }
    }
    pub fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_le_bytes(self.take(8)?.try_into().unwrap()))
    }
    pub fn bool(&mut self) -> Result<bool> {
        match self.take(1)?[0] {
            0 => Ok(false),
            1 => Ok(true),
            _ => Err(corrupt("a flag is neither 0 nor 1")),
        }
    }
    pub fn str(&mut self) -> Result<String> {
        let n = self.usize()?;
        String::from_utf8(self.take(n)?.to_vec()).map_err(|_| corrupt("a name is not UTF-8"))
    }
    fn f64_run(&mut self) -> Result<&'a [u8]> {
        let n = self.usize()?;
        self.take(n.checked_mul(8).ok_or_else(|| corrupt("huge array"))?)
    }
    fn decode_into(raw: &[u8], out: &mut [f64]) {
        for (x, c) in out.iter_mut().zip(raw.chunks_exact(8)) {
            *x = f64::from_le_bytes(c.try_into().unwrap());
        }
    }
    pub fn f64s(&mut self) -> Result<Vec<f64>> {
        let raw = self.f64_run()?;
        let mut v = memory::filled(raw.len() / 8, 0.0, "a checkpoint's array")?;
        Self::decode_into(raw, &mut v);
        Ok(v)
    }
    /// An array that must have `len` values.
    pub fn f64s_of(&mut self, len: usize, what: &str) -> Result<Vec<f64>> {
        let mut v = memory::filled(len, 0.0, what)?;
        self.f64s_into(&mut v, what)?;
        Ok(v)
    }
    /// An array of exactly `out.len()` values, read into `out`.
    pub fn f64s_into(&mut self, out: &mut [f64], what: &str) -> Result<()> {
        let raw = self.f64_run()?;
        if raw.len() / 8 != out.len() {
            return Err(corrupt(&format!(
                "{what} has {} values, expected {}",
                raw.len() / 8,
                out.len()
            )));
        }
        Self::decode_into(raw, out);
        Ok(())
    }
    pub fn u8s(&mut self) -> Result<Vec<u8>> {
        let n = self.usize()?;
        Ok(self.take(n)?.to_vec())
    }
    pub fn done(&self) -> Result<()> {
        if self.pos == self.bytes.len() {
            Ok(())
        } else {
            Err(corrupt("unexpected bytes after the last field"))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_damage_detection() {
        let mut w = Writer::new();
        w.str("replaying-bac");
        w.f64s(&[1.0, -2.5]);
        w.bool(true);
        let bytes = w.finish().unwrap();
        let mut r = Reader::open(&bytes).unwrap();
        assert_eq!(r.str().unwrap(), "replaying-bac");
        assert_eq!(r.f64s().unwrap(), vec![1.0, -2.5]);
        assert!(r.bool().unwrap());
        r.done().unwrap();

        for i in 0..bytes.len() {
            let mut bad = bytes.clone();
            bad[i] ^= 0x10;
            assert!(
                Reader::open(&bad).is_err(),
                "flipped byte {i} went unnoticed"
            );
        }
        assert!(Reader::open(&bytes[..bytes.len() - 1]).is_err());
        assert!(Reader::open(b"PK\x03\x04 a zip file").is_err());
    }
}
