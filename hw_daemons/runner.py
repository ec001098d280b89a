"""``singulate daemons``: build every enabled daemon from the config and run them headless.

They run until SIGINT or SIGTERM, or, with ``parent_pid`` (``--parent-pid``,
how ``singulate demo`` starts them), until that process is gone, SIGKILL
included: a watch thread notices within ``PARENT_CHECK_S`` that the parent
changed. On the way out the arm is halted first, then every daemon stops and
frees its ports.
"""

from __future__ import annotations

import importlib
import logging
import os
import signal
import sys
import threading

from .config import DEVICE_DAEMONS, Config
from .daemon import DeviceError

log = logging.getLogger("singulate.daemons")


def setup_logging(config: Config) -> None:
    handlers: list[logging.Handler] = [logging.StreamHandler(sys.stderr)]
    if config.logging.file:
        handlers.append(logging.FileHandler(config.logging.file))
    logging.basicConfig(level=config.logging.level.upper(), handlers=handlers, force=True,
                        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s")


def make_world(config: Config):
    """The one simulated world all simulated backends share, or None on an all-real rig."""
    if not any(config.daemon(n).backend == "sim" for n in DEVICE_DAEMONS if n in config.daemons):
        return None
    from .world import SimClock, World

    sim = config.sim
    return World(seed=sim.seed, cloth=sim.cloth, clock=SimClock(speed=sim.speed), start=sim.start)


def build_daemons(config: Config, world=None) -> list:
    daemons = []
    for name in config.daemons:
        if name == "world":
            if world is None:
                continue
            from .world_daemon import build
        else:
            build = importlib.import_module(f"hw_daemons.{name}.daemon").build
        daemons.append(build(config, world) if name == "world" else build(config, world=world))
    return daemons


#: How often (s) the daemons look whether the process that started them is still there.
PARENT_CHECK_S = 0.1


def watch_parent(parent_pid: int, stop: threading.Event) -> threading.Thread:
    """Set ``stop`` once ``parent_pid`` is no longer this process's parent (it died and
    this process was handed to init or a subreaper)."""
    def watch():
        while not stop.wait(PARENT_CHECK_S):
            if os.getppid() != parent_pid:
                log.warning("the process that started the daemons (pid %d) is gone: stopping",
                            parent_pid)
                stop.set()
                return
    thread = threading.Thread(target=watch, name="parent-watch", daemon=True)
    thread.start()
    return thread


def _halt_arm(daemons) -> None:
    """Stop any arm motion before the daemons go away (as the arm's stop button would)."""
    for d in daemons:
        if d.name == "franka":
            try:
                d.cmd_stop()
            except Exception as exc:
                log.warning("halting the arm on the way out: %s", exc)


#: exit code when a daemon's thread died (the watchdog): a supervisor should restart us
EXIT_THREAD_DIED = 3


def run(config: Config, stop: threading.Event | None = None, parent_pid: int | None = None) -> int:
    """Start every daemon, wait for SIGINT/SIGTERM, ``stop``, or the death of ``parent_pid``;
    halt the arm and stop them all. Returns the exit code.

    A daemon whose thread died (its ``failed`` event, set by the watchdog in
    ``hw_daemons.daemon``) ends the run with ``EXIT_THREAD_DIED`` and the reason
    on stderr, rather than leaving a process up that no longer answers.
    """
    stop = stop or threading.Event()
    if parent_pid is not None and os.getppid() != parent_pid:
        print(f"singulate daemons: the parent process {parent_pid} is already gone", file=sys.stderr)
        return 2
    from .auth import AuthError, server_keys

    try:
        keys = server_keys(config)
    except AuthError as exc:
        print(f"singulate daemons: {exc}", file=sys.stderr)
        return 2
    world = make_world(config)
    try:
        daemons = build_daemons(config, world)
    except (DeviceError, ValueError, ImportError) as exc:
        print(f"singulate daemons: {exc}", file=sys.stderr)
        return 2
    for d in daemons:
        d.keys = keys
    started = []
    for d in daemons:
        try:
            d.start()
        except (DeviceError, OSError) as exc:
            print(f"singulate daemons: {d.name}: {exc}", file=sys.stderr)
            for s in reversed(started):
                s.stop()
            return 2
        started.append(d)
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    if parent_pid is not None:
        watch_parent(parent_pid, stop)
    log.info("running %s (%s); Ctrl-C stops", ", ".join(d.name for d in started),
             "simulated world" if world is not None else "real devices")
    failed = []
    try:
        while not stop.wait(0.1) and not failed:
            failed = [d for d in started if d.failed.is_set()]
    finally:
        _halt_arm(started)
        for d in reversed(started):
            d.stop()
        log.info("all daemons stopped")
    for d in failed:
        print(f"singulate daemons: {d.name}: {d.failure}; exiting so a supervisor can restart the daemons",
              file=sys.stderr)
    return EXIT_THREAD_DIED if failed else 0
