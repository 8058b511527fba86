"""The robot link (felis.robot): its wire protocol, the robot side's loop and watchdog, and the
agent side driven by the runner in the real-time clock. Every socket is on 127.0.0.1, every
loop bounded in ticks and seconds."""

from __future__ import annotations

import contextlib
import os
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import time
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import felis
import felis.cli
from felis.robot import protocol
from felis.robot.protocol import (
    VERSION,
    BadMagic,
    BadValue,
    Command,
    CorruptMessage,
    DimensionMismatch,
    Hello,
    ProtocolError,
    Refuse,
    Reset,
    SequenceError,
    Tick,
    TruncatedMessage,
    VersionMismatch,
    Welcome,
    check_sequence,
    decode,
    encode,
)

zmq = pytest.importorskip("zmq", reason="the robot link needs pyzmq: pip install 'felis[robot]'")

from recorder import Recorder  # noqa: E402

from felis.robot.link import RemoteRobot  # noqa: E402
from felis.robot.server import RobotServer  # noqa: E402
from felis.robot.transport import RobotLinkError  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PYTHON_PATH = str(Path(felis.__file__).resolve().parents[1])


# --------------------------------------------------------------------------------------------
# The protocol
# --------------------------------------------------------------------------------------------
values = st.floats(-1e6, 1e6, allow_nan=False)
times = st.floats(-1e12, 1e12, allow_nan=False)
counts = st.integers(0, 2**32 - 1)
arrays = st.lists(values, min_size=1, max_size=40).map(lambda v: np.array(v))


@st.composite
def ticks(draw: st.DrawFn) -> Tick:
    end = draw(st.sampled_from(["none", "terminal", "truncated"]))
    return Tick(
        draw(st.integers(0, 2**64 - 1)),
        draw(times),
        draw(times),
        draw(arrays),
        draw(st.floats(0, 1e6)),
        draw(values),
        end == "terminal",
        end == "truncated",
        draw(st.booleans()),
        draw(counts),
        draw(counts),
        draw(counts),
    )


@st.composite
def welcomes(draw: st.DrawFn) -> Welcome:
    def bounds(n: int) -> np.ndarray:  # any floats but NaN: a bound may be infinite
        return np.array(draw(st.lists(st.floats(allow_nan=False), min_size=n, max_size=n)))

    n_obs, n_act = draw(st.integers(1, 8)), draw(st.integers(1, 8))
    return Welcome(
        draw(st.floats(1e-6, 1e3)),
        draw(counts),
        bounds(n_obs),
        bounds(n_obs),
        bounds(n_act),
        bounds(n_act),
        draw(st.text(max_size=30)),
    )


commands = st.builds(Command, st.integers(0, 2**64 - 1), times, times, arrays)
messages = st.one_of(
    ticks(),
    commands,
    welcomes(),
    st.builds(Hello, st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1)),
    st.builds(Refuse, st.text(max_size=60)),
    st.just(Reset()),
)


def same(a: protocol.Message, b: protocol.Message) -> bool:
    """Field by field, arrays bit for bit."""
    if type(a) is not type(b):
        return False
    for name, value in vars(a).items():
        other = vars(b)[name]
        if isinstance(value, np.ndarray):
            if value.tobytes() != np.asarray(other, dtype=np.float64).tobytes():
                return False
        elif value != other:
            return False
    return True


@given(messages)
@settings(max_examples=300, deadline=None)
def test_every_message_decodes_to_itself(message: protocol.Message) -> None:
    data = encode(message)
    back = decode(data)
    assert same(back, message)
    assert encode(back) == data


@given(messages, st.data())
@settings(max_examples=400, deadline=None)
def test_a_mutated_message_is_refused_or_decodes_to_the_same(
    message: protocol.Message, data: st.DataObject
) -> None:
    original = encode(message)
    how = data.draw(st.sampled_from(["byte", "bytes", "cut", "append"]))
    mutated = bytearray(original)
    if how == "byte":
        at = data.draw(st.integers(0, len(original) - 1))
        mutated[at] = data.draw(st.integers(0, 255).filter(lambda b: b != original[at]))
    elif how == "bytes":
        for at in data.draw(st.lists(st.integers(0, len(original) - 1), min_size=1)):
            mutated[at] = data.draw(st.integers(0, 255))
    elif how == "cut":
        mutated = mutated[: data.draw(st.integers(0, len(original) - 1))]
    else:
        mutated += data.draw(st.binary(min_size=1, max_size=16))
    try:
        back = decode(bytes(mutated))
    except ProtocolError:
        return
    assert same(back, message) and bytes(mutated) == original


