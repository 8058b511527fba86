"""The robot link's wire protocol: what the robot side and the agent side send each other.

Every message is little-endian :mod:`struct` packing (no pickle: a message from the network is
data, never code), an 8-byte header, its body, and a CRC32 (:func:`zlib.crc32`) of all the bytes
before it::

    header:  magic b"FLRB" (4 bytes) | version u16 | kind u8 | flags u8
    trailer: crc32 u32 of header and body

The kinds, with their bodies after the header (``f64`` little-endian IEEE 754, ``uN`` unsigned):

============  ==============  =============================================================
kind          direction       body
============  ==============  =============================================================
1 HELLO       agent -> robot  obs_dim u32, act_dim u32 (what the agent expects; 0: any)
2 WELCOME     robot -> agent  obs_dim u32, act_dim u32, control_period f64 (seconds),
                              watchdog_periods u32, name_len u16, 0 u16, obs_low f64[obs_dim],
                              obs_high f64[obs_dim], act_low f64[act_dim],
                              act_high f64[act_dim], name (UTF-8, name_len bytes)
3 REFUSE      robot -> agent  reason_len u16, reason (UTF-8): why the hello was refused
4 RESET       agent -> robot  (none): start a trial (its first tick waits for its command)
5 TICK        robot -> agent  seq u64, tick_time f64, send_time f64, round_trip f64,
                              reward f64, stale u32, trips u32, rejected u32, obs_dim u32,
                              state f64[obs_dim]
6 COMMAND     agent -> robot  seq u64 (the tick it answers), receive_time f64, send_time f64,
                              act_dim u32, 0 u32, action f64[act_dim]
============  ==============  =============================================================

A TICK's flags: bit 0 terminal, bit 1 truncated (never both), bit 2 the first state of a
trial; every other kind's flags are 0. ``tick_time`` and ``send_time`` are seconds of the
robot's clock (when the tick's state was read, when the tick left), ``round_trip`` seconds of
the robot's clock from the previous tick leaving to the command that answers it arriving (0
when none arrived in time, and at a trial's first tick), ``receive_time`` and
``send_time`` of a COMMAND seconds of the agent's clock (when the tick it answers arrived, when
the command left): each side keeps its own clock, none is compared with the other's. ``stale``,
``trips`` and ``rejected`` count, since the robot side started, the ticks that applied
a previous command because none answered in time, the watchdog's trips to the safe command,
and the messages it dropped as bad; counts, not flags, so that a lost tick loses no count.
``seq`` numbers the robot side's ticks from 0 up, one at a time.

The handshake: the agent sends HELLO; the robot answers WELCOME (its dimensions, spaces and
control period) or REFUSE (a peer of another version, or other dimensions). The header and the
CRC trailer are the same in every version, so a peer of another version is told so, in words,
at connect.

:func:`decode` checks everything and raises a :class:`ProtocolError` subclass for a message that
is cut short (:class:`TruncatedMessage`) or too long, garbled (:class:`CorruptMessage`: the CRC
does not match), not ours (:class:`BadMagic`), of another version (:class:`VersionMismatch`),
of an unknown kind or flags (:class:`MalformedMessage`), of other dimensions than agreed
(:class:`DimensionMismatch`), or carrying NaN, infinity or a state, reward or action beyond
:data:`MAX_MAGNITUDE` (:class:`BadValue`). :func:`check_sequence` refuses a tick or command out
of order or repeated (:class:`SequenceError`). The receiving loops catch these, drop the
message and count it.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from felis.errors import FelisError

__all__ = [
    "MAGIC",
    "MAX_DIM",
    "MAX_MAGNITUDE",
    "VERSION",
    "BadMagic",
    "BadValue",
    "Command",
    "CorruptMessage",
    "DimensionMismatch",
    "Hello",
    "MalformedMessage",
    "Message",
    "ProtocolError",
    "Refuse",
    "Reset",
    "SequenceError",
    "Tick",
    "TruncatedMessage",
    "VersionMismatch",
    "Welcome",
    "check_sequence",
    "decode",
    "encode",
]

MAGIC = b"FLRB"
#: The protocol's version: a peer of another one is refused at the handshake.
VERSION = 2
#: The largest magnitude of a state value, reward or action: anything beyond is a fault (a
#: sensor gone wrong, a garbled message that kept its CRC by chance, a diverged policy), not a
#: reading. Bounds of the spaces may be infinite; timestamps need only be finite.
MAX_MAGNITUDE = 1e6
#: The most values a state or action may have (a message stays well under a megabyte).
MAX_DIM = 65_536

HELLO, WELCOME, REFUSE, RESET, TICK, COMMAND = 1, 2, 3, 4, 5, 6
TERMINAL, TRUNCATED, FIRST = 1, 2, 4

_HEADER = struct.Struct("<4sHBB")
_CRC = struct.Struct("<I")
_HELLO = struct.Struct("<II")
_WELCOME = struct.Struct("<IIdIHH")
_REFUSE = struct.Struct("<H")
_TICK = struct.Struct("<QddddIIII")
_COMMAND = struct.Struct("<QddII")
_F64 = np.dtype("<f8")


class ProtocolError(FelisError):
    """A message that breaks the wire protocol: the receiving loop drops it and counts it."""


class TruncatedMessage(ProtocolError):
    """Fewer bytes than the message's kind and dimensions need."""


