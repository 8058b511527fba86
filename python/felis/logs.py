"""A run's logs as one: trials.csv, diagnostics.csv, TensorBoard and the progress report.

Both of felis's training loops write them alike, felis's own (:mod:`felis.training`) and SB3's
or SBX's (:mod:`felis.baselines.training`)::

    logs = RunLogs(folder, total_steps=total, dt=dt, progress="lines", tensorboard="auto",
                   resumed_trials=None, start_steps=0)
    logs.record(trial)   # as each trial ends
    logs.sync()          # before a checkpoint that counts the trials so far
    logs.close()         # at the session's end

Without a run folder only the progress is reported.
"""

from __future__ import annotations

from felis.progress import Progress
from felis.runs import RunFolder, TensorBoardLog, TrialLog, diagnostics_log
from felis.trials import Trial

__all__ = ["RunLogs"]


class RunLogs:
    """Opens a run's logs for a new run or a resume, writes each ended trial to them all and
    closes them.

    Args:
        folder: The run folder, or ``None``: no files, the progress only.
        total_steps: The run's budget in control steps (for the progress).
        dt: Seconds of robot time per step.
        progress: The progress mode (:class:`~felis.progress.Progress`).
        tensorboard: ``True``, ``False`` or ``"auto"`` (if tensorboardX is installed).
        resumed_trials: ``None`` starts new logs; a number (the trials of the checkpoint that
            a resume continues from) rolls trials.csv and diagnostics.csv back to that many rows
            and purges TensorBoard's later trials.
        start_steps: Steps the run has done already (a resume).
        real_time: The run is in the real-time clock (for the progress).
        diagnostics: The learner writes diagnostics.csv (felis's agents; SB3's do not).

    Raises:
        ConfigError: trials.csv or diagnostics.csv cannot be rolled back to ``resumed_trials``.
        FelisError: ``tensorboard=True`` without tensorboardX.
    """

    def __init__(
        self,
        folder: RunFolder | None,
        *,
        total_steps: int,
        dt: float,
        progress: str,
        tensorboard: bool | str,
        resumed_trials: int | None,
        start_steps: int,
        real_time: bool = False,
        diagnostics: bool = True,
    ) -> None:
        self.trials: TrialLog | None = None
        self.diagnostics: TrialLog | None = None
        self.tensorboard: TensorBoardLog | None = None
        resumed = resumed_trials is not None
        if folder is not None:
            self.trials = TrialLog(folder.trials_path, keep_rows=resumed_trials)
            # A run of a felis before the diagnostics goes on without them.
            if diagnostics and (not resumed or folder.diagnostics_path.is_file()):
                self.diagnostics = diagnostics_log(
                    folder.diagnostics_path, keep_rows=resumed_trials
                )
            if tensorboard is True or (tensorboard == "auto" and TensorBoardLog.available()):
                purge = resumed_trials + 1 if resumed_trials is not None else None
                self.tensorboard = TensorBoardLog(folder.tensorboard_path, purge_from=purge)
        self.progress = Progress(
            total_steps, dt, mode=progress, start_steps=start_steps, real_time=real_time
        )

    def _csv(self) -> list[TrialLog]:
        return [log for log in (self.trials, self.diagnostics) if log is not None]

    def record(self, trial: Trial) -> None:
        """Writes an ended trial: its row of trials.csv, its diagnostics, its TensorBoard
        scalars, and reports it in the progress."""
        for log in self._csv():
            log.append(trial)
        if self.tensorboard is not None:
            self.tensorboard.add_trial(trial)
        self.progress.on_trial(trial)

    def sync(self) -> None:
        """Makes the logs so far durable: before a checkpoint that counts their trials."""
        for log in self._csv():
            log.sync()
        if self.tensorboard is not None:
            self.tensorboard.flush()

    def close(self) -> None:
        """Ends the progress report and closes the files."""
        self.progress.close()
        for log in self._csv():
            log.close()
        if self.tensorboard is not None:
            self.tensorboard.close()
