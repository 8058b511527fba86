//! The one check of the numbers a control loop hands a learner (states, actions, rewards): the
//! right count, finite, and within the learner's precision. The agent checks with its learner's
//! limit before anything changes, so a refused value leaves the agent as it was.
use crate::error::{Error, Result};

/// How far a learner's arithmetic holds its inputs: the largest magnitude it takes, and why.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Precision {
    pub limit: f64,
    pub why: &'static str,
}

/// The paper's learners compute in f64: any finite number.
pub const F64: Precision = Precision {
    limit: f64::MAX,
    why: "",
};

/// The SAC family computes in f32, where a gradient multiplies two values of an input's scale:
/// past about sqrt(f32::MAX) = 1.8e19 their product overflows, so 1e18 is where it ends.
pub const F32: Precision = Precision {
    limit: 1e18,
    why: "the learner's networks compute in f32, whose updates overflow past it",
};

/// Checks that `v` holds `len` finite values of magnitude at most `precision.limit`.
pub fn check(what: &str, v: &[f64], len: usize, precision: Precision) -> Result<()> {
    if v.len() != len {
        return Err(Error::Input(format!(
            "{what} has {} values but the agent was made for {len}: pass a vector of length {len}",
            v.len()
        )));
    }
    if let Some(k) = v.iter().position(|x| !x.is_finite()) {
        return Err(Error::Input(format!(
            "{what}[{k}] is {}: states and rewards must be finite numbers; check the environment's output before passing it",
            v[k]
        )));
    }
    if let Some(k) = v.iter().position(|x| x.abs() > precision.limit) {
        return Err(Error::Input(format!(
            "{what}[{k}] is {:e}, beyond this learner's range of +-{:e} ({}): scale it down",
            v[k], precision.limit, precision.why
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refused(r: Result<()>) -> String {
        match r {
            Err(Error::Input(m)) => m,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn counts_non_finite_and_out_of_range_values_are_refused_with_what_to_do() {
        assert!(check("state", &[1.0, -2.0], 2, F64).is_ok());
        assert!(check("state", &[1e300, -1e300], 2, F64).is_ok());
        assert!(refused(check("state", &[1.0], 2, F64)).contains("length 2"));
        assert!(refused(check("state", &[1.0, f64::NAN], 2, F64)).contains("state[1] is NaN"));
        assert!(check("state", &[1e18, -1e18], 2, F32).is_ok());
        let m = refused(check("reward", &[1e39], 1, F32));
        assert!(m.contains("reward[0] is 1e39") && m.contains("f32"), "{m}");
        assert!(refused(check("state", &[0.0, -3.4e38], 2, F32)).contains("scale it down"));
    }
}
