"""Type stubs of felis._core, the Rust bindings (crates/felis-py).

`make lint` checks them against the compiled module with mypy.stubtest; the names that exist
only here (the literal and TypedDict types) are listed in the source tree's
stubtest-allowlist.txt.
"""

from collections.abc import Callable
from os import PathLike
from typing import Literal, Self, TypedDict, final

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "__version__",
    "Agent",
    "CheckpointError",
    "DivergenceError",
    "default_settings",
    "algorithms",
    "algorithm_schema",
    "settings_schema",
    "kernel_names",
    "kernel_name",
    "peak_gflops",
]

__version__: str

AlgorithmName = Literal["bac", "replaying-bac", "olpomdp", "replaying-qac", "sac"]
Kernels = Literal["auto", "avx512", "avx2+fma", "baseline"]
# A setting's name: one of settings_schema()'s rows (a new setting is a row of the core's
# table, with no name to add here).
SettingName = str

class CheckpointError(ValueError):
    """A checkpoint that is not felis's, is damaged, or is of another format version."""

class DivergenceError(RuntimeError):
    """Learning diverged (step sizes too large for the rewards' scale). One rule for every
    learner, checked after each learning step (``observe`` for BAC, ``learn`` for the replaying
    learners): the parameters, and the discounted sum of temporal differences the step took
    (BAC's d_t / (1 - gamma), the replayed SUM), must be finite. A diverged agent then refuses
    to act, observe, learn or be saved (``save``, ``to_bytes``, pickling), and ``load`` refuses
    a checkpoint of one. SAC does not take a step whose loss or gradient is not finite: its
    ``learn`` raises this error, and the agent, still sound, acts, learns on and saves."""

class LearnStats(TypedDict):
    """What one ``learn`` call did: replays done, mean K drawn, mean terms summed (K + 1 unless
    the sum stopped at a trial's end or the newest tuple), the share of terms whose cumulative
    density-ratio product was capped at b, and the mean |z| of the terms (the temporal
    difference |d| for Replaying BAC, the reward for OLPOMDP).

    Diagnostics of the same replays: the mean over them of ln of the (uncapped) density-ratio
    product that weighs the last term (0 for a sum without terms); the share of replays with a
    capped term and the mean index k of their first capped term (k = 0 the first term); the mean
    age of the replayed tuple i (steps from it to the newest tuple); the shares of replays whose
    sum stopped before its K + 1 terms at a trial's end and at the newest tuple."""

    replays: int
    mean_k: float
    mean_terms: float
    capped_share: float
    mean_abs_d: float
    mean_ln_product: float
    capped_replay_share: float
    mean_first_capped: float
    mean_age: float
    trial_end_share: float
    newest_share: float

class LearningProgress(TypedDict):
    """The asynchronous mode's counters (``Agent.learning_progress``)."""

    received: int
    due: int
    done: int
    version: int
    acted_version: int
    steps_behind: int
    updates_behind: int

class SettingSchema(TypedDict):
    """One row of the core's settings table: the setting's name, paper symbol and meaning, its
    kind (``"whole"`` or ``"real"``), its valid range (finite, from ``min`` to ``max``, each end
    open or closed) with the rule in words, and the default of each algorithm that has it."""

    name: SettingName
    symbol: str
    doc: str
    kind: Literal["whole", "real"]
    min: float
    min_open: bool
    max: float
    max_open: bool
    rule: str
    defaults: dict[AlgorithmName, float]

class AlgorithmSchema(TypedDict):
    """One row of the core's algorithm registry."""

    name: AlgorithmName
    doc: str
    replays: bool
    settings: list[SettingName]

class LayerNorms(TypedDict, total=False):
    """The Euclidean norm of each layer's weights, biases included."""

    actor_hidden: float
    actor_output: float
    critic_hidden: float
    critic_output: float

class PolicyParameters(TypedDict):
    hidden: NDArray[np.float64]
    output: NDArray[np.float64]
    sigma: float

class InputNorm(TypedDict):
    """A layer's batch normalisation in evaluation: per input feature, its gain and bias and
    the running mean and variance."""

    gain: NDArray[np.float32]
    bias: NDArray[np.float32]
    mean: NDArray[np.float32]
    var: NDArray[np.float32]

class SacLayer(TypedDict):
    """One linear layer of sac's actor: ``weight`` (n_in, n_out), ``bias`` (n_out,)."""

    weight: NDArray[np.float32]
    bias: NDArray[np.float32]
    input_norm: InputNorm | None

class SacActor(TypedDict):
    layers: list[SacLayer]
    action_bound: float
    norm_eps: float

