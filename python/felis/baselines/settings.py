"""The hyperparameters of the baselines (SB3's and SBX's): names, meanings and defaults.

The defaults are rl-zoo3's tuned values for HalfCheetah (``hyperparams/sac.yml``,
``td3.yml`` and ``ppo.yml`` of rl-zoo3, entry ``HalfCheetah-v3``), SB3's own defaults where
rl-zoo3 sets nothing. SBX's SAC (``sbx-sac``) takes sb3-sac's values, all of which SBX has;
what differs is ``jax_threads`` for ``torch_threads`` (its networks are JAX's) and SBX's own
``policy_delay`` (critic updates per actor update), fixed at 1 as in SB3's SAC. SBX's CrossQ
(``sbx-crossq``; Bhatt et al., "CrossQ: Batch Normalization in Deep Reinforcement Learning for
Greater Sample Efficiency and Simplicity", ICLR 2024) takes SBX's own defaults (step size 1e-3,
an actor step every 3 critic steps, 2 layers of 256 units for the actor and 1024 for each
critic, batch renormalisation, Adam's b1 = 0.5, no target networks) but the replay buffer
settings of the other off-policy baselines, so that they start learning from the same number of
random steps; its networks' widths are settings, since they set its cost. Each value is
a number (a row of config.toml's ``[settings]``); the choices that are not numbers are fixed
(:data:`FIXED`) and written to config.toml's ``[versions]`` table. Not applied from rl-zoo3:
PPO's ``normalize: true`` (VecNormalize), which would make the policy depend on running
statistics outside SB3's checkpoint.
"""

from __future__ import annotations

import math
from typing import Any, Literal

__all__ = [
    "ALGORITHMS",
    "BaselineName",
    "FIXED",
    "SETTINGS",
    "defaults",
    "is_baseline",
    "check_settings",
    "library",
]

BaselineName = Literal["sb3-sac", "sb3-td3", "sb3-ppo", "sbx-sac", "sbx-crossq"]

#: felis's name of each baseline -> its class's name in its library (:func:`library`).
ALGORITHMS = {
    "sb3-sac": "SAC",
    "sb3-td3": "TD3",
    "sb3-ppo": "PPO",
    "sbx-sac": "SAC",
    "sbx-crossq": "CrossQ",
}

#: name -> (meaning, whole number).
SETTINGS: dict[str, tuple[str, bool]] = {
    "learning_rate": ("Adam's step size", False),
    "buffer_size": ("replay buffer capacity, transitions", True),
    "learning_starts": ("steps of random actions before the first update", True),
    "batch_size": ("minibatch size", True),
    "tau": ("target networks' Polyak step", False),
    "gamma": ("discount factor", False),
    "train_freq": ("environment steps between update rounds", True),
    "gradient_steps": ("gradient updates per round", True),
    "policy_delay": ("TD3 and CrossQ: critic updates per actor update", True),
    "actor_hidden": ("CrossQ: units in each of the actor's 2 hidden layers", True),
    "critic_hidden": ("CrossQ: units in each of each critic's 2 hidden layers", True),
    "target_policy_noise": ("TD3: std of the target policy's smoothing noise", False),
    "target_noise_clip": ("TD3: clip of that noise", False),
    "action_noise_std": ("TD3: std of the Gaussian exploration noise", False),
    "n_steps": ("PPO: steps per rollout", True),
    "n_epochs": ("PPO: passes over each rollout", True),
    "gae_lambda": ("PPO: GAE's lambda", False),
    "clip_range": ("PPO: clip of the probability ratio", False),
    "ent_coef": ("PPO: entropy bonus", False),
    "vf_coef": ("PPO: value loss weight", False),
    "max_grad_norm": ("PPO: gradient norm clip", False),
    "log_std_init": ("PPO: initial log std of the policy", False),
    "torch_threads": ("torch threads of the run (one run per core)", True),
    "jax_threads": ("SBX: JAX's CPU threads of the run (one run per core)", True),
}

_OFF_POLICY = {
    "learning_rate": 3e-4,
    "buffer_size": 1_000_000,
    "learning_starts": 10_000,  # rl-zoo3 HalfCheetah
    "batch_size": 256,
    "tau": 0.005,
    "gamma": 0.99,
    "train_freq": 1,
    "gradient_steps": 1,
    "torch_threads": 1,
}

