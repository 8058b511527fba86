"""The robot side of the link: a driver for the machine, its tick loop and its watchdog.

The user implements a :class:`Driver` for their hardware (read the sensors, write the motors'
command, a safe command, reset); :class:`RobotServer` runs the robot's own loop around it, one
tick per control period of the driver's clock, and talks to one agent over
:mod:`felis.robot.protocol`.

A command is written to the motors as it arrives: the newest one wins, also when it answers
an older tick than the last sent (a late command, counted ``late_commands``): on a slow link
the machine runs on the agent's newest decision, never on none. Each tick of a trial:

1. if no command arrived since the last tick, the machine goes on with the previous one and
   the tick counts ``stale``; after ``watchdog_periods`` such ticks in a row it gets the
   driver's safe command, and a watchdog trip is counted (once per silence);
2. the driver reads the state and what the step earned, and the tick leaves for the agent.

Between trials the machine holds its safe command and the watchdog waits: a trial starts when
the agent asks (a RESET message), and its first tick waits for the command that answers it;
the tick that ends a trial (terminal or truncated) is the last until the agent asks for the
next one. Those two ticks are sent again every :data:`RESEND_PERIODS` periods while the robot
waits, so a lost one delays the agent, never loses it a trial's start or end. Whatever the
agent does between trials (its diagnoses, its checkpoints) then takes no robot time and trips
nothing. Bad messages are dropped and counted (``rejected``), never written.
:class:`GymDriver` serves any Gymnasium task at wall-clock rate (``felis serve ENV_ID``), and
:class:`Impairment` adds latency, jitter and loss to the messages, to test a link that is worse
than this machine's loopback.
"""

from __future__ import annotations

import heapq
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces

from felis.envs import control_period, make
from felis.robot.protocol import (
    VERSION,
    Command,
    Hello,
    ProtocolError,
    Refuse,
    Reset,
    SequenceError,
    Tick,
    Welcome,
    check_sequence,
    decode,
    encode,
)
from felis.robot.transport import RobotLinkError, check_bind, curve_server, require_zmq

__all__ = [
    "DEFAULT_WATCHDOG_PERIODS",
    "RESEND_PERIODS",
    "Driver",
    "GymDriver",
    "Impairment",
    "RobotServer",
]

#: Ticks without a command after which the robot side writes the driver's safe command.
DEFAULT_WATCHDOG_PERIODS = 3
#: Periods between the sendings of a tick the robot waits on (a trial's first and last).
RESEND_PERIODS = 5


@runtime_checkable
class Driver(Protocol):
    """What the robot side needs of a machine. Implement it for your hardware.

    ``observation_space`` and ``action_space`` are :class:`gymnasium.spaces.Box` (their bounds
    go to the agent at the handshake), ``control_period`` is the seconds between ticks, and
    ``now()`` the robot's clock in seconds (monotonic), which paces the ticks.
    """

    @property
    def observation_space(self) -> spaces.Box[Any]: ...
    @property
    def action_space(self) -> spaces.Box[Any]: ...
    @property
    def control_period(self) -> float: ...

    def now(self) -> float:
        """The robot's clock, in seconds."""
        ...

    def reset(self) -> np.ndarray:
        """Brings the machine to a trial's start; its first state."""
        ...

    def read(self) -> tuple[np.ndarray, float, bool, bool]:
        """The sensors now: state, the reward since the last read, terminal, truncated."""
        ...

    def write(self, action: np.ndarray) -> None:
        """Sends ``action`` to the motors; returns at once."""
        ...

    def safe_command(self) -> np.ndarray:
        """What the motors get when the agent is gone (the watchdog's command)."""
        ...