class CorruptMessage(ProtocolError):
    """The CRC32 does not match the bytes: garbled on the way."""


class BadMagic(ProtocolError):
    """Not a felis robot link message (its first four bytes are not ``FLRB``)."""


class VersionMismatch(ProtocolError):
    """A peer speaking another version of the protocol."""


class MalformedMessage(ProtocolError):
    """An unknown kind, flags that kind does not have, or bytes past the message's end."""


class DimensionMismatch(ProtocolError):
    """A state or action of another size than the handshake agreed."""


class BadValue(ProtocolError):
    """NaN, infinity, or a value beyond :data:`MAX_MAGNITUDE`."""


class SequenceError(ProtocolError):
    """A tick or command out of order, or one already received."""


# --------------------------------------------------------------------------------------------
# The messages
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Hello:
    """The agent's first message: the dimensions it expects (0: whatever the robot has)."""

    obs_dim: int = 0
    act_dim: int = 0
    version: int = VERSION
    kind: ClassVar[int] = HELLO


@dataclass(frozen=True, eq=False)
class Welcome:
    """The robot's answer to a hello: its dimensions, spaces' bounds and control period."""

    control_period: float
    watchdog_periods: int
    obs_low: np.ndarray
    obs_high: np.ndarray
    act_low: np.ndarray
    act_high: np.ndarray
    name: str = ""
    kind: ClassVar[int] = WELCOME

    @property
    def obs_dim(self) -> int:
        return len(self.obs_low)

    @property
    def act_dim(self) -> int:
        return len(self.act_low)


@dataclass(frozen=True, eq=False)
class Refuse:
    """The robot's answer to a hello it cannot serve, and why."""

    reason: str
    kind: ClassVar[int] = REFUSE


@dataclass(frozen=True, eq=False)
class Reset:
    """The agent asks for a new trial, from the next tick."""

    kind: ClassVar[int] = RESET


@dataclass(frozen=True, eq=False)
class Tick:
    """One control tick of the robot: its state and what the step before it earned."""

    seq: int
    tick_time: float
    send_time: float
    state: np.ndarray
    round_trip: float = 0.0
    reward: float = 0.0
    terminal: bool = False
    truncated: bool = False
    first: bool = False  # the first state of a trial (reward, terminal and truncated unused)
    stale: int = 0
    trips: int = 0
    rejected: int = 0
    kind: ClassVar[int] = TICK


@dataclass(frozen=True, eq=False)
class Command:
    """The agent's action, answering the tick ``seq``."""

    seq: int
    receive_time: float
    send_time: float
    action: np.ndarray
    kind: ClassVar[int] = COMMAND


Message = Hello | Welcome | Refuse | Reset | Tick | Command


# --------------------------------------------------------------------------------------------
# Encoding
# --------------------------------------------------------------------------------------------
def encode(message: Message) -> bytes:
    """The bytes of ``message``, CRC included.

    Raises:
        BadValue: a state, reward or action that :func:`decode` would refuse (NaN, infinite,
            beyond :data:`MAX_MAGNITUDE`), or a non-finite timestamp or period: refused here,
            where the fault is, rather than dropped by the peer.
    """
    flags = 0
    if isinstance(message, Hello):
        body = _HELLO.pack(message.obs_dim, message.act_dim)
        version = message.version
    else:
        version = VERSION
        if isinstance(message, Welcome):
            name = message.name.encode("utf-8")
            bounds = [message.obs_low, message.obs_high, message.act_low, message.act_high]
            arrays = [_array(b, "a bound", finite=False) for b in bounds]
            _finite("control_period", message.control_period)
            body = (
                _WELCOME.pack(
                    message.obs_dim,
                    message.act_dim,
                    message.control_period,
                    message.watchdog_periods,
                    len(name),
                    0,
                )
                + b"".join(a.tobytes() for a in arrays)
                + name
            )
        elif isinstance(message, Refuse):
            reason = message.reason.encode("utf-8")[:4096]
            body = _REFUSE.pack(len(reason)) + reason
        elif isinstance(message, Reset):
            body = b""
        elif isinstance(message, Tick):
            if message.terminal and message.truncated:
                raise BadValue("a tick is terminal or truncated, never both")
            state = _array(message.state, "the state", finite=True)
            _finite("tick_time", message.tick_time)
            _finite("send_time", message.send_time)
            if not (math.isfinite(message.round_trip) and message.round_trip >= 0):
                raise BadValue(f"round_trip must be finite and >= 0, got {message.round_trip!r}")
            _bounded("the reward", message.reward)
            flags = (
                TERMINAL * message.terminal | TRUNCATED * message.truncated | FIRST * message.first
            )
            body = (
                _TICK.pack(
                    message.seq,
                    message.tick_time,
                    message.send_time,
                    message.round_trip,
                    message.reward,
                    message.stale,
                    message.trips,
                    message.rejected,
                    len(state),
                )
                + state.tobytes()
            )
        elif isinstance(message, Command):
            action = _array(message.action, "the action", finite=True)
            _finite("receive_time", message.receive_time)
            _finite("send_time", message.send_time)
            body = (
                _COMMAND.pack(message.seq, message.receive_time, message.send_time, len(action), 0)
                + action.tobytes()
            )
        else:
            raise TypeError(f"not a robot link message: {message!r}")
    data = _HEADER.pack(MAGIC, version, message.kind, flags) + body
    return data + _CRC.pack(zlib.crc32(data))