def _with_crc(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body))


def test_each_fault_is_its_own_protocol_error() -> None:
    tick = Tick(7, 1.0, 1.001, np.array([0.5, -0.25]), 0.0, 2.0)
    data = encode(tick)
    assert same(decode(data, obs_dim=2), tick)
    with pytest.raises(TruncatedMessage):
        decode(data[:5])
    with pytest.raises(CorruptMessage):
        decode(data[:-1] + bytes([data[-1] ^ 1]))
    with pytest.raises(BadMagic):
        decode(_with_crc(b"XXXX" + data[4:-4]))
    other = protocol.VERSION + 1
    with pytest.raises(VersionMismatch, match=f"version {other} .* version {protocol.VERSION}"):
        decode(_with_crc(data[:4] + struct.pack("<H", other) + data[6:-4]))
    with pytest.raises(DimensionMismatch, match="2 values; the handshake agreed on 3"):
        decode(data, obs_dim=3)
    state_at = 8 + protocol._TICK.size
    for bad in (float("nan"), float("inf"), 2e6):
        body = data[:state_at] + struct.pack("<d", bad) + data[state_at + 8 : -4]
        with pytest.raises(BadValue):
            decode(_with_crc(body))
        with pytest.raises(BadValue):  # nor can one be sent
            encode(Command(1, 0.0, 0.0, np.array([bad])))
    # A hello of another version is read as far as its version, to be refused in words.
    stranger = _with_crc(encode(Hello(2, 1))[:4] + struct.pack("<H", 9) + encode(Hello())[6:-4])
    hello = decode(stranger)
    assert isinstance(hello, Hello) and hello.version == 9
    check_sequence(None, 0)
    check_sequence(3, 5)  # a gap: lost ticks, counted by the receiver
    for seq in (3, 2):
        with pytest.raises(SequenceError):
            check_sequence(3, seq)


# --------------------------------------------------------------------------------------------
# The robot side, in a thread of the test's process
# --------------------------------------------------------------------------------------------
@contextlib.contextmanager
def serving(driver: Recorder, **options: Any) -> Iterator[RobotServer]:
    """``driver`` served in a thread (20 seconds at most)."""
    server = RobotServer(driver, "tcp://127.0.0.1:*", **options)
    thread = threading.Thread(target=server.serve, kwargs={"seconds": 20}, daemon=True)
    thread.start()
    try:
        yield server
    finally:
        server.stop_requested.set()
        thread.join(5)
        server.close()
    assert not thread.is_alive()


@pytest.fixture
def served() -> Iterator[tuple[RobotServer, Recorder]]:
    driver = Recorder()
    with serving(driver) as server:
        yield server, driver


def _raw_peer(address: str) -> tuple[Any, Any]:
    ctx = zmq.Context()
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(address)
    return ctx, sock


def _next(sock: Any, kind: type, timeout: float = 2.0, until=lambda m: True) -> Any:
    """The next message of ``kind`` for which ``until`` holds, within ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if sock.poll(50):
            message = decode(sock.recv())
            if isinstance(message, kind) and until(message):
                return message
    raise AssertionError(f"no such {kind.__name__} within {timeout} s")


def _ticks_for(sock: Any, seconds: float) -> list[Tick]:
    """The ticks that come within ``seconds``."""
    ticks, end = [], time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        if sock.poll(max(1, int(left * 1000))):
            message = decode(sock.recv())
            if isinstance(message, Tick):
                ticks.append(message)
    return ticks


@contextlib.contextmanager
def _trial_begun(server: RobotServer) -> Iterator[tuple[Any, Tick]]:
    """A raw agent's session with ``server``, a trial asked for: its socket and the first tick."""
    ctx, sock = _raw_peer(server.address)
    try:
        sock.send(encode(Hello(2, 1)))
        _next(sock, Welcome)
        sock.send(encode(Reset()))
        yield sock, _next(sock, Tick)
    finally:
        sock.close()
        ctx.term()


