"""The robot across a link: felis's learners on the served Half-Cheetah at 100 Hz of wall-clock
time, with and without added latency, beside the same seeds in the simulated clock.

- CrossQ (the ``crossq-small`` preset of ``sac``) and Replaying BAC (the
  ``replaying-bac-stable`` preset), :data:`SEEDS` seeds of :data:`HOURS` robot hours each: on
  ``felis/HalfCheetah-v0`` in the simulated clock, and served in a process of its own
  (``served:felis/HalfCheetah-v0``, :mod:`felis.robot.served`) in the real-time clock with
  each added latency of :data:`LATENCIES_MS` (each way, on the robot's side); with added
  latency, also with the last :data:`COMMAND_HISTORY` commands in the state.
- A learner too heavy for the 10 ms period on one core (:data:`HEAVY`: CrossQ with critics of
  2 x 512 and batches of 256), served without added latency, one seed, inline beside
  asynchronous (``learning = async``).

The runs are ordered seed by seed. The levels, fixed before the runs, are the mean reward per
step over :data:`WINDOW` consecutive trials reaching 1.0 (a trot) and 2.5 (a run).
"""

from __future__ import annotations

from felis.config import Config, preset_config
from felis.experiments.baselines import Task
from felis.experiments.sweep import RunSpec, Sweep, check_budgets

TASK_ID = "felis/HalfCheetah-v0"
SERVED_ID = f"served:{TASK_ID}"
SEEDS = 3
HOURS = 0.25
LATENCIES_MS = (0.0, 10.0)
LEARNERS = ("crossq-small", "replaying-bac-stable")
#: Commands in the state of the added-latency runs' twins (:mod:`felis.envs.history`): 10 ms
#: each way is a round trip of two 10 ms periods, so two commands are on their way.
COMMAND_HISTORY = 2
HEAVY = {"critic_hidden": 512, "batch_size": 256}
WINDOW = 20

#: The table's task: the reward per step over 20 trials reaching 1.0 and 2.5, in robot hours.
TASK = Task(TASK_ID, 0.01, "reward per step", (1.0, 2.5), WINDOW, "robot hours")


def _latency_name(ms: float) -> str:
    return f"{ms:g}ms"


def setting_of(name: str) -> str:
    """A run's setting: its name without the seed."""
    return name.rsplit("-seed", 1)[0]


def robot_sweep(scale: float = 1.0, seeds: int | None = None) -> Sweep:
    """All runs of the experiment; `scale` multiplies the budget and `seeds` caps the seeds
    per setting (for trials of the machinery)."""
    check_budgets(scale, seeds)
    hours = HOURS * scale
    runs = []
    for seed in range(SEEDS if seeds is None else min(SEEDS, seeds)):
        for learner in LEARNERS:
            preset = preset_config(learner)
            base = Config(
                algorithm=preset.algorithm, seed=seed, robot_hours=hours, settings=preset.settings
            )
            runs.append(RunSpec(f"{learner}-simulated-seed{seed}", base.replace(env=TASK_ID)))
            for ms in LATENCIES_MS:
                served = base.replace(
                    env=SERVED_ID,
                    clock="real-time",
                    env_options={"seed": seed, "latency_ms": ms},
                )
                runs.append(RunSpec(f"{learner}-served-{_latency_name(ms)}-seed{seed}", served))
                if ms > 0:  # beside it, the same with the commands on their way in the state
                    options = {**served.env_options, "command_history": COMMAND_HISTORY}
                    name = f"{learner}-served-{_latency_name(ms)}-history{COMMAND_HISTORY}"
                    runs.append(RunSpec(f"{name}-seed{seed}", served.replace(env_options=options)))
        if seed == 0:
            preset = preset_config("crossq-small")
            for learning in ("inline", "async"):
                heavy = Config(
                    algorithm=preset.algorithm,
                    env=SERVED_ID,
                    seed=0,
                    clock="real-time",
                    learning=learning,
                    robot_hours=hours,
                    settings={**preset.settings, **HEAVY},
                    env_options={"seed": 0, "latency_ms": 0.0},
                )
                runs.append(RunSpec(f"crossq-heavy-{learning}-seed0", heavy))
    return Sweep("robot", tuple(runs))
