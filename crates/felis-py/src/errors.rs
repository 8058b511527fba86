//! felis-core's errors as Python exceptions.
use felis_core::Error;
use pyo3::create_exception;
use pyo3::exceptions::{PyMemoryError, PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;

create_exception!(
    _core,
    CheckpointError,
    PyValueError,
    "A checkpoint that is not felis's, is damaged, or is of another format version."
);
create_exception!(
    _core,
    DivergenceError,
    PyRuntimeError,
    "Learning diverged (step sizes too large for the rewards' scale). One rule for every
learner, checked after each learning step (``observe`` for BAC, ``learn`` for the replaying
learners): the parameters, and the discounted sum of temporal differences the step took
(BAC's d_t / (1 - gamma), the replayed SUM), must be finite. A diverged agent then refuses
to act, observe, learn or be saved (``save``, ``to_bytes``, pickling), and ``load`` refuses
a checkpoint of one. SAC does not take a step whose loss or gradient is not finite: its
``learn`` raises this error, and the agent, still sound, acts, learns on and saves."
);

pub(crate) fn to_py(e: Error) -> PyErr {
    match e {
        Error::Setting(m) | Error::Input(m) => PyValueError::new_err(m),
        Error::Usage(m) => PyRuntimeError::new_err(m),
        Error::Checkpoint(m) => CheckpointError::new_err(m),
        Error::Diverged(m) => DivergenceError::new_err(m),
        Error::Io(m) => PyOSError::new_err(m),
        Error::Memory(m) => PyMemoryError::new_err(m),
    }
}