def test_between_trials_the_robot_waits_safe_and_sends_its_waited_on_tick_again() -> None:
    from felis.robot.server import RESEND_PERIODS

    driver = Recorder(trial_steps=5)
    period = driver.control_period
    with serving(driver) as server, _trial_begun(server) as (sock, first):
        assert first.first
        # Unanswered, the first tick waits: no tick after it, only it again; no trip.
        waited = _ticks_for(sock, (2 * RESEND_PERIODS + 1) * period)
        assert len(waited) >= 1 and all(t.seq == first.seq and t.first for t in waited)
        assert server.accounts.trips == server.accounts.stale == 0
        tick = first
        while not tick.truncated:  # the trial runs on the agent's answers
            sock.send(encode(Command(tick.seq, 0.0, 0.0, np.array([0.5]))))
            tick = _next(sock, Tick, until=lambda t, seq=tick.seq: t.seq > seq)
        assert tick.seq == first.seq + 5
        # The last tick waits for a reset the same way, the motors at the safe command.
        waited = _ticks_for(sock, (2 * RESEND_PERIODS + 1) * period)
        assert len(waited) >= 1 and all(t.seq == tick.seq and t.truncated for t in waited)
        assert server.accounts.trips == 0 and server.accounts.resent >= 2
        assert not driver.writes[-1][1].any(), "between trials: the safe command"
        sock.send(encode(Reset()))
        again = _next(sock, Tick, until=lambda t: t.seq > tick.seq)
        assert again.first and again.seq == tick.seq + 1


class DropFirstCommand:
    """The agent's socket, but its first command is lost on the way."""

    def __init__(self, socket: Any) -> None:
        self.socket, self.dropped = socket, 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.socket, name)

    def send(self, data: bytes, *flags: Any) -> None:
        if not self.dropped and isinstance(decode(data), Command):
            self.dropped += 1
            return
        self.socket.send(data, *flags)


def test_a_lost_first_answer_is_sent_again_and_a_second_reset_is_the_same_trial() -> None:
    driver = Recorder()
    with serving(driver) as server, RemoteRobot(server.address, timeout=3) as robot:
        state, _ = robot.reset()
        assert np.array_equal(robot.reset()[0], state), "no step yet: the same trial"
        robot._socket = DropFirstCommand(robot._socket)
        robot.send(np.array([0.4]))  # lost: the robot waits at the first tick, sending it again
        next_state, *_ = robot.receive()  # the agent answers the first tick's repeat again
        assert robot._socket.dropped == 1 and robot.accounts()["resent"] >= 1
        assert next_state[1] == pytest.approx(0.4), "the trial ran on the command sent again"
    assert server.accounts.trials == 1


def test_a_late_command_is_written_the_newest_winning() -> None:
    driver = Recorder()
    with serving(driver) as server, _trial_begun(server) as (sock, first):
        sock.send(encode(Command(first.seq, 0.0, 0.0, np.array([0.1]))))
        # Each later tick is answered only when the one after it came: every answer late.
        previous = _next(sock, Tick, until=lambda t: t.seq > first.seq)
        answers = []
        for k in range(10):
            tick = _next(sock, Tick, until=lambda t, seq=previous.seq: t.seq > seq)
            answers.append(0.2 + 0.05 * k)
            sock.send(encode(Command(previous.seq, 0.0, 0.0, np.array([answers[-1]]))))
            previous = tick
        time.sleep(2 * driver.control_period)
    written = [float(a[0]) for _, a in driver.writes]
    assert [w for w in written if w in answers] == answers, "each written, in order"
    assert server.accounts.late_commands >= len(answers)
    assert server.accounts.trips == 0, "a late command is a command: the watchdog waits"


def test_after_a_stall_the_agent_answers_the_newest_tick() -> None:
    driver = Recorder()
    with serving(driver) as server:
        with RemoteRobot(server.address, timeout=3) as robot:
            robot.reset()
            robot.send(np.array([0.3]))
            robot.receive()
            robot.send(np.array([0.3]))
            last = robot._last
            assert last is not None
            time.sleep(5 * driver.control_period)  # the agent stalls; ticks queue up
            state, reward, terminal, truncated, _ = robot.receive()
            newest = robot._last
            accounts = robot.accounts()
    assert newest is not None and not (terminal or truncated)
    assert accounts["skipped"] == newest.seq - last.seq - 1 >= 2
    assert np.array_equal(state, newest.state)
    # the rewards the stall passed over are in the one answered (the first tick read none)
    assert reward == pytest.approx(sum(driver.rewards[last.seq : newest.seq]))


