//! f32 arrays in checkpoints: their little-endian bytes, so every value (and NaN payload) returns
//! bit for bit at half the size of f64.
use crate::codec::{corrupt, Reader, Writer};
use crate::error::Result;

pub fn write(w: &mut Writer, v: &[f32]) {
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    w.u8s(&bytes);
}

/// An array that must have `len` values; `what` names it in the error.
pub fn read(r: &mut Reader, len: usize, what: &str) -> Result<Vec<f32>> {
    let bytes = r.u8s()?;
    if len.checked_mul(4) != Some(bytes.len()) {
        return Err(corrupt(&format!(
            "{what} has {} bytes, expected 4 x {len}",
            bytes.len()
        )));
    }
    Ok(bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_bit_for_bit_and_checks_the_length() {
        let v = [1.5f32, -0.0, f32::MIN_POSITIVE, f32::from_bits(0x7fc0_1234)];
        let mut w = Writer::new();
        write(&mut w, &v);
        let bytes = w.finish().unwrap();
        let back = read(&mut Reader::open(&bytes).unwrap(), 4, "x").unwrap();
        assert_eq!(
            back.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
            v.map(f32::to_bits)
        );
        let err = read(&mut Reader::open(&bytes).unwrap(), 3, "the actor").unwrap_err();
        assert!(format!("{err}").contains("the actor"));
    }
}
