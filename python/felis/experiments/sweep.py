"""Sweeps: many runs over seeds and settings, resumable, on a process pool or on Ray.

A sweep folder holds ``sweep.toml`` (the runs it is made of, each with its whole configuration
as in a run folder's config.toml), ``runs/<name>/`` (one felis run folder each) and
``status.json`` (what happened to each run). Running a sweep again skips the finished runs,
resumes the interrupted ones from their checkpoints, and retries the failed ones; a run that
failed is reported, never left out silently.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import traceback
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field, replace
from multiprocessing import active_children, get_context
from pathlib import Path
from typing import Any

import tomli_w

from felis import atomic
from felis.baselines.settings import is_baseline
from felis.baselines.store import SUFFIX as SB3_SUFFIX
from felis.baselines.store import read_sb3_checkpoint, write_sb3_checkpoint
from felis.checkpoint import CHECKPOINTS_DIR, CheckpointStore
from felis.config import Config, parse_toml
from felis.envs.robot import control_period
from felis.errors import FelisError
from felis.orphan import on_parent_exit
from felis.runs import snapshot_stem
from felis.training import make_env, resume, train

DONE = "DONE.json"
SWEEP_FILE = "sweep.toml"
OLD_SWEEP_FILE = "sweep.json"  # felis 0.1's definition (a subset of each config): read, replaced
STATUS_FILE = "status.json"
_WRITTEN = re.compile(rf"{re.escape(SWEEP_FILE)}|{re.escape(STATUS_FILE)}")  # in a sweep folder
STOP = "STOP"  # made by a stopped sweep, removed when it runs again


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: its name (the folder under ``runs/``) and its configuration, budget
    included. ``snapshots_at`` lists robot hours, ``snapshot_steps`` control steps, at which to
    keep a copy of the agent in ``snapshots/`` (:func:`snapshot_name`)."""

    name: str
    config: Config
    snapshots_at: tuple[float, ...] = ()
    snapshot_steps: tuple[int, ...] = ()


@dataclass(frozen=True)
class Sweep:
    """A named set of runs."""

    name: str
    runs: tuple[RunSpec, ...]

    def to_toml(self) -> str:
        """The sweep as TOML: a ``[runs.<name>]`` table per run with its config's tables
        (:meth:`Config.to_dict`), ``snapshots_at`` and ``snapshot_steps`` (where it has any)."""
        runs = {}
        for spec in self.runs:
            table: dict[str, Any] = {"snapshots_at": list(spec.snapshots_at)}
            if spec.snapshot_steps:
                table["snapshot_steps"] = list(spec.snapshot_steps)
            runs[spec.name] = {**table, **spec.config.to_dict()}
        return tomli_w.dumps({"sweep": self.name, "runs": runs})

    @classmethod
    def from_toml(cls, text: str, source: str = SWEEP_FILE) -> Sweep:
        """Reads :meth:`to_toml`'s text."""
        return cls.from_dict(parse_toml(text, source=source), source)

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = SWEEP_FILE) -> Sweep:
        """Builds a Sweep from parsed TOML (or the JSON of :data:`OLD_SWEEP_FILE`)."""
        try:
            runs = []
            for name, table in data["runs"].items():
                table = dict(table)
                snapshots = tuple(table.pop("snapshots_at", ()))
                steps = tuple(int(n) for n in table.pop("snapshot_steps", ()))
                config = Config.from_dict(table, source=f"{source}: runs.{name}")
                runs.append(RunSpec(name, config, snapshots, steps))
            return cls(str(data["sweep"]), tuple(runs))
        except (ValueError, KeyError, TypeError, AttributeError) as err:
            raise FelisError(f"{source} is not a felis sweep definition ({err})") from None


def read_sweep(folder: str | Path) -> Sweep | None:
    """The sweep a sweep folder holds, or ``None`` for a folder without one."""
    path = Path(folder) / SWEEP_FILE
    if path.exists():
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as err:
            raise FelisError(
                f"cannot read {path} ({err}): restore it, or give a new --sweep-dir"
            ) from None
        return Sweep.from_toml(text, str(path))
    old = Path(folder) / OLD_SWEEP_FILE
    if old.exists():
        try:
            data = json.loads(old.read_text(encoding="utf-8"))
        except ValueError as err:
            raise FelisError(f"{old} is not a felis sweep definition ({err})") from None
        return Sweep.from_dict(data, str(old))
    return None


