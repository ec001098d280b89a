"""PUB/SUB streams: a thread-safe publisher and a gap-counting subscriber."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable

import zmq

from .auth import require_keys_off_loopback
from .protocol import ProtocolError, StreamMessage, encode_stream

HEARTBEAT_PREFIX = "hb."
_SNDMORE = int(zmq.SNDMORE)
# A publisher sends each frame with the send of zmq.Socket's base class, the compiled backend's
# (zmq.backend.Socket, in pyzmq's backend API): zmq.Socket.send only adds the routing_id / group
# options of SERVER and RADIO sockets on top of it, and costs 5,300 instructions more a ReSkin
# reading (3 frames; 7,200 instead of 12,500, callgrind; send_multipart 36,700): 8 % of the
# daemon's work at 400 Hz (issue 9). pyproject.toml keeps pyzmq below 28, where that base class is
# what this uses; should a release move it, this falls back to the documented zmq.Socket.send
# (tests/test_protocol.py checks which one runs).
_backend_socket = getattr(zmq.backend, "Socket", None)
_send_frame = (_backend_socket.send if isinstance(_backend_socket, type) and issubclass(zmq.Socket, _backend_socket)
               else zmq.Socket.send)

# High-water marks, in messages (docs/architecture.md, "Streams and slow readers"). A
# publisher queues at most SEND_HWM messages for each subscriber that does not read
# (5 s of ReSkin batches at 400 Hz, ~1.5 MB) and drops the rest for that subscriber
# only; the subscriber counts them from the gaps in ``seq`` (``missed``). A daemon
# with big messages sets a smaller ``Daemon.stream_hwm`` (the camera: 2 s of frames).
SEND_HWM = 2000
RECV_HWM = 10_000


def context() -> zmq.Context:
    return zmq.Context.instance()


class Publisher:
    """One PUB socket; numbers every topic's messages from 0.

    Several threads of a daemon publish (the device thread, the heartbeat),
    so sends go through a lock: ZeroMQ sockets must not be used concurrently.
    """

    def __init__(self, endpoint: str, src: str, ctx: zmq.Context | None = None, hwm: int = SEND_HWM,
                 keys=None):
        self.endpoint, self.src = endpoint, src
        self._sock = (ctx or context()).socket(zmq.PUB)
        self._sock.setsockopt(zmq.SNDHWM, hwm)
        self._sock.setsockopt(zmq.LINGER, 0)
        if keys is not None:          # hw_daemons.auth.ServerKeys: CurveZMQ, allow-listed subscribers only
            keys.apply(self._sock)
        try:
            self._sock.bind(endpoint)
        except zmq.ZMQError as exc:
            self._sock.close()
            raise OSError(f"cannot bind stream endpoint {endpoint}: {exc}") from None
        self._lock = threading.Lock()
        self._seq: dict[str, int] = {}

    def publish(self, topic: str, arrays: dict | None = None, fields: dict | None = None,
                t_mono: float | None = None, t_wall: float | None = None) -> int:
        with self._lock:
            seq = self._seq.get(topic, 0)
            self._seq[topic] = seq + 1
            frames = encode_stream(topic, self.src, seq, time.monotonic() if t_mono is None else t_mono,
                                   time.time() if t_wall is None else t_wall, arrays or {}, fields or {})
            sock = self._sock
            for frame in frames[:-1]:  # send_multipart's flag enums cost more than the send at 400 Hz
                _send_frame(sock, frame, _SNDMORE)
            _send_frame(sock, frames[-1])
        return seq

    def close(self) -> None:
        with self._lock:
            self._sock.close(0)


class Subscriber:
    """Subscribes to exact topics on one or more endpoints (with ``keys``, a CurveZMQ client).

    ZeroMQ filters by prefix, so a subscription to ``reskin`` would also get
    ``reskin.tare``; ``recv`` keeps only the topics asked for. Per (source,
    topic) it checks that sequence numbers follow each other and counts the
    messages missed (``gaps`` events, ``missed`` messages) and undecodable ones.
    """

    def __init__(self, endpoints: str | Iterable[str], topics: Iterable[str],
                 ctx: zmq.Context | None = None, prefix_topics: Iterable[str] = (), hwm: int = RECV_HWM,
                 keys=None):
        endpoints = [endpoints] if isinstance(endpoints, str) else list(endpoints)
        for ep in endpoints:
            require_keys_off_loopback(ep, keys, "subscriber")
        self._sock = (ctx or context()).socket(zmq.SUB)
        self._sock.setsockopt(zmq.RCVHWM, hwm)
        self._sock.setsockopt(zmq.LINGER, 0)
        if keys is not None:          # hw_daemons.auth.ClientKeys
            keys.apply(self._sock)
        self.topics = set(topics)
        self.prefix_topics = tuple(prefix_topics)
        for t in list(self.topics) + list(self.prefix_topics):
            self._sock.setsockopt(zmq.SUBSCRIBE, t.encode())
        for ep in endpoints:
            self._sock.connect(ep)
        self._last_seq: dict[tuple[str, str], int] = {}
        self.received = 0
        self.gaps = 0
        self.missed = 0
        self.malformed = 0
        self.last_error: str | None = None

    def _wanted(self, topic: str) -> bool:
        return topic in self.topics or (bool(self.prefix_topics) and topic.startswith(self.prefix_topics))

    def recv(self, timeout: float | None = None) -> StreamMessage | None:
        """The next wanted message, or None after ``timeout`` seconds (None = wait forever)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not self._sock.poll(None if wait is None else int(wait * 1000)):
                return None
            frames = self._sock.recv_multipart(copy=True)
            topic = frames[0].decode("utf-8", "replace")
            if not self._wanted(topic):
                continue
            try:
                msg = StreamMessage.decode(frames)
            except ProtocolError as exc:
                self.malformed += 1
                self.last_error = str(exc)
                continue
            self._track(msg)
            return msg

    def _track(self, msg: StreamMessage) -> None:
        key = (msg.src, msg.topic)
        last = self._last_seq.get(key)
        if last is not None and msg.seq > last + 1:
            self.gaps += 1
            self.missed += msg.seq - last - 1
        # a seq that goes back means the daemon restarted: start counting afresh
        self._last_seq[key] = msg.seq
        self.received += 1

    def close(self) -> None:
        self._sock.close(0)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
