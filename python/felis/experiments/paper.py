"""The paper's experiments (section 4, Fig. 2 and Fig. 3) as one sweep over seeds and settings.

Every run uses the paper's learner settings; only c0 differs between the replay runs. The
level of the results table is fixed here, before any run: the mean reward per step over a trial,
averaged over :data:`WINDOW` consecutive trials, reaching :data:`LEVEL` (a reward of 1 per step
is a mean speed of about 1 m/s: the trot of the paper's Fig. 3, middle).
"""

from __future__ import annotations

from felis.config import Config
from felis.errors import FelisError
from felis.experiments.sweep import RunSpec, Sweep, check_budgets

LEVEL = 1.0
WINDOW = 100

BAC_SEEDS = 10
BAC_HOURS = 42.0
BAC_EXTENDED_HOURS = 100.0  # for BAC runs that have not reached the level by 42 hours
REPLAY_SEEDS = 5
REPLAY_HOURS = 7.0
INTENSITIES = (10, 30, 100, 300)
ABOVE_100_SEEDS = 3  # the setting the paper could not afford: 3 runs of 5 robot hours
ABOVE_100_HOURS = 5.0
FIG3_HOURS = (1.0, 2.5, 7.0)

EXPERIMENTS = ("fig2-bac", "fig2-replay", "fig2-intensity", "fig3", "all")


def bac_name(seed: int) -> str:
    return f"bac-seed{seed}"


def replay_name(c0: int, seed: int) -> str:
    return f"replaying-bac-c0-{c0}-seed{seed}"


def paper_sweep(
    scale: float = 1.0, seeds: int | None = None, extended: tuple[str, ...] = ()
) -> Sweep:
    """All runs of the paper's figures. `scale` multiplies every budget and `seeds` caps the
    seeds per setting (for trials of the machinery); `extended` names BAC runs continued to
    :data:`BAC_EXTENDED_HOURS`."""
    check_budgets(scale, seeds)

    def n(count: int) -> int:
        return count if seeds is None else min(count, seeds)

    runs = []
    for seed in range(n(BAC_SEEDS)):
        name = bac_name(seed)
        hours = BAC_EXTENDED_HOURS if name in extended else BAC_HOURS
        runs.append(RunSpec(name, Config(algorithm="bac", seed=seed, robot_hours=hours * scale)))
    for c0 in INTENSITIES:
        count, hours = (
            (ABOVE_100_SEEDS, ABOVE_100_HOURS) if c0 > 100 else (REPLAY_SEEDS, REPLAY_HOURS)
        )
        for seed in range(n(count)):
            config = Config(
                algorithm="replaying-bac",
                seed=seed,
                robot_hours=hours * scale,
                settings={} if c0 == 30 else {"c0": c0},
            )
            snapshots = tuple(h * scale for h in FIG3_HOURS) if (c0, seed) == (30, 0) else ()
            runs.append(RunSpec(replay_name(c0, seed), config, snapshots))
    return Sweep("paper", tuple(runs))


def runs_of(experiment: str, sweep: Sweep) -> list[str]:
    """The names of the runs an experiment needs."""
    names = [spec.name for spec in sweep.runs]
    if experiment == "fig2-bac":
        return [x for x in names if x.startswith("bac-")]
    if experiment == "fig2-replay":
        return [x for x in names if x.startswith("replaying-bac-c0-30-")]
    if experiment == "fig2-intensity":
        return [x for x in names if x.startswith("replaying-bac-")]
    if experiment == "fig3":
        return [replay_name(30, 0)]
    if experiment == "all":
        return names
    raise FelisError(f"unknown experiment '{experiment}': choose one of {', '.join(EXPERIMENTS)}")
