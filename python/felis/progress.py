"""Progress of a training run: a bar (or a line every few trials) updated as trials end.

Shows robot time, trials, the recent average reward per step, steps per second and the
real-time factor (robot seconds per wall second), the last two over the recent trials; in the
real-time clock also the share of missed deadlines and the replays per step done against the
nu(t) due, over the recent trials. It is
updated once per trial, never per step, so it costs the hot loop nothing.
"""

from __future__ import annotations

import sys
from collections import deque
from typing import IO

from felis.errors import FelisError
from felis.trials import Trial

__all__ = ["Progress"]

MODES = ("auto", "bar", "lines", "none")


class Progress:
    """Reports the trials of a run.

    Args:
        total_steps: The run's budget in control steps.
        dt: Seconds of robot time per step.
        mode: ``"bar"`` (tqdm), ``"lines"`` (a line every ``report_every`` trials, and for
            each of the first few), ``"none"``, or ``"auto"``: a bar on a terminal, lines
            otherwise.
        start_steps: Steps already done (a resumed run).
        real_time: The run is in the real-time clock: report its deadlines and replays.
        window: Trials the recent averages are taken over.
        stream: Where to write (standard error by default).
    """

    def __init__(
        self,
        total_steps: int,
        dt: float,
        *,
        mode: str = "auto",
        start_steps: int = 0,
        window: int = 100,
        report_every: int = 100,
        stream: IO[str] | None = None,
        real_time: bool = False,
    ) -> None:
        if mode not in MODES:
            raise FelisError(f"progress must be one of {', '.join(MODES)}, got {mode!r}")
        self.stream = stream if stream is not None else sys.stderr
        if mode == "auto":
            mode = "bar" if getattr(self.stream, "isatty", lambda: False)() else "lines"
        self.mode = mode
        self.dt = dt
        self.total_steps = total_steps
        self.steps = start_steps
        self.report_every = report_every
        self.real_time = real_time
        self._recent: deque[Trial] = deque(maxlen=window)
        self._bar = None
        if mode == "bar":
            from tqdm import tqdm

            self._bar = tqdm(
                total=total_steps,
                initial=start_steps,
                file=self.stream,
                unit="step",
                dynamic_ncols=True,
                # The summary goes in desc: tqdm prefixes a postfix with ", ".
                bar_format="{percentage:3.0f}%|{bar}| {desc} [{elapsed}<{remaining}]",
            )
            self._bar.set_description_str(self._robot_time(), refresh=True)

    def _robot_time(self) -> str:
        done, total = self.steps * self.dt / 3600, self.total_steps * self.dt / 3600
        if total < 2:
            return f"robot {done * 60:.1f}/{total * 60:.1f} min"
        return f"robot {done:.2f}/{total:.2f} h"

    def summary(self, trial: Trial) -> str:
        """One line about the run after ``trial``."""
        recent = self._recent
        reward = sum(t.mean_reward for t in recent) / len(recent)
        first = recent[0]
        span_steps = sum(t.steps for t in recent) - first.steps
        span_wall = trial.wall_time - first.wall_time
        if span_wall <= 0:  # one trial so far: measure from the run's start
            span_steps, span_wall = trial.steps, trial.wall_time
        rate = span_steps / span_wall if span_wall > 0 else 0.0
        text = (
            f"{self._robot_time()} | trial {trial.trial} | reward/step {reward:.3f} "
            f"(last {len(recent)}) | {rate:,.0f} steps/s | {rate * self.dt:.1f}x real time"
        )
        if self.real_time:
            steps = sum(t.steps for t in recent)
            misses = sum(t.deadline_misses for t in recent)
            replays = sum(t.replays for t in recent) / steps
            due = sum(t.replays_due for t in recent) / steps
            text += (
                f" | {misses / steps:.1%} deadlines missed | {replays:.0f} of nu(t) {due:.0f} "
                "replays/step"
            )
            if trial.timing:  # the worst of the recent trials' own 99th percentiles
                p99 = max(t.timing.get("response_ms_p99", 0.0) for t in recent)
                text += f" | response p99 {p99:.2f} ms"
        return text

    def on_trial(self, trial: Trial) -> None:
        """Reports a trial that has ended."""
        self._recent.append(trial)
        self.steps += trial.steps
        if self._bar is not None:
            self._bar.set_description_str(self.summary(trial), refresh=False)
            self._bar.update(trial.steps)
        elif self.mode == "lines" and (trial.trial <= 3 or trial.trial % self.report_every == 0):
            print(self.summary(trial), file=self.stream, flush=True)

    def write(self, message: str) -> None:
        """Prints a message without breaking the bar."""
        if self._bar is not None:
            self._bar.write(message, file=self.stream)
        elif self.mode != "none":
            print(message, file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