def check_budgets(scale: float, seeds: int | None) -> None:
    """Raises :class:`FelisError` unless ``scale`` (multiplying every budget) is a positive
    number and ``seeds`` (seeds per setting at most) is ``None`` or at least 1."""
    if not (math.isfinite(scale) and scale > 0):
        raise FelisError(f"scale must be a positive number, got {scale!r}")
    if seeds is not None and seeds < 1:
        raise FelisError(f"seeds must be at least 1, got {seeds}")


def read_own_sweep(folder: Path, name: str) -> Sweep:
    """The sweep of the experiment ``name`` (``paper``, ``baselines``, ``stability``) that
    ``folder`` holds, for a report; :class:`FelisError` for none, or another experiment's."""
    sweep = read_sweep(folder)
    command = "felis reproduce " + ("all" if name == "paper" else name)
    if sweep is None:
        raise FelisError(f"{folder} holds no sweep yet: run '{command}' without --report-only")
    if sweep.name != name:
        raise FelisError(
            f"{folder} holds the sweep '{sweep.name}', not the one of '{command}': give its "
            "own sweep folder (--sweep-dir)"
        )
    return sweep


@dataclass
class Outcome:
    """What happened to one run in this invocation."""

    name: str
    state: str  # "finished", "skipped" (finished before), "stopped", "failed"
    robot_hours: float = 0.0
    wall_seconds: float = 0.0
    message: str = ""


@dataclass
class Report:
    outcomes: list[Outcome] = field(default_factory=list)

    @property
    def failed(self) -> list[Outcome]:
        return [o for o in self.outcomes if o.state == "failed"]

    def complete(self) -> bool:
        return all(o.state in ("finished", "skipped") for o in self.outcomes)


def prepare(sweep: Sweep, folder: str | Path) -> Path:
    """Creates the sweep folder, or checks that an existing one holds this same sweep."""
    folder = Path(folder)
    atomic.remove_leftovers(folder, _WRITTEN)  # of writes that a crash cut short
    existing = read_sweep(folder)
    if existing is not None and not _extends(sweep, existing):
        raise FelisError(
            f"{folder} holds another sweep ('{existing.name}', {len(existing.runs)} runs): "
            "give a new --sweep-dir, or delete that folder to start over"
        )
    (folder / "runs").mkdir(parents=True, exist_ok=True)
    definition = folder / SWEEP_FILE
    if sweep != existing or not definition.exists():
        atomic.write_text(definition, sweep.to_toml())
    (folder / OLD_SWEEP_FILE).unlink(missing_ok=True)
    return folder


def _extends(new: Sweep, old: Sweep) -> bool:
    """Whether `new` is `old` with more runs or longer budgets of the same kind (BAC runs are
    continued from 42 to 100 robot hours where they have not learned, felis's CrossQ on
    HalfCheetah-v5 from 300k to 1M steps): the same runs stay the same otherwise."""
    if new.name != old.name:
        return False
    mine = {s.name: s for s in new.runs}
    for spec in old.runs:
        other = mine.get(spec.name)
        if other is None:
            return False
        if not continues(other.config, spec.config):
            return False
    return True


def continues(new: Config, old: Config) -> bool:
    """Whether a run of config `new` is a run of `old` continued: the same config but a budget
    of the same kind (robot hours or steps) at least as long."""
    budget = {"robot_hours": old.robot_hours, "steps": old.steps}
    if new.replace(**budget) != old:
        return False
    for key, before in budget.items():
        after = getattr(new, key)
        if (after is None) != (before is None) or (after or 0) < (before or 0):
            return False
    return True


def is_finished(spec: RunSpec, run_dir: Path) -> bool:
    """Whether the run reached its budget (a larger budget than the one it finished makes it
    unfinished again: it is resumed, not restarted)."""
    done = run_dir / DONE
    if not done.exists():
        return False
    record = json.loads(done.read_text(encoding="utf-8"))
    budget = (record.get("robot_hours"), record.get("steps"))
    return budget == (spec.config.robot_hours, spec.config.steps)


def snapshot_name(hours: float | None = None, steps: int | None = None) -> str:
    """The stem of a snapshot's file in ``snapshots/``: ``agent-2.5h`` or ``agent-100000steps``
    (the suffix is the checkpoint's: ``.ckpt``, or ``.sb3`` for an SB3 baseline)."""
    return f"agent-{hours:g}h" if steps is None else snapshot_stem(steps)