def _array(values: np.ndarray, what: str, *, finite: bool) -> np.ndarray:
    array = np.ascontiguousarray(values, dtype=_F64).reshape(-1)
    if len(array) > MAX_DIM:
        raise BadValue(f"{what} has {len(array)} values, more than the {MAX_DIM} allowed")
    if finite:
        _check_values(array, what)
    elif np.isnan(array).any():
        raise BadValue(f"{what} holds NaN")
    return array


def _check_values(array: np.ndarray, what: str) -> None:
    if not np.isfinite(array).all():
        raise BadValue(f"{what} holds NaN or infinity: {array.tolist()}")
    if array.size and np.abs(array).max() > MAX_MAGNITUDE:
        raise BadValue(f"{what} holds a value beyond +-{MAX_MAGNITUDE:g}: {array.tolist()}")


def _finite(what: str, value: float) -> None:
    if not math.isfinite(value):
        raise BadValue(f"{what} must be finite, got {value!r}")


def _bounded(what: str, value: float) -> None:
    if not (math.isfinite(value) and abs(value) <= MAX_MAGNITUDE):
        raise BadValue(f"{what} must be finite and within +-{MAX_MAGNITUDE:g}, got {value!r}")


# --------------------------------------------------------------------------------------------
# Decoding
# --------------------------------------------------------------------------------------------
@dataclass
class _Reader:
    """The body of one message, read front to back; a read past its end is a truncation."""

    data: bytes
    at: int = _HEADER.size
    end: int = field(init=False)

    def __post_init__(self) -> None:
        self.end = len(self.data) - _CRC.size

    def take(self, fmt: struct.Struct) -> tuple:
        if self.at + fmt.size > self.end:
            raise TruncatedMessage(f"the message ends {self.at + fmt.size - self.end} bytes short")
        values = fmt.unpack_from(self.data, self.at)
        self.at += fmt.size
        return values

    def floats(self, n: int) -> np.ndarray:
        size = 8 * n
        if self.at + size > self.end:
            raise TruncatedMessage(f"the message ends {self.at + size - self.end} bytes short")
        array = np.frombuffer(self.data, dtype=_F64, count=n, offset=self.at).copy()
        self.at += size
        return array

    def raw(self, n: int) -> bytes:
        if self.at + n > self.end:
            raise TruncatedMessage(f"the message ends {self.at + n - self.end} bytes short")
        out = self.data[self.at : self.at + n]
        self.at += n
        return out

    def done(self) -> None:
        if self.at != self.end:
            raise MalformedMessage(f"{self.end - self.at} bytes past the message's end")


