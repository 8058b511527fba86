//! Allocation that can fail: a size the system cannot give becomes an error the caller sees
//! (a `MemoryError` in Python), not an abort of the process.
use crate::error::{Error, Result};

/// Room for `additional` more values in `v`, or an error saying what needed how much.
pub fn reserve<T>(v: &mut Vec<T>, additional: usize, what: &str) -> Result<()> {
    v.try_reserve_exact(additional).map_err(|_| {
        let bytes = additional as f64 * std::mem::size_of::<T>() as f64;
        Error::Memory(format!(
            "out of memory: {what} need {:.3} GB that the system would not give; use smaller sizes (obs_dim, act_dim, actor_hidden, critic_hidden, database_size) or free memory",
            bytes / 1e9
        ))
    })
}

/// `len` copies of `value`, allocated fallibly.
pub fn filled<T: Clone>(len: usize, value: T, what: &str) -> Result<Vec<T>> {
    let mut v = Vec::new();
    reserve(&mut v, len, what)?;
    v.resize(len, value);
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_size_no_system_can_give_is_an_error_not_an_abort() {
        let err = filled(usize::MAX / 16, 0.0f64, "the test's values").unwrap_err();
        let Error::Memory(m) = &err else {
            panic!("{err:?}")
        };
        assert!(m.contains("the test's values") && m.contains("GB"), "{m}");
        assert_eq!(filled(3, 1.5, "x").unwrap(), [1.5; 3]);
    }
}