def _latest_step(run_dir: Path) -> int | None:
    """The step of the run's newest checkpoint, felis's or an SB3 baseline's, or ``None``."""
    found = [
        store.latest()
        for store in (
            CheckpointStore(run_dir / CHECKPOINTS_DIR),
            CheckpointStore(run_dir / CHECKPOINTS_DIR, suffix=SB3_SUFFIX),
        )
    ]
    steps = [int(p.stem.split("-")[-1]) for p in found if p is not None]
    return max(steps) if steps else None


def _keep(checkpoint: Path, target: Path) -> None:
    """A copy of `checkpoint` at `target`; of an SB3 one, its policy without the replay buffer
    (hundreds of megabytes that evaluating the snapshot does not read)."""
    if checkpoint.suffix == SB3_SUFFIX:
        kept = read_sb3_checkpoint(checkpoint)
        write_sb3_checkpoint(target, replace(kept, replay_buffer=None))
        return
    with open(checkpoint, "rb") as source, atomic.atomic_file(target) as copy:
        shutil.copyfileobj(source, copy)


def _snapshots(
    spec: RunSpec, run_dir: Path, start: int
) -> tuple[Callable[[Path], None] | None, tuple[int, ...], tuple[int, ...]]:
    """How the run keeps its agent at the robot times `spec.snapshots_at` (Fig. 3's gaits) and
    at the steps `spec.snapshot_steps`: the hook that copies a checkpoint, the steps at which
    the run must write a checkpoint for it, and the steps at which felis's own loop keeps the
    agent itself (``snapshot_at``: exactly there, mid-trial if need be, so that a body that
    falls is not kept at the fall that ended its trial). An SB3 baseline's steps are
    checkpoints of its own loop, which takes them mid-trial. A run checkpointed between trials
    takes a robot-time snapshot at the first trial end from its time; `start` is the step the
    run goes on from."""
    exact_steps: tuple[int, ...] = ()
    wanted: dict[int, str] = {}
    if is_baseline(spec.config.algorithm):
        wanted = {n: snapshot_name(steps=n) for n in spec.snapshot_steps}
    else:
        exact_steps = tuple(sorted(n for n in spec.snapshot_steps if n > start))
    if spec.snapshots_at:
        probe = make_env(spec.config)
        dt = control_period(probe)
        probe.close()
        wanted.update({int(round(h * 3600 / dt)): snapshot_name(h) for h in spec.snapshots_at})
    if not wanted:
        return None, (), exact_steps
    previous = [start]

    def hook(checkpoint: Path) -> None:
        step = int(checkpoint.stem.split("-")[-1])
        for at, stem in wanted.items():
            if previous[0] < at <= step:
                # made here, not before: the run folder must not exist before felis.train does
                (run_dir / "snapshots").mkdir(exist_ok=True)
                _keep(checkpoint, run_dir / "snapshots" / f"{stem}{checkpoint.suffix}")
        previous[0] = step

    return hook, tuple(sorted(wanted)), exact_steps


def execute(spec: RunSpec, run_dir: str | Path) -> Outcome:
    """Trains, resumes or skips one run; an error becomes a "failed" outcome, not a crash of the
    sweep."""
    run_dir = Path(run_dir)
    try:
        if is_finished(spec, run_dir):
            return Outcome(spec.name, "skipped", spec.config.robot_hours or 0.0)
        started = (run_dir / "config.toml").exists()
        latest = _latest_step(run_dir) if started else None
        hook, steps, exact = _snapshots(spec, run_dir, latest or 0)
        if latest is not None:
            config = spec.config
            result = resume(
                run_dir,
                robot_hours=config.robot_hours,
                steps=config.steps,
                on_checkpoint=hook,
                checkpoint_at=steps,
                snapshot_at=exact,
            )
        else:
            # A folder without a checkpoint holds nothing worth keeping: start it over.
            result = train(
                spec.config,
                run_dir=run_dir,
                force=started,
                on_checkpoint=hook,
                checkpoint_at=steps,
                snapshot_at=exact,
            )
        if result.env is not None and hasattr(result.env, "close"):
            result.env.close()  # a served robot's process goes with its run
        if result.stopped != "budget":
            return Outcome(
                spec.name, "stopped", result.robot_time / 3600, result.wall_time, result.stopped
            )
        record = {
            "robot_hours": spec.config.robot_hours,
            "steps": spec.config.steps,
            "wall_seconds": result.wall_time,
            "trials": result.agent.trials,
        }
        atomic.write_text(run_dir / DONE, json.dumps(record))
        return Outcome(spec.name, "finished", result.robot_time / 3600, result.wall_time)
    except Exception as err:  # noqa: BLE001 - reported in status.json, never dropped
        message = f"{type(err).__name__}: {err}\n{traceback.format_exc(limit=3)}"
        return Outcome(spec.name, "failed", message=message)


