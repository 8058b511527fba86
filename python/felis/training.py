"""``felis.train`` and ``felis.resume``: a whole run, with its folder, logs and checkpoints.

::

    import felis

    result = felis.train(algorithm="replaying-bac", robot_hours=0.5, seed=0,
                         run_dir="runs/rb-seed0",
                         on_trial_end=lambda trial: print(trial.trial, trial.mean_reward))
    felis.resume("runs/rb-seed0", robot_hours=1.0)   # continue the same run to 1 robot hour

A run is a :class:`~felis.config.Config`; the keyword arguments of :func:`train` are its fields.
Without ``run_dir`` nothing is written to disk. Periodic checkpoints, and one at the end or on
SIGINT/SIGTERM, let :func:`resume` continue a run; in the simulated clock the continued run is
bit-identical to one never stopped (trials.csv rows and the agent's final bytes).
"""

from __future__ import annotations

import numbers
import signal
import threading
import warnings
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from felis._core import Agent, CheckpointError, default_settings
from felis.baselines.libraries import check_installed
from felis.baselines.settings import is_baseline
from felis.baselines.training import resume_baseline, train_baseline
from felis.checkpoint import CheckpointStore, write_checkpoint
from felis.clocks import MAX_MISS_SHARE, RealTimeClock, SimulatedClock
from felis.config import Config, ConfigError, make_environment, parse_toml, probe_environment
from felis.envs.robot import control_period
from felis.errors import FelisError, FelisWarning
from felis.fitting import describe, fit_to_period
from felis.logs import RunLogs
from felis.pause import PAUSE_FILE, PauseFile
from felis.progress import MODES as PROGRESS_MODES
from felis.runner import Runner
from felis.runs import (
    SNAPSHOTS_DIR,
    RunFolder,
    check_fits_env,
    check_new_budget,
    check_starting_over,
    env_dims,
    snapshot_stem,
    versions,
)
from felis.trials import Trial

if TYPE_CHECKING:
    from felis._core import AlgorithmName

__all__ = ["RunOptions", "TrainResult", "check_run", "make_agent", "make_env", "resume", "train"]

#: Control periods of a session before felis judges its share of missed deadlines (10 s at
#: 100 Hz: the first periods include the start-up).
MISS_WARNING_STEPS = 1000


@dataclass
class TrainResult:
    """What a call of :func:`train` or :func:`resume` did.

    Attributes:
        agent: The agent, as trained.
        trials: The trials ended in this call.
        run_dir: The run folder, or ``None``.
        steps: Control steps of the run so far (all sessions).
        robot_time: Seconds of robot time of the run so far.
        wall_time: Wall-clock seconds of the run so far (all sessions).
        stopped: ``"budget"``, ``"callback"``, ``"SIGINT"`` or ``"SIGTERM"``.
        checkpoint: The last checkpoint written, or ``None``.
        deadline_misses: Control periods that overran in this call (real-time clock).
        replays: Replays done in this call.
        replays_due: nu(t) summed over this call's steps: the replays the simulated clock
            would have done (the real-time clock does fewer when the periods are too short).
        clock: ``"simulated"`` or ``"real-time"``.
    """

    agent: Agent  # an SB3 baseline's: a felis.baselines.policy.Sb3Policy
    trials: list[Trial]
    run_dir: Path | None
    steps: int
    robot_time: float
    wall_time: float
    stopped: str
    checkpoint: Path | None = None
    deadline_misses: int = 0
    replays: int = 0
    replays_due: int = 0
    clock: str = "simulated"
    session_steps: int = 0
    session_robot_time: float = 0.0
    session_wall_time: float = 0.0
    env: Any = field(default=None, repr=False)

    @property
    def miss_share(self) -> float:
        """The share of this call's control periods that overran (real-time clock)."""
        return self.deadline_misses / self.session_steps if self.session_steps else 0.0

    @property
    def wall_time_per_step(self) -> float:
        """Wall-clock seconds per control step over this call (NaN without steps)."""
        if self.session_steps <= 0:
            return float("nan")
        return self.session_wall_time / self.session_steps

    @property
    def real_time_factor(self) -> float:
        """Robot seconds per wall second over this call."""
        if self.session_wall_time <= 0:
            return 0.0
        return self.session_robot_time / self.session_wall_time


def make_env(config: Config) -> Any:
    """The run's environment; a bad id or option raises :class:`ConfigError`."""
    return make_environment(config.env, config.env_options)


