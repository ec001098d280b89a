"""The daemon framework: one device, its stream, its commands, its heartbeat.

A daemon runs three threads:

- the **device thread** calls ``poll()`` in a loop (read the device, publish);
- the **I/O thread** owns the command socket. It sleeps in a ``zmq.Poller``
  over the command socket and an inproc socket on which the worker posts its
  replies, with the time to the next heartbeat as the timeout: it validates
  requests, answers ``immediate`` commands at once (status, stop), hands the
  others to the worker, sends the worker's replies, and publishes the heartbeat;
- the **worker thread** runs ordinary commands one at a time, so a slow
  motion never blocks heartbeats or an emergency stop.

Nothing a client sends can crash it: a malformed request gets an error reply,
an exception in a handler becomes an ``internal`` error reply and is logged.
A thread that dies anyway (a bug) is the watchdog's: the daemon's ``failure``
says which thread and why, the heartbeat says ``state: failed``, ``failed`` is
set, and ``singulate daemons`` exits non-zero with the reason so a supervisor
restarts it, instead of living on half-dead.
"""

from __future__ import annotations

import inspect
import itertools
import logging
import queue
import threading
import time
import types
import typing
from typing import Any, Callable

import zmq

from . import protocol as P
from .commands import CommandServer
from .heartbeat import PERIOD_S, topic_for
from .streams import SEND_HWM, Publisher, context

_instances = itertools.count()


class DeviceError(Exception):
    """The device can't be opened or stopped answering; the message is one line for the operator."""


class CommandError(Exception):
    """Raise in a command handler to answer with an error code and message."""

    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code, self.message = code, message


class RealClock:
    """Monotonic seconds; what a real device's timestamps use."""

    def now(self) -> float:
        return time.monotonic()

    def sleep(self, dt: float) -> None:
        if dt > 0:
            time.sleep(dt)