def _execute_by_name(sweep_toml: str, name: str, run_dir: str) -> Outcome:
    # What a worker process (or a Ray task) runs: the spec travels as text. A run that a worker
    # takes up after the sweep was told to stop does not start (the pool hands out tasks ahead).
    if (Path(run_dir).parent.parent / STOP).exists():
        return Outcome(name, "stopped", message="the sweep was stopped before this run started")
    # A sweep killed outright (SIGKILL) leaves its workers: each run then stops as on a SIGTERM,
    # at a checkpoint, rather than run on unseen.
    watch = on_parent_exit(lambda: os.kill(os.getpid(), signal.SIGTERM))
    try:
        sweep = Sweep.from_toml(sweep_toml)
        return execute(next(s for s in sweep.runs if s.name == name), run_dir)
    finally:
        watch.set()


def _local(jobs: list[tuple[str, str, str]], workers: int) -> Iterable[Outcome]:
    # spawn: each worker imports felis afresh, with no state inherited from the parent
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        futures = {pool.submit(_execute_by_name, *job): job[1] for job in jobs}

        def stop(signum: int, frame: Any) -> None:
            # A SIGTERM to the sweep reaches its runs, which checkpoint and stop; the runs not
            # started yet wait for the next invocation.
            (Path(jobs[0][2]).parent.parent / STOP).touch()
            for future in futures:
                future.cancel()
            for process in active_children():  # the pool's workers: a sweep starts no others
                process.terminate()

        previous = signal.signal(signal.SIGTERM, stop)
        try:
            for future in as_completed(futures):
                if future.cancelled():
                    continue
                try:
                    yield future.result()
                except BrokenProcessPool:
                    # an idle worker ended by the SIGTERM: its run had not started
                    yield Outcome(futures[future], "stopped", message="SIGTERM")
        finally:
            signal.signal(signal.SIGTERM, previous)


def _ray(jobs: list[tuple[str, str, str]], address: str | None) -> Iterable[Outcome]:
    try:
        import ray
    except ImportError:
        raise FelisError(
            "--backend ray needs Ray: pip install 'felis[ray]' (or pip install ray)"
        ) from None
    if not ray.is_initialized():
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    task = ray.remote(num_cpus=1)(_execute_by_name)
    pending = [task.remote(*job) for job in jobs]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        yield ray.get(done[0])


def _record(status_path: Path, outcome: Outcome) -> None:
    # Read afresh for each outcome: another process may be running other runs of the same
    # sweep folder (a part of it, --runs) and recording theirs. The file only reports; a
    # damaged one is begun again rather than failing a sweep whose runs are done.
    try:
        status = json.loads(status_path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        status = {}
    if not isinstance(status, dict):
        status = {}
    status[outcome.name] = {
        "state": outcome.state,
        "robot_hours": outcome.robot_hours,
        "wall_seconds": outcome.wall_seconds,
        "message": outcome.message,
    }
    atomic.write_text(status_path, json.dumps(status, indent=1, sort_keys=True))


def run_sweep(
    sweep: Sweep,
    folder: str | Path,
    *,
    backend: str = "local",
    workers: int | None = None,
    ray_address: str | None = None,
    on_outcome: Callable[[Outcome], None] | None = None,
    only: Iterable[str] | None = None,
) -> Report:
    """Runs every unfinished run of `sweep` (or of those named in `only`) in `folder`, one run
    per core by default, and records each outcome in ``status.json``."""
    folder = prepare(sweep, folder)
    (folder / STOP).unlink(missing_ok=True)
    text = (folder / SWEEP_FILE).read_text(encoding="utf-8")
    chosen = set(only) if only is not None else {spec.name for spec in sweep.runs}
    jobs = [
        (text, spec.name, str(folder / "runs" / spec.name))
        for spec in sweep.runs
        if spec.name in chosen
    ]
    if backend == "local":
        outcomes = _local(jobs, workers or os.cpu_count() or 1)
    elif backend == "ray":
        outcomes = _ray(jobs, ray_address)
    else:
        raise FelisError(f"unknown backend '{backend}': use 'local' or 'ray'")
    report = Report()
    for outcome in outcomes:
        report.outcomes.append(outcome)
        _record(folder / STATUS_FILE, outcome)
        if on_outcome is not None:
            on_outcome(outcome)
    report.outcomes.sort(key=lambda o: o.name)
    return report
