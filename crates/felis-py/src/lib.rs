//! Python bindings of felis-core (module `felis._core`): type conversion and nothing else.
mod agent;
mod convert;
mod dicts;
mod errors;

use felis_core::settings::TABLE;
use felis_core::{Algorithm, Settings, Simd};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::agent::PyAgent;
use crate::convert::*;
use crate::dicts::*;
use crate::errors::*;

/// The paper's settings of ``algorithm`` (b = 3 and OLPOMDP's step sizes are felis's).
#[pyfunction]
fn default_settings<'py>(py: Python<'py>, algorithm: &str) -> PyResult<Bound<'py, PyDict>> {
    let a = Algorithm::parse(algorithm).map_err(to_py)?;
    settings_dict(py, &Settings::paper(a))
}

/// The algorithms' names, in the registry's order.
#[pyfunction]
fn algorithms() -> Vec<&'static str> {
    Algorithm::all().map(|a| a.name()).collect()
}

/// The registry of algorithms, in its order.
#[pyfunction]
fn algorithm_schema(py: Python<'_>) -> PyResult<Vec<Bound<'_, PyDict>>> {
    Algorithm::all()
        .map(|a| {
            let d = PyDict::new(py);
            d.set_item("name", a.name())?;
            d.set_item("doc", a.doc())?;
            d.set_item("replays", a.replays())?;
            d.set_item("settings", a.keys())?;
            Ok(d)
        })
        .collect()
}

/// The table of every learner setting, in its order.
#[pyfunction]
fn settings_schema(py: Python<'_>) -> PyResult<Vec<Bound<'_, PyDict>>> {
    TABLE
        .iter()
        .map(|s| {
            let d = PyDict::new(py);
            d.set_item("name", s.name)?;
            d.set_item("symbol", s.symbol)?;
            d.set_item("doc", s.doc)?;
            d.set_item("kind", s.kind.name())?;
            d.set_item("min", s.range.min)?;
            d.set_item("min_open", s.range.min_open)?;
            d.set_item("max", s.range.max)?;
            d.set_item("max_open", s.range.max_open)?;
            d.set_item("rule", s.range.rule)?;
            let defaults = PyDict::new(py);
            for &(a, v) in s.defaults {
                defaults.set_item(a, setting_value(py, s.kind, v)?)?;
            }
            d.set_item("defaults", defaults)?;
            Ok(d)
        })
        .collect()
}

/// What ``kernels`` may be: ``"auto"``, then each level, widest first.
#[pyfunction]
fn kernel_names() -> Vec<&'static str> {
    Simd::CHOICES.to_vec()
}

/// The kernels ``kernels`` selects on this CPU: ``"avx512"``, ``"avx2+fma"``, ``"sse2"``
/// or ``"neon"``.
#[pyfunction]
#[pyo3(signature = (kernels = "auto"))]
fn kernel_name(kernels: &str) -> PyResult<&'static str> {
    Ok(parse_kernels(kernels)?.name())
}

/// Measured peak f64 multiply-add throughput of one core with the selected kernels.
#[pyfunction]
#[pyo3(signature = (kernels = "auto"))]
fn peak_gflops(py: Python<'_>, kernels: &str) -> PyResult<f64> {
    let simd = parse_kernels(kernels)?;
    Ok(py.detach(|| felis_core::peak_gflops(simd)))
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", felis_core::VERSION)?;
    m.add_class::<PyAgent>()?;
    m.add("CheckpointError", m.py().get_type::<CheckpointError>())?;
    m.add("DivergenceError", m.py().get_type::<DivergenceError>())?;
    m.add_function(wrap_pyfunction!(default_settings, m)?)?;
    m.add_function(wrap_pyfunction!(algorithms, m)?)?;
    m.add_function(wrap_pyfunction!(algorithm_schema, m)?)?;
    m.add_function(wrap_pyfunction!(settings_schema, m)?)?;
    m.add_function(wrap_pyfunction!(kernel_names, m)?)?;
    m.add_function(wrap_pyfunction!(kernel_name, m)?)?;
    m.add_function(wrap_pyfunction!(peak_gflops, m)?)?;
    Ok(())
}
