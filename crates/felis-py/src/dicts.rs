//! felis-core's settings, replay statistics and progress as Python dicts.
use felis_core::agent::Progress;
use felis_core::settings::Kind;
use felis_core::{ReplayStats, Settings};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// A setting's value as Python has it: an int for a whole setting, else a float.
pub(crate) fn setting_value<'py>(
    py: Python<'py>,
    kind: Kind,
    v: f64,
) -> PyResult<Bound<'py, PyAny>> {
    Ok(match kind {
        Kind::Whole => (v as u64).into_pyobject(py)?.into_any(),
        Kind::Real => v.into_pyobject(py)?.into_any(),
    })
}

pub(crate) fn settings_dict<'py>(py: Python<'py>, s: &Settings) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (setting, v) in s.iter() {
        d.set_item(setting.name, setting_value(py, setting.kind, v)?)?;
    }
    Ok(d)
}

pub(crate) fn stats_dict<'py>(py: Python<'py>, s: &ReplayStats) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let per = |x: f64, n: u64| if n == 0 { 0.0 } else { x / n as f64 };
    d.set_item("replays", s.replays)?;
    d.set_item("mean_k", per(s.k_drawn as f64, s.replays))?;
    d.set_item("mean_terms", per(s.terms as f64, s.replays))?;
    d.set_item("capped_share", per(s.capped as f64, s.terms))?;
    d.set_item("mean_abs_d", per(s.abs_z, s.terms))?;
    d.set_item("mean_ln_product", per(s.ln_product_last, s.replays))?;
    let capped_replays = per(s.capped_replays as f64, s.replays);
    d.set_item("capped_replay_share", capped_replays)?;
    d.set_item(
        "mean_first_capped",
        per(s.first_capped_k as f64, s.capped_replays),
    )?;
    d.set_item("mean_age", per(s.age as f64, s.replays))?;
    d.set_item(
        "trial_end_share",
        per(s.stopped_at_trial_end as f64, s.replays),
    )?;
    d.set_item("newest_share", per(s.stopped_at_newest as f64, s.replays))?;
    Ok(d)
}

/// The asynchronous mode's counters as a dict, with the age of the policy the last ``act`` used.
pub(crate) fn progress_dict<'py>(
    py: Python<'py>,
    p: &Progress,
    age: Option<felis_core::agent::PolicyAge>,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("received", p.received)?;
    d.set_item("due", p.due)?;
    d.set_item("done", p.done)?;
    d.set_item("version", p.version)?;
    let age = age.unwrap_or_default();
    d.set_item("acted_version", age.version)?;
    d.set_item("steps_behind", age.steps_behind)?;
    d.set_item("updates_behind", age.updates_behind)?;
    Ok(d)
}