def decode(data: bytes, *, obs_dim: int | None = None, act_dim: int | None = None) -> Message:
    """The message in ``data``, checked from its first byte to its CRC.

    Args:
        data: One whole message, as received.
        obs_dim: The state's size the handshake agreed (a TICK of another is refused); ``None``
            before the handshake.
        act_dim: The action's size likewise (a COMMAND of another is refused).

    Raises:
        ProtocolError: one of its subclasses, naming what is wrong (see the module's docstring).
    """
    data = bytes(data)
    if len(data) < _HEADER.size + _CRC.size:
        raise TruncatedMessage(
            f"{len(data)} bytes: shorter than any message ({_HEADER.size + _CRC.size})"
        )
    magic, version, kind, flags = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise BadMagic(f"not a felis robot link message (it starts {magic!r}, not {MAGIC!r})")
    (crc,) = _CRC.unpack_from(data, len(data) - _CRC.size)
    if crc != zlib.crc32(data[: -_CRC.size]):
        raise CorruptMessage("the CRC32 does not match: the message was garbled on the way")
    if version != VERSION:
        # Header and CRC are the same in every version: a peer of another version's hello is
        # read as far as its version, so that the robot side can refuse it in words.
        if kind == HELLO:
            return Hello(0, 0, version)
        raise VersionMismatch(_version_message(version))
    if kind != TICK and flags:
        raise MalformedMessage(f"kind {kind} has no flags, got {flags:#04x}")
    body = _Reader(data)
    message: Message
    if kind == HELLO:
        hello_obs, hello_act = body.take(_HELLO)
        message = Hello(hello_obs, hello_act, version)
    elif kind == WELCOME:
        n_obs, n_act, period, watchdog, name_len, _ = body.take(_WELCOME)
        _dims(n_obs, n_act)
        arrays = [body.floats(n) for n in (n_obs, n_obs, n_act, n_act)]
        for array in arrays:
            if np.isnan(array).any():
                raise BadValue("a bound of the robot's spaces holds NaN")
        if not (math.isfinite(period) and period > 0):
            raise BadValue(f"the control period must be a positive number, got {period!r}")
        name = _text(body.raw(name_len), "the robot's name")
        obs_low, obs_high, act_low, act_high = arrays
        message = Welcome(period, watchdog, obs_low, obs_high, act_low, act_high, name)
    elif kind == REFUSE:
        (reason_len,) = body.take(_REFUSE)
        message = Refuse(_text(body.raw(reason_len), "the reason"))
    elif kind == RESET:
        message = Reset()
    elif kind == TICK:
        if flags & ~(TERMINAL | TRUNCATED | FIRST) or flags & (TERMINAL | TRUNCATED) == (
            TERMINAL | TRUNCATED
        ):
            raise MalformedMessage(f"a tick's flags are not ones the protocol has: {flags:#04x}")
        seq, tick_time, send_time, round_trip, reward, stale, trips, rejected, n = body.take(_TICK)
        _expect(n, obs_dim, "state")
        state = body.floats(n)
        for what, value in (("tick_time", tick_time), ("send_time", send_time)):
            _decoded_finite(what, value)
        if not (math.isfinite(round_trip) and round_trip >= 0):
            raise BadValue(f"round_trip must be finite and >= 0, got {round_trip!r}")
        if not (math.isfinite(reward) and abs(reward) <= MAX_MAGNITUDE):
            raise BadValue(f"the reward must be finite and within +-{MAX_MAGNITUDE:g}")
        _check_values(state, "the state")
        message = Tick(
            seq,
            tick_time,
            send_time,
            state,
            round_trip,
            reward,
            bool(flags & TERMINAL),
            bool(flags & TRUNCATED),
            bool(flags & FIRST),
            stale,
            trips,
            rejected,
        )
    elif kind == COMMAND:
        seq, receive_time, send_time, n, _ = body.take(_COMMAND)
        _expect(n, act_dim, "action")
        action = body.floats(n)
        for what, value in (("receive_time", receive_time), ("send_time", send_time)):
            _decoded_finite(what, value)
        _check_values(action, "the action")
        message = Command(seq, receive_time, send_time, action)
    else:
        raise MalformedMessage(f"unknown message kind {kind}")
    body.done()
    return message


def _version_message(version: int) -> str:
    return (
        f"the peer speaks version {version} of felis' robot link protocol, this side version "
        f"{VERSION}: run the same felis release on the robot side and the agent side"
    )


def _dims(obs_dim: int, act_dim: int) -> None:
    for what, n in (("obs_dim", obs_dim), ("act_dim", act_dim)):
        if not 1 <= n <= MAX_DIM:
            raise MalformedMessage(f"{what} must be from 1 to {MAX_DIM}, got {n}")


def _expect(n: int, agreed: int | None, what: str) -> None:
    if agreed is not None and n != agreed:
        raise DimensionMismatch(f"the {what} has {n} values; the handshake agreed on {agreed}")
    if n > MAX_DIM:
        raise MalformedMessage(f"the {what} has {n} values, more than the {MAX_DIM} allowed")


def _decoded_finite(what: str, value: float) -> None:
    if not math.isfinite(value):
        raise BadValue(f"{what} must be finite, got {value!r}")


def _text(raw: bytes, what: str) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        raise MalformedMessage(f"{what} is not UTF-8") from None


def check_sequence(last: int | None, seq: int) -> None:
    """Refuses ``seq`` unless it comes after ``last`` (``None``: nothing received yet).

    Raises:
        SequenceError: ``seq`` is ``last`` again (a duplicate) or before it (out of order).
    """
    if last is not None and seq <= last:
        word = "a duplicate of" if seq == last else "out of order after"
        raise SequenceError(f"sequence number {seq} is {word} {last}")
