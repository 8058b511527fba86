"""felis: real-time learning of continuous control with actor-critics and experience replay.

The learners of P. Wawrzynski, "A Cat-Like Robot Real-Time Learning to Run": the Basic
Actor-Critic (``"bac"``), the Basic Actor-Critic with experience replay (``"replaying-bac"``),
and in the same replay engine OLPOMDP (``"olpomdp"``) and an actor-critic whose critic is of
state and action (``"replaying-qac"``); beside them the Soft Actor-Critic (``"sac"``) on f32
minibatches; all with a Rust core (``algorithms()`` lists them). A control loop drives an
:class:`Agent` with three calls::

    import felis
    agent = felis.Agent("replaying-bac", obs_dim=31, act_dim=6, seed=0)
    action = agent.act(state)                      # a ~ pi(.; s, theta)
    agent.observe(reward, next_state, terminal, truncated)
    stats = agent.learn()                          # nu(t) replays, or until a time budget

Around the agent: :func:`train` and :func:`resume` (a run with its folder, logs and exact
checkpoints; the ``felis`` command wraps them), :class:`Runner` with its simulated and real-time
clocks, :func:`evaluate`, :func:`render_trial`, :func:`learning_curves`, :func:`export_policy`
and :func:`bench`. Importing felis also registers ``felis/HalfCheetah-v0``, the paper's robot
on MuJoCo.
"""

from felis import envs
from felis._core import (
    Agent,
    CheckpointError,
    DivergenceError,
    __version__,
    algorithm_schema,
    algorithms,
    default_settings,
    kernel_name,
    kernel_names,
    peak_gflops,
    settings_schema,
)
from felis.bench import bench
from felis.checkpoint import load_agent
from felis.clocks import RealTimeClock, SimulatedClock
from felis.config import Config, ConfigError, load_config
from felis.envs.robot import FunctionEnv, Robot
from felis.evaluation import Evaluation, evaluate
from felis.export import export_policy, load_policy
from felis.pictures import render_trial
from felis.plots import learning_curves
from felis.runner import Runner
from felis.training import TrainResult, resume, train
from felis.trials import Trial

__all__ = [
    "Agent",
    "CheckpointError",
    "Config",
    "ConfigError",
    "DivergenceError",
    "Evaluation",
    "FunctionEnv",
    "RealTimeClock",
    "Robot",
    "Runner",
    "SimulatedClock",
    "TrainResult",
    "Trial",
    "__version__",
    "algorithm_schema",
    "algorithms",
    "bench",
    "default_settings",
    "envs",
    "evaluate",
    "export_policy",
    "kernel_name",
    "kernel_names",
    "learning_curves",
    "load_agent",
    "load_config",
    "load_policy",
    "peak_gflops",
    "render_trial",
    "resume",
    "settings_schema",
    "train",
]
