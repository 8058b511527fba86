"""How well a run's mean action did at given steps: its snapshots evaluated once, then cached.

A sweep's run keeps its agent at given control steps in ``snapshots/agent-<steps>steps.<suffix>``
(:func:`felis.experiments.sweep.snapshot_name`). Each is evaluated with
:func:`felis.evaluate` (the deterministic action, :data:`EPISODES` trials from the fixed seed
:data:`felis.evaluation.EVAL_SEED`), and the result is written to ``snapshots/evaluations.json``,
so that drawing the table again evaluates nothing anew; a snapshot whose file changed (a run
started over) is evaluated again.
"""

from __future__ import annotations

import json
import re
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from felis import atomic
from felis.errors import FelisError
from felis.evaluation import EVAL_SEED, evaluate
from felis.runs import policy_source

EPISODES = 10
CACHE = "evaluations.json"
_NAME = re.compile(r"^agent-(\d+)steps\.(ckpt|sb3)$")


@dataclass(frozen=True)
class MeanAction:
    """The evaluation of one snapshot."""

    steps: int  # the step the snapshot asked for
    taken_at: int  # the step of the checkpoint it copies (later between trials at small scales)
    mean_return: float  # mean over the episodes of each one's sum of rewards
    mean_reward: float  # mean over the episodes of each one's reward per step
    episodes: int
    seed: int
    size: int  # bytes of the snapshot evaluated: a changed file is evaluated again


def _cache(folder: Path) -> dict[str, dict]:
    path = folder / CACHE
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except ValueError:
        return {}  # a damaged cache costs an evaluation, nothing else
    return data if isinstance(data, dict) else {}


def mean_actions(
    run_dir: str | Path, *, episodes: int | None = None
) -> tuple[dict[int, MeanAction], list[str]]:
    """Each snapshot of `run_dir` by its step, evaluated over `episodes` (:data:`EPISODES`) or
    read from the cache, and what could not be evaluated (e.g. an SB3 snapshot without the
    baselines extra), one line each."""
    episodes = episodes or EPISODES
    folder = Path(run_dir) / "snapshots"
    if not folder.is_dir():
        return {}, []
    cache, changed = _cache(folder), False
    found: dict[int, MeanAction] = {}
    problems = []
    for path in sorted(folder.iterdir()):
        match = _NAME.match(path.name)
        if not match:
            continue
        entry = cache.get(path.name)
        size = path.stat().st_size
        if not isinstance(entry, dict) or (
            entry.get("episodes"),
            entry.get("seed"),
            entry.get("size"),
        ) != (episodes, EVAL_SEED, size):
            try:
                entry = _evaluate(path, int(match.group(1)), episodes, size)
            except FelisError as err:  # CheckpointError is one
                problems.append(f"{Path(run_dir).name}/{path.name}: {err}")
                continue
            cache[path.name], changed = entry, True
        found[int(match.group(1))] = MeanAction(**entry)
    if changed:
        atomic.write_text(folder / CACHE, json.dumps(cache, indent=1, sort_keys=True))
    return found, problems


def _evaluate(path: Path, steps: int, episodes: int, size: int) -> dict:
    _, _, taken_at = policy_source(path)
    result = evaluate(path, trials=episodes, seed=EVAL_SEED)
    returns = [t.mean_reward * t.steps for t in result.trials]
    measured = MeanAction(
        steps=steps,
        taken_at=int(taken_at or steps),
        mean_return=float(np.mean(returns)),
        mean_reward=result.mean_reward,
        episodes=episodes,
        seed=EVAL_SEED,
        size=size,
    )
    return asdict(measured)
