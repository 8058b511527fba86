"""The runner: the one loop that steps an environment, feeds the agent and lets it learn.

Each control step: ``a_t = agent.act(s_t)``; the environment steps; ``agent.observe(...)``; then
the agent learns (Algorithm 2, step 4). The clock (:mod:`felis.clocks`) decides how much it
learns and when the next step starts: the :class:`~felis.clocks.SimulatedClock` as fast as the
machine goes, reproducible bit for bit, so that a run resumed from a :meth:`Runner.snapshot`
continues exactly as one never stopped; the :class:`~felis.clocks.RealTimeClock` one step per
control period of wall-clock time, as on a physical machine.

The environment is anything with Gymnasium's ``reset(seed=...)`` and ``step(action)``, or a
:class:`~felis.envs.Robot`, which splits the step into ``send(action)`` and ``receive()``
(:mod:`felis.envs.robot`); the agent is a :class:`DrivenAgent`. The runner keeps each trial's
accounts and hands each ended trial over as a :class:`~felis.trials.Trial`. Data flows one way:
environment -> runner -> agent.
"""

from __future__ import annotations

import math
import operator
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Generic, Protocol, TypeVar

import numpy as np

from felis.clocks import Learner, Pacing, RealTimeClock, RealTimeStats, SimulatedClock, pacing
from felis.diagnostics import NetworkProbe, ReplaySums
from felis.envs.adapter import action_scale
from felis.envs.robot import Robot, control_period
from felis.trials import LINK_COLUMNS, SPEED_KEYS, Trial, response_times

#: Seconds between the looks at whether a pause goes on.
PAUSE_POLL = 0.05

__all__ = ["DrivenAgent", "Runner", "run"]


class DrivenAgent(Learner, Protocol):
    """The agent a :class:`Runner` drives: ``act`` on each state, ``observe`` what followed, and
    the clock's calls of :class:`felis.clocks.Learner` (``replays_due``, ``learn``).

    A :class:`felis.Agent` is one. An agent with ``layer_norms``, ``mean_actions``, ``values``
    and ``settings`` (as :class:`felis.Agent` has) is also diagnosed every ``diagnose_every``
    trials (:class:`felis.diagnostics.NetworkProbe`); one without them is not.
    """

    def act(self, state: Any, /) -> np.ndarray:
        """The (exploring) action for ``state``, passed to the environment as it is."""
        ...

    def observe(self, reward: float, next_state: Any, terminal: bool, truncated: bool, /) -> None:
        """Completes the transition of the last ``act``: its reward, the next state and how the
        step ended (``terminal`` and ``truncated`` never both)."""
        ...


#: The type of the agent a :class:`Runner` drives (e.g. ``Runner[felis.Agent]``).
AgentT = TypeVar("AgentT", bound=DrivenAgent)


@dataclass
class _Learned:
    """A trial's learning so far: the sums behind its replay diagnostics."""

    replays: int = 0
    k_sum: float = 0.0  # of the K drawn
    terms: float = 0.0  # terms summed over the replays
    capped_terms: float = 0.0  # of those, terms whose density-ratio product was capped
    abs_d_sum: float = 0.0  # of |d| (or |z|) over the terms
    diagnosed: ReplaySums = field(default_factory=ReplaySums)  # diagnostics.csv's sums

    def add(self, stats: Mapping[str, Any]) -> int:
        """Adds a learn() call's diagnostics; returns its replays."""
        n = stats["replays"]
        if n:
            self.diagnosed.add(stats)
            terms = stats["mean_terms"] * n
            self.replays += n
            self.k_sum += stats["mean_k"] * n
            self.terms += terms
            self.capped_terms += stats["capped_share"] * terms
            self.abs_d_sum += stats["mean_abs_d"] * terms
        return n

    def as_list(self) -> list[float]:
        """The snapshot's form: the five sums in the order above."""
        return [self.replays, self.k_sum, self.terms, self.capped_terms, self.abs_d_sum]

    @classmethod
    def from_list(cls, values: Sequence[float]) -> _Learned:
        replays, k_sum, terms, capped_terms, abs_d_sum = values
        return cls(int(replays), float(k_sum), float(terms), float(capped_terms), float(abs_d_sum))


