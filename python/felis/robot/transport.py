"""The robot link's transport: ZeroMQ sockets, where they may listen, and their CURVE keys.

The robot side binds a ROUTER socket, the agent side connects a DEALER: messages are whole
(ZeroMQ frames them), either side may send at any time (a command never waits for a tick), and
a dead agent's ticks are dropped by the ROUTER instead of queueing.

Why pyzmq (benchmarks/bench_transport.py, docs/results/robot/bench-transport.json: round trips
of a 448-byte tick and its command between two processes, on a loaded 2-core machine): over
TCP on 127.0.0.1 its median was 103 us as fast as possible and 429 us paced at 100 Hz, 1.4x
and 2.9x the shared-memory floor's (72 and 148 us, which only works on one host), and half
eclipse-zenoh's in peer mode (201 and 844 us); the p99s, 4-18 ms for all four, were the other
process's load, not the transport. Every candidate stays far under a 10 ms period. pyzmq also
weighs 2.8 MB installed (zenoh 34 MB), has wheels for x86_64 and aarch64 Linux (as zenoh has),
and CURVE (elliptic-curve encryption and authentication by public key) built in, a mature
choice that robot middleware has used for a decade.

The robot side listens on 127.0.0.1 unless told otherwise; any other address needs CURVE keys
(:func:`curve_server`), so that only agents whose public keys the robot holds can drive it, and
the link is encrypted. The keys are ZeroMQ's certificate files, as
``zmq.auth.create_certificates(folder, name)`` writes them: ``name.key`` (public) and
``name.key_secret`` (public and secret).
"""

from __future__ import annotations

import ipaddress
import re
from pathlib import Path
from types import ModuleType
from typing import Any

from felis.errors import FelisError

try:
    import zmq
    import zmq.auth
    from zmq.auth.thread import ThreadAuthenticator
except ImportError:  # the robot extra is not installed: said when a link is made
    zmq = None  # type: ignore[assignment]

__all__ = [
    "DEFAULT_PORT",
    "RobotLinkError",
    "check_bind",
    "curve_client",
    "curve_server",
    "endpoint",
    "is_loopback",
    "load_keys",
    "require_zmq",
]

#: The port ``felis serve`` listens on unless told another.
DEFAULT_PORT = 5755


class RobotLinkError(FelisError):
    """The link cannot be made or has gone silent: no robot at the address, a refused
    handshake, a bind the robot side will not make."""


def require_zmq() -> ModuleType:
    """The ``zmq`` module, or a :class:`RobotLinkError` saying how to install it."""
    if zmq is None:
        raise RobotLinkError(
            "the robot link needs pyzmq, which is not installed: pip install 'felis[robot]'"
        )
    return zmq


def endpoint(host: str, port: int | str) -> str:
    """The ZeroMQ TCP endpoint of ``host`` and ``port`` (``"*"``: any free port; IPv6
    addresses in brackets)."""
    if ":" in host and not host.startswith("["):
        host = f"[{host}]"
    return f"tcp://{host}:{port}"


_TCP = re.compile(r"^tcp://(?P<host>\[[^\]]*\]|[^:/]*):(?P<port>\d+|\*)$")


def is_loopback(address: str) -> bool:
    """Whether ``address`` (a ``tcp://HOST:PORT`` endpoint) stays on this machine: 127.0.0.0/8,
    ::1 or ``localhost``. An ``ipc://`` endpoint is a file on this machine, so it does too."""
    if address.startswith("ipc://"):
        return True
    match = _TCP.match(address)
    if match is None:
        return False
    host = match["host"].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name, or "*": all interfaces
        return False


def check_bind(address: str, key: Path | None) -> None:
    """Refuses to listen on ``address`` off this machine without a key.

    Raises:
        RobotLinkError: ``address`` is not a ``tcp://HOST:PORT`` or ``ipc://`` endpoint, or it
            is reachable from other machines and no key was given.
    """
    if not (address.startswith("ipc://") or _TCP.match(address)):
        raise RobotLinkError(
            f"cannot listen on {address!r}: give an endpoint such as tcp://127.0.0.1:{DEFAULT_PORT}"
        )
    if key is None and not is_loopback(address):
        raise RobotLinkError(
            f"refusing to listen on {address} without an authentication key: anyone who can "
            "reach it could drive the robot. Give a CURVE secret key file (felis serve --key "
            "FILE; zmq.auth.create_certificates makes one) with the agents' public keys beside "
            "it, or listen on 127.0.0.1"
        )


def load_keys(path: Path, *, secret: bool) -> tuple[bytes, bytes | None]:
    """The public key (and with ``secret`` the secret key) of a ZeroMQ certificate file."""
    zmq_ = require_zmq()
    try:
        public, secret_key = zmq_.auth.load_certificate(str(path))
    except (OSError, ValueError) as err:
        raise RobotLinkError(f"cannot read the key file {path}: {err}") from None
    if secret and secret_key is None:
        raise RobotLinkError(
            f"{path} holds no secret key: give the .key_secret file, not the public .key"
        )
    return public, secret_key


def curve_server(context: Any, socket: Any, key: Path, clients: Path | None) -> Any:
    """Makes ``socket`` a CURVE server with the secret ``key``, accepting only the clients
    whose public keys (``*.key`` files) are in the folder ``clients`` (default: the key's own
    folder). Returns the authenticator's thread, to ``stop()`` when the socket closes."""
    public, secret = load_keys(key, secret=True)
    folder = clients if clients is not None else key.parent
    if not folder.is_dir():
        raise RobotLinkError(f"the folder of the agents' public keys, {folder}, does not exist")
    auth = ThreadAuthenticator(context)
    auth.start()
    auth.configure_curve(domain="*", location=str(folder))
    socket.curve_secretkey = secret
    socket.curve_publickey = public
    socket.curve_server = True
    return auth


def curve_client(socket: Any, server_key: Path, key: Path) -> None:
    """Makes ``socket`` a CURVE client of the server whose public key is in ``server_key``,
    with its own secret ``key``."""
    server_public, _ = load_keys(server_key, secret=False)
    public, secret = load_keys(key, secret=True)
    socket.curve_serverkey = server_public
    socket.curve_publickey = public
    socket.curve_secretkey = secret
