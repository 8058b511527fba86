"""The MuJoCo suite: felis's CrossQ on five of Gymnasium's bodies, 300k steps each, one sweep.

Tasks (Gymnasium MuJoCo v5; the published figures beside them are of v4,
:mod:`felis.experiments.reference`): ``HalfCheetah-v5``, ``Hopper-v5``, ``Walker2d-v5``,
``Ant-v5`` and ``Humanoid-v5``, :data:`SEEDS` seeds of :data:`STEPS` control steps each, the
agent kept at :data:`SNAPSHOT_STEPS` for its mean action's return over 10 episodes
(:mod:`felis.experiments.mean_action`).

The learner is felis's CrossQ (the ``crossq`` preset's settings of ``sac``: batch
renormalisation, no target critics, Adam's beta1 0.5, the actor every 3rd update) at the
largest network that keeps each task's control period on one core: what ``felis train
--fit-to-period`` (:mod:`felis.fitting`, margin 0.3, one update per step) chose for each task
on the machine of the runs, beside the other sweeps' runs (``python benchmarks/bench_fit.py``,
kept in ``docs/results/suite/fit.json``), written here as fixed settings (:data:`SIZES`) so
that every seed of a task learns with the same network. A reader's machine may fit others.

The runs are ordered seed by seed (every task's seed 0 first), so that a sweep stopped part
way has every task. After felis's seed 1 come SBX's CrossQ runs (the ``sbx`` extra: the same
algorithm in JAX, one thread) at felis's sizes on each task, one seed of :data:`SBX_STEPS`
steps: they are there for the speed column, which compares the wall time per step after the
random steps of ``learning_starts``, when every step makes an update.

The levels of the tables (:data:`TASKS`), fixed before any run: the published SAC's and
CrossQ's returns at 300k steps (the means of their 10 seeds), reached by the return of a
training episode averaged over 10 consecutive episodes.
"""

from __future__ import annotations

from felis.config import Config, preset_config
from felis.experiments.baselines import Task
from felis.experiments.sweep import RunSpec, Sweep, check_budgets

SEEDS = 5
STEPS = 300_000
SNAPSHOT_STEPS = (100_000, 300_000)
PRESET = "crossq"
SBX_STEPS = 40_000
SBX_AFTER_SEED = 1  # SBX's runs come after this seed of felis's

#: Each task's network: (actor width, each critic's width, minibatch), two hidden layers each.
SIZES: dict[str, tuple[int, int, int]] = {
    "Hopper-v5": (256, 256, 128),
    "Walker2d-v5": (256, 256, 128),
    "Humanoid-v5": (256, 256, 128),
    "HalfCheetah-v5": (256, 512, 256),
    "Ant-v5": (256, 512, 256),
}

#: The tasks, their control periods and levels (SAC's and CrossQ's published returns at 300k).
TASKS = {
    "HalfCheetah-v5": Task("HalfCheetah-v5", 0.05, "return", (8593.0, 10012.0), 10, "steps"),
    "Hopper-v5": Task("Hopper-v5", 0.008, "return", (2160.0, 2644.0), 10, "steps"),
    "Walker2d-v5": Task("Walker2d-v5", 0.008, "return", (2470.0, 5941.0), 10, "steps"),
    "Ant-v5": Task("Ant-v5", 0.05, "return", (3532.0, 5712.0), 10, "steps"),
    "Humanoid-v5": Task("Humanoid-v5", 0.015, "return", (3015.0, 9039.0), 10, "steps"),
}


def slug(env: str) -> str:
    """A task's short name in run names: ``hopper`` for ``Hopper-v5``."""
    return env.split("-")[0].lower()


def setting_name(env: str) -> str:
    """The setting of a task's runs: its runs' names without the seed."""
    return f"crossq-{slug(env)}"


def task_config(env: str, seed: int, steps: int) -> Config:
    """The configuration of one run of the suite on `env`."""
    actor, critic, batch = SIZES[env]
    base = preset_config(PRESET)
    settings = {
        **base.settings,
        "actor_hidden": actor,
        "critic_hidden": critic,
        "batch_size": batch,
    }
    return Config(algorithm=base.algorithm, env=env, seed=seed, steps=steps, settings=settings)


def sbx_setting_name(env: str) -> str:
    """The setting of SBX's CrossQ runs on `env`."""
    return f"sbx-crossq-{slug(env)}"


def sbx_config(env: str, steps: int) -> Config:
    """SBX's CrossQ at felis's sizes on `env`, its buffer no larger than its steps."""
    actor, critic, batch = SIZES[env]
    settings: dict[str, float] = {
        "actor_hidden": actor,
        "critic_hidden": critic,
        "batch_size": batch,
        "buffer_size": min(steps, 1_000_000),
    }
    return Config(algorithm="sbx-crossq", env=env, seed=0, steps=steps, settings=settings)


def suite_sweep(scale: float = 1.0, seeds: int | None = None) -> Sweep:
    """All runs of the suite, seed by seed; `scale` multiplies the budget and the snapshot
    steps and `seeds` caps the seeds per task (for trials of the machinery)."""
    check_budgets(scale, seeds)
    steps = max(1, int(round(STEPS * scale)))
    snapshots = tuple(sorted({max(1, int(round(n * scale))) for n in SNAPSHOT_STEPS}))
    runs = []
    count = SEEDS if seeds is None else min(SEEDS, seeds)
    for seed in range(count):
        for env in SIZES:
            runs.append(
                RunSpec(
                    f"{setting_name(env)}-seed{seed}",
                    task_config(env, seed, steps),
                    snapshot_steps=tuple(n for n in snapshots if n <= steps),
                )
            )
        if seed == min(SBX_AFTER_SEED, count - 1):
            sbx_steps = max(1, int(round(SBX_STEPS * scale)))
            for env in SIZES:
                runs.append(RunSpec(f"{sbx_setting_name(env)}-seed0", sbx_config(env, sbx_steps)))
    return Sweep("suite", tuple(runs))