# --------------------------------------------------------------------------------------------
# The runner
# --------------------------------------------------------------------------------------------
class Runner(Generic[AgentT]):
    """Drives ``agent`` on ``env`` step by step, keeping each trial's accounts.

    The runner's whole state (step and trial counts, the current state, the trial in progress)
    is in :meth:`snapshot`; with the agent's bytes and the environment's own state that is a
    checkpoint. Call :meth:`run` as often as needed: each call continues where the last ended.

    Args:
        env: A Gymnasium environment, a :class:`~felis.envs.FunctionEnv`, a
            :class:`~felis.envs.Robot` or anything with ``reset(seed=...)`` and ``step(action)``.
        agent: A :class:`felis.Agent`, or any :class:`DrivenAgent` (``act``, ``observe``,
            ``learn``, ``replays_due``); :attr:`agent` keeps its type.
        clock: ``"simulated"``, ``"real-time"``, or a :class:`~felis.clocks.SimulatedClock` /
            :class:`~felis.clocks.RealTimeClock`.
        seed: Seed of the first ``env.reset``; later trials continue the environment's RNG.
        on_trial_end: Called with each :class:`Trial` as it ends; returning ``False`` stops the
            run after that step.
        start_wall_time: Wall-clock seconds already spent (a resumed run's).
        diagnose_every: Trials between diagnoses of the networks (:mod:`felis.diagnostics`;
            0: never). Each trial's :attr:`Trial.diagnostics` holds the replay diagnostics.
    """

    def __init__(
        self,
        env: Any,
        agent: AgentT,
        *,
        clock: str | SimulatedClock | RealTimeClock = "simulated",
        seed: int | None = 0,
        on_trial_end: Callable[[Trial], bool | None] | None = None,
        start_wall_time: float = 0.0,
        diagnose_every: int = 10,
    ) -> None:
        if isinstance(clock, str):
            if clock == "simulated":
                clock = SimulatedClock()
            elif clock == "real-time":
                clock = RealTimeClock()
            else:
                raise ValueError(f"clock must be 'simulated' or 'real-time', got {clock!r}")
        self.env = env
        self.agent = agent
        self.clock = clock
        self.seed = seed
        self.on_trial_end = on_trial_end
        self.dt = control_period(env)
        self.period = clock.period if isinstance(clock, RealTimeClock) and clock.period else self.dt
        self._pacing: Pacing = pacing(clock, self.period)
        base = getattr(env, "unwrapped", env)
        # Environments without get_state() are checkpointed between trials; a resume redoes
        # the last reset from the RNG state it drew from, kept here.
        self._base_env = None if hasattr(base, "get_state") else base
        self.reset_rng: Any = None
        self.stop_requested = False
        """Set (e.g. from a signal handler) to end :meth:`run` after the current step."""
        self.pause_requested: Callable[[], bool] | None = None
        """In the real-time clock, asked after each step: while it says so, the run holds."""
        self.on_pause: Callable[[bool], None] | None = None
        """Called with ``True`` as a pause starts and ``False`` as it ends."""
        self.steps = 0
        self.trials = 0
        self.wall_time = float(start_wall_time)
        self._is_robot = isinstance(env, Robot) and not hasattr(env, "step")
        self._obs: Any = None
        self._term_keys: tuple[str, ...] | None = None
        self._speed_key: str | None = None
        self._has_speed = False
        self._term_count = 0
        self._getter: Callable[[dict[str, Any]], tuple[float, ...]] | None = None
        self._probe = NetworkProbe(diagnose_every, action_scale(env))
        self._link_totals: dict[str, int] = {}  # a linked robot's counts at the last trial end
        self._reset_trial()

    # ------------------------------------------------------------------------------------
    @property
    def robot_time(self) -> float:
        """Seconds of robot time over the run."""
        return self.steps * self.dt

    @property
    def at_trial_start(self) -> bool:
        """Whether no step of the current trial has been taken."""
        return not self._rewards

    def _reset_trial(self) -> None:
        self._rewards: list[float] = []
        self._rows: list[tuple[float, ...]] = []  # per step: the reward terms, then the speed
        self._learned = _Learned()
        # the trial's states, kept only for a diagnosis of the networks at its end
        self._states: list[np.ndarray] | None = [] if self._probe.records(self.trials + 1) else None
        self._misses = 0
        self._due_from = self._pacing.due  # the pacing's count at the trial's start
        # real-time clock: per step, seconds from the state's arrival to its command leaving
        self._responses: list[float] = []

    def _start(self) -> None:
        obs, _ = self.env.reset(seed=self.seed)
        self._obs = obs

    def _reset(self) -> Any:
        base = self._base_env
        if base is not None and getattr(base, "np_random", None) is not None:
            self.reset_rng = base.np_random.bit_generator.state
        obs, _ = self.env.reset()
        return obs

    def _keys_from(self, info: dict[str, Any]) -> None:
        terms = tuple(k for k in info if k.startswith("reward_"))
        speed = next((k for k in SPEED_KEYS if k in info), None)
        self._set_keys(terms, speed)

    def _set_keys(self, terms: tuple[str, ...], speed: str | None) -> None:
        self._term_keys, self._speed_key = terms, speed
        keys = (*terms, speed) if speed else terms
        if not keys:
            self._getter = lambda info: ()
        elif len(keys) == 1:
            key = keys[0]
            self._getter = lambda info: (info[key],)
        else:
            self._getter = operator.itemgetter(*keys)
        self._has_speed = speed is not None
        self._term_count = len(terms)

    def _end_trial(
        self, started: float, now: Callable[[], float], next_obs: Any, terminal: bool
    ) -> bool:
        rewards, n = self._rewards, len(self._rewards)
        columns = list(zip(*self._rows, strict=True)) if self._rows else []
        keys = self._term_keys or ()
        terms = {k: sum(c) / n for k, c in zip(keys, columns[: self._term_count], strict=True)}
        speed = sum(columns[-1]) / n if self._has_speed and columns else math.nan
        learned = self._learned
        replays, terms_sum = learned.replays, learned.terms
        self.trials += 1
        diagnostics = learned.diagnosed.means()
        if self._states is not None:
            diagnostics.update(
                self._probe.diagnose(
                    self.agent,
                    self.trials,
                    np.array(self._states, dtype=np.float64),
                    rewards,
                    np.asarray(next_obs, dtype=np.float64),
                    terminal,
                )
            )
        trial = Trial(
            trial=self.trials,
            robot_time=self.steps * self.dt,
            steps=n,
            mean_reward=sum(rewards) / n,
            mean_speed=speed,
            replays=replays,
            mean_k=learned.k_sum / replays if replays else 0.0,
            capped_share=learned.capped_terms / terms_sum if terms_sum else 0.0,
            mean_abs_d=learned.abs_d_sum / terms_sum if terms_sum else 0.0,
            wall_time=self.wall_time + (now() - started),
            deadline_misses=self._misses,
            terms=terms,
            replays_due=self._pacing.due - self._due_from,
            diagnostics=diagnostics,
            timing={**response_times(self._responses), **self._link_counts()},
        )
        self._reset_trial()
        if self.on_trial_end is not None and self.on_trial_end(trial) is False:
            self.stop_requested = True
        return True

    def _link_counts(self) -> dict[str, int]:
        # A robot across a link counts what the link did; each trial books its share.
        accounts = getattr(self.env, "accounts", None)
        if not callable(accounts):
            return {}
        now = accounts()
        totals = {col: sum(int(now[k]) for k in keys) for col, keys in LINK_COLUMNS.items()}
        before, self._link_totals = self._link_totals, totals
        return {col: totals[col] - before.get(col, 0) for col in totals}

    # ------------------------------------------------------------------------------------
    def run(self, steps: int, *, to_trial_end: bool = False) -> RealTimeStats:
        """Takes up to ``steps`` control steps (more if ``to_trial_end`` and a trial is in
        progress: then it stops at the first trial end after them).

        Stops early after a step when :attr:`stop_requested` is set (by a callback or a
        signal handler). Returns what the clock measured over the call.
        """
        if steps < 0:
            raise ValueError(f"steps must be >= 0, got {steps}")
        if self._obs is None:
            self._start()
        # The hot loop: locals for the agent's and environment's methods, no dict built; the
        # clock's pacing decides how much the agent learns and when the next step starts.
        pacing, env, agent = self._pacing, self.env, self.agent
        act, observe = agent.act, agent.observe
        learn, overran, next_period, now = (
            pacing.learn,
            pacing.overran,
            pacing.next_period,
            pacing.now,
        )
        # A robot in real time moves through the period while the agent learns, and its
        # receive() waits for the machine's next tick; otherwise a step is one call.
        moving = self._is_robot and pacing.learns_while_moving
        step = self._step_function()
        start_steps = self.steps
        total_replays = total_misses = 0
        due_from = pacing.due
        obs = self._obs
        started = now()
        pacing.start()
        # In the real-time clock the runner times its own response: from a state's arrival
        # (the step or receive that brought it) to its command leaving (send or step).
        timed = isinstance(self.clock, RealTimeClock)
        responses = self._responses
        arrived = started
        remaining = steps
        while remaining > 0 or (to_trial_end and self._rewards):
            remaining -= 1
            action = act(obs)
            if timed:
                responses.append(now() - arrived)
            if moving:
                env.send(action)
            else:
                next_obs, reward, terminal, truncated, info = step(action)
                # Gymnasium may say both at a time limit; the agent takes one end: terminal.
                observe(reward, next_obs, bool(terminal), bool(truncated and not terminal))
            stats = learn(agent)
            late = overran()
            if moving:
                next_obs, reward, terminal, truncated, info = env.receive()
                if timed:
                    arrived = now()
                observe(reward, next_obs, bool(terminal), bool(truncated and not terminal))
            next_period(late, moving)
            if timed and not moving:  # a stepped environment's state is there as its period starts
                arrived = now()
            if stats is not None:
                total_replays += self._learned.add(stats)
            if late:
                total_misses += 1
                self._misses += 1
            obs = self._book_step(
                obs, reward, info, bool(terminal), bool(truncated), next_obs, started, now
            )
            if timed and (terminal or truncated):
                responses = self._responses  # a new trial's list; its state arrived at reset
                arrived = now()
            if timed and self.pause_requested is not None and self.pause_requested():
                obs, held = self._hold(obs, started, now)
                started += held  # a pause is no time of the run's
                responses, arrived = self._responses, now()
            if self.stop_requested:
                break
        self._obs = obs
        wall = now() - started
        self.wall_time += wall
        done = self.steps - start_steps
        due = pacing.due - due_from
        return RealTimeStats(done, total_replays, total_misses, done * self.dt, wall, due)

    def _hold(self, obs: Any, started: float, now: Callable[[], float]) -> tuple[Any, float]:
        """A pause: the trial in progress ends here (cut, as truncated), the next one starts
        (a robot then holds its safe command at that trial's first state, its watchdog
        waiting), and nothing acts, learns or counts robot time until :attr:`pause_requested`
        says no more (or :attr:`stop_requested` is set). Returns the state to act on and the
        seconds held."""
        held_from = now()
        if self._rewards:
            self._end_trial(started, now, obs, terminal=False)
            obs = self._reset()
        agent = self.agent
        learner_thread = bool(getattr(agent, "asynchronous", False))
        if learner_thread:
            agent.stop_learning()  # type: ignore[attr-defined]
        if self.on_pause is not None:
            self.on_pause(True)
        pause = self.pause_requested
        while pause is not None and pause() and not self.stop_requested:
            time.sleep(PAUSE_POLL)
        if learner_thread:
            agent.start_learning()  # type: ignore[attr-defined]
            self._pacing.learner_restarted()
        if self.on_pause is not None:
            self.on_pause(False)
        self._pacing.start()  # the deadlines go on from now, none missed while held
        return obs, now() - held_from

    def _step_function(self) -> Callable[[np.ndarray], tuple[Any, float, bool, bool, dict]]:
        """One step of the environment as one call (a robot's send then receive)."""
        env = self.env
        if not self._is_robot:
            return env.step

        def send_and_receive(action: np.ndarray) -> tuple[Any, float, bool, bool, dict]:
            env.send(action)
            return env.receive()

        return send_and_receive

    def _book_step(
        self,
        obs: Any,
        reward: float,
        info: dict[str, Any],
        terminal: bool,
        truncated: bool,
        next_obs: Any,
        started: float,
        now: Callable[[], float],
    ) -> Any:
        """Books a step into the trial in progress, and at a trial's end closes the trial and
        resets the environment. Returns the observation the next step acts on."""
        if self._getter is None:
            self._keys_from(info)
        self._rewards.append(reward)
        self._rows.append(self._getter(info))  # type: ignore[misc]
        if self._states is not None:
            self._states.append(np.array(obs, dtype=np.float64))
        self.steps += 1
        if terminal or truncated:
            self._end_trial(started, now, next_obs, terminal)
            return self._reset()
        return next_obs

    # ------------------------------------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """The runner's state between steps (plain numbers, lists and one array)."""
        if self._obs is None:
            self._start()
        return {
            "steps": self.steps,
            "trials": self.trials,
            "wall_time": self.wall_time,
            "obs": np.array(self._obs, dtype=np.float64),
            "obs_dtype": str(np.asarray(self._obs).dtype),
            "rewards": [float(r) for r in self._rewards],
            "rows": [[float(x) for x in row] for row in self._rows],
            "learned": self._learned.as_list(),
            "learned_diagnostics": list(self._learned.diagnosed.sums),
            "states": None if self._states is None else np.array(self._states, dtype=np.float64),
            "probe": self._probe.snapshot(),
            "misses": self._misses,
            "responses": list(self._responses),
            "replays_due": self._pacing.due - self._due_from,
            "term_keys": None if self._term_keys is None else list(self._term_keys),
            "speed_key": self._speed_key,
            "replay_cost": self._pacing.replay_cost,
        }

    def restore(self, snapshot: dict[str, Any]) -> None:
        """Continue from a :meth:`snapshot`; the environment must be restored alongside."""
        self.steps = int(snapshot["steps"])
        self.trials = int(snapshot["trials"])
        self.wall_time = float(snapshot["wall_time"])
        self._obs = np.asarray(snapshot["obs"]).astype(snapshot.get("obs_dtype", "float64"))
        self._rewards = [float(r) for r in snapshot["rewards"]]
        self._rows = [tuple(row) for row in snapshot["rows"]]
        self._learned = _Learned.from_list(snapshot["learned"])
        # What a checkpoint of felis before the diagnostics lacks starts afresh.
        if "learned_diagnostics" in snapshot:
            self._learned.diagnosed = ReplaySums(snapshot["learned_diagnostics"])
        self._probe.restore(snapshot.get("probe"))
        states = snapshot.get("states")
        self._states = None if states is None else list(np.asarray(states, dtype=np.float64))
        self._misses = int(snapshot["misses"])
        self._responses = [float(x) for x in snapshot.get("responses", [])]
        self._due_from = self._pacing.due - int(snapshot.get("replays_due", 0))
        self._pacing.replay_cost = float(snapshot.get("replay_cost", 0.0))
        keys = snapshot["term_keys"]
        if keys is None:
            self._term_keys, self._speed_key, self._getter = None, None, None
        else:
            self._set_keys(tuple(keys), snapshot["speed_key"])


def run(
    env: Any,
    agent: DrivenAgent,
    *,
    robot_seconds: float,
    seed: int = 0,
    on_trial_end: Callable[[Trial], None] | None = None,
) -> list[Trial]:
    """Trains ``agent`` on ``env`` for ``robot_seconds`` of robot time in the simulated clock.

    A shortcut for :class:`Runner` that returns the trials ended.
    """
    trials: list[Trial] = []

    def record(trial: Trial) -> None:
        trials.append(trial)
        if on_trial_end is not None:
            on_trial_end(trial)

    runner = Runner(env, agent, seed=seed, on_trial_end=record)
    runner.run(int(round(robot_seconds / runner.dt)))
    return trials