def make_agent(config: Config, env: Any) -> Agent:
    """A new agent for ``env``; a setting out of range raises :class:`ConfigError`."""
    if is_baseline(config.algorithm):
        raise ConfigError(
            f"{config.algorithm} is SB3's learner, not a felis.Agent: felis.train runs it"
        )
    algorithm = cast("AlgorithmName", config.algorithm)
    obs_dim, act_dim = env_dims(env)
    settings = config.agent_settings()
    # A learner with bounded actions (sac) acts over the environment's whole Box unless told.
    if "action_bound" in default_settings(algorithm) and "action_bound" not in settings:
        settings["action_bound"] = _action_bound(env)
    try:
        return Agent(
            algorithm,
            obs_dim,
            act_dim,
            seed=config.seed,
            kernels=config.kernels,
            **settings,
        )
    except (ValueError, TypeError) as err:
        raise ConfigError(str(err)) from None


def check_run(config: Config, env: Any) -> None:
    """Builds the run's agent for ``env`` (for a baseline: checks that its libraries are
    installed), takes a step of ``env`` if the run gives environment options
    (:func:`~felis.config.probe_environment`) and closes ``env``: every error that
    :func:`train` would raise before writing."""
    try:
        if config.env_options:
            probe_environment(env, config.env, config.env_options)
        if is_baseline(config.algorithm):
            check_installed(config.algorithm)
        else:
            make_agent(config, env)
    finally:
        env.close()


def _action_bound(env: Any) -> float:
    """The largest magnitude of the action Box's bounds, where they are finite."""
    bound = float(np.max(np.abs(np.concatenate([env.action_space.low, env.action_space.high]))))
    if not np.isfinite(bound) or bound <= 0:
        raise ConfigError(
            f"the environment's action space {env.action_space} has no finite bound: "
            "give --action-bound (actions are tanh(.) times it)"
        )
    return bound


def _env_state(env: Any, runner: Runner) -> dict[str, Any]:
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    if hasattr(base, "get_state"):
        return {"kind": "full", "state": base.get_state()}
    # Other environments are checkpointed between trials, with the RNG their last reset drew
    # from: a resume redoes that reset.
    return {"kind": "reset_rng", "state": runner.reset_rng}


def restore_env(env: Any, meta: dict[str, Any], config: Config, what: Any) -> dict[str, Any]:
    """Puts ``env`` in the state of the checkpoint ``what`` (its metadata ``meta``) and returns
    the runner's snapshot to continue from.

    Raises:
        CheckpointError: the checkpoint's environment state does not fit ``env``.
    """
    env_state = meta["env"]
    env.reset(seed=config.seed)  # wrappers want a reset before any step
    base = getattr(env, "unwrapped", env)
    snapshot = meta["runner"]
    try:
        if env_state["kind"] == "full":
            base.set_state(env_state["state"])
            resume_commands = getattr(env, "resume_commands", None)
            if callable(resume_commands):  # command_history: the commands are the state's tail
                resume_commands(snapshot["obs"])
        elif env_state["state"] is not None:
            base.np_random.bit_generator.state = env_state["state"]
            obs, _ = env.reset()
            snapshot = {**snapshot, "obs": np.asarray(obs, dtype=np.float64)}
    except (ValueError, KeyError, TypeError, AttributeError) as err:
        raise CheckpointError(
            f"{what}: its environment state does not fit {config.env}: {err}"
        ) from None
    return snapshot


def _exact_anywhere(env: Any) -> bool:
    return hasattr(getattr(env, "unwrapped", env), "get_state")


