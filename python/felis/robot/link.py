"""The agent side of the link: a robot served elsewhere, as the runner's :class:`~felis.Robot`.

:class:`RemoteRobot` connects to a :class:`~felis.robot.server.RobotServer` (``felis serve``),
shakes hands (protocol version, dimensions, spaces, control period) and then implements
``reset``, ``send`` and ``receive`` over the link, so that the runner drives it in the real-time
clock as it drives a machine on this computer::

    robot = RemoteRobot("tcp://127.0.0.1:5755")
    agent = felis.Agent("replaying-bac", robot.obs_dim, robot.act_dim)
    felis.Runner(robot, agent, clock="real-time").run(steps=1000)
    print(robot.accounts())

The robot's clock paces the loop: ``receive()`` returns when the next tick arrives. What the
link did is kept per tick and told by :meth:`RemoteRobot.accounts`: the time from a state's
arrival to its command leaving, the ticks the robot side ran on a stale command (late), the ticks
lost on the way (gaps in their sequence numbers), the watchdog's trips and the bad messages
dropped on either side.
"""

from __future__ import annotations

import math
import statistics
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from felis.robot.protocol import (
    Command,
    Hello,
    ProtocolError,
    Refuse,
    Reset,
    Tick,
    VersionMismatch,
    Welcome,
    check_sequence,
    decode,
    encode,
)
from felis.robot.transport import RobotLinkError, curve_client, require_zmq

__all__ = ["RemoteRobot"]

#: Reaction times kept for the accounts' quantiles (the most recent; counts cover all).
KEPT_TIMES = 100_000


