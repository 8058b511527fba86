"""Round trips of a robot link's tick and command between two processes on this host.

The robot side's message each control tick is a tick (50 float64 state values and a header,
448 bytes), the agent's answer a command (6 float64 actions and a header, 88 bytes): about what
felis.robot.protocol sends for felis/HalfCheetah-v0's 18 values, with room for a bigger robot.
Here a measuring process sends the tick and times until the command that answers it comes back
from an echo process, for each candidate transport:

- ``zmq-tcp``: pyzmq, DEALER to ROUTER over TCP on 127.0.0.1 (the link's own pattern);
- ``zmq-ipc``: the same over a Unix domain socket (``ipc://``);
- ``zenoh-peer``: eclipse-zenoh in peer mode, publisher and subscriber each way, a TCP endpoint
  on 127.0.0.1, multicast scouting off;
- ``shm-poll``: multiprocessing.shared_memory with a sequence number written after its payload,
  both sides polling it (one host only; the floor a network transport is measured against).

Each is timed paced at 100 Hz (a tick every 10 ms, as the robot's clock sends them) and as fast
as possible (the next tick as soon as the command is back), ``--ticks`` round trips after 100
for warm-up. The JSON gives median, p99 and max in microseconds and each median's ratio to the
fastest candidate's in the same mode, beside what each library weighs installed.

    nice -n 5 python benchmarks/bench_transport.py [--ticks 2000] [-o bench-transport.json]
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import multiprocessing as mp
import os
import statistics
import struct
import sys
import tempfile
import time
from collections.abc import Callable
from multiprocessing import shared_memory
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import machine  # noqa: E402

STATE_VALUES, ACTION_VALUES = 50, 6
TICK_BYTES = 48 + 8 * STATE_VALUES  # 448
COMMAND_BYTES = 40 + 8 * ACTION_VALUES  # 88
WARM_UP = 100
PERIOD = 0.01  # the paced mode's 100 Hz
TIMEOUT = 10.0  # seconds a side waits for its peer before the run is called failed


def tick_message(seq: int) -> bytes:
    return struct.pack("<Q", seq) + bytes(TICK_BYTES - 8)


def command_message(tick: bytes) -> bytes:
    return tick[:8] + bytes(COMMAND_BYTES - 8)  # answers the tick's sequence number


# --------------------------------------------------------------------------------------------
# The echo side of each candidate: answers `count` ticks, then exits.
# --------------------------------------------------------------------------------------------
def echo_zmq(endpoint: str, count: int) -> None:
    import zmq

    ctx = zmq.Context()
    sock = ctx.socket(zmq.DEALER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.connect(endpoint)
    sock.send(b"hello")
    for _ in range(count):
        if not sock.poll(int(TIMEOUT * 1000)):
            break
        sock.send(command_message(sock.recv()))
    sock.close()
    ctx.term()


def echo_zenoh(port: int, count: int) -> None:
    import zenoh

    session = zenoh.open(zenoh_config(connect=port))
    pub = session.declare_publisher("felis/bench/command")
    sub = session.declare_subscriber("felis/bench/tick")
    deadline = time.monotonic() + TIMEOUT
    answered = 0
    while answered < count and time.monotonic() < deadline:
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0)  # the default channel has no timeout on recv()
            continue
        pub.put(command_message(sample.payload.to_bytes()))
        answered += 1
        deadline = time.monotonic() + TIMEOUT
    session.close()


def echo_shm(name: str, count: int) -> None:
    block = shared_memory.SharedMemory(name=name)
    buf = block.buf
    seen = 0
    deadline = time.monotonic() + TIMEOUT
    while seen < count and time.monotonic() < deadline:
        (seq,) = struct.unpack_from("<Q", buf, 0)
        if seq == seen:
            time.sleep(0)
            continue
        tick = bytes(buf[8 : 8 + TICK_BYTES])
        reply = command_message(tick)
        off = 8 + TICK_BYTES
        buf[off + 8 : off + 8 + COMMAND_BYTES] = reply
        struct.pack_into("<Q", buf, off, seq)  # after the payload: the reader's flag
        seen = seq
        deadline = time.monotonic() + TIMEOUT
    buf.release()
    block.close()


def zenoh_config(*, listen: int | None = None, connect: int | None = None) -> Any:
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{listen}"]))
    if connect is not None:
        conf.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{connect}"]))
        conf.insert_json5("listen/endpoints", "[]")
    return conf


# --------------------------------------------------------------------------------------------
# The measuring side: one round trip is send(tick) -> receive(command).
# --------------------------------------------------------------------------------------------
def timed(round_trip: Callable[[int], None], ticks: int, paced: bool) -> list[float]:
    """Microseconds per round trip over ``ticks`` ticks after the warm-up ones."""
    times = []
    next_tick = time.perf_counter()
    for seq in range(1, WARM_UP + ticks + 1):
        if paced:
            next_tick += PERIOD
            time.sleep(max(0.0, next_tick - time.perf_counter()))
        start = time.perf_counter_ns()
        round_trip(seq)
        if seq > WARM_UP:
            times.append((time.perf_counter_ns() - start) / 1000)
    return times


def run_zmq(endpoint: str, ticks: int, paced: bool) -> list[float]:
    import zmq

    ctx = zmq.Context()
    sock = ctx.socket(zmq.ROUTER)
    sock.setsockopt(zmq.LINGER, 0)
    sock.bind(endpoint)
    proc = mp.get_context("spawn").Process(
        target=echo_zmq, args=(endpoint, WARM_UP + ticks), daemon=True
    )
    proc.start()
    if not sock.poll(int(TIMEOUT * 1000)):
        raise RuntimeError(f"no peer on {endpoint}")
    peer, _ = sock.recv_multipart()

    def round_trip(seq: int) -> None:
        sock.send_multipart([peer, tick_message(seq)])
        if not sock.poll(int(TIMEOUT * 1000)):
            raise RuntimeError("no command back")
        _, reply = sock.recv_multipart()
        assert reply[:8] == struct.pack("<Q", seq)

    try:
        return timed(round_trip, ticks, paced)
    finally:
        proc.join(TIMEOUT)
        sock.close()
        ctx.term()


def run_zenoh(port: int, ticks: int, paced: bool) -> list[float]:
    import zenoh

    session = zenoh.open(zenoh_config(listen=port))
    pub = session.declare_publisher("felis/bench/tick")
    sub = session.declare_subscriber("felis/bench/command")
    proc = mp.get_context("spawn").Process(
        target=echo_zenoh, args=(port, WARM_UP + ticks + 1), daemon=True
    )
    proc.start()
    # Until the peers have met, a put goes nowhere: tick 0 until one is answered.
    deadline = time.monotonic() + TIMEOUT
    while True:
        pub.put(tick_message(0))
        time.sleep(0.05)
        if sub.try_recv() is not None:
            break
        if time.monotonic() > deadline:
            raise RuntimeError("the zenoh peers did not meet")
    while sub.try_recv() is not None:  # answers to the extra tick 0s
        pass

    def round_trip(seq: int) -> None:
        pub.put(tick_message(seq))
        while True:
            reply = sub.recv().payload.to_bytes()
            if reply[:8] == struct.pack("<Q", seq):
                return

    try:
        return timed(round_trip, ticks, paced)
    finally:
        proc.join(TIMEOUT)
        proc.kill()
        session.close()


def run_shm(ticks: int, paced: bool) -> list[float]:
    block = shared_memory.SharedMemory(create=True, size=16 + TICK_BYTES + COMMAND_BYTES)
    buf = block.buf
    buf[:] = bytes(len(buf))
    proc = mp.get_context("spawn").Process(
        target=echo_shm, args=(block.name, WARM_UP + ticks), daemon=True
    )
    proc.start()
    off = 8 + TICK_BYTES

    def round_trip(seq: int) -> None:
        buf[8 : 8 + TICK_BYTES] = tick_message(seq)
        struct.pack_into("<Q", buf, 0, seq)
        deadline = time.monotonic() + TIMEOUT
        while struct.unpack_from("<Q", buf, off)[0] != seq:  # spin: the baseline's floor
            if time.monotonic() > deadline:
                raise RuntimeError("no command back")

    try:
        return timed(round_trip, ticks, paced)
    finally:
        proc.join(TIMEOUT)
        buf.release()
        block.close()
        block.unlink()


def summary(times: list[float]) -> dict[str, float]:
    ordered = sorted(times)
    return {
        "median_us": round(statistics.median(ordered), 1),
        "p99_us": round(ordered[int(0.99 * (len(ordered) - 1))], 1),
        "max_us": round(ordered[-1], 1),
    }


def installed_mb(distribution: str) -> float | None:
    """Megabytes that ``distribution``'s installed files take (None if not installed)."""
    try:
        dist = importlib.metadata.distribution(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None
    total = 0
    for file in dist.files or []:
        path = Path(str(dist.locate_file(file)))
        if path.is_file():
            total += path.stat().st_size
    return round(total / 1e6, 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=2000, help="timed round trips per case")
    parser.add_argument("--port", type=int, default=47810, help="first TCP port on 127.0.0.1")
    parser.add_argument("-o", "--output", help="also write the JSON here")
    args = parser.parse_args()
    if not 10 <= args.ticks <= 100_000:
        parser.error("--ticks: from 10 to 100000")
    ipc = Path(tempfile.mkdtemp(prefix="felis-bench-")) / "link"
    candidates: dict[str, Callable[[bool], list[float]]] = {
        "zmq-tcp": lambda paced: run_zmq(f"tcp://127.0.0.1:{args.port}", args.ticks, paced),
        "zmq-ipc": lambda paced: run_zmq(f"ipc://{ipc}", args.ticks, paced),
        "zenoh-peer": lambda paced: run_zenoh(args.port + 1 + paced, args.ticks, paced),
        "shm-poll": lambda paced: run_shm(args.ticks, paced),
    }
    results: dict[str, dict[str, Any]] = {}
    for mode, paced in (("fast", False), ("paced_100hz", True)):
        for name, run in candidates.items():
            results.setdefault(name, {})[mode] = summary(run(paced))
            print(f"{name} {mode}: {results[name][mode]}", file=sys.stderr)
        fastest = min(results[n][mode]["median_us"] for n in candidates)
        for name in candidates:
            median = results[name][mode]["median_us"]
            results[name][mode]["median_ratio_to_fastest"] = round(median / fastest, 2)
    out = {
        "benchmark": "bench_transport",
        "command": " ".join(["python", "benchmarks/bench_transport.py", *sys.argv[1:]]),
        "machine": machine(),
        "load": os.getloadavg(),
        "ticks": args.ticks,
        "warm_up": WARM_UP,
        "tick_bytes": TICK_BYTES,
        "command_bytes": COMMAND_BYTES,
        "paced_period_s": PERIOD,
        "libraries": {
            "pyzmq": {
                "version": _version("pyzmq"),
                "libzmq": _libzmq(),
                "installed_mb": installed_mb("pyzmq"),
            },
            "eclipse-zenoh": {
                "version": _version("eclipse-zenoh"),
                "installed_mb": installed_mb("eclipse-zenoh"),
            },
        },
        "round_trip": results,
    }
    text = json.dumps(out, indent=2)
    print(text)
    if args.output:
        Path(args.output).write_text(text + "\n", encoding="utf-8")


def _version(distribution: str) -> str | None:
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None


def _libzmq() -> str | None:
    try:
        import zmq
    except ImportError:
        return None
    return zmq.zmq_version()


if __name__ == "__main__":
    main()