class _Session:
    """One process's share of a run: the loop between checkpoints, signals and logs."""

    def __init__(
        self,
        config: Config,
        env: Any,
        agent: Agent,
        folder: RunFolder | None,
        options: RunOptions,
        *,
        resume_meta: dict[str, Any] | None = None,
    ) -> None:
        self.config, self.env, self.agent, self.folder = config, env, agent, folder
        self.checkpoint_at = sorted(options.checkpoint_at)
        self.snapshot_at = sorted(options.snapshot_at)
        self.user_on_trial_end, self.on_checkpoint = options.on_trial_end, options.on_checkpoint
        self.handle_signals = options.handle_signals
        clock = options.clock
        self.trials: list[Trial] = []
        self.stopped = "budget"
        self.checkpoint: Path | None = None
        if clock is None:
            clock = RealTimeClock() if config.clock == "real-time" else SimulatedClock()
        start_wall = float(resume_meta["runner"]["wall_time"]) if resume_meta else 0.0
        self.runner = Runner(
            env,
            agent,
            clock=clock,
            seed=config.seed,
            on_trial_end=self._on_trial_end,
            start_wall_time=start_wall,
            diagnose_every=config.diagnose_every,
        )
        self.dt = self.runner.dt
        self.total = config.total_steps(self.dt)
        self.every = max(1, int(round(config.checkpoint_minutes * 60.0 / self.dt)))
        self.store: CheckpointStore | None = None
        if resume_meta is not None:
            self._restore(resume_meta)
        self.real_time = isinstance(clock, RealTimeClock)
        self.logs = RunLogs(
            folder,
            total_steps=self.total,
            dt=self.dt,
            progress=options.progress,
            tensorboard=options.tensorboard,
            resumed_trials=self.runner.trials if resume_meta is not None else None,
            start_steps=self.runner.steps,
            real_time=self.real_time,
        )
        if folder is not None:
            self.store = folder.checkpoints(keep=config.keep_checkpoints)
            if resume_meta is not None:  # once the logs are rolled back without an error
                self.store.discard_after(self.runner.steps)
        self._late = [0, 0]  # this session's ended trials: missed deadlines, steps
        self._warned = False
        if folder is not None and self.real_time:  # felis pause RUN holds the run
            self.runner.pause_requested = PauseFile(folder.path / PAUSE_FILE)
            self.runner.on_pause = self._on_pause

    def _on_pause(self, paused: bool) -> None:
        run = self.folder.path if self.folder is not None else "the run"
        self.logs.progress.write(
            f"felis: paused at {self.runner.steps} steps (felis unpause {run} goes on)"
            if paused
            else f"felis: going on from {self.runner.steps} steps"
        )

    def _restore(self, meta: dict[str, Any]) -> None:
        # The environment is in the checkpoint's state already (restore_env, in resume).
        env_state = meta["env"]
        self.runner.restore(meta["runner"])
        self.runner.reset_rng = env_state["state"] if env_state["kind"] != "full" else None

    # ----------------------------------------------------------------------------------
    def _on_trial_end(self, trial: Trial) -> bool | None:
        self.trials.append(trial)
        self.logs.record(trial)
        self._late[0] += trial.deadline_misses
        self._late[1] += trial.steps
        self._warn_if_late(*self._late)
        if self.user_on_trial_end is not None and self.user_on_trial_end(trial) is False:
            self.stopped = "callback"
            return False
        return None

    def _next_checkpoint(self) -> int:
        # The next periodic checkpoint, or an earlier one asked for by checkpoint_at.
        periodic = (self.runner.steps // self.every + 1) * self.every
        return min([periodic, *(s for s in self.checkpoint_at if s > self.runner.steps)])

    def _next_snapshot(self) -> int | None:
        return next((s for s in self.snapshot_at if s > self.runner.steps), None)

    def _meta(self) -> dict[str, Any]:
        runner = self.runner
        return {
            "algorithm": self.config.algorithm,
            "env_id": self.config.env,
            "obs_dim": self.agent.obs_dim,
            "act_dim": self.agent.act_dim,
            "config": self.config.to_toml(),
            "runner": runner.snapshot(),
            "env": _env_state(self.env, runner),
        }

    def _save(self) -> None:
        if self.store is None:
            return
        self.logs.sync()
        self.checkpoint = self.store.save(self.runner.steps, self._meta(), self.agent.to_bytes())
        if self.on_checkpoint is not None:
            self.on_checkpoint(self.checkpoint)

    def _snapshot(self) -> None:
        # The agent at exactly this step, mid-trial if need be: a file to evaluate, not to
        # resume from (the checkpoints are where a run continues).
        if self.folder is None:
            return
        path = self.folder.path / SNAPSHOTS_DIR / f"{snapshot_stem(self.runner.steps)}.ckpt"
        path.parent.mkdir(exist_ok=True)
        write_checkpoint(path, self._meta(), self.agent.to_bytes())

    def _warn_if_late(self, misses: int, steps: int) -> None:
        # Once, and only over enough periods that start-up hiccups do not count.
        if self._warned or steps < MISS_WARNING_STEPS or misses <= MAX_MISS_SHARE * steps:
            return
        self._warned = True
        warnings.warn(
            f"the real-time clock missed {misses / steps:.1%} of its deadlines ({misses} of "
            f"{steps} control periods): this machine is too slow for these settings at "
            f"{1 / self.runner.period:g} Hz; each missed period does fewer replays than nu(t) "
            "(lower c0, or train in the simulated clock)",
            FelisWarning,
            stacklevel=2,
        )

    def _signal(self, signum: int, frame: Any) -> None:
        self.stopped = signal.Signals(signum).name
        self.runner.stop_requested = True
        self.runner.pause_requested = None  # stopping: on to the trial's end, never held there
        # A second signal of the same kind ends the process without waiting for the step.
        signal.signal(signum, signal.SIG_DFL)

    def run(self) -> TrainResult:
        runner = self.runner
        previous: dict[signal.Signals, Any] = {}
        if self.handle_signals and threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                previous[signum] = signal.signal(signum, self._signal)
        exact = _exact_anywhere(self.env)
        if self.config.learning == "async":  # the learner thread runs while the loop acts
            self.agent.start_learning()
        replays = misses = due = 0
        wall0 = runner.wall_time
        steps0 = runner.steps
        try:
            while runner.steps < self.total and not runner.stop_requested:
                target = min(self._next_checkpoint(), self.total)
                snapshot = self._next_snapshot()
                if snapshot is not None and snapshot <= target:
                    stats = runner.run(snapshot - runner.steps)  # exactly there
                    replays += stats.replays
                    misses += stats.deadline_misses
                    due += stats.replays_due
                    if runner.steps == snapshot:
                        self._snapshot()
                    if runner.stop_requested:
                        target = runner.steps  # stopped: on to the trial's end, a checkpoint
                    elif snapshot < target:
                        continue
                # to the checkpoint (at the first trial end from it, where that is the only
                # place a checkpoint of the environment can be taken)
                stats = runner.run(target - runner.steps, to_trial_end=not exact)
                replays += stats.replays
                misses += stats.deadline_misses
                due += stats.replays_due
                if runner.stop_requested and not exact and not runner.at_trial_start:
                    # Checkpoints of such environments are taken between trials.
                    runner.stop_requested = False
                    stats = runner.run(0, to_trial_end=True)
                    replays += stats.replays
                    misses += stats.deadline_misses
                    due += stats.replays_due
                    runner.stop_requested = True
                if runner.steps < self.total and not runner.stop_requested:
                    self._save()
            self._save()
            if self.real_time:
                self._warn_if_late(misses, runner.steps - steps0)
        except BaseException:
            # the run ends here: a served robot's process with it (on success the environment
            # is handed back with the result)
            if hasattr(self.env, "close"):
                self.env.close()
            raise
        finally:
            if self.agent.asynchronous:
                self.agent.stop_learning()
            for signum, handler in previous.items():
                signal.signal(signum, handler)
            self.logs.close()
        return TrainResult(
            agent=self.agent,
            trials=self.trials,
            run_dir=self.folder.path if self.folder else None,
            steps=runner.steps,
            robot_time=runner.robot_time,
            wall_time=runner.wall_time,
            stopped=self.stopped,
            checkpoint=self.checkpoint,
            deadline_misses=misses,
            replays=replays,
            replays_due=due,
            clock="real-time" if self.real_time else "simulated",
            session_steps=runner.steps - steps0,
            session_robot_time=(runner.steps - steps0) * self.dt,
            session_wall_time=runner.wall_time - wall0,
            env=self.env,
        )


_Callback = Callable[[Trial], "bool | None"]


@dataclass(frozen=True)
class RunOptions:
    """How a run reports and stops: the keywords :func:`train` and :func:`resume` share (see
    :func:`train` for each), one set for felis's loop and SB3's. Checked when made, before a
    run folder is written.

    Raises:
        FelisError: an option of the wrong type or out of range.
    """

    on_trial_end: _Callback | None = None
    on_checkpoint: Callable[[Path], None] | None = None
    checkpoint_at: Collection[int] = ()
    snapshot_at: Collection[int] = ()
    progress: str = "none"
    tensorboard: bool | str = "auto"
    handle_signals: bool = True
    clock: SimulatedClock | RealTimeClock | None = None

    def __post_init__(self) -> None:
        # An object of another type would fail only at the first step, after the run folder
        # is written.
        if self.clock is not None and not isinstance(self.clock, SimulatedClock | RealTimeClock):
            raise FelisError(
                "clock must be a felis SimulatedClock or RealTimeClock (or None: the one "
                f"config.clock names), got {self.clock!r}"
            )
        if self.progress not in PROGRESS_MODES:
            raise FelisError(
                f"progress must be one of {', '.join(PROGRESS_MODES)}, got {self.progress!r}"
            )
        if self.tensorboard not in (True, False, "auto"):
            raise FelisError(f"tensorboard must be True, False or 'auto', got {self.tensorboard!r}")
        for name, callback in (
            ("on_trial_end", self.on_trial_end),
            ("on_checkpoint", self.on_checkpoint),
        ):
            if callback is not None and not callable(callback):
                raise FelisError(f"{name} must be a function (or None), got {callback!r}")
        for name, steps in (
            ("checkpoint_at", self.checkpoint_at),
            ("snapshot_at", self.snapshot_at),
        ):
            if isinstance(steps, int | str) or not all(
                isinstance(s, numbers.Integral) and not isinstance(s, bool) and s >= 0
                for s in steps
            ):
                raise FelisError(f"{name} must be control steps >= 0, got {steps!r}")

    def session(self) -> dict[str, Any]:
        """The keywords of a session of SB3's loop (:mod:`felis.baselines.training`): all but
        the clock, which that loop does not take."""
        return dict(
            on_trial_end=self.on_trial_end,
            on_checkpoint=self.on_checkpoint,
            checkpoint_at=self.checkpoint_at,
            progress=self.progress,
            tensorboard=self.tensorboard,
            handle_signals=self.handle_signals,
        )


def train(
    config: Config | None = None,
    *,
    run_dir: str | Path | None = None,
    force: bool = False,
    on_trial_end: _Callback | None = None,
    on_checkpoint: Callable[[Path], None] | None = None,
    checkpoint_at: Collection[int] = (),
    snapshot_at: Collection[int] = (),
    progress: str = "none",
    tensorboard: bool | str = "auto",
    handle_signals: bool = True,
    clock: SimulatedClock | RealTimeClock | None = None,
    **fields: Any,
) -> TrainResult:
    """Trains a new agent; see :class:`~felis.config.Config` for the run's fields.

    Args:
        config: The run; ``Config()`` (Replaying BAC on felis/HalfCheetah-v0 with the paper's
            settings, 7 robot hours) if ``None``. Keyword ``fields`` override its fields, e.g.
            ``algorithm="bac", robot_hours=1, settings={"c0": 100}``.
        run_dir: The run folder to create (config.toml, trials.csv, checkpoints/,
            tensorboard/); nothing is written if ``None``.
        force: Replace ``run_dir`` if it is an existing run folder.
        on_trial_end: Called with each :class:`~felis.trials.Trial`; return ``False`` to stop
            (a checkpoint is written).
        on_checkpoint: Called with each checkpoint's path once it is written.
        checkpoint_at: Control steps at which to write a checkpoint besides the periodic ones
            (e.g. to keep the agent at given steps); an environment checkpointed between trials
            (not felis/HalfCheetah-v0) writes it at the first trial end from there, an SB3
            baseline at that step.
        snapshot_at: Control steps at which to keep the agent, at exactly that step (mid-trial
            if need be), in ``snapshots/agent-<step>steps.ckpt`` of the run folder: files to
            evaluate (``felis evaluate``, the experiments' mean action), not to resume from.
            felis's learners only (an SB3 baseline keeps its agent with ``checkpoint_at``).
        progress: ``"bar"``, ``"lines"``, ``"none"`` or ``"auto"`` (see
            :class:`~felis.progress.Progress`).
        tensorboard: ``"auto"`` writes TensorBoard scalars if tensorboardX is installed (the
            ``tensorboard`` extra); ``True`` requires it.
        handle_signals: On SIGINT/SIGTERM finish the step, checkpoint and return
            (``stopped="SIGINT"``); only in the main thread.
        clock: A clock object (e.g. a :class:`~felis.clocks.RealTimeClock` with an injected
            ``now``/``sleep``) instead of the one ``config.clock`` names.

    Raises:
        ConfigError: a bad configuration or run folder; nothing has been written then.
    """
    config = (config or Config()).replace(**fields) if fields else (config or Config())
    config.validate()
    options = RunOptions(
        on_trial_end=on_trial_end,
        on_checkpoint=on_checkpoint,
        checkpoint_at=checkpoint_at,
        snapshot_at=snapshot_at,
        progress=progress,
        tensorboard=tensorboard,
        handle_signals=handle_signals,
        clock=clock,
    )
    return _train(config, run_dir=run_dir, force=force, options=options)


def _train(
    config: Config, *, run_dir: str | Path | None, force: bool, options: RunOptions
) -> TrainResult:
    # A new run of a valid config: train's, or resume's of a run with nothing to continue.
    if config.env_options:  # options that fail only when the environment runs: before writing
        probe = make_env(config)
        try:
            probe_environment(probe, config.env, config.env_options)
        finally:
            probe.close()
    if is_baseline(config.algorithm):  # SB3's learners (felis.baselines), in SB3's loop
        if options.snapshot_at:
            raise ConfigError(
                f"snapshot_at keeps felis's agents; {config.algorithm} keeps its agent at given "
                "steps with checkpoint_at (SB3's loop checkpoints mid-trial)"
            )
        return TrainResult(
            **train_baseline(config, run_dir=run_dir, force=force, **options.session())
        )
    env = make_env(config)
    if config.fit and "chosen" not in config.fit:
        config = fit_to_period(config, env)
        if options.progress != "none":
            print(describe(config.fit), flush=True)
    agent = make_agent(config, env)
    config = config.spelt_out(agent.settings)
    folder = None
    if run_dir is not None:
        RunFolder.check_new(run_dir, force=force)
        folder = RunFolder.create(run_dir, force=force)
        folder.write_config(config.to_toml(versions=versions(agent.kernels)))
    return _Session(config, env, agent, folder, options).run()


def resume(
    run_dir: str | Path,
    *,
    robot_hours: float | None = None,
    steps: int | None = None,
    on_trial_end: _Callback | None = None,
    on_checkpoint: Callable[[Path], None] | None = None,
    checkpoint_at: Collection[int] = (),
    snapshot_at: Collection[int] = (),
    progress: str = "none",
    tensorboard: bool | str = "auto",
    handle_signals: bool = True,
    clock: SimulatedClock | RealTimeClock | None = None,
) -> TrainResult:
    """Continues a run from its latest checkpoint, to its budget or to a new one.

    The logs are rolled back to the checkpoint first. In the simulated clock the result is
    the same, bit for bit, as a run never stopped. A run with neither a checkpoint nor a trial
    is started over, with a warning. The keyword arguments are :func:`train`'s.

    Raises:
        ConfigError: ``run_dir`` is not a run folder or its config.toml is bad.
        CheckpointError: no intact checkpoint (of the run, or at all while trials.csv holds
            trials), or one of another run.
    """
    # How the session reports and stops: the same whether it continues or starts over.
    options = RunOptions(
        on_trial_end=on_trial_end,
        on_checkpoint=on_checkpoint,
        checkpoint_at=checkpoint_at,
        snapshot_at=snapshot_at,
        progress=progress,
        tensorboard=tensorboard,
        handle_signals=handle_signals,
        clock=clock,
    )
    folder = RunFolder.open(run_dir)
    config = folder.read_config()
    if robot_hours is not None or steps is not None:
        config = config.replace(robot_hours=robot_hours, steps=steps).validate()
    if is_baseline(config.algorithm):
        if clock is not None:
            raise ConfigError(f"{config.algorithm} runs in SB3's own loop: give no clock")
        new_budget = robot_hours is not None or steps is not None
        return TrainResult(
            **resume_baseline(folder, config, new_budget=new_budget, **options.session())
        )
    if not folder.checkpoints().paths():
        # Stopped before its first checkpoint and its first trial: nothing to lose.
        check_starting_over(folder, stacklevel=2)
        return _train(config, run_dir=folder.path, force=True, options=options)
    # After the checks above, so that a refused resume changes nothing.
    folder.remove_leftovers(stacklevel=2)  # of writes that a crash cut short
    env = make_env(config)

    def fits_env(path: Path, agent: Agent, meta: dict[str, Any]) -> None:
        # Inside the search for the newest intact checkpoint: one that does not fit is passed
        # over for an older one.
        check_fits_env(path, agent, config.env, env)
        meta["runner"] = restore_env(env, meta, config, path)

    _, agent, meta = folder.load_checkpoint(config, kernels=config.kernels, check=fits_env)
    if robot_hours is not None or steps is not None:
        total = config.total_steps(control_period(env))
        check_new_budget(folder.path, int(meta["runner"]["steps"]), total)
    session = _Session(config, env, agent, folder, options, resume_meta=meta)
    # Only once the run folder has passed every check (trials.csv too): the new budget.
    if robot_hours is not None or steps is not None:
        text = folder.config_path.read_text(encoding="utf-8")
        recorded = parse_toml(text, source=str(folder.config_path)).get("versions")
        folder.write_config(config.to_toml(versions=recorded))
    return session.run()