class GymDriver:
    """A Gymnasium task as a :class:`Driver`: one control step of the simulation per tick.

    ``write`` keeps the action, ``read`` steps the environment with it; the tick loop sleeps
    to each period, so the simulation runs at wall-clock rate, as a machine would.

    Args:
        env: A Gymnasium environment with Box spaces, or an id for :func:`felis.envs.make`
            (e.g. ``"felis/HalfCheetah-v0"``, ``"Pendulum-v1"``).
        seed: Seed of the first reset; later trials continue the environment's generator.
        **make_kwargs: Passed to :func:`felis.envs.make` with an id (e.g.
            ``max_episode_steps``).
    """

    def __init__(self, env: Any, *, seed: int | None = 0, **make_kwargs: Any) -> None:
        self.env = make(env, **make_kwargs) if isinstance(env, str) else env
        self.name = env if isinstance(env, str) else str(getattr(env, "spec", None) or env)
        observation_space, action_space = self.env.observation_space, self.env.action_space
        if not (isinstance(observation_space, spaces.Box) and isinstance(action_space, spaces.Box)):
            raise TypeError(f"{self.name}: a driver's spaces must both be Box")
        self.observation_space: spaces.Box[Any] = observation_space
        self.action_space: spaces.Box[Any] = action_space
        self.control_period = control_period(self.env)
        self._seed = seed
        self._action = self.safe_command()

    def now(self) -> float:
        return time.monotonic()

    def reset(self) -> np.ndarray:
        state, _ = self.env.reset(seed=self._seed)
        self._seed = None  # later trials continue the generator
        return np.asarray(state, dtype=np.float64)

    def read(self) -> tuple[np.ndarray, float, bool, bool]:
        state, reward, terminal, truncated, _ = self.env.step(self._action)
        return np.asarray(state, dtype=np.float64), float(reward), bool(terminal), bool(truncated)

    def write(self, action: np.ndarray) -> None:
        self._action = np.asarray(action, dtype=self.action_space.dtype)

    def safe_command(self) -> np.ndarray:
        """The middle of the action space (no torque for a symmetric one)."""
        box = self.action_space
        return ((box.low.astype(np.float64) + box.high) / 2).astype(box.dtype)


@dataclass(frozen=True)
class Impairment:
    """What the robot side does to its link's ticks and commands, to test a worse network.

    Each tick the robot sends and each command it receives is dropped with probability
    ``loss``, else delayed by ``latency_ms`` plus a uniform draw from [0, ``jitter_ms``]
    milliseconds (so jitter may reorder them). The handshake and resets are untouched.
    """

    latency_ms: float = 0.0
    jitter_ms: float = 0.0
    loss: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("latency_ms", "jitter_ms"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 <= value <= 10_000):
                raise ValueError(f"{name} must be from 0 to 10000 milliseconds, got {value!r}")
        if not 0 <= self.loss < 1:
            raise ValueError(f"loss must be a probability from 0 up to 1, got {self.loss!r}")

    @property
    def active(self) -> bool:
        return bool(self.latency_ms or self.jitter_ms or self.loss)


@dataclass
class _Accounts:
    """The robot side's counts since it started (``stale``, ``trips`` and ``rejected`` go to
    the agent in every tick)."""

    ticks: int = 0
    sessions: int = 0
    trials: int = 0
    stale: int = 0  # ticks that ran on the previous command: none had come since
    trips: int = 0  # watchdog trips: silences of watchdog_periods ticks
    safe_ticks: int = 0  # ticks that wrote the safe command
    resent: int = 0  # sendings again of a tick the robot waited on (a trial's first or last)
    rejected: int = 0  # messages dropped as bad (protocol errors, strangers, repeats)
    refused: int = 0  # hellos refused (another version, other dimensions)
    late_commands: int = 0  # commands that answered an older tick than the last sent
    lost_ticks: int = 0  # ticks the impairment dropped
    lost_commands: int = 0  # commands the impairment dropped
    overruns: int = 0  # ticks that started a period or more late
    driver_faults: int = 0  # states the driver read that no tick can carry (NaN, huge)


# Where the robot's trial stands: between trials, at a trial's first tick (waiting for its
# command), or running on the robot's clock.
_IDLE, _STARTING, _RUNNING = "idle", "starting", "running"


