"""Command-line verbs to run and look inside the daemons: daemons, status, tap, call.

What ``rostopic``/``rosservice`` gave the original lab: every daemon's
heartbeat in one table, a stream's messages or its rate, one command.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import socket
import sys
import time
from urllib.parse import urlsplit

import numpy as np

from .auth import AuthError, client_keys
from .config import ConfigError, load_config
from .protocol import to_jsonable

# stream topic -> the daemon that publishes it
STREAMS = {"reskin": "reskin", "reskin.tare": "reskin", "arm": "franka", "gripper": "delta",
           "camera": "camera", "world": "world"}


def streams_of(cfg) -> list[str]:
    """The stream topics a configured (enabled) daemon publishes: what ``tap`` offers."""
    return [topic for topic, daemon in STREAMS.items() if daemon in cfg.reachable_daemons]


def quiet_on_closed_pipe(run):
    """``singulate tap reskin | head -1``: when the reader goes away, stop quietly (exit 0)."""
    @functools.wraps(run)
    def wrapped(args) -> int:
        try:
            code = run(args)
            sys.stdout.flush()
            return code
        except BrokenPipeError:
            # Python flushes stdout again at exit; point it at /dev/null so that flush is silent too
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            return 0
    return wrapped


def add_config_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="TOML", help="config file (default: built-in defaults)")
    p.add_argument("--sim", action="store_true", help="simulated devices (the default when no --config)")
    p.add_argument("--base-port", type=int, metavar="N", help="override network.base_port")


#: --config, --sim, --base-port, shared by daemons, status, tap and call (``parents=[CONFIG]``).
CONFIG = argparse.ArgumentParser(add_help=False)
add_config_arguments(CONFIG)


def config_from(args):
    sim = args.sim or not args.config
    cfg = load_config(args.config, sim=sim)
    if getattr(args, "base_port", None) is not None:      # 0 is refused by the config, not ignored
        cfg.set("network.base_port", args.base_port)
    return cfg


def _fail(verb: str, message: str, code: int = 1) -> int:
    print(f"singulate {verb}: {message}", file=sys.stderr)
    return code


# ---------------------------------------------------------------- daemons

def add_daemons_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, help="override sim.seed")
    p.add_argument("--speed", type=float, help="override sim.speed (simulated s per real s)")
    p.add_argument("--cloth", help="override sim.cloth")
    p.add_argument("--parent-pid", type=int, default=None, metavar="PID",
                   help="stop (halting the arm) when process PID, which started the daemons, is gone "
                        "(how `singulate demo` runs them)")


def run_daemons(args) -> int:
    from .runner import run, setup_logging

    if not args.sim and not args.config:
        args.sim = True
    try:
        cfg = config_from(args)
        for key, value in (("sim.seed", args.seed), ("sim.speed", args.speed), ("sim.cloth", args.cloth)):
            if value is not None:
                cfg.set(key, value)
    except ConfigError as exc:
        return _fail("daemons", str(exc), 2)
    setup_logging(cfg)
    return run(cfg, parent_pid=args.parent_pid)


# ---------------------------------------------------------------- status

def add_status_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--wait", type=float, default=1.6, metavar="S", help="listen this long for heartbeats")


def collect_status(cfg, wait: float) -> list[dict]:
    from .heartbeat import Liveness
    from .streams import HEARTBEAT_PREFIX, Subscriber

    names = cfg.reachable_daemons
    live = Liveness(cfg.daemons)
    with Subscriber([cfg.endpoint(n, "pub") for n in names], [], prefix_topics=[HEARTBEAT_PREFIX],
                    keys=client_keys(cfg)) as sub:
        deadline = time.monotonic() + wait
        while (left := deadline - time.monotonic()) > 0:
            msg = sub.recv(timeout=left)
            if msg is not None:
                live.observe(msg)
    return live.table()  # the simulator's world daemon appears only when heard from


@quiet_on_closed_pipe
def run_status(args) -> int:
    try:
        cfg = config_from(args)
        rows = collect_status(cfg, args.wait)
    except (ConfigError, AuthError) as exc:
        return _fail("status", str(exc), 2)
    if args.json:
        print(json.dumps(to_jsonable(rows), indent=2))
    else:
        cols = ["daemon", "liveness", "state", "rate_hz", "frames", "drops", "parse_errors", "last_error"]
        table = [[("" if r.get(c) is None else str(r.get(c))) for c in cols] for r in rows]
        widths = [max(len(c), *(len(t[i]) for t in table)) for i, c in enumerate(cols)]
        print("  ".join(c.ljust(w) for c, w in zip(cols, widths)))
        for t in table:
            print("  ".join(v.ljust(w) for v, w in zip(t, widths)))
    return 0 if all(r["liveness"] == "alive" for r in rows) else 1


# ---------------------------------------------------------------- tap

def add_tap_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("stream", help="stream topic: reskin, reskin.tare, arm, gripper, camera, world (those of"
                                  " the configured daemons) or hb.DAEMON")
    p.add_argument("--json", action="store_true", help="one JSON object per line, arrays as lists")
    p.add_argument("--count", type=int, metavar="N", help="exit after N messages")
    p.add_argument("--rate", action="store_true", help="print the measured rate, gaps and latency instead")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="give up after S seconds without a message (default: wait forever)")


def _values(a: np.ndarray) -> str:
    """An array's values in a line: all of a small one, the last row of a batch, else a summary."""
    if a.size <= 16 or (a.ndim == 2 and a.shape[1] <= 16):
        row, label = (a[-1], f"last of {a.shape[0]}: ") if a.ndim == 2 and a.shape[0] > 1 else (a, "")
        if row.size == 0:
            return "[]"
        text = np.array2string(np.asarray(row).ravel(), max_line_width=10**6, separator=" ",
                               formatter={"float_kind": lambda v: f"{v:.2f}"})
        return label + text
    if a.dtype.kind in "biuf" and a.size:
        return f"min {a.min():.4g} mean {a.mean():.4g} max {a.max():.4g}"
    return "..."


