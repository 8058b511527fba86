"""Running felis' agents unchanged on other Gymnasium tasks with Box observations and actions.

felis' agents act in the paper's units: a Gaussian policy with sigma 5 whose actions reach about
+-30 where the paper's robot saturates (a0 = a / 30). :class:`ScaleAction` maps such actions onto
any bounded Box action space, and :func:`make` builds an environment from an id, wrapping it
where needed.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from felis.envs._gl import configure_headless_gl
from felis.envs._registration import HALF_CHEETAH_ID, register_envs

__all__ = ["DEFAULT_ACTION_SCALE", "ScaleAction", "action_scale", "make"]

#: Agent action that reaches the edge of the wrapped Box, mirroring the paper's a0 = a / 30.
DEFAULT_ACTION_SCALE = 30.0

#: MuJoCo's notice that Gymnasium's own Half-Cheetah model triggers: MuJoCo 4.0.1 (felis's pin)
#: deprecates the compiler attribute ``settotalmass``, which the ``half_cheetah.xml`` of
#: Gymnasium 1.4.0 (HalfCheetah-v4, HalfCheetah-v5) still sets. MuJoCo prints it and appends it
#: to ``MUJOCO_LOG.TXT`` in the working folder at every make, and there is nothing a user of
#: felis can do about it. (felis/HalfCheetah-v0 calls ``mj_setTotalmass`` itself.)
_GYMNASIUM_DEPRECATION = "compiler attribute 'settotalmass' is deprecated"


class ScaleAction(gymnasium.ActionWrapper[Any, np.ndarray, Any]):
    """Map agent actions in paper units onto a bounded Box action space.

    The agent's action ``a`` becomes ``center + halfwidth * (a / scale)``, clipped to the Box,
    where ``center`` and ``halfwidth`` are those of the wrapped environment's action space. So
    ``a = +-scale`` reaches the Box's bounds, as ``a = +-30`` saturates the paper's robot. The
    wrapper's own action space is ``Box(-scale, scale)``; larger actions are clipped, not
    rejected (agents keep the unclipped sample they drew).

    Args:
        env: An environment with a bounded ``Box`` action space.
        scale: Agent action that maps to the Box's upper bound (default 30).
    """

    def __init__(self, env: gymnasium.Env[Any, Any], scale: float = DEFAULT_ACTION_SCALE) -> None:
        super().__init__(env)
        box = env.action_space
        if not isinstance(box, spaces.Box):
            raise TypeError(f"ScaleAction needs a Box action space, got {box!r}")
        if not (np.all(np.isfinite(box.low)) and np.all(np.isfinite(box.high))):
            raise ValueError(
                f"ScaleAction needs a bounded Box action space, got {box!r}; an unbounded "
                "action space has no scale to map onto"
            )
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be a positive number, got {scale!r}")
        self.scale = float(scale)
        self._low = box.low.astype(np.float64)
        self._high = box.high.astype(np.float64)
        self._center = (self._high + self._low) / 2.0
        self._halfwidth_per_unit = (self._high - self._low) / 2.0 / self.scale
        self._dtype = box.dtype
        self.action_space = spaces.Box(-self.scale, self.scale, box.shape, np.float64)

    def action(self, action: Any) -> np.ndarray:
        """Return the wrapped environment's action for agent action ``action``."""
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"action must be finite, got {a!r}")
        env_action = self._center + self._halfwidth_per_unit * a
        np.clip(env_action, self._low, self._high, out=env_action)
        return env_action.astype(self._dtype, copy=False)


def make(env_id: str, *, action_scale: float | None = None, **kwargs: Any) -> gymnasium.Env:
    """Make a Gymnasium environment for felis' agents.

    ``felis/HalfCheetah-v0`` is returned as :func:`gymnasium.make` builds it: its actions are in
    the paper's units already. Any other id must have Box observation and action spaces and is
    wrapped in :class:`ScaleAction`.

    Args:
        env_id: A registered Gymnasium id, e.g. ``"felis/HalfCheetah-v0"``, ``"HalfCheetah-v5"``,
            ``"Pendulum-v1"``.
        action_scale: Agent action that reaches the Box's bound (default 30); not allowed for
            ``felis/HalfCheetah-v0``.
        **kwargs: Passed to :func:`gymnasium.make` (e.g. ``render_mode``, constructor arguments).

    Raises:
        ValueError: unknown id, or ``action_scale`` given for ``felis/HalfCheetah-v0``.
        TypeError: the environment's spaces are not both Box.
    """
    register_envs()
    configure_headless_gl()
    if env_id == HALF_CHEETAH_ID:
        if action_scale is not None:
            raise ValueError(
                f"{HALF_CHEETAH_ID} takes actions in the paper's units (a0 = a / 30) already; "
                "do not pass action_scale"
            )
        return gymnasium.make(env_id, **kwargs)
    try:
        with _gymnasium_model_notices(env_id):
            env = gymnasium.make(env_id, **kwargs)
    except gymnasium.error.UnregisteredEnv as err:
        raise ValueError(
            f"unknown environment id {env_id!r} ({err}). felis runs {HALF_CHEETAH_ID} and any "
            "registered Gymnasium id with Box observations and actions, e.g. HalfCheetah-v5 or "
            "Pendulum-v1"
        ) from err
    if not isinstance(env.observation_space, spaces.Box) or not isinstance(
        env.action_space, spaces.Box
    ):
        observation_space, action_space = env.observation_space, env.action_space
        env.close()
        raise TypeError(
            f"{env_id} has observation space {observation_space} and action space "
            f"{action_space}; felis' agents need Box observations and Box actions"
        )
    scale = DEFAULT_ACTION_SCALE if action_scale is None else action_scale
    try:
        return ScaleAction(env, scale)
    except ValueError:
        env.close()
        raise


@contextmanager
def _gymnasium_model_notices(env_id: str) -> Iterator[None]:
    """While Gymnasium makes ``env_id``, one of its MuJoCo tasks: MuJoCo's warnings are taken
    in, :data:`_GYMNASIUM_DEPRECATION` is dropped and any other is passed on afterwards (to the
    handler that was set, else as a Python warning). Other ids are made as they are."""
    try:
        entry_point = gymnasium.spec(env_id).entry_point
    except gymnasium.error.Error:  # an unknown id: gymnasium.make says so
        entry_point = None
    if not (isinstance(entry_point, str) and entry_point.startswith("gymnasium.envs.mujoco")):
        yield
        return
    import mujoco  # Gymnasium's MuJoCo tasks import it anyway; after configure_headless_gl

    caught: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(caught.append)  # MuJoCo's handler is process-wide: held briefly
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)
        for message in caught:
            if _GYMNASIUM_DEPRECATION in message:
                continue
            if previous is not None:
                previous(message)
            else:
                warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=3)


def action_scale(env: Any) -> float:
    """The largest finite bound of ``env``'s action space (NaN if it has none): the action
    magnitude at which the environment saturates, ``scale`` behind :class:`ScaleAction`. The
    runner's diagnostics count the actor's outputs beyond it as saturated
    (:class:`felis.diagnostics.NetworkProbe`)."""
    space = getattr(env, "action_space", None)
    try:
        bounds = np.abs(np.concatenate([space.low, space.high]))  # type: ignore[union-attr]
    except (AttributeError, TypeError, ValueError):
        return math.nan
    bound = float(np.max(bounds)) if bounds.size else math.nan
    return bound if math.isfinite(bound) and bound > 0 else math.nan
