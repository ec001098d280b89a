"""Request/reply commands: a ROUTER server half and a Lazy Pirate client.

The client (zguide's "Lazy Pirate") sends on a REQ socket, waits with a
timeout, and on silence throws the socket away and resends the *same*
request id. The server remembers recent replies by id, so a resent request
is answered from memory and never executed twice: a retried "move down 2 cm"
must not move 4 cm.
"""

from __future__ import annotations

import itertools
import os
import threading
import time
from collections import OrderedDict

import zmq

from .protocol import (
    BAD_REQUEST, INTERNAL, ProtocolError, clip, decode_reply, decode_request, encode_reply, encode_request,
)
from .streams import context


class CommandFailed(Exception):
    """The daemon answered with an error."""

    def __init__(self, code: str, message: str, daemon: str = ""):
        super().__init__(f"{daemon + ': ' if daemon else ''}{message} [{code}]")
        self.code, self.message, self.daemon = code, message, daemon


class DaemonUnavailable(Exception):
    """No reply after all retries: the daemon is down or hung."""


class CommandServer:
    """The daemon's side: a ROUTER socket read from one thread.

    ``recv()`` returns ``(envelope, request)`` for a request that passed
    :func:`~hw_daemons.protocol.decode_request`'s checks; any other is answered
    with ``bad_request`` at once (or dropped and counted when it can't even be
    routed back). Replies may be sent later, from the same thread.

    Replies are remembered per client and request id -- the client is its
    routing id, which :class:`CommandClient` keeps across the sockets of its
    retries -- so a retry is answered from memory and never run twice, and
    another client that happens to send the same id is never handed that
    reply. The memory is bounded in bytes (``remember_bytes``) and in count.
    """

    #: a frame above this is refused by ZeroMQ itself (the connection drops); between
    #: protocol.MAX_REQUEST_BYTES and this, the request gets a ``bad_request`` reply
    TRANSPORT_MAX_BYTES = 64 * 1024 * 1024

    def __init__(self, endpoint: str, ctx: zmq.Context | None = None, remember: int = 256,
                 remember_bytes: int = 1024 * 1024, keys=None):
        self.endpoint = endpoint
        self._sock = (ctx or context()).socket(zmq.ROUTER)
        self._sock.setsockopt(zmq.LINGER, 0)
        self._sock.setsockopt(zmq.ROUTER_HANDOVER, 1)   # a client's retry socket takes over its routing id
        self._sock.setsockopt(zmq.MAXMSGSIZE, self.TRANSPORT_MAX_BYTES)
        if keys is not None:          # hw_daemons.auth.ServerKeys: CurveZMQ, allow-listed clients only
            keys.apply(self._sock)
        try:
            self._sock.bind(endpoint)
        except zmq.ZMQError as exc:
            self._sock.close()
            raise OSError(f"cannot bind command endpoint {endpoint}: {exc}") from None
        self._replies: OrderedDict[tuple, bytes] = OrderedDict()
        self._in_flight: dict[tuple, list[bytes]] = {}
        self._remember, self._remember_bytes = remember, remember_bytes
        self.remembered_bytes = 0
        self.malformed = 0
        self.dropped = 0
        self.joined = 0        # retries that arrived while their request ran: one reply answers both
        self.last_error: str | None = None

    @property
    def socket(self) -> zmq.Socket:
        """The ROUTER socket, for the daemon's poller."""
        return self._sock

    def recv(self, timeout: float = 0.0) -> tuple[list[bytes], dict] | None:
        """One request if one is waiting (or arrives within ``timeout`` s), else None."""
        if timeout and not self._sock.poll(int(timeout * 1000)):
            return None
        try:
            frames = self._sock.recv_multipart(zmq.NOBLOCK)
        except zmq.Again:
            return None
        # A REQ peer's envelope is [identity, b"", body]; anything else is not ours.
        if len(frames) < 3 or frames[-2] != b"":
            self.dropped += 1
            self.last_error = f"unroutable message with {len(frames)} frame(s) dropped"
            return None
        envelope, body = frames[:-1], frames[-1]
        try:
            req = decode_request(body)
        except ProtocolError as exc:
            self.malformed += 1
            self.last_error = str(exc)
            self._send(envelope, encode_reply("", error=(exc.code, str(exc))))
            return None
        key = self._key(envelope, req["id"])
        if key is not None and key in self._replies:  # a retry of something already answered
            self._send(envelope, self._replies[key])
            return None
        if key is not None and key in self._in_flight:  # a retry of something still running: answer when done
            self._in_flight[key] = envelope
            self.joined += 1
            return None
        if key is not None:
            self._in_flight[key] = envelope
        return envelope, req

    @staticmethod
    def _key(envelope: list[bytes], req_id: str) -> tuple | None:
        return (tuple(envelope), req_id) if req_id else None

    def reply(self, envelope: list[bytes], req_id: str, result=None, error: tuple[str, str] | None = None) -> None:
        try:
            body = encode_reply(req_id, result, error)
        except Exception as exc:  # a handler returned something msgpack can't carry
            body = encode_reply(req_id, error=(INTERNAL, f"reply not encodable: {exc.__class__.__name__}: "
                                                         f"{clip(str(exc))}"))
        key = self._key(envelope, req_id)
        if key is not None:
            envelope = self._in_flight.pop(key, envelope)
            self._remember_reply(key, body)
        self._send(envelope, body)

    def _remember_reply(self, key: tuple, body: bytes) -> None:
        if len(body) > self._remember_bytes:
            return  # only an immediate command (status, help) answers this much; they are safe to rerun
        self._replies[key] = body
        self.remembered_bytes += len(body)
        while len(self._replies) > self._remember or self.remembered_bytes > self._remember_bytes:
            _, old = self._replies.popitem(last=False)
            self.remembered_bytes -= len(old)

    def _send(self, envelope: list[bytes], body: bytes) -> None:
        try:
            self._sock.send_multipart([*envelope, body], zmq.NOBLOCK)
        except zmq.ZMQError as exc:  # the peer went away, or its queue is full: count it
            self.dropped += 1
            self.last_error = f"reply not sent: {exc}"

    def close(self) -> None:
        self._sock.close(0)


