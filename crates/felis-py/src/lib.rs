//! Python bindings of felis-core (module `felis._core`): type conversion and nothing else.
use felis_core::agent::{deadline_after, Progress};
use felis_core::settings::{Kind, TABLE};
use felis_core::{Agent, Algorithm, Error, ReplayStats, Settings, Simd};
use numpy::{
    PyArray1, PyArray2, PyArrayDescrMethods, PyArrayMethods, PyReadonlyArray2, PyUntypedArray,
    PyUntypedArrayMethods,
};
use pyo3::create_exception;
use pyo3::exceptions::{
    PyMemoryError, PyOSError, PyOverflowError, PyRuntimeError, PyTypeError, PyValueError,
};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyBytes, PyDict, PyFloat, PyInt, PySequence};
use std::time::Instant;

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

fn to_py(e: Error) -> PyErr {
    match e {
        Error::Setting(m) | Error::Input(m) => PyValueError::new_err(m),
        Error::Usage(m) => PyRuntimeError::new_err(m),
        Error::Checkpoint(m) => CheckpointError::new_err(m),
        Error::Diverged(m) => DivergenceError::new_err(m),
        Error::Io(m) => PyOSError::new_err(m),
        Error::Memory(m) => PyMemoryError::new_err(m),
    }
}

fn type_name(obj: &Bound<'_, PyAny>) -> String {
    obj.get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_default()
}

/// Python's and NumPy's bools: flags, which felis does not take as numbers.
fn is_bool(obj: &Bound<'_, PyAny>) -> bool {
    obj.is_instance_of::<PyBool>()
        || obj
            .getattr("dtype")
            .and_then(|d| d.getattr("kind"))
            .is_ok_and(|k| k.eq("b").unwrap_or(false))
}