def _describe(msg) -> str:
    arrays = "  ".join(f"{k}{list(v.shape)} {_values(v)}" for k, v in msg.arrays.items())
    fields = json.dumps(to_jsonable(msg.fields))
    if len(fields) > 160:
        fields = fields[:157] + "..."
    return f"{msg.topic} #{msg.seq} from {msg.src} t={msg.t_mono:.4f}  {arrays}  {fields}"


@quiet_on_closed_pipe
def run_tap(args) -> int:
    from .streams import Subscriber

    try:
        cfg = config_from(args)
        keys = client_keys(cfg)
    except (ConfigError, AuthError) as exc:
        return _fail("tap", str(exc), 2)
    daemon = args.stream[3:] if args.stream.startswith("hb.") else STREAMS.get(args.stream)
    if daemon is None or daemon not in cfg.reachable_daemons:
        return _fail("tap", f"unknown stream '{args.stream}' (streams: {', '.join(streams_of(cfg))}, hb.DAEMON)", 2)
    try:
        sub = Subscriber(cfg.endpoint(daemon, "pub"), [args.stream], keys=keys)
    except AuthError as exc:
        return _fail("tap", str(exc), 2)
    with sub:
        try:
            return _tap(args, sub)
        finally:
            if sub.malformed:
                print(f"singulate tap: {sub.malformed} malformed message(s) on '{args.stream}' skipped"
                      f" (the last: {sub.last_error})", file=sys.stderr)


