//! Python values read as felis-core's: counts, numbers, vectors, arrays, kernel names.
use felis_core::Simd;
use numpy::{
    PyArray1, PyArrayDescrMethods, PyArrayMethods, PyReadonlyArray2, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyOverflowError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyFloat, PyInt, PySequence};

pub(crate) fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_default()
}

/// Python's and NumPy's bools: flags, which felis does not take as numbers.
pub(crate) fn is_bool(obj: &Bound<'_, PyAny>) -> bool {
    obj.is_instance_of::<PyBool>()
        || obj
            .getattr("dtype")
            .and_then(|d| d.getattr("kind"))
            .is_ok_and(|k| k.eq("b").unwrap_or(false))
}

/// A count from 0 to 2**64 - 1: an int (Python's or NumPy's), not a bool or a float.
pub(crate) fn read_count(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<u64> {
    if is_bool(obj) {
        return Err(PyTypeError::new_err(format!(
            "{name} must be an int, got the bool {obj}"
        )));
    }
    if let Ok(v) = obj.extract::<u64>() {
        return Ok(v);
    }
    let int = obj.is_instance_of::<PyInt>() || obj.hasattr("__index__").unwrap_or(false);
    if !int {
        return Err(PyTypeError::new_err(format!(
            "{name} must be an int, got {} {obj}",
            type_name(obj)
        )));
    }
    if obj.lt(0).unwrap_or(false) {
        Err(PyValueError::new_err(format!(
            "{name} must be >= 0, got {obj}"
        )))
    } else {
        Err(PyOverflowError::new_err(format!(
            "{name} must be at most 2**64 - 1, got {obj}"
        )))
    }
}

/// A real number (an int or a float, Python's or NumPy's; not a bool).
pub(crate) fn read_number(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
    if let Ok(f) = obj.cast::<PyFloat>() {
        return Ok(f.value()); // the hot path: rewards are floats
    }
    if is_bool(obj) {
        return Err(PyTypeError::new_err(format!(
            "{name} must be a number, got the bool {obj}"
        )));
    }
    obj.extract::<f64>().map_err(|e| {
        if e.is_instance_of::<PyOverflowError>(obj.py()) {
            PyOverflowError::new_err(format!("{name} is too large for a float64"))
        } else {
            PyTypeError::new_err(format!(
                "{name} must be a number, got {} {obj}",
                type_name(obj)
            ))
        }
    })
}

/// The largest integer magnitude a float64 holds exactly, with all the integers below it.
const EXACT_INT: i128 = 1 << 53;

/// An integer state value as a float64: exactly, or refused (`None`: beyond 64 bits).
pub(crate) fn exact(x: Option<i128>, name: &str, k: usize) -> PyResult<f64> {
    match x {
        Some(x) if x.abs() <= EXACT_INT => Ok(x as f64),
        _ => Err(PyValueError::new_err(format!(
            "{name}[{k}] is an integer beyond 2**53, which float64 cannot hold exactly; pass floats"
        ))),
    }
}

/// A 1-D float vector from a NumPy array or a sequence of numbers. Floats (float64, float32)
/// and integers (any width; converted exactly, so of magnitude at most 2**53) are taken, the
/// same in an array as in a list; bools and other types are refused.
pub(crate) fn read_vector(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f64>> {
    if let Ok(a) = obj.cast::<PyUntypedArray>() {
        return read_array(a, name);
    }
    let seq = obj.cast::<PySequence>().map_err(|_| {
        PyTypeError::new_err(format!(
            "{name} must be a 1-D NumPy array or a sequence of numbers, got {}",
            type_name(obj)
        ))
    })?;
    let mut v = Vec::with_capacity(seq.len().unwrap_or(0));
    for (k, x) in seq.try_iter()?.enumerate() {
        let x = x?;
        let value = read_number(&x, &format!("{name}[{k}]"))?;
        if x.is_instance_of::<PyInt>() {
            let int = x.extract::<i64>().ok().map(i128::from);
            exact(int, name, k)?;
        }
        v.push(value);
    }
    Ok(v)
}

/// `a` as floats, by its dtype (see `read_vector`).
pub(crate) fn read_array(a: &Bound<'_, PyUntypedArray>, name: &str) -> PyResult<Vec<f64>> {
    if a.ndim() != 1 {
        return Err(PyValueError::new_err(format!(
            "{name} must be a 1-D array, got shape {:?}",
            a.shape()
        )));
    }
    let py = a.py();
    // as_array() reads strided (non-contiguous) views too
    macro_rules! widen {
        ($($t:ty),*) => {$(
            if a.dtype().is_equiv_to(&numpy::dtype::<$t>(py)) {
                let values = a.cast::<PyArray1<$t>>()?.readonly();
                return values
                    .as_array()
                    .iter()
                    .enumerate()
                    .map(|(k, &x)| exact(Some(x as i128), name, k))
                    .collect();
            }
        )*};
    }
    if a.dtype().is_equiv_to(&numpy::dtype::<f64>(py)) {
        let values = a.cast::<PyArray1<f64>>()?.readonly();
        return Ok(values.as_array().iter().copied().collect());
    }
    if a.dtype().is_equiv_to(&numpy::dtype::<f32>(py)) {
        let values = a.cast::<PyArray1<f32>>()?.readonly();
        return Ok(values.as_array().iter().map(|&x| x as f64).collect());
    }
    widen!(i8, i16, i32, i64, u8, u16, u32, u64);
    Err(PyTypeError::new_err(format!(
        "{name} has dtype {}; pass a float (float64, float32) or integer array",
        a.dtype()
    )))
}

/// The rows of a 2-D float64 array of `width` columns, flattened.
pub(crate) fn read_rows(
    a: &PyReadonlyArray2<'_, f64>,
    width: usize,
) -> PyResult<(usize, Vec<f64>)> {
    let shape = a.shape();
    if shape[1] != width {
        return Err(PyValueError::new_err(format!(
            "states must have obs_dim = {width} columns, got shape {shape:?}"
        )));
    }
    Ok((shape[0], a.as_array().iter().copied().collect()))
}

pub(crate) fn parse_kernels(kernels: &str) -> PyResult<Simd> {
    Simd::choose(kernels).ok_or_else(|| {
        let [auto, levels @ ..] = Simd::CHOICES;
        PyValueError::new_err(format!(
            "kernels must be '{auto}' (the fastest this CPU runs) or one of '{}' (the fastest no wider than that), got '{kernels}'",
            levels.join("', '")
        ))
    })
}
