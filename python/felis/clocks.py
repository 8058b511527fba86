"""The runner's two clocks, and how each paces the runner's one loop.

- :class:`SimulatedClock`: as fast as the machine goes, exactly nu(t) replays after each step. A
  run is reproducible bit for bit from its seeds.
- :class:`RealTimeClock`: one control step per control period of wall-clock time, as on a
  physical machine. After acting the agent replays until the period's deadline (never more than
  nu(t)); :class:`RealTimeStats` holds the replays, the deadline misses and the real-time factor.

A clock's :class:`Pacing` (:func:`pacing`) decides how much the agent learns after a step and
when the next step starts; :class:`felis.runner.Runner` drives the same loop with either. Both
take their time from an injected ``now`` (and ``sleep``), so tests can run either on a fake
clock. How many replays are due the agent says (``agent.replays_due``: 0 for BAC, which learns
in ``observe``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

__all__ = [
    "MAX_MISS_SHARE",
    "REPLAY_COST_FADE",
    "Learner",
    "Pacing",
    "RealTimeClock",
    "RealTimeStats",
    "SimulatedClock",
    "pacing",
]

#: The share of missed deadlines above which the real-time clock no longer keeps the pace the
#: run was planned for (felis warns, and ``felis bench`` fails its target).
MAX_MISS_SHARE = 0.01

#: The real-time clock's estimate of a replay's cost shrinks by this factor in each period with
#: time left that it says no replay fits, so that one slow replay does not stop learning for
#: good.
REPLAY_COST_FADE = 0.9


class Learner(Protocol):
    """What a clock's pacing asks of the agent: how many replays are due, and to replay.

    A :class:`felis.Agent` is one; so is any object with these two members.
    """

    @property
    def replays_due(self) -> int:
        """nu(t), the replays due after the step just observed (0 for an agent that learns in
        ``observe``, as BAC does)."""
        ...

    def learn(
        self, max_replays: int | None = None, time_budget: float | None = None
    ) -> Mapping[str, Any]:
        """Replays up to ``max_replays`` times, stopping after ``time_budget`` seconds; what it
        did (``learn()``'s statistics: at least ``replays``, ``mean_k``, ``mean_terms``,
        ``capped_share`` and ``mean_abs_d``)."""
        ...


@dataclass(frozen=True)
class SimulatedClock:
    """As fast as possible: exactly nu(t) replays after every step; reproducible.

    Args:
        now: A monotonic clock in seconds, for the wall time the trials record.
    """

    now: Callable[[], float] = time.perf_counter
    name: str = field(default="simulated", init=False)


@dataclass(frozen=True)
class RealTimeClock:
    """One control step per control period of wall-clock time.

    Args:
        period: Seconds of wall-clock time per control step; the environment's control period
            (:func:`felis.envs.control_period`) if ``None``.
        now: A monotonic clock in seconds (injected so that tests can use a fake one).
        sleep: Sleeps for the given seconds.
        margin: Seconds kept free before each deadline for the runner's own work after
            learning; learning also stops one replay's duration early, since a replay that has
            started runs to its end.
    """

    period: float | None = None
    now: Callable[[], float] = time.perf_counter
    sleep: Callable[[float], None] = time.sleep
    margin: float = 50e-6
    name: str = field(default="real-time", init=False)


@dataclass
class RealTimeStats:
    """What the real-time clock measured over a :meth:`felis.runner.Runner.run` call."""

    steps: int
    replays: int
    deadline_misses: int
    robot_time: float
    wall_time: float
    replays_due: int = 0  # nu(t) summed over the steps: what the simulated clock would replay

    @property
    def miss_share(self) -> float:
        return self.deadline_misses / self.steps if self.steps else 0.0

    @property
    def replays_per_step(self) -> float:
        return self.replays / self.steps if self.steps else 0.0

    @property
    def replays_due_per_step(self) -> float:
        """nu(t) per step, on average: what :attr:`replays_per_step` falls short of."""
        return self.replays_due / self.steps if self.steps else 0.0

    @property
    def real_time_factor(self) -> float:
        """Robot seconds per wall-clock second."""
        return self.robot_time / self.wall_time if self.wall_time > 0 else 0.0


class Pacing(Protocol):
    """How a clock paces the runner's one loop: how much the agent learns after each step, and
    when the next step starts."""

    now: Callable[[], float]
    #: Seconds per replay, as last measured (kept in snapshots: a resumed run starts with it).
    replay_cost: float
    #: nu(t) summed over the steps so far (the replays due, done or not).
    due: int
    #: Whether a :class:`felis.envs.Robot` keeps moving while the agent learns (send, learn,
    #: receive); otherwise the step's outcome is received before the agent learns.
    learns_while_moving: bool

    def start(self) -> None:
        """Called when :meth:`felis.runner.Runner.run` begins: the first period starts now."""

    def learner_restarted(self) -> None:
        """A learner thread was started again (its counts begin at 0)."""

    def learn(self, agent: Learner) -> Mapping[str, Any] | None:
        """Lets the agent learn after a step; its statistics, or ``None`` if it did not."""

    def overran(self) -> bool:
        """Whether the step's work so far has overrun its period."""

    def next_period(self, overran: bool, ticked: bool) -> None:
        """Waits for the next period unless the machine's tick already has (``ticked``)."""