def test_bad_messages_are_dropped_and_counted_never_written(served) -> None:
    server, driver = served
    ctx, sock = _raw_peer(server.address)
    try:
        old = encode(Hello())
        sock.send(_with_crc(old[:4] + struct.pack("<H", VERSION + 1) + old[6:-4]))
        refused = _next(sock, Refuse)
        assert "version" in refused.reason and server.accounts.refused == 1
        sock.send(encode(Hello(2, 1)))
        _next(sock, Welcome)
        sock.send(encode(Reset()))
        tick = _next(sock, Tick)
        assert tick.first
        good = encode(Command(tick.seq, 0.0, 0.0, np.array([0.5])))
        action_at = 8 + protocol._COMMAND.size
        bad = [
            good[:-3],  # truncated
            good[:10] + bytes([good[10] ^ 0x40]) + good[11:],  # garbled
            _with_crc(good[:4] + struct.pack("<H", VERSION + 1) + good[6:-4]),  # other version
            _with_crc(good[:action_at] + struct.pack("<d", float("nan"))),  # NaN
            _with_crc(good[:action_at] + struct.pack("<d", 1e9)),  # huge
            encode(Command(tick.seq, 0.0, 0.0, np.array([0.1, 0.2]))),  # other dimensions
            encode(Command(tick.seq + 5, 0.0, 0.0, np.array([0.2]))),  # a tick not sent
            b"",
            os.urandom(64),
        ]
        for data in bad:
            sock.send(data)
        sock.send_multipart([good, good])  # two frames: not a message
        sock.send(good)
        sock.send(good)  # a repeat
        rejected = len(bad) + 2
        _next(sock, Tick, until=lambda t: t.rejected == rejected)  # the robot says so in ticks
        time.sleep(3 * driver.control_period)
        assert server.accounts.rejected == rejected
        written = np.array([w[1] for w in driver.writes])
        assert np.isfinite(written).all() and np.abs(written).max() <= 1.0
        assert any(np.array_equal(w, [0.5]) for w in written), "the good command was written"
        # Raw garbage from a stranger is dropped too, and the loop goes on ticking.
        stranger_ctx, stranger = _raw_peer(server.address)
        stranger.send(good)
        stranger.send(os.urandom(16))
        time.sleep(0.1)
        stranger.close()
        stranger_ctx.term()
        _next(sock, Tick, until=lambda t: t.rejected == rejected + 2)
        assert server.accounts.rejected == rejected + 2
    finally:
        sock.close()
        ctx.term()


def test_the_agent_side_refuses_another_version_and_a_silent_address() -> None:
    ctx = zmq.Context()
    router = ctx.socket(zmq.ROUTER)
    router.setsockopt(zmq.LINGER, 0)
    port = router.bind_to_random_port("tcp://127.0.0.1")
    box = np.zeros(1)
    welcome = encode(Welcome(0.01, 3, box, box + 1, box, box + 1))
    other = _with_crc(welcome[:4] + struct.pack("<H", VERSION + 1) + welcome[6:-4])

    def answer(data: bytes) -> None:
        if router.poll(3000):
            peer, _ = router.recv_multipart()
            router.send_multipart([peer, data])

    try:
        for data, error, words in (
            (other, VersionMismatch, f"speaks version {VERSION + 1}"),
            (encode(Refuse("the robot has 3 state values")), RobotLinkError, "3 state values"),
        ):
            thread = threading.Thread(target=answer, args=(data,))
            thread.start()
            with pytest.raises(error, match=words):
                RemoteRobot(f"tcp://127.0.0.1:{port}", timeout=3)
            thread.join()
    finally:
        router.close()
        ctx.term()
    with pytest.raises(RobotLinkError, match="no robot answered"):
        RemoteRobot(f"tcp://127.0.0.1:{port}", timeout=0.3)


def test_a_non_loopback_bind_needs_a_key(capsys) -> None:
    with pytest.raises(RobotLinkError, match="without an authentication key"):
        RobotServer(Recorder(), "tcp://0.0.0.0:*")
    code = felis.cli.main(["serve", "Pendulum-v1", "--bind", "0.0.0.0", "--port", "0"])
    err = capsys.readouterr().err
    assert code == 2 and "refusing to listen on tcp://0.0.0.0:* without an authentication" in err


