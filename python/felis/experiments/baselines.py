"""Baselines side by side: Stable-Baselines3's learners beside felis's on two tasks, one sweep.

- ``felis/HalfCheetah-v0``: SB3's SAC and TD3 (rl-zoo3's hyperparameters, the defaults of
  :mod:`felis.baselines.settings`, one torch thread), :data:`V0_SEEDS` seeds of
  :data:`V0_HOURS` robot hour each; SBX's SAC (JAX, the same hyperparameters, one thread),
  :data:`V0_SBX_SEEDS` seed of the same hour, a row of its own for the speed columns. Beside
  them the paper sweep's Replaying BAC runs at c0 = :data:`PAPER_INTENSITIES`, read, not run
  again (:mod:`felis.experiments.paper`).
- Gymnasium's ``HalfCheetah-v5``: felis's Replaying BAC at c0 = :data:`V5_INTENSITIES` (the
  paper's settings otherwise), :data:`V5_FELIS_SEEDS` seeds of :data:`V5_FELIS_STEPS` steps, and
  SB3's SAC, :data:`V5_SB3_SEEDS` seeds of :data:`V5_SB3_STEPS` steps.
- felis's CrossQ (its ``sac`` learner with the preset :data:`CROSSQ_PRESET`, small networks
  that keep real time on one core): :data:`CROSSQ_V0_SEEDS` seeds of :data:`CROSSQ_V0_HOURS`
  robot hours on felis/HalfCheetah-v0, whether it holds what it learns being part of the
  question, and :data:`V5_SB3_SEEDS` seeds (SB3's SAC's) of :data:`CROSSQ_V5_STEPS` steps on
  HalfCheetah-v5: SB3's SAC's 300k steps, where the two are compared, and on to the 1M of
  felis's other runs there and of the published benchmarks, which its speed affords.

Every run keeps its agent at :data:`SNAPSHOT_STEPS` control steps (those within its budget),
whose mean action is evaluated afterwards (:mod:`felis.experiments.mean_action`). The replay
buffer of SB3's SAC and TD3 holds at most the run's steps (rl-zoo3's 1M otherwise): a buffer that
never fills is sampled the same whatever its capacity, so the runs learn exactly as with 1M,
and their checkpoints, which hold the whole buffer, are that much smaller (533 MB at 1M on
felis/HalfCheetah-v0).

SBX's run has the SB3 runs' budget, not a shorter one, because the table's speed is the whole
run's (the last trial's wall time): a run's first ``learning_starts`` = 10000 steps make no
update and go several times faster, and they are 3% of an hour's 360000 steps but 28% of a
tenth of an hour's, which would make a short run look faster than a long one of the same
learner. One seed: the run is there for its speed; its learning cells are one run's, not a
statistic across runs.

The levels of the table are fixed here, in the code, before any run was made (:data:`TASKS`):
on felis/HalfCheetah-v0 the paper table's measure, the mean reward per step over
:data:`V0_WINDOW` consecutive trials, reaching 1.0 (the paper table's level, a trot of about
1 m/s) and 2.5 (a run); on HalfCheetah-v5 the measure of the field, the return of a training
episode averaged over 10 consecutive episodes, reaching 1000 (the cheetah moves forward
steadily) and 3000 (a running gait). The levels are not tuned to any learner's result.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from felis.baselines.settings import defaults, is_baseline
from felis.config import Config, preset_config
from felis.errors import FelisError
from felis.experiments.paper import replay_name
from felis.experiments.sweep import RunSpec, Sweep, check_budgets

V0, V5 = "felis/HalfCheetah-v0", "HalfCheetah-v5"

V0_SEEDS = 3
V0_HOURS = 1.0
V0_BASELINES = ("sb3-sac", "sb3-td3")
V0_SBX = "sbx-sac"
V0_SBX_SEEDS = 1
V0_WINDOW = 100
PAPER_INTENSITIES = (30, 100, 300)  # the paper sweep's Replaying BAC runs shown beside them

V5_INTENSITIES = (30, 100)
V5_FELIS_SEEDS = 5
V5_FELIS_STEPS = 1_000_000
V5_SB3_SEEDS = 3
V5_SB3_STEPS = 300_000

CROSSQ_PRESET = "crossq-small"
CROSSQ_V0_SEEDS = 5
CROSSQ_V0_HOURS = 7.0
CROSSQ_V5_STEPS = V5_FELIS_STEPS

SNAPSHOT_STEPS = (100_000, 300_000, 1_000_000)

#: What ``--learners`` chooses: all runs, felis's alone (no torch needed), or the baselines'
#: alone (SB3's and SBX's).
LEARNERS = ("all", "felis", "sb3")


@dataclass(frozen=True)
class Task:
    """A task of the table: its environment, control period and the levels of its measure."""

    env: str
    control_period: float  # seconds of robot time per step (a test checks it on the task)
    measure: str  # "reward per step": mean reward per step of a trial; "return": its sum
    levels: tuple[float, float]
    window: int  # consecutive trials averaged before a level is judged
    budget_unit: str  # "robot hours" or "steps": how the table counts time to a level


TASKS = {
    V0: Task(V0, 0.01, "reward per step", (1.0, 2.5), V0_WINDOW, "robot hours"),
    V5: Task(V5, 0.05, "return", (1000.0, 3000.0), 10, "steps"),
}

#: Each setting's label in the table, by the prefix of its runs' names (a name without its seed).
LABELS = {
    "sb3-sac-v0": "SB3 SAC",
    "sb3-td3-v0": "SB3 TD3",
    "sbx-sac-v0": "SBX SAC (1 seed: for speed)",
    **{
        f"replaying-bac-c0-{c0}": f"Replaying BAC, c0 = {c0} (paper sweep)" for c0 in (30, 100, 300)
    },
    **{f"replaying-bac-c0-{c0}-v5": f"Replaying BAC, c0 = {c0}" for c0 in V5_INTENSITIES},
    "sb3-sac-v5": "SB3 SAC",
    "crossq-v0": f"felis CrossQ ({CROSSQ_PRESET})",
    "crossq-v5": f"felis CrossQ ({CROSSQ_PRESET})",
}


def paper_runs(seeds: int | None = None) -> dict[str, list[str]]:
    """The paper sweep's runs shown on felis/HalfCheetah-v0, by setting prefix (3 seeds of
    c0 = 300, 5 of the others; at most `seeds`)."""
    out = {}
    for c0 in PAPER_INTENSITIES:
        count = 3 if c0 > 100 else 5
        count = count if seeds is None else min(count, seeds)
        out[f"replaying-bac-c0-{c0}"] = [replay_name(c0, seed) for seed in range(count)]
    return out


def _snapshots(total_steps: int, scale: float) -> tuple[int, ...]:
    # The snapshot steps a run of `total_steps` reaches, scaled with the budgets.
    scaled = (max(1, int(round(n * scale))) for n in SNAPSHOT_STEPS)
    return tuple(sorted({n for n in scaled if n <= total_steps}))


def _buffer(algorithm: str, total_steps: int) -> dict[str, float]:
    # The replay buffer capped at the run's steps (see the module's docstring).
    return {"buffer_size": min(defaults(algorithm)["buffer_size"], total_steps)}


def baselines_sweep(scale: float = 1.0, seeds: int | None = None) -> Sweep:
    """All runs of the experiment; `scale` multiplies every budget and snapshot step and `seeds`
    caps the seeds per setting (for trials of the machinery)."""
    check_budgets(scale, seeds)

    runs = []

    def setting(prefix: str, count: int, total_steps: int, **fields: Any) -> None:
        # `count` runs of one setting (at most `seeds`), named by seed
        for seed in range(count if seeds is None else min(count, seeds)):
            config = Config(seed=seed, **fields)
            snapshots = _snapshots(total_steps, scale)
            runs.append(RunSpec(f"{prefix}-seed{seed}", config, snapshot_steps=snapshots))

    hours = V0_HOURS * scale
    v0_steps = int(round(hours * 3600 / TASKS[V0].control_period))
    v0_runs = {**{algorithm: V0_SEEDS for algorithm in V0_BASELINES}, V0_SBX: V0_SBX_SEEDS}
    for algorithm, count in v0_runs.items():
        buffer = _buffer(algorithm, v0_steps)
        setting(
            f"{algorithm}-v0",
            count,
            v0_steps,
            algorithm=algorithm,
            env=V0,
            robot_hours=hours,
            settings=buffer,
        )
    felis_steps = max(1, int(round(V5_FELIS_STEPS * scale)))
    for c0 in V5_INTENSITIES:
        setting(
            f"replaying-bac-c0-{c0}-v5",
            V5_FELIS_SEEDS,
            felis_steps,
            algorithm="replaying-bac",
            env=V5,
            steps=felis_steps,
            settings={} if c0 == 30 else {"c0": c0},
        )
    sb3_steps = max(1, int(round(V5_SB3_STEPS * scale)))
    setting(
        "sb3-sac-v5",
        V5_SB3_SEEDS,
        sb3_steps,
        algorithm="sb3-sac",
        env=V5,
        steps=sb3_steps,
        settings=_buffer("sb3-sac", sb3_steps),
    )
    crossq = preset_config(CROSSQ_PRESET)
    crossq_hours = CROSSQ_V0_HOURS * scale
    setting(
        "crossq-v0",
        CROSSQ_V0_SEEDS,
        int(round(crossq_hours * 3600 / TASKS[V0].control_period)),
        algorithm=crossq.algorithm,
        env=V0,
        robot_hours=crossq_hours,
        settings=dict(crossq.settings),
    )
    crossq_steps = max(1, int(round(CROSSQ_V5_STEPS * scale)))
    setting(
        "crossq-v5",
        V5_SB3_SEEDS,
        crossq_steps,
        algorithm=crossq.algorithm,
        env=V5,
        steps=crossq_steps,
        settings=dict(crossq.settings),
    )
    return Sweep("baselines", tuple(runs))


def chosen(sweep: Sweep, learners: str) -> list[str]:
    """The names of the runs of `learners` (:data:`LEARNERS`)."""
    if learners not in LEARNERS:
        raise FelisError(f"unknown learners '{learners}': choose one of {', '.join(LEARNERS)}")
    return [
        spec.name
        for spec in sweep.runs
        if learners == "all" or (learners == "sb3") == is_baseline(spec.config.algorithm)
    ]


def setting_of(name: str) -> str:
    """A run's setting: its name without the seed (a key of :data:`LABELS`)."""
    return name.rsplit("-seed", 1)[0]


def task_of(spec: RunSpec) -> Task:
    """The task a run of the sweep is on."""
    return TASKS[spec.config.env]