class _AsFastAsPossible:
    """The simulated clock: nu(t) replays after every step, no waiting."""

    learns_while_moving = False

    def __init__(self, clock: SimulatedClock) -> None:
        self.now = clock.now
        self.replay_cost = 0.0  # not measured, only kept for a clock that measures it
        self.due = 0

    def start(self) -> None:
        pass

    def learner_restarted(self) -> None:
        pass

    def learn(self, agent: Learner) -> Mapping[str, Any] | None:
        due = agent.replays_due  # 0 for an agent that learns in observe(), as BAC does
        self.due += due
        return agent.learn(max_replays=due) if due else None

    def overran(self) -> bool:
        return False

    def next_period(self, overran: bool, ticked: bool) -> None:
        pass


class _Deadlines:
    """The real-time clock: replays until the period's deadline (never more than nu(t)), then
    sleeps to the deadline or, late, starts the next period at once."""

    learns_while_moving = True

    def __init__(self, clock: RealTimeClock, period: float) -> None:
        self.now, self._sleep, self._margin, self._period = (
            clock.now,
            clock.sleep,
            clock.margin,
            period,
        )
        self.deadline = self._finished = 0.0
        self.replay_cost = 0.0  # seconds per replay, as last measured
        self.due = 0
        self._thread_due = 0  # an asynchronous agent's updates due so far

    def start(self) -> None:
        self.deadline = self.now() + self._period

    def learner_restarted(self) -> None:
        self._thread_due = 0  # a learner thread started again counts its updates from 0

    def learn(self, agent: Learner) -> Mapping[str, Any] | None:
        if getattr(agent, "asynchronous", False):
            # Its learner thread updates on its own: take what it did since the last step.
            progress = agent.learning_progress  # type: ignore[attr-defined]
            self.due += progress["due"] - self._thread_due
            self._thread_due = progress["due"]
            return agent.learn()
        due = agent.replays_due
        self.due += due
        if not due:
            return None
        begun = self.now()
        # Stop one replay early: a replay that has started runs to its end.
        room = self.deadline - self._margin - begun
        budget = room - self.replay_cost
        if budget <= 0:
            if room > 0:
                # A replay once measured slower than the period's room (the process
                # descheduled, a first update's allocations) would otherwise stop learning for
                # good, since only a replay measures the cost again: the estimate fades.
                self.replay_cost *= REPLAY_COST_FADE
            return None
        stats = agent.learn(max_replays=due, time_budget=budget)
        if stats["replays"]:
            self.replay_cost = (self.now() - begun) / stats["replays"]
        return stats

    def overran(self) -> bool:
        self._finished = self.now()
        return self._finished > self.deadline

    def next_period(self, overran: bool, ticked: bool) -> None:
        if ticked:
            # On time, receive() returned at the tick; late, the tick was at the deadline,
            # unless that too has passed: the agent's deadline then fell a period or more
            # behind the robot's ticks (one long update), and would stay behind for good,
            # starving the learning; the tick that came now starts the next period.
            now = self.now()
            self.deadline = self.deadline + self._period if overran else now + self._period
            if self.deadline <= now:
                self.deadline = now + self._period
        elif overran:
            # Start the next period now rather than catch up with a burst of short ones.
            self.deadline = self._finished + self._period
        else:
            self._sleep(self.deadline - self._finished)
            self.deadline += self._period


def pacing(clock: SimulatedClock | RealTimeClock, period: float) -> Pacing:
    """The pacing of ``clock`` for a loop of ``period`` seconds per control step (the real-time
    clock's period; the simulated clock does not wait)."""
    if isinstance(clock, RealTimeClock):
        return _Deadlines(clock, period)
    return _AsFastAsPossible(clock)
