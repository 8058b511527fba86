"""``felis export``: the learned policy as ``.npz`` (NumPy alone) or ``.onnx`` (an ONNX runtime).

**ONNX**, for every learner (the arctan perceptrons of bac, replaying-bac, olpomdp and
replaying-qac, and sac's tanh-squashed MLP, batch renormalisation of crossq included): the model
maps the float32 input ``state`` (``[N, obs_dim]``) to the float32 output ``action``
(``[N, act_dim]``), the action the environment receives for the policy's mean action, the action
adapter and the clip to the environment's bounds inside (:mod:`felis.onnx_policy`)::

    import numpy as np, onnxruntime

    policy = onnxruntime.InferenceSession("policy.onnx")
    action = policy.run(["action"], {"state": states.astype(np.float32)})[0]

**npz**, for the arctan perceptrons. The file holds the actor of the Gaussian policy
a ~ N(mu(s; theta), sigma^2 I); a robot runs its mean action mu(s). This is all it needs,
without felis::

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

import io
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from felis import envs
from felis._core import CheckpointError, __version__
from felis.atomic import atomic_file
from felis.config import make_environment
from felis.envs.robot import Wrapper
from felis.errors import FelisError
from felis.onnx_policy import ActionAdapter, policy_model
from felis.runs import check_fits_env, policy_source

__all__ = ["FORMATS", "export_policy", "load_policy"]

#: The formats ``export_policy`` writes, by the suffix of their files.
FORMATS = {".npz": "npz", ".onnx": "onnx"}


def export_policy(
    source: Any, path: str | Path, *, env: str | None = None, format: str | None = None
) -> Path:
    """Writes the policy of ``source`` (an agent, a run folder or a checkpoint) to ``path``,
    atomically, as ``format``: ``"npz"`` or ``"onnx"`` (None: by the suffix of ``path``).

    The ``.onnx`` holds the model that maps ``state`` (float32, ``[N, obs_dim]``) to
    ``action`` (float32, ``[N, act_dim]``): the environment's action for the policy's mean
    action, what ``agent.act(state, explore=False)`` gives and the action adapter makes of
    it, clipped to the environment's bounds (see :mod:`felis.export`); without an environment
    (an agent exported without ``env``) the learner's own action. Its metadata properties name
    felis's version, the algorithm and the environment. It needs the ``onnx`` extra.

    The ``.npz`` (arctan perceptrons only) holds ``hidden``, ``output``, ``sigma``,
    ``obs_dim``, ``act_dim``, ``algorithm``, ``env`` and, for environments behind the action
    adapter, ``action_low``, ``action_high`` and ``action_scale``.

    ``env`` names the environment (a run's own otherwise).

    Raises:
        FelisError: an unknown format, a file of another suffix, a source that is no intact
            checkpoint or run folder, a policy the format does not hold, or no onnx package.
    """
    path = Path(path)
    fmt = _format(path, format)
    try:
        agent, config, _ = policy_source(source)
    except CheckpointError as err:
        raise FelisError(
            f"no policy to export: {err}; give a run folder or an intact checkpoint"
        ) from None
    actor = _actor(agent, fmt)  # before the environment is made: a robot's may be far
    env_id = env or (config.env if config else "")
    # The run's environment options are its environment's, not those of another one named.
    options = config.env_options if config and config.env == env_id else {}
    box, scale = _action_box(agent, env_id, options)
    if fmt == "npz":
        data = _npz_bytes(agent, actor, env_id, box, scale)
    else:
        data = _onnx_bytes(agent, actor, env_id, box, scale)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path) as f:
        f.write(data)
    return path


def _format(path: Path, format: str | None) -> str:
    suffixes = " or ".join(FORMATS)
    if format is not None and format not in FORMATS.values():
        known = ", ".join(FORMATS.values())
        raise FelisError(f"no export format {format!r}: the formats are {known}")
    by_suffix = FORMATS.get(path.suffix.lower())
    if by_suffix is None:
        raise FelisError(f"the policy file must end in {suffixes}, got {path.name!r}")
    if format is not None and format != by_suffix:
        raise FelisError(
            f"an {format} policy is a .{format} file, got {path.name!r}: name it .{format}, "
            f"or give format {by_suffix!r} (or none)"
        )
    return by_suffix


def _actor(agent: Any, fmt: str) -> Any:
    """The parameters of `agent`'s actor that a `fmt` file holds."""
    if fmt == "onnx" and agent.algorithm == "sac":
        return agent.sac_actor()
    try:
        return agent.policy_parameters()
    except RuntimeError:  # a learner of another actor (sac); SB3's policy says its own
        raise FelisError(
            f"{agent.algorithm}'s policy is not an arctan perceptron: a .npz holds those of "
            "bac, replaying-bac, olpomdp and replaying-qac; export it as ONNX (a .onnx file, "
            "--format onnx), or act from its checkpoints (felis evaluate, felis render)"
        ) from None


def _action_box(
    agent: Any, env_id: str, options: dict[str, Any]
) -> tuple[spaces.Box | None, float | None]:
    """The Box the environment's actions lie in and, for one behind the action adapter, its
    scale (the learner's action that reaches the Box's bound); ``(None, None)`` without an
    environment or a Box action space. The environment must be of the agent's sizes."""
    if not env_id:
        return None, None
    environment = make_environment(env_id, options)
    try:
        try:
            check_fits_env("the policy", agent, env_id, environment)
        except CheckpointError as err:
            raise FelisError(f"{err}: export it with the environment it learned on") from None
        adapter = environment
        while isinstance(adapter, Wrapper):  # felis's own (command_history, safety limits)
            adapter = adapter.env
        if isinstance(adapter, envs.ScaleAction):
            box = adapter.env.action_space
            assert isinstance(box, spaces.Box)  # ScaleAction wraps only Box action spaces
            return box, adapter.scale
        space = getattr(environment, "action_space", None)
        return (space, None) if isinstance(space, spaces.Box) else (None, None)
    finally:
        environment.close()


def _npz_bytes(
    agent: Any, params: Any, env_id: str, box: spaces.Box | None, scale: float | None
) -> bytes:
    arrays: dict[str, Any] = {
        "hidden": params["hidden"],
        "output": params["output"],
        "sigma": np.float64(params["sigma"]),
        "obs_dim": np.int64(agent.obs_dim),
        "act_dim": np.int64(agent.act_dim),
        "algorithm": np.str_(agent.algorithm),
        "env": np.str_(env_id),
    }
    if box is not None and scale is not None:
        arrays["action_low"] = box.low.astype(np.float64)
        arrays["action_high"] = box.high.astype(np.float64)
        arrays["action_scale"] = np.float64(scale)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def _onnx_bytes(
    agent: Any, actor: Any, env_id: str, box: spaces.Box | None, scale: float | None
) -> bytes:
    adapter = None
    if box is not None and np.all(np.isfinite(box.low)) and np.all(np.isfinite(box.high)):
        low, high = box.low.astype(np.float64), box.high.astype(np.float64)
        if scale is None:  # the learner's units are the environment's (felis/HalfCheetah-v0)
            adapter = ActionAdapter(low, high)
        else:  # as ScaleAction computes it
            adapter = ActionAdapter(low, high, (high + low) / 2, (high - low) / 2 / scale)
    metadata = {
        "felis": __version__,
        "algorithm": agent.algorithm,
        "env": env_id,
        "obs_dim": str(agent.obs_dim),
        "act_dim": str(agent.act_dim),
    }
    model = policy_model(actor, agent.obs_dim, agent.act_dim, adapter, metadata)
    return bytes(model.SerializeToString())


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