class RemoteRobot:
    """A robot served over the link, as a :class:`felis.Robot` (``reset``, ``send``,
    ``receive``, ``control_period``, ``observation_space``, ``action_space``).

    Args:
        address: The robot side's endpoint, e.g. ``"tcp://127.0.0.1:5755"``.
        server_key: The robot side's public CURVE key file, where it listens with one.
        key: This agent's secret CURVE key file (its public key must be in the robot side's
            folder of agents' keys); needed with ``server_key``.
        timeout: Seconds to wait for the handshake, and for a tick, before the robot is taken
            to be gone (:class:`~felis.robot.transport.RobotLinkError`).
        reconnect: Seconds to keep trying a new link to the same address after such a
            silence (0: none): the trial in progress ends (truncated) and the run goes on with
            the robot's next trial, every transition before the silence kept; the accounts
            count the ``reconnects`` and keep the counts of the links before.
        obs_dim: The state size the agent expects; the robot refuses another one (0: any).
        act_dim: The action size the agent expects, likewise (0: any).
        now: The agent's clock (seconds, monotonic), for the timestamps and the accounts.

    Raises:
        RobotLinkError: no answer within ``timeout``, a refused handshake, or a bad key.
        VersionMismatch: the robot side speaks another version of the protocol.
    """

    def __init__(
        self,
        address: str,
        *,
        server_key: Path | None = None,
        key: Path | None = None,
        timeout: float = 5.0,
        reconnect: float = 0.0,
        obs_dim: int = 0,
        act_dim: int = 0,
        now: Callable[[], float] = time.monotonic,
    ) -> None:
        zmq = require_zmq()
        if (server_key is None) != (key is None):
            raise RobotLinkError("a CURVE link needs both server_key and key (or neither)")
        if not (math.isfinite(reconnect) and reconnect >= 0):
            raise ValueError(f"reconnect must be seconds >= 0, got {reconnect!r}")
        self._zmq, self.address, self.timeout, self._now = zmq, address, float(timeout), now
        self.reconnect = float(reconnect)
        self._keys = (server_key, key)
        self._context = zmq.Context()
        self._socket = self._connect()
        # The counts, and the robot side's at this link's first tick (they are its totals).
        self._reactions: deque[float] = deque(maxlen=KEPT_TIMES)
        self._round_trips: deque[float] = deque(maxlen=KEPT_TIMES)
        self._commands = self._ticks = self._lost = self._dropped = 0
        self._skipped = self._resent = 0
        self._answered: int | None = None  # the last tick a command was sent for, and its bytes
        self._answer = b""
        self._robot_first: tuple[int, int, int] | None = None
        self._robot_last = (0, 0, 0)
        self._robot_before = (0, 0, 0)  # the robot side's counts over the links before this
        self._reconnects = 0
        self._last: Tick | None = None  # the last tick taken, which the next command answers
        self._arrived = 0.0  # when it arrived
        self._pending: Tick | None = None  # a trial's first tick, received before reset()
        try:
            welcome = self._handshake(Hello(obs_dim, act_dim))
        except BaseException:
            self.close()
            raise
        self.welcome = welcome
        self.name = welcome.name
        self.control_period = welcome.control_period
        self.obs_dim, self.act_dim = welcome.obs_dim, welcome.act_dim
        self.observation_space = spaces.Box(welcome.obs_low, welcome.obs_high, dtype=np.float64)
        self.action_space = spaces.Box(welcome.act_low, welcome.act_high, dtype=np.float64)

    def _connect(self) -> Any:
        zmq = self._zmq
        socket = self._context.socket(zmq.DEALER)
        socket.setsockopt(zmq.LINGER, 0)
        socket.setsockopt(zmq.SNDHWM, 64)
        server_key, key = self._keys
        if server_key is not None and key is not None:
            curve_client(socket, server_key, key)
        socket.connect(self.address)
        return socket

    def _reconnect(self) -> Tick:
        """After a silence: a new link to the same address until one is welcomed, within
        ``reconnect`` seconds, then a new trial's first tick. The robot's counts so far are
        kept; its own restart from 0 with a new robot side."""
        give_up = self._now() + self.reconnect
        first, last = self._robot_first or (0, 0, 0), self._robot_last
        carried = zip(self._robot_before, last, first, strict=True)
        self._robot_before = tuple(b + (x - f) for b, x, f in carried)  # type: ignore[assignment]
        self._robot_first, self._robot_last, self._last = None, (0, 0, 0), None
        self._answered = None  # a new robot side numbers its ticks from 0
        while self._now() < give_up:
            self._socket.close(linger=0)
            self._socket = self._connect()
            try:
                welcome = self._handshake(Hello(self.obs_dim, self.act_dim))
            except RobotLinkError:
                continue
            if (welcome.obs_dim, welcome.act_dim) != (self.obs_dim, self.act_dim):
                raise RobotLinkError(
                    f"the robot at {self.address} came back with {welcome.obs_dim} state values "
                    f"and {welcome.act_dim} actions, not {self.obs_dim} and {self.act_dim}"
                )
            self._reconnects += 1
            self._socket.send(encode(Reset()))
            return self._next_tick(reconnecting=False)
        raise RobotLinkError(
            f"the robot at {self.address} went silent and did not come back within "
            f"{self.reconnect:g} s"
        )

    def _handshake(self, hello: Hello) -> Welcome:
        self._socket.send(encode(hello))
        deadline = self._now() + self.timeout
        while (left := deadline - self._now()) > 0:
            if not self._socket.poll(max(1, int(left * 1000))):
                continue
            try:
                message = decode(self._socket.recv())
            except VersionMismatch as err:
                raise VersionMismatch(f"the robot at {self.address}: {err}") from None
            except ProtocolError:
                self._dropped += 1
                continue
            if isinstance(message, Refuse):
                raise RobotLinkError(f"the robot at {self.address} refused: {message.reason}")
            if isinstance(message, Welcome):
                return message
            self._dropped += 1
        raise RobotLinkError(
            f"no robot answered at {self.address} within {self.timeout:g} s: is `felis serve` "
            "running there (and the address, port and keys right)?"
        )

    # ------------------------------------------------------------------------------------
    # The runner's Robot
    # ------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Asks the robot side for a trial and returns its first state (the robot holds its
        safe command between trials, and the first tick waits for its command). ``seed`` is
        not used: the robot side seeds its own."""
        pending, self._pending = self._pending, None
        last = self._last
        if pending is None and last is not None and last.first and self._answered != last.seq:
            pending = last  # a trial asked for and not begun: its first tick still waits
        if pending is None:
            self._socket.send(encode(Reset()))
            pending = self._next_tick()
            while not pending.first:  # the ticks of a trial that the reset ends
                pending = self._next_tick()
        return pending.state, {}

    def send(self, action: np.ndarray) -> None:
        """Sends ``action`` as the answer to the last tick; returns at once."""
        last = self._last
        if last is None:
            raise RuntimeError("send() before reset(): there is no tick to answer")
        sent = self._now()
        command = Command(last.seq, self._arrived, sent, np.asarray(action, dtype=np.float64))
        data = encode(command)
        self._answered, self._answer = last.seq, data
        try:
            self._socket.send(data, self._zmq.NOBLOCK)
        except self._zmq.Again:  # the robot side is not reading: it counts the tick stale
            return
        self._commands += 1
        reaction = sent - self._arrived
        self._reactions.append(reaction)

    def receive(self) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Waits for the robot's next tick; what ``step(action)`` would return.

        Ticks that queued up while the agent was away (a stall) are not answered one by one:
        the newest is, with the rewards of those it passes (counted ``skipped``), and never
        past a trial's end. A tick that starts a trial the agent never saw end (a new link
        after a silence) ends the agent's trial as truncated, and is the next
        :meth:`reset`'s state.
        """
        before = self._last
        tick = self._next_tick()
        reward = 0.0 if tick.first else tick.reward
        while not (tick.first or tick.terminal or tick.truncated):
            newer = self._queued_tick()
            if newer is None:
                break
            if newer.first:  # a new trial's first state is the next reset's, below
                tick = newer
                break
            self._skipped += 1
            reward += newer.reward
            before, tick = tick, newer
        if tick.first:
            # The trial ends where its last tick left it (cut, as truncated), not in the new
            # trial's first state, which is the next reset's.
            self._pending = tick
            state = before.state if before is not None and not before.first else tick.state
            return state, reward, False, True, {}
        return tick.state, reward, tick.terminal, tick.truncated, {}

    def _send_again(self) -> None:
        try:
            self._socket.send(self._answer, self._zmq.NOBLOCK)
        except self._zmq.Again:
            pass

    def _queued_tick(self) -> Tick | None:
        """The next good tick if one is waiting already, else ``None``."""
        while self._socket.poll(0):
            try:
                data = self._socket.recv(self._zmq.NOBLOCK)
            except self._zmq.Again:
                return None
            tick = self._accept(data)
            if tick is not None:
                return tick
        return None

    def _next_tick(self, reconnecting: bool = True) -> Tick:
        """The next good tick, dropping and counting bad ones; after a silence of ``timeout``,
        the first tick of a new link (``reconnect`` > 0) or :class:`RobotLinkError`."""
        zmq, socket = self._zmq, self._socket
        deadline = self._now() + self.timeout
        while True:
            left = deadline - self._now()
            if left <= 0:
                if reconnecting and self.reconnect > 0:
                    return self._reconnect()
                raise RobotLinkError(
                    f"no tick from the robot at {self.address} for {self.timeout:g} s: the "
                    "robot side stopped, or the link is down"
                )
            if not socket.poll(max(1, int(left * 1000))):
                continue
            try:
                data = socket.recv(zmq.NOBLOCK)
            except zmq.Again:
                continue
            tick = self._accept(data)
            if tick is not None:
                return tick

    def _accept(self, data: bytes) -> Tick | None:
        """``data`` as the next tick, counted; ``None`` for a bad message (counted dropped) or a
        trial's first or last tick sent again (counted resent)."""
        arrived = self._now()
        last = self._last
        try:
            message = decode(data, obs_dim=self.obs_dim)
            if not isinstance(message, Tick):
                raise ProtocolError(f"a {type(message).__name__} where a tick was due")
            if last is not None and message.seq <= last.seq and _waited_on(message):
                self._resent += 1  # the robot waits on it, and sent it again
                if message.first and message.seq == self._answered:
                    self._send_again()  # our answer was lost on the way
                return None
            check_sequence(None if last is None else last.seq, message.seq)
        except ProtocolError:
            self._dropped += 1
            return None
        if last is not None:
            self._lost += message.seq - last.seq - 1
        counts = (message.stale, message.trips, message.rejected)
        if self._robot_first is None:
            self._robot_first = counts
        self._robot_last = counts
        if message.round_trip > 0:
            self._round_trips.append(message.round_trip)
        self._ticks += 1
        self._last, self._arrived = message, arrived
        return message

    # ------------------------------------------------------------------------------------
    def accounts(self) -> dict[str, Any]:
        """What the link did since it was made.

        ``reaction_ms``: median, p99 and max of the milliseconds from a tick's arrival to the
        command answering it leaving; ``round_trip_ms``: the same of the robot side's
        milliseconds from a tick leaving to its command arriving, for the commands that came
        in time (both of the last :data:`KEPT_TIMES` ticks);
        ``late``: ticks the robot side ran on a previous command because the answer was not
        there in time; ``lost``: ticks that never arrived (sequence gaps); ``trips``: watchdog
        trips; ``rejected_by_robot``: messages the robot side dropped as bad; ``dropped``: bad
        messages dropped here; ``skipped``: ticks passed over after a stall (the newest
        answered); ``resent``: a trial's first or last tick received again (the robot side
        sends those until it is answered).
        """
        first, last = self._robot_first or (0, 0, 0), self._robot_last
        before = self._robot_before
        # this link's share of the robot side's counts, after those of the links before it
        last = tuple(b + x for b, x in zip(before, last, strict=True))  # type: ignore[assignment]
        return {
            "ticks": self._ticks,
            "commands": self._commands,
            "reaction_ms": _milliseconds(self._reactions),
            "round_trip_ms": _milliseconds(self._round_trips),
            "late": last[0] - first[0],
            "lost": self._lost,
            "trips": last[1] - first[1],
            "rejected_by_robot": last[2] - first[2],
            "dropped": self._dropped,
            "skipped": self._skipped,
            "resent": self._resent,
            "reconnects": self._reconnects,
        }

    def close(self) -> None:
        """Closes the link (the robot side's watchdog then takes over)."""
        self._socket.close(linger=0)
        self._context.term()

    def __enter__(self) -> RemoteRobot:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _waited_on(tick: Tick) -> bool:
    """Whether the robot side sends ``tick`` again until answered: a trial's first or last."""
    return tick.first or tick.terminal or tick.truncated


def _milliseconds(seconds: deque[float]) -> dict[str, float]:
    """Median, p99 and max of ``seconds``, in milliseconds (NaN if there are none)."""
    if not seconds:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan")}
    ordered = sorted(seconds)
    return {
        "median": 1000 * statistics.median(ordered),
        "p99": 1000 * ordered[int(0.99 * (len(ordered) - 1))],
        "max": 1000 * ordered[-1],
    }
