"""Start the operator station: ``singulate demo`` and ``singulate station``.

``singulate demo`` starts the simulated daemons as a child process
(``singulate daemons --sim --config ...``), waits until they answer, runs the
station against them and stops them on exit. ``singulate station`` connects to
daemons that already run (the robot PC). Both build the same engine and app,
so every screen behaves the same against the simulated world and the robot.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _add(parser: argparse.ArgumentParser, *flags: str, **kwargs) -> None:
    """Add an option unless the caller's parser already has it (e.g. a global --config)."""
    if any(f in parser._option_string_actions for f in flags):
        return
    parser.add_argument(*flags, **kwargs)


def _add_common_arguments(parser: argparse.ArgumentParser) -> None:
    _add(parser, "--config", default=None, metavar="TOML",
         help="config file (defaults for every key in hw_daemons/default_config.toml)")
    _add(parser, "--logs", default="logs", metavar="DIR",
         help="folder of session logs (default: ./logs)")
    _add(parser, "--models", default="models", metavar="DIR",
         help="folder of trained classifiers (default: ./models)")
    _add(parser, "--session", default=None, metavar="NAME",
         help="resume this session (or start it under this name); without it the station offers to resume the last one")
    _add(parser, "--cloth", default=None, metavar="NAME",
         help="cloth of a new session (gray_towel, white_towel, patterned_cloth)")
    _add(parser, "--operator", default=os.environ.get("USER", "operator"), metavar="NAME",
         help="operator's name written in a new session's log")


def add_demo_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``singulate demo`` (simulated daemons started as a child process)."""
    _add_common_arguments(parser)
    _add(parser, "--speed", type=float, default=None, metavar="X",
         help="simulated seconds per real second (default: the config's sim.speed)")
    _add(parser, "--base-port", type=int, default=None, metavar="PORT",
         help="first TCP port of the simulated daemons (default: the config's network.base_port)")
    _add(parser, "--ready-timeout", type=float, default=20.0, metavar="S",
         help="how long to wait for the daemons to come up (default 20 s)")


def add_station_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``singulate station`` (connect to daemons already running)."""
    _add_common_arguments(parser)


# -- the simulated daemons as a child process ---------------------------------------

def _singulate_command() -> list[str]:
    """How to run the ``singulate`` CLI from here: the installed script, else the module."""
    script = Path(sys.executable).with_name("singulate")
    if script.exists():
        return [str(script)]
    found = shutil.which("singulate")
    if found:
        return [found]
    return [sys.executable, "-c", "import sys; from station.cli import main; sys.exit(main())"]


def write_demo_config(path: Path, base_config: str | None, speed: float | None,
                      base_port: int | None) -> Path:
    """Write the config the demo's daemons and station share: the user's file plus overrides.

    Only ``[network] base_port`` and ``[sim] speed`` are overridden; every other
    key comes from ``base_config`` (or the defaults).
    """
    import tomllib

    data: dict = {}
    if base_config:
        with open(base_config, "rb") as f:
            data = tomllib.load(f)
    if base_port is not None:
        data.setdefault("network", {})["base_port"] = int(base_port)
    if speed is not None:
        data.setdefault("sim", {})["speed"] = float(speed)
    path.write_text(_to_toml(data))
    return path


def _to_toml(data: dict, prefix: str = "") -> str:
    """A minimal TOML writer for config tables (str, bool, int, float, lists of them)."""
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        raise TypeError(f"cannot write {type(v).__name__} to TOML")

    scalars = [f"{k} = {value(v)}" for k, v in data.items() if not isinstance(v, dict)]
    out = []
    if scalars:
        if prefix:
            out.append(f"[{prefix}]")
        out.extend(scalars)
        out.append("")
    for k, v in data.items():
        if isinstance(v, dict):
            out.append(_to_toml(v, f"{prefix}.{k}" if prefix else k))
    return "\n".join(out)


class DaemonProcess:
    """The simulated daemons (``singulate daemons --sim``) running as a child process.

    Parameters
    ----------
    config_path : Path
        The config file both the daemons and the station read.
    log_path : Path, optional
        Where the daemons' stdout/stderr go (they must not draw over the UI).
    """

    def __init__(self, config_path: Path, log_path: Path | None = None):
        self.config_path = Path(config_path)
        self.log_path = log_path
        self.proc: subprocess.Popen | None = None
        self._log_file = None

    def start(self) -> "DaemonProcess":
        cmd = _singulate_command() + ["daemons", "--sim", "--config", str(self.config_path)]
        if self.log_path is not None:
            self._log_file = open(self.log_path, "ab")
        out = self._log_file or subprocess.DEVNULL
        # Own process group: Ctrl-C in the terminal reaches the station, which then
        # stops the daemons in order, instead of killing both at once.
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=out,
                                     start_new_session=True)
        return self

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout: float = 5.0) -> int | None:
        """Ask the daemons to stop (SIGTERM), kill them if they don't within ``timeout``."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            try:
                self.proc.send_signal(signal.SIGTERM)
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout)
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
        return self.proc.returncode

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()


def wait_for_daemons(config, daemons, timeout: float, proc: DaemonProcess | None = None) -> list[str]:
    """Wait until every daemon's heartbeat is heard; return the names still not heard.

    Heartbeats are ``hb.<daemon>`` on each daemon's stream endpoint.
    """
    from hw_daemons.heartbeat import Liveness, ALIVE, topic_for
    from hw_daemons.streams import Subscriber

    endpoints = [config.endpoint(d, "pub") for d in daemons]
    live = Liveness(daemons)
    deadline = time.monotonic() + timeout
    with Subscriber(endpoints, [topic_for(d) for d in daemons]) as sub:
        while time.monotonic() < deadline:
            if proc is not None and not proc.running:
                break
            msg = sub.recv(timeout=0.2)
            if msg is not None:
                live.observe(msg)
            missing = [d for d in daemons if live.state(d) != ALIVE]
            if not missing:
                return []
    return [d for d in daemons if live.state(d) != ALIVE]
