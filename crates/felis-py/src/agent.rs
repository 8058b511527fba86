//! ``felis._core.Agent``: felis-core's agent, its arguments read and its answers made Python's.
use felis_core::agent::deadline_after;
use felis_core::{Agent, Algorithm, Error, Settings};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use std::time::Instant;

use crate::convert::*;
use crate::dicts::*;
use crate::errors::*;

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
pub(crate) struct PyAgent {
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

    /// sac's actor as its deterministic action reads it: ``layers``, input first, each a dict
    /// of ``weight`` (n_in, n_out) and ``bias`` (n_out,), float32, and ``input_norm``: None,
    /// or with batch normalisation (crossq) the dict of its input's ``gain``, ``bias`` and
    /// running ``mean`` and ``var`` (n_in,); ``action_bound``; ``norm_eps``. In float32, from
    /// the state rounded to float32: x <- gain (x - mean) / sqrt(var + norm_eps) + bias where
    /// a layer has ``input_norm``, then x <- x @ weight + bias, ReLU after each hidden layer;
    /// the action is tanh(x) * action_bound. The last layer holds the mean's columns only.
    fn sac_actor<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let actor = self
            .inner
            .with_learner(|l| l.mean_actor())
            .map_err(to_py)?
            .ok_or_else(|| {
                PyRuntimeError::new_err(format!(
                    "{} has no SAC actor: its policy_parameters() are its arctan perceptron's",
                    self.inner.algorithm()
                ))
            })?;
        let layers = actor
            .layers
            .iter()
            .map(|layer| {
                let d = PyDict::new(py);
                let weight = PyArray1::from_slice(py, &layer.weight);
                d.set_item("weight", weight.reshape([layer.n_in, layer.n_out])?)?;
                d.set_item("bias", PyArray1::from_slice(py, &layer.bias))?;
                let norm = match &layer.input_norm {
                    None => None,
                    Some(bn) => {
                        let n = PyDict::new(py);
                        n.set_item("gain", PyArray1::from_slice(py, &bn.gain))?;
                        n.set_item("bias", PyArray1::from_slice(py, &bn.bias))?;
                        n.set_item("mean", PyArray1::from_slice(py, &bn.mean))?;
                        n.set_item("var", PyArray1::from_slice(py, &bn.var))?;
                        Some(n)
                    }
                };
                d.set_item("input_norm", norm)?;
                Ok(d)
            })
            .collect::<PyResult<Vec<_>>>()?;
        let d = PyDict::new(py);
        d.set_item("layers", layers)?;
        d.set_item("action_bound", actor.action_bound)?;
        d.set_item("norm_eps", actor.norm_eps as f64)?;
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