def test_a_curve_link_admits_only_the_agents_whose_keys_the_robot_holds(tmp_path: Path) -> None:
    import zmq.auth

    for folder in ("robot", "agents", "other"):
        (tmp_path / folder).mkdir()
    _, robot_secret = zmq.auth.create_certificates(str(tmp_path / "robot"), "robot")
    agents = tmp_path / "agents"
    agent_public, agent_secret = zmq.auth.create_certificates(str(agents), "agent")
    _, stranger_secret = zmq.auth.create_certificates(str(tmp_path / "other"), "stranger")
    server = RobotServer(Recorder(), "tcp://127.0.0.1:*", key=Path(robot_secret), clients=agents)
    thread = threading.Thread(target=server.serve, kwargs={"seconds": 10}, daemon=True)
    thread.start()
    robot_public = Path(robot_secret).with_suffix(".key")
    try:
        with RemoteRobot(
            server.address, server_key=robot_public, key=Path(agent_secret), timeout=3
        ) as robot:
            state, _ = robot.reset()
            assert state.shape == (2,)
        with pytest.raises(RobotLinkError, match="no robot answered"):
            RemoteRobot(server.address, server_key=robot_public, key=Path(stranger_secret),
                        timeout=0.5)  # fmt: skip
    finally:
        server.stop_requested.set()
        thread.join(5)
        server.close()


# --------------------------------------------------------------------------------------------
# Across processes
# --------------------------------------------------------------------------------------------
def _environment() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": PYTHON_PATH}


def test_the_runner_drives_a_served_task_through_a_remote_robot() -> None:
    latency_ms, loss = 8.0, 0.15
    serve = subprocess.Popen(
        [sys.executable, "-m", "felis.cli", "serve", "Pendulum-v1", "--port", "0",
         "--trial-steps", "15", "--latency-ms", str(latency_ms), "--jitter-ms", "2",
         "--loss", str(loss), "--seed", "3", "--seconds", "15"],
        stdout=subprocess.PIPE,
        text=True,
        env=_environment(),
    )  # fmt: skip
    try:
        assert serve.stdout is not None
        line = serve.stdout.readline()
        address = line.split(" on ", 1)[1].split(",", 1)[0]
        assert address.startswith("tcp://127.0.0.1:"), line
        with RemoteRobot(address, timeout=3) as robot:
            assert (robot.obs_dim, robot.act_dim, robot.control_period) == (3, 1, 0.05)
            agent = felis.Agent("replaying-bac", robot.obs_dim, robot.act_dim, seed=0)
            trials: list[felis.Trial] = []
            runner = felis.Runner(robot, agent, clock="real-time", on_trial_end=trials.append)
            stats = runner.run(steps=40)  # 2 seconds of the robot's clock
            accounts = robot.accounts()
        assert stats.steps == 40 and len(trials) >= 2
        assert all(np.isfinite(t.mean_reward) and t.steps >= 1 for t in trials)
        assert accounts["commands"] == 40
        assert accounts["lost"] >= 1, "ticks the robot side dropped are sequence gaps"
        assert accounts["late"] >= 1, "commands it dropped made stale ticks"
        # Injected each way: a tick's round trip takes at least twice the added latency.
        assert accounts["round_trip_ms"]["median"] >= 2 * latency_ms
        assert accounts["reaction_ms"]["median"] < 50
        # each trial books the link's counts since the last (the trial in progress: not yet)
        for column, key in (("lost_messages", "lost"), ("late_commands", "late")):
            booked = [t.timing[column] for t in trials]
            assert all(n >= 0 for n in booked) and sum(booked) <= accounts[key]
        assert all(t.timing["response_ms_p99"] > 0 for t in trials)
        serve.send_signal(signal.SIGINT)
        out, _ = serve.communicate(timeout=10)
        assert serve.returncode == 130 and '"lost_ticks"' in out
    finally:
        serve.kill()
        serve.wait()


AGENT = textwrap.dedent(
    """
    import sys
    import felis
    from felis.robot.link import RemoteRobot

    robot = RemoteRobot(sys.argv[1], timeout=5)
    agent = felis.Agent("replaying-bac", robot.obs_dim, robot.act_dim, seed=0, sigma=0.5)
    felis.Runner(robot, agent, clock="real-time").run(steps=1000)  # killed long before
    """
)