/// A count from 0 to 2**64 - 1: an int (Python's or NumPy's), not a bool or a float.
fn read_count(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<u64> {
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
fn read_number(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<f64> {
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
fn exact(x: Option<i128>, name: &str, k: usize) -> PyResult<f64> {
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
fn read_vector(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<f64>> {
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
fn read_array(a: &Bound<'_, PyUntypedArray>, name: &str) -> PyResult<Vec<f64>> {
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
fn read_rows(a: &PyReadonlyArray2<'_, f64>, width: usize) -> PyResult<(usize, Vec<f64>)> {
    let shape = a.shape();
    if shape[1] != width {
        return Err(PyValueError::new_err(format!(
            "states must have obs_dim = {width} columns, got shape {shape:?}"
        )));
    }
    Ok((shape[0], a.as_array().iter().copied().collect()))
}

fn parse_kernels(kernels: &str) -> PyResult<Simd> {
    Simd::choose(kernels).ok_or_else(|| {
        let [auto, levels @ ..] = Simd::CHOICES;
        PyValueError::new_err(format!(
            "kernels must be '{auto}' (the fastest this CPU runs) or one of '{}' (the fastest no wider than that), got '{kernels}'",
            levels.join("', '")
        ))
    })
}

/// A setting's value as Python has it: an int for a whole setting, else a float.
fn setting_value<'py>(py: Python<'py>, kind: Kind, v: f64) -> PyResult<Bound<'py, PyAny>> {
    Ok(match kind {
        Kind::Whole => (v as u64).into_pyobject(py)?.into_any(),
        Kind::Real => v.into_pyobject(py)?.into_any(),
    })
}

fn settings_dict<'py>(py: Python<'py>, s: &Settings) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (setting, v) in s.iter() {
        d.set_item(setting.name, setting_value(py, setting.kind, v)?)?;
    }
    Ok(d)
}

fn stats_dict<'py>(py: Python<'py>, s: &ReplayStats) -> PyResult<Bound<'py, PyDict>> {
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
fn progress_dict<'py>(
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

/// An actor-critic agent: the Gaussian policy a ~ N(mu(s; theta), sigma^2 I) with an arctan
/// perceptron mu, its learner, and the run's state.
///
/// ``algorithm`` is ``"bac"`` (Algorithm 1: learns in ``observe``), ``"replaying-bac"``
/// (Algorithm 3), ``"olpomdp"`` or ``"replaying-qac"`` (a critic of state and action with SARSA
/// differences, chi = 1 in eq. (6)); the last three replay a database in ``learn``. ``"sac"``
/// is the Soft Actor-Critic (twin critics, a tuned temperature, with DroQ's and CrossQ's
/// options) on f32 minibatches: its policy is a squashed Gaussian, and it takes states and
/// rewards of magnitude up to 1e18, where the squares of its f32 updates would overflow.
/// ``settings`` override the paper's values (see :func:`default_settings`); ``lambda_`` may
/// stand for ``lambda``.
/// ``kernels`` caps the kernels used: ``"auto"`` is the fastest the CPU runs; ``"avx2+fma"``
/// or ``"baseline"`` (portable) the fastest no wider than that.
/// Wrong shapes, non-finite numbers and settings out of range raise ``ValueError``; calls out
/// of order raise ``RuntimeError``. Types follow one rule each: ``obs_dim``, ``act_dim``,
/// ``seed`` and ``max_replays`` are ints from 0 to 2**64 - 1 (larger ones raise
/// ``OverflowError``); settings, rewards and time budgets are ints or floats; a bool is never
/// a number (``TypeError``); ``seed=None`` is seed 0. Sizes the memory cannot hold raise
/// ``MemoryError``.
#[pyclass(module = "felis._core", name = "Agent")]
struct PyAgent {
    inner: Agent,
}

#[pymethods]
impl PyAgent {
    #[new]
    #[pyo3(signature = (algorithm, obs_dim, act_dim, *, seed = None, kernels = "auto", **settings))]
    fn new(
        py: Python<'_>,
        algorithm: &str,
        obs_dim: &Bound<'_, PyAny>,
        act_dim: &Bound<'_, PyAny>,
        seed: Option<&Bound<'_, PyAny>>,
        kernels: &str,
        settings: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let algorithm = Algorithm::parse(algorithm).map_err(to_py)?;
        let mut s = Settings::paper(algorithm);
        if let Some(d) = settings {
            for (k, v) in d.iter() {
                let key: String = k.extract()?;
                let key = if key == "lambda_" {
                    "lambda".to_string()
                } else {
                    key
                };
                s.set(&key, read_number(&v, &key)?).map_err(to_py)?;
            }
        }
        let obs_dim = read_count(obs_dim, "obs_dim")? as usize;
        let act_dim = read_count(act_dim, "act_dim")? as usize;
        let seed = seed
            .map(|v| read_count(v, "seed"))
            .transpose()?
            .unwrap_or(0);
        let simd = parse_kernels(kernels)?;
        let inner = py
            .detach(|| Agent::new(s, obs_dim, act_dim, seed, simd))
            .map_err(to_py)?;
        Ok(PyAgent { inner })
    }

    /// The action for ``state``, shape ``(obs_dim,)``: a float array (float64, float32), an
    /// integer array of any width, or a sequence of numbers; integers are converted exactly, so
    /// of magnitude at most 2**53 (in an array as in a list); bools are refused. Exploring draws
    /// from the policy and records the draw for the ``observe`` that must follow; with
    /// ``explore=False`` returns the mean action and records nothing.
    #[pyo3(signature = (state, explore = true))]
    fn act<'py>(
        &mut self,
        py: Python<'py>,
        state: &Bound<'py, PyAny>,
        explore: bool,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let s = read_vector(state, "state")?;
        let a = self.inner.act(&s, explore).map_err(to_py)?;
        Ok(PyArray1::from_vec(py, a))
    }

    /// Completes the transition of the last exploring ``act``. ``terminal``: the next state
    /// has value 0; ``truncated``: the trial was cut (time limit) and still bootstraps. A
    /// transition ends its trial one way: both true raises ``ValueError``.
    #[pyo3(signature = (reward, next_state, terminal, truncated))]
    fn observe(
        &mut self,
        reward: &Bound<'_, PyAny>,
        next_state: &Bound<'_, PyAny>,
        terminal: bool,
        truncated: bool,
    ) -> PyResult<()> {
        let reward = read_number(reward, "reward")?;
        let s = read_vector(next_state, "next_state")?;
        self.inner
            .observe(reward, &s, terminal, truncated)
            .map_err(to_py)
    }

    /// Replays ``max_replays`` times (``None``: nu(t) = min(c0, floor(c1 t))), stopping
    /// early when ``time_budget`` seconds of wall-clock time have passed (a number from 0 to
    /// 1e9; ``None`` for no limit). Releases the GIL, and looks for Ctrl-C every 50 ms: a
    /// ``KeyboardInterrupt`` ends it with the replays done kept and the agent whole. In the
    /// asynchronous mode (``start_learning``) it replays nothing itself and returns at once the
    /// totals of the updates the learner thread did since the last call.
    #[pyo3(signature = (max_replays = None, time_budget = None))]
    fn learn<'py>(
        &mut self,
        py: Python<'py>,
        max_replays: Option<&Bound<'py, PyAny>>,
        time_budget: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let max = max_replays
            .map(|n| read_count(n, "max_replays"))
            .transpose()?;
        let deadline = time_budget
            .map(|t| -> PyResult<Instant> {
                let t = read_number(t, "time_budget")?;
                deadline_after(Instant::now(), t).map_err(to_py)
            })
            .transpose()?;
        let inner = &mut self.inner;
        // Without the GIL, Ctrl-C is only seen where learn looks for it between its slices.
        let mut signal: Option<PyErr> = None;
        let learned = py.detach(|| {
            inner.learn_polling(max, deadline, || {
                Python::attach(|py| py.check_signals()).map_err(|e| {
                    signal = Some(e);
                    Error::Usage("interrupted by a signal".into())
                })
            })
        });
        if let Some(e) = signal {
            return Err(e);
        }
        stats_dict(py, &learned.map_err(to_py)?)
    }

    /// Starts the asynchronous mode: a learner thread does the updates due by the transitions
    /// observed from now on (``replays_due`` of each step, as the simulated clock), while
    /// ``act`` answers at once from the newest policy it published and ``observe`` queues the
    /// transition. Not reproducible bit for bit. ``learn`` then reports the thread's updates;
    /// checkpoints and reads of the learner wait for an update boundary and see the agent as
    /// ``stop_learning`` would leave it. An error of the thread (``DivergenceError``) is raised
    /// by the next ``act``, ``observe``, ``learn`` or ``stop_learning``, which leaves the agent
    /// inline. Nothing happens if it runs already.
    fn start_learning(&mut self) -> PyResult<()> {
        self.inner.start_learning().map_err(to_py)
    }

    /// Stops the asynchronous mode at the thread's next update boundary (waiting for it without
    /// the GIL), takes in the transitions it had not, and leaves the agent inline, exactly an
    /// inline agent that had done those updates; returns the mode's counters
    /// (``learning_progress``).
    fn stop_learning<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let age = self.inner.policy_age();
        let inner = &mut self.inner;
        let p = py.detach(|| inner.stop_learning()).map_err(to_py)?;
        progress_dict(py, &p, age)
    }

    /// Waits without the GIL until the learner thread has taken in every transition and done
    /// every update due, or ``timeout`` seconds have passed (``None``: no limit); whether it
    /// caught up (``True`` at once inline; ``False`` if the thread kept an error).
    #[pyo3(signature = (timeout = None))]
    fn catch_up(&self, py: Python<'_>, timeout: Option<&Bound<'_, PyAny>>) -> PyResult<bool> {
        let deadline = timeout
            .map(|t| -> PyResult<Instant> {
                let t = read_number(t, "timeout")?;
                deadline_after(Instant::now(), t).map_err(to_py)
            })
            .transpose()?;
        let inner = &self.inner;
        Ok(py.detach(|| inner.catch_up(deadline)))
    }

    /// Whether the agent is in the asynchronous mode (``start_learning``).
    #[getter]
    fn asynchronous(&self) -> bool {
        self.inner.asynchronous()
    }

    /// The asynchronous mode's counters since ``start_learning`` (``None`` inline): transitions
    /// the learner thread took in (``received``), updates due after them and done (``due``,
    /// ``done``), policies published (``version``); and of the policy the last ``act`` used,
    /// its version, the transitions observed that its learner had not taken in
    /// (``steps_behind``) and the updates due that it lacked (``updates_behind``).
    #[getter]
    fn learning_progress<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        self.inner
            .learning_progress()
            .map(|p| progress_dict(py, &p, self.inner.policy_age()))
            .transpose()
    }

    /// The critic's V(state) (BAC and Replaying BAC; Replaying QAC's critic is Q(s, a)).
    fn value(&self, state: &Bound<'_, PyAny>) -> PyResult<f64> {
        let s = read_vector(state, "state")?;
        self.inner.value(&s).map_err(to_py)
    }

    /// Writes everything needed to continue identically, atomically: through a temporary
    /// file ``.<name>.tmp<pid>`` beside ``path``; the next save to ``path`` removes those that
    /// killed saves left. A diverged agent raises ``DivergenceError`` and writes nothing.
    fn save(&self, py: Python<'_>, path: std::path::PathBuf) -> PyResult<()> {
        let inner = &self.inner;
        py.detach(|| inner.save(&path)).map_err(to_py)
    }

    /// The agent ``save`` wrote at ``path``, to run with ``kernels``; a file that is not an
    /// intact felis checkpoint raises ``CheckpointError``.
    #[staticmethod]
    #[pyo3(signature = (path, *, kernels = "auto"))]
    fn load(py: Python<'_>, path: std::path::PathBuf, kernels: &str) -> PyResult<Self> {
        let simd = parse_kernels(kernels)?;
        let inner = py.detach(|| Agent::load(&path, simd)).map_err(to_py)?;
        Ok(PyAgent { inner })
    }

    /// What ``save`` writes (``DivergenceError`` for a diverged agent).
    fn to_bytes<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let inner = &self.inner;
        let bytes = py.detach(|| inner.to_bytes()).map_err(to_py)?;
        // new_with reports a failed allocation as MemoryError (PyBytes::new would panic)
        PyBytes::new_with(py, bytes.len(), |b| {
            b.copy_from_slice(&bytes);
            Ok(())
        })
    }

    /// The agent ``to_bytes`` wrote (``CheckpointError`` for bytes that are not one).
    #[staticmethod]
    #[pyo3(signature = (data, *, kernels = "auto"))]
    fn from_bytes(data: &[u8], kernels: &str) -> PyResult<Self> {
        let inner = Agent::from_bytes(data, parse_kernels(kernels)?).map_err(to_py)?;
        Ok(PyAgent { inner })
    }

    /// Pickling: the agent travels as its ``to_bytes`` checkpoint and comes back through
    /// ``from_bytes`` (``DivergenceError`` for a diverged agent).
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyAny>, (Bound<'py, PyBytes>,))> {
        let ctor = slf.get_type().getattr("from_bytes")?;
        let bytes = slf.borrow().to_bytes(slf.py())?;
        Ok((ctor, (bytes,)))
    }

    /// The actor's weights: ``hidden`` (obs_dim + 1, M^A) with the bias input last, and
    /// ``output`` (act_dim, M^A + 1) with the bias last; mu(s) = output @ [atan([s, 1] @
    /// hidden), 1].
    fn policy_parameters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let actor = self
            .inner
            .with_learner(|l| {
                l.gaussian_actor()
                    .map(|(net, policy)| (net.clone(), *policy))
            })
            .map_err(to_py)?;
        let (net, policy) = actor.ok_or_else(|| {
            PyRuntimeError::new_err(format!(
                "{} has no arctan-perceptron actor to export",
                self.inner.algorithm()
            ))
        })?;
        let (n, h, o) = (net.n_in, net.n_hidden, net.n_out);
        let d = PyDict::new(py);
        let split = (n + 1) * h;
        let hidden = PyArray1::from_slice(py, &net.params[..split]).reshape([n + 1, h])?;
        let output: Bound<'py, PyArray2<f64>> =
            PyArray1::from_slice(py, &net.params[split..]).reshape([o, h + 1])?;
        d.set_item("hidden", hidden)?;
        d.set_item("output", output)?;
        d.set_item("sigma", policy.sigma)?;
        Ok(d)
    }

    /// mu(s) of each row of ``states`` (n, obs_dim), as (n, act_dim); changes nothing.
    fn mean_actions<'py>(
        &self,
        py: Python<'py>,
        states: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let (rows, flat) = read_rows(&states, self.inner.obs_dim())?;
        let mu = self.inner.mean_actions(&flat).map_err(to_py)?;
        PyArray1::from_vec(py, mu).reshape([rows, self.inner.act_dim()])
    }

    /// The critic's V(s) of each row of ``states`` (n, obs_dim).
    fn values<'py>(
        &self,
        py: Python<'py>,
        states: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (_, flat) = read_rows(&states, self.inner.obs_dim())?;
        let v = self.inner.values(&flat).map_err(to_py)?;
        Ok(PyArray1::from_vec(py, v))
    }

    /// The norm of each layer's weights: the actor's, and the critic's where it is an arctan
    /// perceptron.
    fn layer_norms<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        let norms = self
            .inner
            .with_learner(|l| {
                let actor = l.gaussian_actor().map(|(mlp, _)| mlp.layer_norms());
                [
                    ("actor", actor),
                    ("critic", l.critic().map(|c| c.layer_norms())),
                ]
            })
            .map_err(to_py)?;
        for (name, norms) in norms {
            if let Some((hidden, output)) = norms {
                d.set_item(format!("{name}_hidden"), hidden)?;
                d.set_item(format!("{name}_output"), output)?;
            }
        }
        Ok(d)
    }

    /// The learner's name.
    #[getter]
    fn algorithm(&self) -> &'static str {
        self.inner.algorithm().name()
    }
    /// The length of a state.
    #[getter]
    fn obs_dim(&self) -> usize {
        self.inner.obs_dim()
    }
    /// The length of an action.
    #[getter]
    fn act_dim(&self) -> usize {
        self.inner.act_dim()
    }
    /// The seed the agent was made with.
    #[getter]
    fn seed(&self) -> u64 {
        self.inner.seed()
    }
    /// The kernels in use: ``"avx512"``, ``"avx2+fma"``, ``"sse2"`` or ``"neon"``.
    #[getter]
    fn kernels(&self) -> &'static str {
        self.inner.simd().name()
    }
    /// t: transitions observed over the run.
    #[getter]
    fn steps(&self) -> u64 {
        self.inner.steps()
    }
    /// Trials ended (a terminal or truncated transition ends one).
    #[getter]
    fn trials(&self) -> u64 {
        self.inner.trials()
    }
    /// Transitions kept for replay (0 for BAC).
    #[getter]
    fn database_len(&self) -> usize {
        self.inner.database_len()
    }
    /// nu(t), the replays ``learn()`` does by default now; in the asynchronous mode, the
    /// updates due that the learner thread has not done yet.
    #[getter]
    fn replays_due(&self) -> u64 {
        self.inner.replays_due()
    }
    /// Every setting of the learner, by name.
    #[getter]
    fn settings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        settings_dict(py, self.inner.settings())
    }
    /// The learned parameters' count (actor and critics).
    #[getter]
    fn n_parameters(&self) -> usize {
        self.inner.n_parameters()
    }

    fn __repr__(&self) -> String {
        format!(
            "Agent('{}', obs_dim={}, act_dim={}, seed={}, steps={}, trials={})",
            self.inner.algorithm(),
            self.inner.obs_dim(),
            self.inner.act_dim(),
            self.inner.seed(),
            self.inner.steps(),
            self.inner.trials()
        )
    }
}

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
