"""A baseline's policy (SB3's or SBX's) as felis's evaluate and render run it: its
deterministic action.

:func:`load_model` is also what a resumed run starts from; the baseline's library is imported
on first use (:mod:`felis.baselines.libraries`), with a one-line error if its extra is missing.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from felis._core import CheckpointError
from felis.baselines.libraries import learners, use_threads
from felis.baselines.settings import ALGORITHMS
from felis.baselines.store import SUFFIX, Sb3Checkpoint, Sb3Store, read_sb3_checkpoint
from felis.config import Config
from felis.errors import FelisError

__all__ = ["Sb3Policy", "is_sb3_checkpoint", "load_model", "load_policy"]


def load_model(
    algorithm: str, checkpoint: Sb3Checkpoint, what: Path, env: Any = None, *, buffer: bool = True
) -> Any:
    """The model of ``checkpoint`` (the file ``what``) on the CPU, with its replay buffer if it
    has one and ``buffer`` (a policy to act needs none); the caller has given the run its
    threads (:func:`felis.baselines.libraries.use_threads`).

    Raises:
        CheckpointError: SB3 cannot read the model or the buffer that the file holds.
    """
    cls = getattr(learners(algorithm), ALGORITHMS[algorithm])
    try:
        model = cls.load(io.BytesIO(checkpoint.model), env=env, device="cpu")
        if buffer and checkpoint.replay_buffer is not None and hasattr(model, "load_replay_buffer"):
            model.load_replay_buffer(io.BytesIO(checkpoint.replay_buffer))
    except Exception as err:  # SB3's loaders raise what zipfile, pickle or torch raise
        raise CheckpointError(
            f"{what} is damaged: SB3 cannot load the model or replay buffer it holds ({err})"
        ) from None
    return model


class Sb3Policy:
    """The part of :class:`felis.Agent` that evaluate, render and a sweep use, for an SB3 or
    SBX model (``trials``: the run's trials so far, where the run that made it knows them)."""

    def __init__(self, model: Any, config: Config, trials: int = 0) -> None:
        self.model = model
        self.trials = trials
        self.algorithm = config.algorithm
        self.seed = config.seed
        self.settings = dict(config.settings)
        self.obs_dim = int(model.observation_space.shape[0])
        self.act_dim = int(model.action_space.shape[0])

    def act(self, state: Any, explore: bool = False) -> np.ndarray:
        """SB3's action for ``state``: deterministic unless ``explore``."""
        action, _ = self.model.predict(np.asarray(state), deterministic=not explore)
        return np.asarray(action, dtype=np.float64)

    def policy_parameters(self) -> Any:
        raise FelisError(
            f"felis export writes the weights of felis's own actors; a {self.algorithm} "
            "policy is in its run's checkpoint as SB3 saved it (model.zip)"
        )


def is_sb3_checkpoint(path: Path) -> bool:
    """Whether ``path`` names an SB3 checkpoint file (by its suffix)."""
    return path.suffix == SUFFIX


def load_policy(source: Path, config: Config | None) -> tuple[Sb3Policy, Config, int]:
    """The policy of a run folder's newest intact SB3 checkpoint (``source`` its
    ``checkpoints/`` folder; one whose model SB3 cannot load is passed over, with a warning)
    or of one checkpoint file, its run's config and its step count. ``config`` is the run
    folder's; a checkpoint of another run raises CheckpointError."""

    def use(path: Path, checkpoint: Sb3Checkpoint) -> tuple[Config, Any]:
        own = Config.from_toml(checkpoint.counters["config"], source=f"{path} (config)")
        use_threads(config or own)
        return own, load_model(own.algorithm, checkpoint, path, buffer=False)

    if source.is_dir():
        path, checkpoint, (own, model) = Sb3Store(source).load_newest(use)
    else:
        path, checkpoint = source, read_sb3_checkpoint(source)
        own, model = use(path, checkpoint)
    if config is not None and (own.algorithm, own.env, own.seed) != (
        config.algorithm,
        config.env,
        config.seed,
    ):
        raise CheckpointError(
            f"{path} is not a checkpoint of this run: it is {own.algorithm} on {own.env}, "
            f"seed {own.seed}; config.toml says {config.algorithm} on {config.env}, seed "
            f"{config.seed}"
        )
    return Sb3Policy(model, config or own), config or own, int(checkpoint.counters["steps"])