class RobotServer:
    """Serves a :class:`Driver` to one agent at a time over the link.

    Args:
        driver: The machine.
        address: Where to listen: ``tcp://127.0.0.1:PORT`` (``PORT`` may be ``*``: any free
            one, then :attr:`address` tells it). An address reachable from other machines
            needs ``key``.
        key: A CURVE secret key file (``zmq.auth.create_certificates``): the link is encrypted
            and only agents whose public keys are in ``clients`` may connect.
        clients: The folder of the agents' public ``*.key`` files (default: ``key``'s folder).
        impairment: Latency, jitter and loss added on this side (default: none).
        watchdog_periods: Ticks without a command before the safe command is written.

    Raises:
        RobotLinkError: a non-loopback ``address`` without ``key``, a bad key, or pyzmq missing.
    """

    def __init__(
        self,
        driver: Driver,
        address: str = "tcp://127.0.0.1:*",
        *,
        key: Path | None = None,
        clients: Path | None = None,
        impairment: Impairment | None = None,
        watchdog_periods: int = DEFAULT_WATCHDOG_PERIODS,
    ) -> None:
        check_bind(address, key)
        if watchdog_periods < 1:
            raise ValueError(f"watchdog_periods must be >= 1, got {watchdog_periods}")
        zmq = require_zmq()
        self._zmq = zmq
        self.driver = driver
        self.period = float(driver.control_period)
        self.watchdog_periods = int(watchdog_periods)
        self.impairment = impairment or Impairment()
        self._rng = np.random.default_rng(self.impairment.seed)
        self.accounts = _Accounts()
        self._act_dim = int(np.prod(driver.action_space.shape))
        self._obs_dim = int(np.prod(driver.observation_space.shape))
        self._welcome = encode(
            Welcome(
                self.period,
                self.watchdog_periods,
                driver.observation_space.low.astype(np.float64).reshape(-1),
                driver.observation_space.high.astype(np.float64).reshape(-1),
                driver.action_space.low.astype(np.float64).reshape(-1),
                driver.action_space.high.astype(np.float64).reshape(-1),
                name=str(getattr(driver, "name", type(driver).__name__)),
            )
        )
        self._context = zmq.Context()
        self._socket = self._context.socket(zmq.ROUTER)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.SNDHWM, 64)  # a stalled agent's ticks are dropped, not kept
        self._auth = None
        try:
            if key is not None:
                self._auth = curve_server(self._context, self._socket, key, clients)
            self._socket.bind(address)
        except zmq.ZMQError as err:
            self.close()
            raise RobotLinkError(f"cannot listen on {address}: {err}") from None
        self.address: str = self._socket.getsockopt(zmq.LAST_ENDPOINT).decode()
        self.stop_requested = threading.Event()
        """Set (from another thread or a signal handler) to end :meth:`serve`."""
        # The session: the agent's identity, and where its trial stands.
        self._peer: bytes | None = None
        self._phase = _IDLE
        self._reset_due = False
        self._seq = 0  # the next tick's
        self._first_seq = 0  # the trial's first tick's: commands before it are the last trial's
        self._answered: int | None = None  # the last tick a command answered
        self._fresh = False  # a command arrived since the last tick
        self._round_trip = 0.0  # of the command that answered the last tick, if in time
        self._sent_at = 0.0  # when the last tick left
        self._waiting: bytes | None = None  # the tick the robot waits on, to send again
        self._not_before = -math.inf  # no trial starts before (after a driver's fault)
        self._command = np.asarray(driver.safe_command(), dtype=np.float64)
        self._missed = 0
        self._tripped = False
        self._delayed: list[tuple[float, int, str, bytes, Any]] = []  # a heap by release time
        self._order = 0

    # ------------------------------------------------------------------------------------
    def serve(
        self,
        *,
        seconds: float | None = None,
        on_tick: Callable[[Tick], None] | None = None,
    ) -> dict[str, int]:
        """Runs the robot's loop until :attr:`stop_requested` is set or ``seconds`` have
        passed; the driver then gets its safe command. Returns the accounts."""
        zmq, socket, now = self._zmq, self._socket, self.driver.now
        poller = zmq.Poller()
        poller.register(socket, zmq.POLLIN)
        end = math.inf if seconds is None else now() + seconds
        next_tick = resend_at = math.inf
        try:
            while not self.stop_requested.is_set():
                t = now()
                if t >= end:
                    break
                due = next_tick if self._phase == _RUNNING else resend_at
                if self._phase != _RUNNING and self._waiting is None:
                    due = math.inf  # nothing to tick or send again: wait for a message
                if self._reset_due:
                    due = self._not_before
                wake = min(end, due, t + 0.1, self._delayed[0][0] if self._delayed else end)
                if wake > t:
                    # ZeroMQ polls in whole milliseconds: the rest of a wait is slept.
                    if poller.poll(int((wake - t) * 1000)) == [] and (left := wake - now()) > 0:
                        time.sleep(left)
                phase = self._phase
                self._drain()
                self._release(now())
                if self._reset_due and now() >= self._not_before:
                    tick = self._start_trial()
                    resend_at = now() + RESEND_PERIODS * self.period
                elif self._phase == _RUNNING and phase != _RUNNING:
                    next_tick = now() + self.period  # the first command came: the trial runs
                    continue
                elif self._phase == _RUNNING and now() >= next_tick:
                    tick = self._tick()
                    next_tick += self.period
                    if now() > next_tick:  # a whole period late: start afresh, not in a burst
                        self.accounts.overruns += 1
                        next_tick = now() + self.period
                    resend_at = now() + RESEND_PERIODS * self.period
                elif self._waiting is not None and now() >= resend_at:
                    self._post(self._waiting)  # a trial's first or last tick, once more
                    self.accounts.resent += 1
                    resend_at = now() + RESEND_PERIODS * self.period
                    continue
                else:
                    continue
                if on_tick is not None and tick is not None:
                    on_tick(tick)
        finally:
            self.driver.write(self.driver.safe_command())
        return self.summary()

    def summary(self) -> dict[str, int]:
        """The robot side's counts so far."""
        return dict(vars(self.accounts))

    def close(self) -> None:
        """Closes the socket (and the authenticator's thread)."""
        if self._auth is not None:
            self._auth.stop()
            self._auth = None
        self._socket.close(linger=0)
        self._context.term()

    def __enter__(self) -> RobotServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------------------------
    def _drain(self) -> None:
        """Takes every message waiting in the socket."""
        zmq, socket = self._zmq, self._socket
        while True:
            try:
                frames = socket.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                return
            if len(frames) != 2:  # a DEALER sends one frame; the ROUTER adds its identity
                self.accounts.rejected += 1
                continue
            peer, data = frames
            try:
                message = decode(data, act_dim=self._act_dim)
            except ProtocolError:
                self.accounts.rejected += 1
                continue
            if isinstance(message, Command) and self.impairment.active:
                self._impair("in", peer, message)
            else:
                self._handle(peer, message)

    def _handle(self, peer: bytes, message: Any) -> None:
        accounts = self.accounts
        if isinstance(message, Hello):
            self._hello(peer, message)
        elif peer != self._peer:  # not the agent of the session (a stale or a stranger)
            accounts.rejected += 1
        elif isinstance(message, Reset):
            # at a trial's first tick already: the same trial (the first tick goes again)
            self._reset_due = self._phase != _STARTING
        elif isinstance(message, Command):
            self._take(message)
        else:  # a robot's message sent to the robot
            accounts.rejected += 1

    def _hello(self, peer: bytes, hello: Hello) -> None:
        reason = None
        if hello.version != VERSION:
            reason = (
                f"the robot side speaks version {VERSION} of felis' robot link protocol, the "
                f"agent version {hello.version}: run the same felis release on both sides"
            )
        elif hello.obs_dim not in (0, self._obs_dim) or hello.act_dim not in (0, self._act_dim):
            reason = (
                f"the robot has {self._obs_dim} state values and {self._act_dim} actions; the "
                f"agent expects {hello.obs_dim} and {hello.act_dim}"
            )
        if reason is not None:
            self.accounts.refused += 1
            self._send(peer, encode(Refuse(reason)))
            return
        # A new agent takes over: the motors hold the safe command until it asks for a trial.
        self.accounts.sessions += 1
        self._peer, self._phase, self._reset_due = peer, _IDLE, False
        self._answered, self._fresh, self._waiting = None, False, None
        self._hold_safe()
        self._send(peer, self._welcome)

    def _hold_safe(self) -> None:
        self._command = np.asarray(self.driver.safe_command(), dtype=np.float64)
        self.driver.write(self._command)

    def _take(self, command: Command) -> None:
        """Writes a command of this trial that is newer than the last one taken; counts it
        late if it answers an older tick than the last sent, and drops any other."""
        if self._answered is not None and command.seq < self._answered:
            self.accounts.late_commands += 1  # overtaken by a newer one (jitter reorders)
            return
        try:
            check_sequence(self._answered, command.seq)
            if command.seq >= self._seq:
                raise SequenceError(f"command {command.seq} answers a tick not sent")
        except SequenceError:
            self.accounts.rejected += 1
            return
        self._answered = command.seq
        if self._phase == _IDLE or command.seq < self._first_seq:
            self.accounts.late_commands += 1  # for a trial that has ended
            return
        if self._phase == _STARTING:  # the first tick's answer: the trial runs (its wait was
            self._phase, self._waiting = _RUNNING, None  # the agent's, between trials)
        elif command.seq < self._seq - 1:
            self.accounts.late_commands += 1
        else:
            self._round_trip = max(0.0, self.driver.now() - self._sent_at)
        self._command, self._fresh = command.action, True
        self.driver.write(self._command)

    def _start_trial(self) -> Tick | None:
        """Brings the machine to a trial's start and sends its first tick, which then waits
        for its command."""
        self._reset_due = False
        state = self.driver.reset()
        self._hold_safe()
        self._missed, self._tripped, self._fresh = 0, False, False
        self.accounts.trials += 1
        self._first_seq = self._seq
        self._phase = _STARTING
        return self._send_tick(self.driver.now(), state, 0.0, False, False, first=True)

    def _tick(self) -> Tick | None:
        driver, accounts = self.driver, self.accounts
        tick_time = driver.now()
        if self._fresh:
            self._missed, self._tripped = 0, False
        else:
            self._missed += 1
            if self._missed >= self.watchdog_periods:
                if not self._tripped:
                    accounts.trips += 1
                    self._tripped = True
                self._hold_safe()
                accounts.safe_ticks += 1
            else:
                accounts.stale += 1
        self._fresh = False
        state, reward, terminal, truncated = driver.read()
        truncated = truncated and not terminal
        if terminal or truncated:  # the trial's last tick: the machine holds still
            self._phase = _IDLE
            self._hold_safe()
        return self._send_tick(tick_time, state, reward, terminal, truncated, first=False)

    def _send_tick(
        self,
        tick_time: float,
        state: np.ndarray,
        reward: float,
        terminal: bool,
        truncated: bool,
        *,
        first: bool,
    ) -> Tick | None:
        accounts = self.accounts
        tick = Tick(
            self._seq,
            tick_time,
            self.driver.now(),
            np.asarray(state, dtype=np.float64),
            0.0 if first else self._round_trip,
            float(reward),
            bool(terminal),
            bool(truncated),
            first,
            accounts.stale,
            accounts.trips,
            accounts.rejected,
        )
        self._seq += 1
        self._round_trip = 0.0  # told once; the next tick's is its own command's
        accounts.ticks += 1
        try:
            data = encode(tick)
        except ProtocolError:
            # The driver read what no tick can carry (NaN, a value beyond the limit): the
            # agent sees a lost tick, and the machine starts a trial afresh.
            accounts.driver_faults += 1
            self._phase, self._waiting, self._reset_due = _IDLE, None, True
            self._not_before = self.driver.now() + self.period  # tried again a period on
            return None
        self._sent_at = self.driver.now()
        self._waiting = data if (first or terminal or truncated) else None
        self._post(data)
        return tick

    def _post(self, data: bytes) -> None:
        """Sends a tick's bytes to the agent of the session, through the impairment."""
        if self._peer is not None:
            if self.impairment.active:
                self._impair("out", self._peer, data)
            else:
                self._send(self._peer, data)

    # ------------------------------------------------------------------------------------
    def _impair(self, way: str, peer: bytes, item: Any) -> None:
        """Drops or delays ``item``: a tick's bytes going out, or a command come in."""
        impairment = self.impairment
        if self._rng.random() < impairment.loss:
            if way == "out":
                self.accounts.lost_ticks += 1
            else:
                self.accounts.lost_commands += 1
            return
        delay = impairment.latency_ms + impairment.jitter_ms * self._rng.random()
        self._order += 1
        release = self.driver.now() + delay / 1000
        heapq.heappush(self._delayed, (release, self._order, way, peer, item))

    def _release(self, t: float) -> None:
        """Delivers the delayed messages whose time has come."""
        while self._delayed and self._delayed[0][0] <= t:
            _, _, way, peer, item = heapq.heappop(self._delayed)
            if way == "out":
                self._send(peer, item)
            else:
                self._handle(peer, item)

    def _send(self, peer: bytes, data: bytes) -> None:
        try:
            self._socket.send_multipart([peer, data], self._zmq.NOBLOCK)
        except self._zmq.Again:  # the agent's queue is full: it is not reading
            pass