@final
class Agent:
    """An actor-critic agent: the Gaussian policy a ~ N(mu(s; theta), sigma^2 I) with an arctan
    perceptron mu, its learner, and the run's state.

    ``algorithm`` is ``"bac"`` (Algorithm 1: learns in ``observe``), ``"replaying-bac"``
    (Algorithm 3), ``"olpomdp"`` or ``"replaying-qac"`` (a critic of state and action with SARSA
    differences, chi = 1 in eq. (6)); the last three replay a database in ``learn``. ``"sac"``
    is the Soft Actor-Critic (twin critics, a tuned temperature, with DroQ's and CrossQ's
    options) on f32 minibatches: its policy is a squashed Gaussian, and it takes states and
    rewards of magnitude up to 1e18, where the squares of its f32 updates would overflow.
    ``settings`` override the paper's values (see :func:`default_settings`); ``lambda_`` may
    stand for ``lambda``.
    ``kernels`` caps the kernels used: ``"auto"`` is the fastest the CPU runs; ``"avx2+fma"``
    or ``"baseline"`` (portable) the fastest no wider than that.
    Wrong shapes, non-finite numbers and settings out of range raise ``ValueError``; calls out
    of order raise ``RuntimeError``. Types follow one rule each: ``obs_dim``, ``act_dim``,
    ``seed`` and ``max_replays`` are ints from 0 to 2**64 - 1 (larger ones raise
    ``OverflowError``); settings, rewards and time budgets are ints or floats; a bool is never
    a number (``TypeError``); ``seed=None`` is seed 0. Sizes the memory cannot hold raise
    ``MemoryError``.
    """

    def __new__(
        cls,
        algorithm: AlgorithmName,
        obs_dim: int,
        act_dim: int,
        *,
        seed: int | None = None,
        kernels: Kernels = "auto",
        **settings: float,
    ) -> Self: ...
    def act(self, state: ArrayLike, explore: bool = True) -> NDArray[np.float64]:
        """The action for ``state``, shape ``(obs_dim,)``: a float array (float64, float32), an
        integer array of any width, or a sequence of numbers; integers are converted exactly, so
        of magnitude at most 2**53 (in an array as in a list); bools are refused. Exploring draws
        from the policy and records the draw for the ``observe`` that must follow; with
        ``explore=False`` returns the mean action and records nothing."""
    def observe(
        self, reward: float, next_state: ArrayLike, terminal: bool, truncated: bool
    ) -> None:
        """Completes the transition of the last exploring ``act``. ``terminal``: the next state
        has value 0; ``truncated``: the trial was cut (time limit) and still bootstraps. A
        transition ends its trial one way: both true raises ``ValueError``."""
    def learn(self, max_replays: int | None = None, time_budget: float | None = None) -> LearnStats:
        """Replays ``max_replays`` times (``None``: nu(t) = min(c0, floor(c1 t))), stopping
        early when ``time_budget`` seconds of wall-clock time have passed (a number from 0 to
        1e9; ``None`` for no limit). Releases the GIL, and looks for Ctrl-C every 50 ms: a
        ``KeyboardInterrupt`` ends it with the replays done kept and the agent whole. In the
        asynchronous mode (``start_learning``) it replays nothing itself and returns at once the
        totals of the updates the learner thread did since the last call."""
    def start_learning(self) -> None:
        """Starts the asynchronous mode: a learner thread does the updates due by the transitions
        observed from now on (``replays_due`` of each step, as the simulated clock), while
        ``act`` answers at once from the newest policy it published and ``observe`` queues the
        transition. Not reproducible bit for bit. ``learn`` then reports the thread's updates;
        checkpoints and reads of the learner wait for an update boundary and see the agent as
        ``stop_learning`` would leave it. An error of the thread (``DivergenceError``) is raised
        by the next ``act``, ``observe``, ``learn`` or ``stop_learning``, which leaves the agent
        inline. Nothing happens if it runs already."""
    def stop_learning(self) -> LearningProgress:
        """Stops the asynchronous mode at the thread's next update boundary (waiting for it without
        the GIL), takes in the transitions it had not, and leaves the agent inline, exactly an
        inline agent that had done those updates; returns the mode's counters
        (``learning_progress``)."""
    def catch_up(self, timeout: float | None = None) -> bool:
        """Waits without the GIL until the learner thread has taken in every transition and done
        every update due, or ``timeout`` seconds have passed (``None``: no limit); whether it
        caught up (``True`` at once inline; ``False`` if the thread kept an error)."""
    @property
    def asynchronous(self) -> bool:
        """Whether the agent is in the asynchronous mode (``start_learning``)."""
    @property
    def learning_progress(self) -> LearningProgress | None:
        """The asynchronous mode's counters since ``start_learning`` (``None`` inline): transitions
        the learner thread took in (``received``), updates due after them and done (``due``,
        ``done``), policies published (``version``); and of the policy the last ``act`` used,
        its version, the transitions observed that its learner had not taken in
        (``steps_behind``) and the updates due that it lacked (``updates_behind``)."""
    def value(self, state: ArrayLike) -> float:
        """The critic's V(state) (BAC and Replaying BAC; Replaying QAC's critic is Q(s, a))."""
    def save(self, path: str | PathLike[str]) -> None:
        """Writes everything needed to continue identically, atomically: through a temporary
        file ``.<name>.tmp<pid>`` beside ``path``; the next save to ``path`` removes those that
        killed saves left. A diverged agent raises ``DivergenceError`` and writes nothing."""
    @staticmethod
    def load(path: str | PathLike[str], *, kernels: Kernels = "auto") -> Agent:
        """The agent ``save`` wrote at ``path``, to run with ``kernels``; a file that is not an
        intact felis checkpoint raises ``CheckpointError``."""
    def to_bytes(self) -> bytes:
        """What ``save`` writes (``DivergenceError`` for a diverged agent)."""
    @staticmethod
    def from_bytes(data: bytes, *, kernels: Kernels = "auto") -> Agent:
        """The agent ``to_bytes`` wrote (``CheckpointError`` for bytes that are not one)."""
    def __reduce__(self) -> tuple[Callable[[bytes], Agent], tuple[bytes]]:
        """Pickling: the agent travels as its ``to_bytes`` checkpoint and comes back through
        ``from_bytes`` (``DivergenceError`` for a diverged agent)."""
    def policy_parameters(self) -> PolicyParameters:
        """The actor's weights: ``hidden`` (obs_dim + 1, M^A) with the bias input last, and
        ``output`` (act_dim, M^A + 1) with the bias last; mu(s) = output @ [atan([s, 1] @
        hidden), 1]."""
    def sac_actor(self) -> SacActor:
        """sac's actor as its deterministic action reads it: ``layers``, input first, each a dict
        of ``weight`` (n_in, n_out) and ``bias`` (n_out,), float32, and ``input_norm``: None,
        or with batch normalisation (crossq) the dict of its input's ``gain``, ``bias`` and
        running ``mean`` and ``var`` (n_in,); ``action_bound``; ``norm_eps``. In float32, from
        the state rounded to float32: x <- gain (x - mean) / sqrt(var + norm_eps) + bias where
        a layer has ``input_norm``, then x <- x @ weight + bias, ReLU after each hidden layer;
        the action is tanh(x) * action_bound. The last layer holds the mean's columns only."""
    def mean_actions(self, states: NDArray[np.float64]) -> NDArray[np.float64]:
        """mu(s) of each row of ``states`` (n, obs_dim), as (n, act_dim); changes nothing."""
    def values(self, states: NDArray[np.float64]) -> NDArray[np.float64]:
        """The critic's V(s) of each row of ``states`` (n, obs_dim)."""
    def layer_norms(self) -> LayerNorms:
        """The norm of each layer's weights: the actor's, and the critic's where it is an arctan
        perceptron."""
    @property
    def algorithm(self) -> AlgorithmName:
        """The learner's name."""
    @property
    def obs_dim(self) -> int:
        """The length of a state."""
    @property
    def act_dim(self) -> int:
        """The length of an action."""
    @property
    def seed(self) -> int:
        """The seed the agent was made with."""
    @property
    def kernels(self) -> str:
        """The kernels in use: ``"avx512"``, ``"avx2+fma"``, ``"sse2"`` or ``"neon"``."""
    @property
    def steps(self) -> int:
        """t: transitions observed over the run."""
    @property
    def trials(self) -> int:
        """Trials ended (a terminal or truncated transition ends one)."""
    @property
    def database_len(self) -> int:
        """Transitions kept for replay (0 for BAC)."""
    @property
    def replays_due(self) -> int:
        """nu(t), the replays ``learn()`` does by default now; in the asynchronous mode, the
        updates due that the learner thread has not done yet."""
    @property
    def settings(self) -> dict[str, float]:
        """Every setting of the learner, by name."""
    @property
    def n_parameters(self) -> int:
        """The learned parameters' count (actor and critics)."""

def default_settings(algorithm: AlgorithmName) -> dict[str, float]:
    """The paper's settings of ``algorithm`` (b = 3 and OLPOMDP's step sizes are felis's)."""

def algorithms() -> list[AlgorithmName]:
    """The algorithms' names, in the registry's order."""

def algorithm_schema() -> list[AlgorithmSchema]:
    """The registry of algorithms, in its order."""

def settings_schema() -> list[SettingSchema]:
    """The table of every learner setting, in its order."""

def kernel_names() -> list[Kernels]:
    """What ``kernels`` may be: ``"auto"``, then each level, widest first."""

def kernel_name(kernels: Kernels = "auto") -> str:
    """The kernels ``kernels`` selects on this CPU: ``"avx512"``, ``"avx2+fma"``, ``"sse2"``
    or ``"neon"``."""

def peak_gflops(kernels: Kernels = "auto") -> float:
    """Measured peak f64 multiply-add throughput of one core with the selected kernels."""
