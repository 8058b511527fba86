"""Finished runs of a sweep kept in its results folder, so that a sweep can be made in parts.

A sweep too long for one machine or one sitting (the baselines' is about 16 core-hours) is made
in parts: each part's report keeps every finished run of its sweep folder in the results folder,
as ``runs/<name>.csv.gz`` (its trials.csv, gzipped) and ``runs/<name>.json`` (the config it ran
with, the versions that made it, its budget and the mean-action results of its snapshots). A
later report, in a sweep folder that lacks the run (another machine, a folder started afresh),
reads it from there. The kept files are what the results commit: trials and numbers, no
checkpoints.

A kept run stands for a run of the sweep only if it ran with that run's config (learner, task,
seed, settings and budget alike) and snapshots: a trial of the machinery at ``--scale 0.01``
never stands for the full run, and its report refuses to write over a full run kept in the
same folder.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from felis import atomic
from felis.config import Config
from felis.errors import FelisError
from felis.experiments.mean_action import MeanAction
from felis.experiments.report import sweep_progress, write_run_csvs
from felis.experiments.sweep import DONE, RunSpec, Sweep, continues
from felis.trials import load_trials


@dataclass(frozen=True)
class KeptRun:
    """A finished run as its results folder keeps it."""

    name: str
    trials: Path  # the gzipped trials.csv
    columns: dict[str, np.ndarray]  # its trials, read once (:func:`felis.trials.load_trials`)
    versions: dict[str, Any]  # the ``[versions]`` table of its config.toml, but its command
    mean_action: dict[int, MeanAction]  # by snapshot step


def run_versions(run_dir: Path) -> dict[str, Any]:
    """The ``[versions]`` table of a run folder's config.toml ({} if it has none)."""
    try:
        text = (run_dir / "config.toml").read_text(encoding="utf-8")
        return dict(tomllib.loads(text).get("versions", {}))
    except (OSError, tomllib.TOMLDecodeError):
        return {}


def _identity(spec: RunSpec) -> dict[str, Any]:
    # What makes a run this run: its config and the steps of its snapshots, as JSON gives them
    # back, so that a kept one compares equal to the spec's.
    return json.loads(
        json.dumps({"config": spec.config.to_dict(), "snapshots": spec.snapshot_steps})
    )


def _same_run(record: dict[str, Any], spec: RunSpec) -> bool:
    return {k: record.get(k) for k in ("config", "snapshots")} == _identity(spec)


def _record(out: Path, name: str) -> dict[str, Any] | None:
    try:
        record = json.loads((out / f"{name}.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def _continued_by(record: dict[str, Any], spec: RunSpec) -> bool:
    # Whether `spec` is the kept run continued (a longer budget, the kept snapshots among its
    # own): its first part is the kept run, so keeping it loses nothing.
    try:
        config = Config.from_dict(record["config"])
        snapshots = set(record["snapshots"])
    except (KeyError, TypeError, FelisError):
        return False
    return continues(spec.config, config) and snapshots <= set(spec.snapshot_steps)


def check_keepable(spec: RunSpec, out: Path) -> None:
    """Refuses (:class:`FelisError`) to keep `spec` where `out` keeps another run of its name
    (another config or other snapshots, e.g. the full run where a ``--scale`` trial reports):
    keeping it would lose the run kept there. The same run continued to a longer budget may
    replace it."""
    record = _record(out, spec.name)
    if record is None or _same_run(record, spec) or _continued_by(record, spec):
        return
    raise FelisError(
        f"{out / spec.name}.json keeps a run of {spec.name} with another config than this "
        "sweep's; give this sweep a results folder of its own (--results-dir)"
    )


def keep(
    spec: RunSpec,
    run_dir: Path,
    mean_action: dict[int, MeanAction],
    out: Path,
    *,
    diagnostics: bool = False,
) -> None:
    """Keeps the finished run `spec` of `run_dir` in `out` (its trials, with `diagnostics` its
    diagnostics too, and its record); call :func:`check_keepable` first."""
    write_run_csvs(run_dir.parent, [spec.name], out, diagnostics=diagnostics)
    versions = run_versions(run_dir)
    versions.pop("command", None)  # it names the folders of the machine; the config says what ran
    record = {
        **_identity(spec),
        "versions": versions,
        "done": json.loads((run_dir / DONE).read_text(encoding="utf-8")),
        "mean_action": {str(n): asdict(m) for n, m in sorted(mean_action.items())},
    }
    atomic.write_text(out / f"{spec.name}.json", json.dumps(record, indent=1, sort_keys=True))


def kept(spec: RunSpec, out: Path) -> KeptRun | None:
    """The run `spec` as `out` keeps it, or ``None`` if it keeps no run of that config and
    those snapshots, or its files are damaged: the run then counts as not made, never as made
    with other settings."""
    trials, record = out / f"{spec.name}.csv.gz", _record(out, spec.name)
    if record is None or not trials.is_file():
        return None
    if not _same_run(record, spec):
        return None
    try:
        columns = load_trials(trials)[1]  # a truncated file is a run not kept
        actions = {int(n): MeanAction(**m) for n, m in record.get("mean_action", {}).items()}
        return KeptRun(spec.name, trials, columns, dict(record.get("versions", {})), actions)
    except (FelisError, ValueError, TypeError, AttributeError):
        return None


@dataclass(frozen=True)
class Finished:
    """A finished run of a sweep, and where it is read: its folder in the sweep folder
    (`kept` is ``None``), or the results folder that keeps it."""

    spec: RunSpec
    trials: Path  # its trials.csv, or the kept gzipped copy
    columns: dict[str, np.ndarray]  # the trials, read once (:func:`felis.trials.load_trials`)
    versions: dict[str, Any]  # what made it (:func:`run_versions`)
    kept: KeptRun | None


def finished_runs(folder: Path, sweep: Sweep, out: Path) -> tuple[list[Finished], list[str]]:
    """The finished runs of the sweep `folder`, in the sweep's order, each read from the sweep
    folder if it finished there, else from the results folder `out` if it keeps it; and a line
    for each run that is in neither (:func:`felis.experiments.report.sweep_progress`), or whose
    trials cannot be read (a damaged file is a run not made, said, never a report not made)."""
    done, missing = sweep_progress(folder, sweep)
    found = []
    for spec in sweep.runs:
        run_dir = folder / "runs" / spec.name
        trouble = None
        if spec.name in done:
            try:
                _, columns = load_trials(run_dir / "trials.csv")
            except FelisError as err:
                trouble = f"{spec.name} (finished, but its trials cannot be read: {err})"
            else:
                versions = run_versions(run_dir)
                found.append(Finished(spec, run_dir / "trials.csv", columns, versions, None))
                continue
        earlier = kept(spec, out)
        if earlier is not None:
            found.append(Finished(spec, earlier.trials, earlier.columns, earlier.versions, earlier))
            missing = [line for line in missing if line.split()[0] != spec.name]
        elif trouble is not None:
            missing.append(trouble)
    return found, missing
