"""``felis export``: the learned policy's weights as ``.npz``, runnable with NumPy alone.

The file holds the actor of the Gaussian policy a ~ N(mu(s; theta), sigma^2 I); a robot runs
its mean action mu(s). This is all it needs, without felis::

    import numpy as np

    with np.load("policy.npz") as policy:
        hidden, output = policy["hidden"], policy["output"]  # (obs + 1, M^A), (act, M^A + 1)

    def mu(state):
        h = np.arctan(np.append(state, 1.0) @ hidden)      # bias input last
        return output @ np.append(h, 1.0)                  # bias last

For felis/HalfCheetah-v0 ``mu(state)`` is the action in the paper's units (the robot applies
a0 = a / 30). For other environments, which felis drives through an action adapter, the file
also holds ``action_low``, ``action_high`` and ``action_scale`` (read them like ``hidden``);
the environment's action is::

    center, halfwidth = (action_high + action_low) / 2, (action_high - action_low) / 2
    action = np.clip(center + halfwidth * mu(state) / action_scale, action_low, action_high)
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from felis import envs
from felis.atomic import atomic_file
from felis.config import make_environment
from felis.errors import FelisError
from felis.runs import policy_source

__all__ = ["export_policy", "load_policy"]


def export_policy(source: Any, path: str | Path, *, env: str | None = None) -> Path:
    """Writes the policy of ``source`` (an agent, a run folder or a checkpoint) to ``path``.

    The ``.npz`` holds ``hidden``, ``output``, ``sigma``, ``obs_dim``, ``act_dim``,
    ``algorithm``, ``env`` and, for environments behind the action adapter, ``action_low``,
    ``action_high`` and ``action_scale``.
    """
    path = Path(path)
    if path.suffix != ".npz":
        raise FelisError(f"the policy file must end in .npz, got {path.name!r}")
    agent, config, _ = policy_source(source)
    env_id = env or (config.env if config else "")
    try:
        params = agent.policy_parameters()
    except RuntimeError:  # a learner of another actor (sac); SB3's policy says its own
        raise FelisError(
            f"{agent.algorithm}'s policy is not an arctan perceptron: felis export writes "
            "those of bac, replaying-bac, olpomdp and replaying-qac; this run's policy acts "
            "from its checkpoints (felis evaluate, felis render)"
        ) from None
    arrays: dict[str, Any] = {
        "hidden": params["hidden"],
        "output": params["output"],
        "sigma": np.float64(params["sigma"]),
        "obs_dim": np.int64(agent.obs_dim),
        "act_dim": np.int64(agent.act_dim),
        "algorithm": np.str_(agent.algorithm),
        "env": np.str_(env_id),
    }
    if env_id and env_id != envs.HALF_CHEETAH_ID:
        environment = make_environment(env_id, config.env_options if config else {})
        try:
            if isinstance(environment, envs.ScaleAction):
                box = environment.env.action_space
                assert isinstance(box, spaces.Box)  # ScaleAction wraps only Box action spaces
                arrays["action_low"] = box.low.astype(np.float64)
                arrays["action_high"] = box.high.astype(np.float64)
                arrays["action_scale"] = np.float64(environment.scale)
        finally:
            environment.close()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path) as f:
        np.savez(f, **arrays)
    return path


def load_policy(path: str | Path):
    """The mean action ``mu(state)`` of an exported policy, as a NumPy function (what the
    module's docstring spells out, with the action adapter applied where the file has one)."""
    with np.load(path) as policy:
        hidden, output = policy["hidden"], policy["output"]
        adapter = None
        if "action_scale" in policy:
            low, high = policy["action_low"], policy["action_high"]
            adapter = ((high + low) / 2, (high - low) / 2 / policy["action_scale"], low, high)

    def mu(state: Any) -> np.ndarray:
        h = np.arctan(np.append(state, 1.0) @ hidden)
        action = output @ np.append(h, 1.0)
        if adapter is not None:
            center, per_unit, low, high = adapter
            action = np.clip(center + per_unit * action, low, high)
        return action

    return mu
