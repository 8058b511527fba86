"""The MuJoCo suite's reference figures: published returns to print beside felis's own.

The figures are the returns the SimbaV2 repository publishes for SimbaV2 and the baselines its
paper compares with (SAC, CrossQ, MR.Q, BRO) on Gymnasium's MuJoCo ``-v4`` tasks. The committed
extract, :data:`EXTRACT` (``reference.csv`` beside a ``SOURCE.md`` naming the commit and files it
came from; ``scripts/reference_extract.py`` writes both), holds each seed's return at the logged
step nearest at or below each target step (:data:`TARGET_STEPS`). This module reads it and
averages over seeds: per learner and task, the mean return and the seed count at each target.
"""

from __future__ import annotations

import csv
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from felis.errors import FelisError
from felis.experiments.analysis import markdown_table

#: The committed extract, relative to the repository's root.
EXTRACT = Path("docs/results/suite/reference/reference.csv")
#: The environment steps the table reports, in its order.
TARGET_STEPS = (300_000, 1_000_000)
#: The seed count the table does not state (a learner run on other counts says so).
USUAL_SEEDS = 10
COLUMNS = ("learner", "updates_per_step", "task", "seed", "target_step", "step", "return")


@dataclass(frozen=True)
class Learner:
    """A published learner at its number of updates per environment step."""

    name: str
    updates_per_step: int

    @property
    def label(self) -> str:
        """``SimbaV2 (2)``: the name and updates per step, as the table's rows begin."""
        return f"{self.name} ({self.updates_per_step})"


@dataclass(frozen=True)
class Cell:
    """The mean over seeds of the return at one target step, and how many seeds."""

    mean: float
    seeds: int


@dataclass(frozen=True)
class ReferenceTable:
    """Per learner, task and target step, a :class:`Cell`; learners and tasks in the extract's
    order, every combination present."""

    learners: tuple[Learner, ...]
    tasks: tuple[str, ...]
    steps: tuple[int, ...]
    cells: Mapping[tuple[Learner, str, int], Cell]

    def cell(self, learner: Learner, task: str, step: int) -> Cell:
        """The cell of `learner` on `task` at target `step`."""
        return self.cells[(learner, task, step)]

    def seed_counts(self, learner: Learner) -> set[int]:
        """The seed counts of `learner`'s cells (one number when every task had as many)."""
        return {self.cells[(learner, t, s)].seeds for t in self.tasks for s in self.steps}


def load_reference(path: str | Path = EXTRACT) -> ReferenceTable:
    """Reads the extract at `path` and averages each learner's seeds per task and target step.

    A file without the columns, with a seed twice for one cell, or without some learner's task
    at some target step is an error: the table is complete or not made.
    """
    path = Path(path)
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        missing = [c for c in COLUMNS if c not in (reader.fieldnames or ())]
        if missing:
            raise FelisError(f"{path} has no column {', '.join(missing)}")
        rows = list(reader)
    learners: dict[Learner, None] = {}
    tasks: dict[str, None] = {}
    returns: dict[tuple[Learner, str, int], dict[int, float]] = {}
    for row in rows:
        learner = Learner(row["learner"], int(row["updates_per_step"]))
        learners.setdefault(learner)
        tasks.setdefault(row["task"])
        key = (learner, row["task"], int(row["target_step"]))
        if key[2] not in TARGET_STEPS:
            raise FelisError(f"{path}: target step {key[2]} is none of {TARGET_STEPS}")
        if int(row["step"]) > key[2]:
            raise FelisError(f"{path}: step {row['step']} is past its target {key[2]}")
        seeds = returns.setdefault(key, {})
        seed = int(row["seed"])
        if seed in seeds:
            raise FelisError(f"{path}: {learner.label} {row['task']} seed {seed} twice")
        seeds[seed] = float(row["return"])
    cells = {}
    for learner in learners:
        for task in tasks:
            for step in TARGET_STEPS:
                found = returns.get((learner, task, step))
                if not found:
                    raise FelisError(f"{path} has no {learner.label} {task} at step {step:,}")
                values = np.fromiter(found.values(), dtype=float)
                cells[(learner, task, step)] = Cell(float(values.mean()), len(values))
    return ReferenceTable(tuple(learners), tuple(tasks), TARGET_STEPS, cells)


def reference_markdown(table: ReferenceTable) -> str:
    """The table in Markdown: a row per learner, a column per task, each cell the means at the
    target steps (``8,593 / 11,321``). Seed counts other than :data:`USUAL_SEEDS` are stated:
    in the row's label when all its cells share one (``BRO (10, 5 seeds)``), else in the cell."""
    head = ["learner (updates per step)", *table.tasks]
    rows = []
    for learner in table.learners:
        counts = table.seed_counts(learner)
        shared = counts.pop() if len(counts) == 1 else None
        label = learner.label
        if shared is not None and shared != USUAL_SEEDS:
            label = f"{learner.name} ({learner.updates_per_step}, {shared} seeds)"
        cells = []
        for task in table.tasks:
            parts = []
            for step in table.steps:
                cell = table.cell(learner, task, step)
                text = f"{cell.mean:,.0f}"
                if shared is None and cell.seeds != USUAL_SEEDS:
                    text += f" ({cell.seeds} seeds)"
                parts.append(text)
            cells.append(" / ".join(parts))
        rows.append([label, *cells])
    return markdown_table(head, rows)


def caption(table: ReferenceTable) -> str:
    """One sentence saying what the table's numbers are, to print above it."""
    steps = " / ".join(f"{s:,}" for s in table.steps)
    return (
        f"Mean over seeds of the return at {steps} environment steps ({USUAL_SEEDS} seeds "
        "unless said), as published in the SimbaV2 repository's results "
        f"({EXTRACT.parent.as_posix()}/SOURCE.md)."
    )