_DEFAULTS: dict[str, dict[str, float]] = {
    "sb3-sac": dict(_OFF_POLICY),
    "sb3-td3": {
        **_OFF_POLICY,
        "learning_rate": 1e-3,  # rl-zoo3 HalfCheetah
        "policy_delay": 2,
        "target_policy_noise": 0.2,
        "target_noise_clip": 0.5,
        "action_noise_std": 0.1,  # rl-zoo3 HalfCheetah: noise_type normal, noise_std 0.1
    },
    "sb3-ppo": {  # all rl-zoo3 HalfCheetah but torch_threads
        "learning_rate": 2.0633e-05,
        "n_steps": 512,
        "batch_size": 64,
        "n_epochs": 20,
        "gamma": 0.98,
        "gae_lambda": 0.92,
        "clip_range": 0.1,
        "ent_coef": 0.000401762,
        "vf_coef": 0.58096,
        "max_grad_norm": 0.8,
        "log_std_init": -2.0,
        "torch_threads": 1,
    },
    "sbx-sac": {**{k: v for k, v in _OFF_POLICY.items() if k != "torch_threads"}, "jax_threads": 1},
    "sbx-crossq": {  # SBX's CrossQ defaults; the buffer's as the other off-policy baselines'
        **{k: v for k, v in _OFF_POLICY.items() if k not in ("torch_threads", "tau")},
        "learning_rate": 1e-3,
        "policy_delay": 3,
        "actor_hidden": 256,
        "critic_hidden": 1024,
        "jax_threads": 1,
    },
}

#: The choices that are not numbers, per baseline (rl-zoo3 HalfCheetah, else SB3's defaults).
FIXED: dict[str, dict[str, Any]] = {
    "sb3-sac": {"policy": "MlpPolicy", "net_arch": [256, 256], "ent_coef": "auto"},
    "sbx-sac": {
        "policy": "MlpPolicy",
        "net_arch": [256, 256],
        "ent_coef": "auto",
        "policy_delay": 1,
    },
    "sbx-crossq": {
        "policy": "MlpPolicy",
        "ent_coef": "auto",
        "batch_norm": "batch renormalisation in actor and critics, momentum 0.99, "
        "renormalising after 100000 updates",
        "adam_b1": 0.5,
    },
    "sb3-td3": {"policy": "MlpPolicy", "net_arch": [400, 300], "action_noise": "normal"},
    "sb3-ppo": {
        "policy": "MlpPolicy",
        "net_arch": "pi [256, 256], vf [256, 256]",
        "activation_fn": "ReLU",
        "ortho_init": False,
        "n_envs": 1,
    },
}


def is_baseline(algorithm: str) -> bool:
    """Whether ``algorithm`` names a baseline (SB3's or SBX's)."""
    return algorithm in ALGORITHMS


def library(algorithm: str) -> Literal["sb3", "sbx"]:
    """The library a baseline comes from, by its name's prefix: ``"sb3"`` (Stable-Baselines3,
    torch) or ``"sbx"`` (SBX, JAX)."""
    return "sbx" if algorithm.startswith("sbx-") else "sb3"


def defaults(algorithm: str) -> dict[str, float]:
    """The baseline's settings with their default values."""
    return dict(_DEFAULTS[algorithm])


def check_settings(algorithm: str, settings: dict[str, float]) -> str | None:
    """What is wrong with ``settings`` for the baseline ``algorithm``, or ``None``."""
    own = _DEFAULTS[algorithm]
    for name, value in settings.items():
        if name not in own:
            return f"{algorithm} has no setting {name!r}; its settings are: " + ", ".join(own)
        if not math.isfinite(value):
            return f"{name} of {algorithm} must be a finite number, got {value!r}"
        whole = SETTINGS[name][1]
        least = 0 if name == "learning_starts" else 1
        if whole and (value != int(value) or value < least):
            return f"{name} of {algorithm} must be a whole number >= {least}, got {value!r}"
        if name in ("gamma", "tau", "gae_lambda") and not 0 < value <= 1:
            return f"{name} of {algorithm} must be in (0, 1], got {value!r}"
        if name != "log_std_init" and value < 0:
            return f"{name} of {algorithm} must be >= 0, got {value!r}"
    return None