def _name_os_thread(name: str) -> None:
    """Give the OS thread the daemon thread's name (``top -H``, /proc/PID/task/*/comm); Linux only."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(15, name.encode()[:15], 0, 0, 0)  # 15 = PR_SET_NAME
    except Exception:  # not Linux, or no libc: the name is a convenience
        pass


# ---------------------------------------------------------------- commands

def command(fn: Callable | None = None, *, immediate: bool = False, name: str | None = None):
    """Mark a method ``cmd_<name>`` as a command; its signature is the argument schema."""

    def mark(f):
        f._command = {"immediate": immediate, "name": name or f.__name__.removeprefix("cmd_")}
        return f

    return mark(fn) if fn is not None else mark


def _type_ok(value: Any, tp: Any) -> bool:
    if tp is inspect.Parameter.empty or tp is Any:
        return True
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return any(_type_ok(value, t) for t in typing.get_args(tp))
    if tp is type(None):
        return value is None
    if tp is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if origin in (list, tuple):
        args = typing.get_args(tp)
        return isinstance(value, (list, tuple)) and (not args or all(_type_ok(v, args[0]) for v in value))
    if origin is dict:
        return isinstance(value, dict)
    if isinstance(tp, type):
        return isinstance(value, tp)
    return True


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


class _Command:
    def __init__(self, daemon: "Daemon", method: Callable):
        self.method = method
        self.name = method._command["name"]
        self.immediate = method._command["immediate"]
        self.sig = inspect.signature(method)
        try:
            self.hints = typing.get_type_hints(method)
        except Exception:  # unresolved annotation: skip type checks rather than refuse to start
            self.hints = {}

    def bind(self, args: dict) -> dict:
        """Check the arguments against the signature; ``CommandError(bad_argument)`` names the culprit."""
        params = self.sig.parameters
        extra = sorted(set(args) - set(params))
        if extra:
            allowed = ", ".join(params) or "none"
            raise CommandError(P.BAD_ARGUMENT,
                               f"{self.name}: unknown argument {P.brief(extra[0])} (takes: {allowed})")
        for pname, param in params.items():
            if pname not in args:
                if param.default is inspect.Parameter.empty:
                    raise CommandError(P.BAD_ARGUMENT, f"{self.name}: missing argument '{pname}'")
                continue
            tp = self.hints.get(pname, param.annotation)
            if not _type_ok(args[pname], tp):
                raise CommandError(
                    P.BAD_ARGUMENT,
                    f"{self.name}: argument '{pname}' = {P.brief(args[pname])} should be {_type_name(tp)}",
                )
        return args

    def describe(self) -> dict:
        return {
            "immediate": self.immediate,
            "args": {
                n: {"type": _type_name(self.hints.get(n, p.annotation)),
                    **({} if p.default is inspect.Parameter.empty else {"default": p.default})}
                for n, p in self.sig.parameters.items()
            },
        }


# ---------------------------------------------------------------- daemon

class Daemon:
    """Base class of every device daemon. See docs/architecture.md for the contract."""

    topic = ""                 # the data stream's topic; subclasses set it
    poll_idle_s = 0.005        # sleep between polls when poll() says there was nothing to do
    requests_per_round = 64    # requests handled between two looks at the heartbeat and the replies
    stream_hwm = SEND_HWM      # messages queued per subscriber that does not read (streams.SEND_HWM)

    def __init__(self, name: str, pub_endpoint: str, cmd_endpoint: str, clock=None,
                 device: str = "", heartbeat_period: float = PERIOD_S):
        self.name = name
        self.pub_endpoint, self.cmd_endpoint = pub_endpoint, cmd_endpoint
        self.clock = clock or RealClock()
        self.device = device
        self.heartbeat_period = heartbeat_period
        self.log = logging.getLogger(f"singulate.{name}")
        self.state = "starting"
        self.last_error: str | None = None
        self.counters = {"frames": 0, "drops": 0, "parse_errors": 0}
        self.health: dict = {}
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._jobs: queue.Queue = queue.Queue()
        self._done: queue.Queue = queue.Queue()
        self._busy = threading.Event()
        self._replies_endpoint = f"inproc://singulate-{name}-replies-{next(_instances)}"
        self._replies_in: zmq.Socket | None = None
        self.failed = threading.Event()   # set by the watchdog when a thread died
        self.failure: str | None = None   # which thread, and why
        self._rate = (0.0, 0, 0.0)  # (clock time, frames, rate_hz) for the heartbeat's rate
        self.pub: Publisher | None = None
        self.server: CommandServer | None = None
        self.keys = None                  # hw_daemons.auth.ServerKeys: CurveZMQ on both sockets
        self.commands: dict[str, _Command] = {}
        for attr in dir(type(self)):
            fn = getattr(self, attr, None)
            if callable(fn) and hasattr(fn, "_command"):
                c = _Command(self, fn)
                self.commands[c.name] = c

    # -- hooks for subclasses
    def open(self) -> None:
        """Open the device; raise DeviceError with a one-line reason if it can't be."""

    def close(self) -> None:
        """Release the device."""

    def poll(self) -> bool | None:
        """Do one round of device work (≤ ~10 ms). Return False when idle, to sleep a little."""
        return False

    def status(self) -> dict:
        """Extra fields for the heartbeat and the status command."""
        return {}

    # -- for subclasses
    def publish(self, arrays: dict | None = None, fields: dict | None = None,
                t_mono: float | None = None, t_wall: float | None = None, topic: str | None = None) -> int:
        return self.pub.publish(topic or self.topic, arrays, fields,
                                self.clock.now() if t_mono is None else t_mono, t_wall)

    def error(self, message: str) -> None:
        """Record an error for the heartbeat (and the log) without stopping."""
        self.last_error = message
        self.log.warning(message)

    @property
    def stopping(self) -> bool:
        return self._stop.is_set()

    # -- built-in commands
    @command(immediate=True)
    def cmd_ping(self) -> dict:
        return {"daemon": self.name, "t_mono": self.clock.now(), "t_wall": time.time()}

    @command(immediate=True)
    def cmd_status(self) -> dict:
        return self.heartbeat_fields()

    @command(immediate=True)
    def cmd_help(self) -> dict:
        return {name: c.describe() for name, c in sorted(self.commands.items())}

    def heartbeat_fields(self) -> dict:
        now = self.clock.now()
        t0, f0, rate = self._rate
        frames = self.counters["frames"]
        if now - t0 >= 0.25:
            rate = (frames - f0) / (now - t0) if t0 else 0.0
            self._rate = (now, frames, rate)
        fields = {
            "daemon": self.name, "state": self.state, "rate_hz": round(rate, 2),
            **self.counters, "last_error": self.last_error, "health": self.health,
            "device": self.device, "period_s": self.heartbeat_period, "busy": self._busy.is_set(),
        }
        try:
            fields.update(self.status())
        except Exception as exc:  # a status hook must never take the heartbeat down
            fields["status_error"] = repr(exc)
        return fields

    def publish_heartbeat(self) -> None:
        self.pub.publish(topic_for(self.name), fields=self.heartbeat_fields(), t_mono=self.clock.now())

    # -- lifecycle
    def start(self) -> None:
        """Bind, open the device and start the threads. Raises OSError / DeviceError.

        Beyond loopback the daemon needs ``self.keys`` (``hw_daemons.auth.ServerKeys``,
        set by the runner from the config) and refuses to start without them.
        """
        from .auth import AuthError, require_keys_off_loopback

        try:
            for ep in (self.pub_endpoint, self.cmd_endpoint):
                require_keys_off_loopback(ep, self.keys, self.name)
        except AuthError as exc:
            raise DeviceError(str(exc)) from None
        self.pub = Publisher(self.pub_endpoint, self.name, hwm=self.stream_hwm, keys=self.keys)
        try:
            self.server = CommandServer(self.cmd_endpoint, keys=self.keys)
        except OSError:
            self.pub.close()
            raise
        try:
            self.open()
        except Exception:
            self.pub.close()
            self.server.close()
            raise
        if self.state == "starting":
            self.state = "running"
        self._replies_in = context().socket(zmq.PULL)
        self._replies_in.bind(self._replies_endpoint)
        for target, tname in ((self._device_loop, "device"), (self._io_loop, "io"), (self._work_loop, "worker")):
            t = threading.Thread(target=self._watched(target, f"{self.name}-{tname}"),
                                 name=f"{self.name}-{tname}", daemon=True)
            t.start()
            self._threads.append(t)
        self.log.info("%s up: stream %s, commands %s%s", self.name, self.pub_endpoint, self.cmd_endpoint,
                      f", device {self.device}" if self.device else "")

    def stop(self) -> None:
        self._stop.set()
        self._jobs.put(None)
        self._post_wakeup()
        for t in self._threads:
            t.join(timeout=3.0)
        try:
            self.close()
        except Exception as exc:
            self.log.warning("closing %s: %s", self.name, exc)
        if self.failure is None:
            self.state = "stopped"
        if self.pub:
            try:
                self.publish_heartbeat()
            except Exception:
                self._publish_failure_heartbeat()
            self.pub.close()
        if self.server:
            self.server.close()

    # -- watchdog
    def _watched(self, target: Callable[[], None], thread: str) -> Callable[[], None]:
        def run():
            _name_os_thread(thread)
            try:
                target()
            except BaseException as exc:  # noqa: BLE001 -- whatever killed it, say so
                self._thread_died(thread, f"{exc.__class__.__name__}: {P.clip(str(exc))}", exc)
                return
            if not self._stop.is_set():
                self._thread_died(thread, "returned while the daemon runs", None)
        return run

    def _thread_died(self, thread: str, why: str, exc: BaseException | None) -> None:
        self.failure = f"thread {thread} died: {why}"
        self.state = "failed"
        self.last_error = self.failure
        self.log.critical("%s", self.failure, exc_info=exc)
        self._publish_failure_heartbeat()
        self.failed.set()

    def _publish_failure_heartbeat(self) -> None:
        if self.pub is None:
            return
        try:
            self.publish_heartbeat()
        except Exception:  # the heartbeat's own fields may be what broke: say the least that is true
            try:
                self.pub.publish(topic_for(self.name), t_mono=time.monotonic(), fields={
                    "daemon": self.name, "state": self.state, "last_error": self.last_error,
                    "period_s": self.heartbeat_period, "device": self.device})
            except Exception:
                self.log.exception("%s: no heartbeat could be published", self.name)

    def _post_wakeup(self) -> None:
        """Wake the I/O thread from any thread (a socket of the caller's own, as ZeroMQ wants)."""
        if self._replies_in is None:
            return
        s = context().socket(zmq.PUSH)
        s.setsockopt(zmq.LINGER, 200)
        try:
            s.connect(self._replies_endpoint)
            s.send(b"", zmq.NOBLOCK)
        except zmq.ZMQError:
            pass
        finally:
            s.close()

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()

    # -- threads
    def _device_loop(self) -> None:
        if type(self).poll is Daemon.poll:  # no device work (the world daemon): no wake-ups for nothing
            self._stop.wait()
            return
        while not self._stop.is_set():
            try:
                worked = self.poll()
            except Exception as exc:  # keep the daemon up; a driver reports its own device errors
                self.error(f"device loop: {exc.__class__.__name__}: {exc}")
                self.log.debug("device loop", exc_info=True)
                worked = False
                self._stop.wait(0.1)
            if worked is False:
                self._stop.wait(self.poll_idle_s)

    def _work_loop(self) -> None:
        done = context().socket(zmq.PUSH)   # tells the I/O thread a reply waits in self._done
        done.setsockopt(zmq.LINGER, 0)
        done.connect(self._replies_endpoint)
        try:
            while True:
                job = self._jobs.get()
                if job is None:
                    return
                envelope, req_id, cmd, args = job
                self._done.put((envelope, req_id, *self._run(cmd, args)))
                self._busy.clear()
                done.send(b"")
        finally:
            done.close()

    def _run(self, cmd: _Command, args: dict) -> tuple[Any, tuple[str, str] | None]:
        try:
            return P.to_jsonable(cmd.method(**args)), None
        except CommandError as exc:
            return None, (exc.code, exc.message)
        except DeviceError as exc:
            self.error(f"{cmd.name}: {exc}")
            return None, (P.DEVICE_ERROR, str(exc))
        except Exception as exc:
            self.log.exception("command %s failed", cmd.name)
            return None, (P.INTERNAL, f"{cmd.name}: {exc.__class__.__name__}: {P.clip(str(exc))}")

    def _io_loop(self) -> None:
        server, replies_in = self.server, self._replies_in
        poller = zmq.Poller()
        poller.register(server.socket, zmq.POLLIN)
        poller.register(replies_in, zmq.POLLIN)
        next_hb = time.monotonic()
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if now >= next_hb:
                    self.publish_heartbeat()
                    next_hb = now + self.heartbeat_period
                ready = dict(poller.poll(max(0.0, next_hb - time.monotonic()) * 1000))
                if replies_in in ready:
                    self._send_replies()
                if server.socket in ready:
                    for _ in range(self.requests_per_round):
                        if not server.socket.getsockopt(zmq.EVENTS) & zmq.POLLIN:
                            break
                        got = server.recv()
                        if got is not None:
                            self._dispatch_safely(*got)
        finally:
            replies_in.close(0)

    def _send_replies(self) -> None:
        while True:  # the wake-up tokens, then the replies they announce
            try:
                self._replies_in.recv(zmq.NOBLOCK)
            except zmq.Again:
                break
        while True:
            try:
                envelope, req_id, result, err = self._done.get_nowait()
            except queue.Empty:
                return
            self.server.reply(envelope, req_id, result, err)

    def _dispatch_safely(self, envelope, req: dict) -> None:
        try:
            self._dispatch(envelope, req)
        except Exception as exc:  # a bug in dispatch is this request's error, never the thread's death
            self.log.exception("dispatching %s", P.brief(req.get("cmd")))
            self.server.reply(envelope, req["id"], error=(
                P.INTERNAL, f"{self.name}: {exc.__class__.__name__}: {P.clip(str(exc))}"))

    def _dispatch(self, envelope, req: dict) -> None:
        req_id, name = req["id"], req["cmd"]
        cmd = self.commands.get(name)
        if cmd is None:
            known = ", ".join(sorted(self.commands))
            self.server.reply(envelope, req_id, error=(P.UNKNOWN_COMMAND,
                                                       f"{self.name} has no command {P.brief(name)} (has: {known})"))
            return
        try:
            args = cmd.bind(req["args"])
        except CommandError as exc:
            self.server.reply(envelope, req_id, error=(exc.code, exc.message))
            return
        if cmd.immediate:
            result, err = self._run(cmd, args)
            self.server.reply(envelope, req_id, result, err)
            return
        if self._busy.is_set():
            self.server.reply(envelope, req_id, error=(P.BUSY, f"{self.name} is busy with another command"))
            return
        self._busy.set()
        self._jobs.put((envelope, req_id, cmd, args))