_ids = itertools.count(1)


class CommandClient:
    """Send commands to one daemon with timeout and retries.

    ``call(cmd, **args)`` returns the reply's ``result`` dict, raises
    ``CommandFailed`` for an error reply and ``DaemonUnavailable`` when no
    reply came after ``retries`` attempts. One client per thread.
    """

    def __init__(self, endpoint: str, timeout: float = 2.0, retries: int = 3, name: str = "",
                 ctx: zmq.Context | None = None, keys=None):
        from .auth import require_keys_off_loopback

        require_keys_off_loopback(endpoint, keys, f"{name or 'command'} client")
        self.endpoint, self.timeout, self.retries = endpoint, timeout, retries
        self._keys = keys             # hw_daemons.auth.ClientKeys, or None on loopback
        self.name = name or endpoint
        self._ctx = ctx or context()
        self._sock: zmq.Socket | None = None
        self._lock = threading.Lock()
        # The client's identity at the server: one per client, kept by every socket of its
        # retries, so the server's reply memory answers a retry and nobody else.
        self._routing_id = b"c" + os.urandom(15)

    def _socket(self) -> zmq.Socket:
        if self._sock is None:
            self._sock = self._ctx.socket(zmq.REQ)
            self._sock.setsockopt(zmq.LINGER, 0)
            self._sock.setsockopt(zmq.ROUTING_ID, self._routing_id)
            if self._keys is not None:
                self._keys.apply(self._sock)
            self._sock.connect(self.endpoint)
        return self._sock

    def _drop_socket(self) -> None:
        if self._sock is not None:
            self._sock.close(0)
            self._sock = None

    def call(self, cmd: str, timeout: float | None = None, retries: int | None = None, **args) -> dict:
        timeout = self.timeout if timeout is None else timeout
        retries = self.retries if retries is None else retries
        req_id = f"{os.getpid()}-{id(self):x}-{next(_ids)}"
        body = encode_request(req_id, cmd, args)
        with self._lock:
            for _ in range(max(1, retries)):
                sock = self._socket()
                # A server that refused the handshake (no key, a key not on its list) makes libzmq
                # drop the connection's pipe, and a REQ send then waits for a peer forever: give
                # the send the call's timeout, and a send that could not go counts as no reply.
                sock.setsockopt(zmq.SNDTIMEO, max(1, int(timeout * 1000)))
                try:
                    sock.send(body)
                except zmq.Again:
                    self._drop_socket()
                    continue
                deadline = time.monotonic() + timeout
                while True:
                    left = deadline - time.monotonic()
                    if left <= 0 or not sock.poll(int(left * 1000)):
                        break
                    try:
                        rep = decode_reply(sock.recv())
                    except ProtocolError as exc:
                        self._drop_socket()
                        raise CommandFailed(exc.code, str(exc), self.name) from None
                    if rep.get("id") not in (req_id, ""):
                        continue  # a late answer to an earlier request; REQ won't give us one, but be safe
                    if rep["ok"]:
                        return rep.get("result") or {}
                    err = rep.get("error") or {}
                    raise CommandFailed(err.get("code", BAD_REQUEST), err.get("message", "error"), self.name)
                self._drop_socket()  # Lazy Pirate: a REQ socket that missed a reply is stuck; make a new one
        raise DaemonUnavailable(
            f"{self.name}: no reply to {cmd!r} from {self.endpoint} after {max(1, retries)} tries of {timeout:g} s"
        )

    def close(self) -> None:
        with self._lock:
            self._drop_socket()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
