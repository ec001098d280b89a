"""Free loopback ports, for runs that must not collide with daemons already up (tests, benchmarks)."""

from __future__ import annotations

import socket


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_free(port: int) -> bool:
    """Whether TCP ``port`` on 127.0.0.1 can be bound now (no daemon holds it).

    Bound as ZeroMQ binds, with SO_REUSEADDR: connections of stopped daemons left in
    TIME_WAIT on the port (60 s) do not stop the next start, so they do not count.
    """
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_base_port(span: int = 10) -> int:
    """A base port with ``span`` free ports after it (each daemon takes two from ``network.base_port``)."""
    for _ in range(50):
        base = free_port()
        if base + span >= 65535:
            continue
        socks = []
        try:
            for p in range(base, base + span):
                s = socket.socket()
                socks.append(s)
                s.bind(("127.0.0.1", p))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free range of loopback ports")
