"""Registration of felis' environments with Gymnasium (imports no MuJoCo)."""

from __future__ import annotations

import gymnasium

#: Gymnasium id of the paper's robot.
HALF_CHEETAH_ID = "felis/HalfCheetah-v0"


def register_envs() -> None:
    """Register ``felis/HalfCheetah-v0`` unless it is registered already."""
    if HALF_CHEETAH_ID in gymnasium.registry:
        return
    # No max_episode_steps: a trial is a duration of robot time, enforced by the environment
    # itself so that it survives a change of control period.
    gymnasium.register(
        id=HALF_CHEETAH_ID,
        entry_point="felis.envs.half_cheetah:HalfCheetahEnv",
    )