def _tap(args, sub) -> int:
    n = 0
    window_start, window_msgs, window_readings, lat = time.monotonic(), 0, 0, []
    try:
        while args.count is None or n < args.count:
            msg = sub.recv(timeout=args.timeout if not args.rate else 1.0)
            now_wall = time.time()
            if msg is None and not args.rate:
                return _fail("tap", f"no message on '{args.stream}' for {args.timeout:g} s")
            if args.rate:
                if msg is not None:
                    window_msgs += 1
                    n_readings = msg.fields.get("n", 1)
                    window_readings += n_readings if isinstance(n_readings, int) else 1
                    lat.append(now_wall - msg.t_wall)
                dt = time.monotonic() - window_start
                if dt >= 1.0:
                    lat.sort()
                    p50 = f"{1000 * lat[len(lat) // 2]:.2f} ms" if lat else "-"
                    print(f"{args.stream}: {window_msgs / dt:8.1f} msg/s {window_readings / dt:9.1f} readings/s"
                          f"  gaps {sub.gaps} (missed {sub.missed})  latency p50 {p50}"
                          f"  malformed {sub.malformed}", flush=True)
                    window_start, window_msgs, window_readings, lat = time.monotonic(), 0, 0, []
                    n += 1
                continue
            n += 1
            if args.json:
                print(json.dumps(to_jsonable({"topic": msg.topic, "src": msg.src, "seq": msg.seq,
                                              "t_mono": msg.t_mono, "t_wall": msg.t_wall,
                                              "fields": msg.fields, **msg.arrays})), flush=True)
            else:
                print(_describe(msg), flush=True)
    except KeyboardInterrupt:
        pass
    return 0


# ---------------------------------------------------------------- call

def add_call_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("daemon", help="reskin, franka, delta, world")
    p.add_argument("command", help="e.g. status, tare, move, close (try 'help')")
    p.add_argument("args", nargs="*", metavar="name=value", help="arguments; values are JSON (1, 0.5, true, [1,2]) or text")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S", help="seconds to wait for each try")
    p.add_argument("--json", action="store_true", help="print the result as JSON (the default is also JSON, indented)")


_NON_FINITE = {"nan": math.nan, "inf": math.inf, "+inf": math.inf, "-inf": -math.inf,
               "infinity": math.inf, "+infinity": math.inf, "-infinity": -math.inf}


def parse_call_args(items: list[str]) -> dict:
    """``name=value`` pairs; values are JSON, a spelling of NaN / infinity (any case), else text."""
    out = {}
    for item in items:
        name, sep, raw = item.partition("=")
        if not sep or not name:
            raise ValueError(f"argument '{item}' is not name=value")
        if raw.strip().lower() in _NON_FINITE:  # so dz=nan is the number the daemon refuses, like dz=NaN
            out[name] = _NON_FINITE[raw.strip().lower()]
            continue
        try:
            out[name] = json.loads(raw)
        except json.JSONDecodeError:
            out[name] = raw
    return out


def nothing_listens(endpoint: str, timeout: float = 1.0) -> bool:
    """True when a tcp:// endpoint refuses connections (or can't be reached within ``timeout``)."""
    url = urlsplit(endpoint)
    if url.scheme != "tcp" or url.port is None:
        return False
    try:
        with socket.create_connection((url.hostname, url.port), timeout=timeout):
            return False
    except OSError:
        return True


@quiet_on_closed_pipe
def run_call(args) -> int:
    from .commands import CommandClient, CommandFailed, DaemonUnavailable

    try:
        cfg = config_from(args)
        cmd_args = parse_call_args(args.args)
        keys = client_keys(cfg)
    except (ConfigError, ValueError) as exc:   # AuthError too
        return _fail("call", str(exc), 2)
    if args.daemon not in cfg.reachable_daemons:
        return _fail("call", f"no daemon '{args.daemon}' (configured: {', '.join(cfg.reachable_daemons)})", 2)
    endpoint = cfg.endpoint(args.daemon, "cmd")
    if nothing_listens(endpoint):
        return _fail("call", f"nothing listens on {endpoint} for {args.daemon}: are the daemons running"
                             " (singulate status)? Are --config / --base-port the ones they were started with?")
    try:
        client = CommandClient(endpoint, timeout=args.timeout, retries=2, name=args.daemon, keys=keys)
    except AuthError as exc:
        return _fail("call", str(exc), 2)
    with client as c:
        try:
            result = c.call(args.command, **cmd_args)
        except CommandFailed as exc:
            return _fail("call", str(exc))
        except DaemonUnavailable as exc:
            return _fail("call", f"{exc} (is it a singulate daemon, and are network.client_secret_key / "
                                 "server_public_key the keys it allows? singulate status shows which answer)")
    print(json.dumps(to_jsonable(result), indent=None if args.json else 2))
    return 0