def test_the_watchdog_writes_the_safe_command_when_the_agent_is_killed(served) -> None:
    server, driver = served
    agent = subprocess.Popen([sys.executable, "-c", AGENT, server.address], env=_environment())
    try:
        deadline = time.monotonic() + 8
        while time.monotonic() < deadline and server.accounts.ticks < 30:
            time.sleep(0.05)
        assert server.accounts.ticks >= 30, "the agent never drove the robot"
        agent.send_signal(signal.SIGKILL)
        agent.wait(5)
        time.sleep(8 * driver.control_period)
    finally:
        agent.kill()
        agent.wait()
    writes = list(driver.writes)
    # The last switch from the agent's command to the safe one (a slow start may have tripped
    # the watchdog before).
    switches = [
        i for i in range(1, len(writes)) if writes[i - 1][1].any() and not writes[i][1].any()
    ]
    assert switches, "no safe command after the agent's"
    first_safe = switches[-1]
    # The last command came (and was written) before a tick; the watchdog_periods ticks after
    # that one ran on it, and the last of them wrote the safe command.
    seconds = writes[first_safe][0] - writes[first_safe - 1][0]
    period, periods = driver.control_period, server.watchdog_periods
    assert (periods - 0.5) * period <= seconds <= (periods + 1.5) * period
    assert all(not a.any() for _, a in writes[first_safe:]), "safe until an agent returns"
    assert server.accounts.trips >= 1 and server.summary()["safe_ticks"] >= 5


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _serve_on(port: int) -> subprocess.Popen:
    serve = subprocess.Popen(
        [sys.executable, "-m", "felis.cli", "serve", "Pendulum-v1", "--port", str(port),
         "--trial-steps", "30", "--seconds", "20"],
        stdout=subprocess.PIPE,
        text=True,
        env=_environment(),
    )  # fmt: skip
    assert serve.stdout is not None and " on tcp://127.0.0.1:" in serve.stdout.readline()
    return serve


def _stop(process: subprocess.Popen) -> None:
    process.kill()
    process.wait()
    if process.stdout is not None and not process.stdout.closed:
        process.stdout.close()


def test_a_dropped_link_reconnects_and_the_run_goes_on() -> None:
    port = _free_port()
    serve = _serve_on(port)
    again = None
    try:
        robot = RemoteRobot(f"tcp://127.0.0.1:{port}", timeout=0.5, reconnect=10)
        agent = felis.Agent("replaying-bac", robot.obs_dim, robot.act_dim, seed=0, c0=2)
        trials: list[felis.Trial] = []
        runner = felis.Runner(robot, agent, clock="real-time", on_trial_end=trials.append)
        runner.run(steps=10)  # in the first trial
        _stop(serve)  # the robot side dies mid-trial, and comes back on the same port
        again = _serve_on(port)
        runner.run(steps=40)
        accounts = robot.accounts()
        robot.close()
        assert accounts["reconnects"] == 1
        assert runner.steps == 50  # every step taken, none lost to the silence
        # the trial the silence cut ended truncated; the run went on with the next
        assert trials[0].steps < 30 and all(t.steps == 30 for t in trials[1:])
        assert agent.steps == 50
    finally:
        for process in (serve, again):
            if process is not None:
                _stop(process)


def test_felis_train_drives_a_robot_served_elsewhere_by_its_address(tmp_path: Path) -> None:
    from felis.cli import main

    port = _free_port()
    serve = _serve_on(port)
    try:
        run = tmp_path / "run"
        argv = ["train", "--env", f"robot:tcp://127.0.0.1:{port}", "--clock", "real-time"]
        argv += ["--steps", "40", "--run-dir", str(run), "--no-tensorboard", "--progress", "none"]
        assert main([*argv, "--env-option", "timeout=3"]) == 0
        header, *rows = (run / "trials.csv").read_text().splitlines()
        assert len(rows) >= 1 and "late_commands" in header.split(",")
        assert "robot:tcp://127.0.0.1" in (run / "config.toml").read_text()
    finally:
        _stop(serve)
    with pytest.raises(Exception, match="give clock = real-time"):
        from felis.config import Config

        Config(env=f"robot:tcp://127.0.0.1:{port}").validate()
