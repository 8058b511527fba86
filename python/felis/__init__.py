"""felis: real-time learning of continuous control with actor-critics and experience replay.

The learners of P. Wawrzynski, "A Cat-Like Robot Real-Time Learning to Run": the Basic
Actor-Critic (``"bac"``), the Basic Actor-Critic with experience replay (``"replaying-bac"``)
and OLPOMDP in the same replay engine (``"olpomdp"``), with a Rust core. A control loop drives
an :class:`Agent` with three calls::

    import felis
    agent = felis.Agent("replaying-bac", obs_dim=31, act_dim=6, seed=0)
    action = agent.act(state)                      # a ~ pi(.; s, theta)
    agent.observe(reward, next_state, terminal, truncated)
    stats = agent.learn()                          # nu(t) replays, or until a time budget

Importing felis also registers ``felis/HalfCheetah-v0``, the paper's robot on MuJoCo.
"""

from felis import envs
from felis._core import (
    Agent,
    CheckpointError,
    DivergenceError,
    __version__,
    algorithms,
    default_settings,
    kernel_name,
    peak_gflops,
)

__all__ = [
    "Agent",
    "CheckpointError",
    "DivergenceError",
    "__version__",
    "algorithms",
    "default_settings",
    "envs",
    "kernel_name",
    "peak_gflops",
]
