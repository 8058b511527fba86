"""Environments for felis: the paper's Half-Cheetah, an adapter for other Gymnasium tasks, and
environments that are not Gymnasium's (:class:`FunctionEnv`, :class:`Robot`).

Importing this package registers ``felis/HalfCheetah-v0`` with Gymnasium without importing
MuJoCo; the model is loaded when the environment is made::

    import gymnasium, felis.envs
    env = gymnasium.make("felis/HalfCheetah-v0")
    env = felis.envs.make("Pendulum-v1")  # another Box/Box task, behind the action adapter
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from felis.envs._registration import HALF_CHEETAH_ID, register_envs
from felis.envs.adapter import DEFAULT_ACTION_SCALE, ScaleAction, action_scale, make
from felis.envs.robot import FunctionEnv, Robot, control_period

if TYPE_CHECKING:
    from felis.envs.half_cheetah import HalfCheetahEnv

__all__ = [
    "DEFAULT_ACTION_SCALE",
    "HALF_CHEETAH_ID",
    "FunctionEnv",
    "HalfCheetahEnv",
    "Robot",
    "ScaleAction",
    "action_scale",
    "control_period",
    "make",
]

register_envs()


def __getattr__(name: str) -> Any:
    # HalfCheetahEnv is imported on first use, so that `import felis.envs` does not load MuJoCo.
    if name == "HalfCheetahEnv":
        from felis.envs.half_cheetah import HalfCheetahEnv

        return HalfCheetahEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
