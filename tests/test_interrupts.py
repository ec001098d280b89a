"""Signals stop the robot: real processes, real daemons, a real terminal (a pty) for the UI.

SIGINT, SIGTERM and SIGHUP to ``singulate station --headless``, ``singulate
station`` and ``singulate demo`` take the E-STOP path: the arm's stop is
latched (the franka daemon says ``stopped``), the trial cut short is logged
as interrupted, the terminal is given back, the demo's daemons stop and free
their ports, and the exit code is 128 + the signal. Daemons started by a demo
follow it when it is killed outright; a next demo cleans what a killed one left.
"""

from __future__ import annotations

import fcntl
import json
import os
import pty
import signal
import struct
import subprocess
import sys
import tempfile
import termios
import threading
import time
from pathlib import Path

import pytest

from analysis.logs import read_session
from hw_daemons.commands import CommandClient
from hw_daemons.config import load_config
from hw_daemons.ports import port_free
from station.bootstrap import ensure_model
from station.launch import DEMO_DIR_PREFIX, leftover_file
from station.rig_sim import SimRig
from tests.helpers import REPO, SimDaemons, free_base_port, write_sim_config

pytestmark = pytest.mark.timeout(180)

CLI = [sys.executable, "-m", "station.cli"]
CODES = {signal.SIGINT: 130, signal.SIGTERM: 143, signal.SIGHUP: 129}


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("models")
    ensure_model(SimRig(seed=99), root / "logs", root / "models", n_per_label=4)
    return root / "models"


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """Simulated daemons in real time (so a trial takes seconds); the arm recovered after each test."""
    path = write_sim_config(tmp_path_factory.mktemp("lab") / "sim.toml", free_base_port(),
                            speed=1.0, seed=4)
    daemons = SimDaemons(path)
    try:
        daemons.wait_ready()
        yield load_config(path, sim=True), path
    finally:
        daemons.stop()


@pytest.fixture
def config(lab):
    cfg, path = lab
    yield cfg, path
    _franka(cfg, "recover")


def _franka(cfg, cmd: str) -> dict:
    with CommandClient(cfg.endpoint("franka", "cmd"), timeout=2.0, retries=2, name="franka") as c:
        return c.call(cmd)


def _arm_state(cfg) -> str:
    return _franka(cfg, "status")["arm"]["state"]


def _until(condition, what: str, limit: float = 60.0, proc=None) -> None:
    deadline = time.monotonic() + limit
    while time.monotonic() < deadline:
        if condition():
            return
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"exited {proc.returncode} before: {what}")
        time.sleep(0.05)
    raise AssertionError(f"never happened: {what}")


def _records(session_dir: Path, kind: str) -> list[dict]:
    if not (session_dir / "session.jsonl").exists():
        return []
    return [r for r in read_session(session_dir).records if r["type"] == kind]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/stat").exists() and \
        Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"


class Terminal:
    """A child process on a pty (120 x 40), its output (Textual draws on stderr) drained in a thread."""

    def __init__(self, argv, cwd):
        master, slave = pty.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
        env = {**os.environ, "TERM": "xterm-256color", "PYTHONPATH": str(REPO)}
        self.proc = subprocess.Popen(argv, cwd=cwd, stdin=slave, stdout=slave, stderr=slave,
                                     env=env, start_new_session=True)
        os.close(slave)
        self.master = master
        self.output = bytearray()
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()

    def _drain(self):
        while True:
            try:
                data = os.read(self.master, 65536)
            except OSError:
                return
            if not data:
                return
            self.output += data

    def keys(self, data: bytes) -> None:
        os.write(self.master, data)

    def wait(self, timeout: float = 30.0) -> tuple[int, str]:
        """The exit code and the text after the UI was given back (the last line says why)."""
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            raise
        self._reader.join(2.0)
        os.close(self.master)
        out = bytes(self.output)
        return code, out[out.rfind(b"\x1b[?1049l"):].decode(errors="replace")


# ---------------------------------------------------------------- headless


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP], ids=lambda s: s.name)
def test_a_signal_to_a_headless_run_stops_the_arm_and_logs_the_trial_interrupted(
        config, model_dir, tmp_path, sig):
    cfg, path = config
    session = tmp_path / "logs" / "night"
    proc = subprocess.Popen(CLI + ["station", "--headless", "--auto-judge", "--config", str(path),
                                   "--models", str(model_dir), "--logs", str(tmp_path / "logs"),
                                   "--session", "night", "--methods", "Feedback-Tactile",
                                   "--trials", "5", "--seed", "2"],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _until(lambda: _records(session, "trial_start"), "a trial started", proc=proc)
        _until(lambda: _franka(cfg, "status")["arm"]["moving"], "the arm moving", proc=proc)
        proc.send_signal(sig)
        code = proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = proc.stderr.read()
    assert code == CODES[sig], err
    assert f"stopped by {sig.name}" in err and "Traceback" not in err
    assert _arm_state(cfg) == "stopped"            # the E-STOP reached the arm and latched
    started = _records(session, "trial_start")
    interrupted = _records(session, "trial_interrupted")
    assert [r["trial"] for r in interrupted] == [started[-1]["trial"]]
    assert sig.name in interrupted[0]["reason"]
    assert started[-1]["trial"] not in {r["trial"] for r in _records(session, "outcome")}


def test_a_signal_while_the_outcome_is_asked_ends_the_wait_and_logs_the_trial(config, model_dir,
                                                                             tmp_path):
    cfg, path = config
    session = tmp_path / "logs" / "by_hand"
    proc = subprocess.Popen(CLI + ["station", "--headless", "--config", str(path),
                                   "--models", str(model_dir), "--logs", str(tmp_path / "logs"),
                                   "--session", "by_hand", "--methods", "Fixed-Open-Loop",
                                   "--trials", "2"],
                            cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        _until(lambda: _records(session, "attempt"), "the attempt done, the outcome asked",
               proc=proc)
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        code = proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = proc.stderr.read()
    assert code == 143, err
    (rec,) = _records(session, "trial_interrupted")
    assert "SIGTERM" in rec["reason"] and not _records(session, "outcome")


# ---------------------------------------------------------------- the station's UI


def _station(path, model_dir, tmp_path, name="ui") -> tuple[Terminal, Path]:
    term = Terminal(CLI + ["station", "--config", str(path), "--models", str(model_dir),
                           "--logs", str(tmp_path / "logs"), "--session", name], cwd=REPO)
    session = tmp_path / "logs" / name
    _until(lambda: _records(session, "session"), "the session opened", proc=term.proc)
    time.sleep(1.0)   # the keyboard is in the Collect tab once the engine is attached
    return term, session


def _episode_moving(term: Terminal, cfg) -> None:
    term.keys(b" ")                                  # space: run one training episode
    _until(lambda: _franka(cfg, "status")["arm"]["moving"], "the episode moving the arm",
           proc=term.proc)


def test_sigterm_to_the_station_stops_the_arm_gives_back_the_terminal_and_exits_143(
        config, model_dir, tmp_path):
    cfg, path = config
    term, session = _station(path, model_dir, tmp_path)
    try:
        _episode_moving(term, cfg)
        term.proc.send_signal(signal.SIGTERM)
        code, err = term.wait()
    finally:
        if term.proc.poll() is None:
            term.proc.kill()
    assert code == 143, err
    assert "stopped by SIGTERM" in err and "Traceback" not in err
    assert _arm_state(cfg) == "stopped"
    assert _records(session, "episode") == []        # cut short: nothing half-recorded...
    (cut,) = _records(session, "episode_interrupted")  # ...but the log says it was
    assert "SIGTERM" in cut["reason"]
    assert bytes(term.output).rfind(b"\x1b[?1049l") > bytes(term.output).rfind(b"\x1b[?1049h")


def test_ctrl_c_in_the_station_is_an_emergency_stop_that_asks_before_quitting(
        config, model_dir, tmp_path):
    cfg, path = config
    term, session = _station(path, model_dir, tmp_path, name="ctrl_c")
    try:
        _episode_moving(term, cfg)
        term.keys(b"\x03")                           # Ctrl-C: a key in the TUI's raw mode
        _until(lambda: _arm_state(cfg) == "stopped", "the arm stopped", proc=term.proc)
        time.sleep(0.5)
        assert term.proc.poll() is None              # it asks first
        term.keys(b"y")
        code, err = term.wait()
    finally:
        if term.proc.poll() is None:
            term.proc.kill()
    assert code == 130, err
    assert bytes(term.output).rfind(b"\x1b[?1049l") > bytes(term.output).rfind(b"\x1b[?1049h")
    (cut,) = _records(session, "episode_interrupted")
    assert "emergency stop" in cut["reason"]


# ---------------------------------------------------------------- the demo and its daemons


def _demo(tmp_path, model_dir, base_port) -> Terminal:
    return Terminal(CLI + ["demo", "--base-port", str(base_port), "--speed", "1",
                           "--logs", str(tmp_path / "logs"), "--models", str(model_dir),
                           "--session", "demo"], cwd=REPO)


def _demo_up(term: Terminal, tmp_path, base_port) -> tuple[int, dict]:
    note = leftover_file(base_port)
    _until(lambda: _records(tmp_path / "logs" / "demo", "session"), "the demo's session opened",
           proc=term.proc)
    held = json.loads(note.read_text())
    cfg = load_config(None, sim=True)
    cfg.set("network.base_port", base_port)
    return held["pid"], cfg


def _ports(base_port: int) -> list[int]:
    return [base_port + i for i in range(10)]


def test_sigterm_to_the_demo_stops_the_arm_and_its_daemons_and_frees_the_ports(
        tmp_path, model_dir):
    base_port = free_base_port()
    term = _demo(tmp_path, model_dir, base_port)
    try:
        daemons_pid, cfg = _demo_up(term, tmp_path, base_port)
        time.sleep(1.0)
        _episode_moving(term, cfg)
        term.proc.send_signal(signal.SIGTERM)
        code, err = term.wait()
    finally:
        if term.proc.poll() is None:
            term.proc.kill()
    assert code == 143, err
    assert "stopped by SIGTERM" in err
    assert not _alive(daemons_pid)
    assert all(port_free(p) for p in _ports(base_port))
    assert not list(Path(tempfile.gettempdir()).glob(
        f"{DEMO_DIR_PREFIX}{term.proc.pid}-*"))       # its temporary folder is gone
    assert not leftover_file(base_port).exists()


def test_a_station_that_cannot_exit_after_the_stop_is_ended_with_the_signals_code(tmp_path):
    # the main thread blocked for good after the stop (as in Textual's writes to a gone
    # terminal): the station is ended after its grace, its last words said (the demo's daemons)
    words = tmp_path / "last_words"
    script = ("import queue, sys\n"
              "from station.interrupts import Interrupts\n"
              "with Interrupts(exit_grace_s=0.5) as it:\n"
              "    it.at_forced_exit(lambda: open(sys.argv[1], 'w').write('daemons stopped'))\n"
              "    print('ready', flush=True)\n"
              "    q = queue.Queue(1); q.put(1); q.put(2)\n")
    proc = subprocess.Popen([sys.executable, "-c", script, str(words)], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline() == "ready\n"
        proc.send_signal(signal.SIGHUP)
        code = proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert code == 129
    assert words.read_text() == "daemons stopped"
    assert "did not exit by itself" in proc.stderr.read()


def test_a_demo_whose_terminal_is_gone_stops_the_arm_and_exits_129(tmp_path, model_dir):
    # tmux kill-session / a dropped ssh: the pty goes away, then SIGHUP. The stop worked,
    # but the UI's last writes to the dead terminal blocked forever (Textual's writer
    # thread dies on EIO, its queue fills): the demo lived on, ignoring SIGTERM.
    base_port = free_base_port()
    term = _demo(tmp_path, model_dir, base_port)
    try:
        daemons_pid, cfg = _demo_up(term, tmp_path, base_port)
        time.sleep(1.0)
        _episode_moving(term, cfg)
        os.close(term.master)                        # the terminal is gone
        os.killpg(term.proc.pid, signal.SIGHUP)     # what tmux and sshd send
        code = term.proc.wait(40)
    finally:
        if term.proc.poll() is None:
            term.proc.kill()
        leftover_file(base_port).unlink(missing_ok=True)
    assert code == 129
    (cut,) = _records(tmp_path / "logs" / "demo", "episode_interrupted")
    assert "SIGHUP" in cut["reason"]
    _until(lambda: not _alive(daemons_pid), "the daemons exited", limit=10)
    _until(lambda: all(port_free(p) for p in _ports(base_port)), "the ports freed", limit=10)


def test_the_demos_daemons_follow_a_killed_demo_and_free_their_ports(tmp_path, model_dir):
    base_port = free_base_port()
    term = _demo(tmp_path, model_dir, base_port)
    try:
        daemons_pid, _ = _demo_up(term, tmp_path, base_port)
        os.kill(term.proc.pid, signal.SIGKILL)
        term.wait()
        # the latency (target 2 s) is measured in bench/bench_interrupts.py, not here
        _until(lambda: not _alive(daemons_pid), "the daemons exit by themselves", limit=20)
        _until(lambda: all(port_free(p) for p in _ports(base_port)), "the ports freed", limit=10)
        assert not list(Path(tempfile.gettempdir()).glob(
            f"{DEMO_DIR_PREFIX}{term.proc.pid}-*"))
    finally:
        if term.proc.poll() is None:
            term.proc.kill()
        leftover_file(base_port).unlink(missing_ok=True)


def test_the_next_demo_stops_daemons_a_killed_demo_left_holding_the_ports(tmp_path, model_dir):
    base_port = free_base_port()
    cfg_path = write_sim_config(tmp_path / "left.toml", base_port, speed=1.0)
    # daemons that outlived their demo (one without the parent watch, or a wedged one):
    # they watch this test process, and the note names a parent that is gone
    left = subprocess.Popen(CLI + ["daemons", "--sim", "--config", str(cfg_path),
                                   "--parent-pid", str(os.getpid())],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    gone = subprocess.Popen(["true"])
    gone.wait()
    leftover_file(base_port).write_text(json.dumps({"pid": left.pid, "parent": gone.pid,
                                                    "base_port": base_port}))
    stale = Path(tempfile.gettempdir()) / f"{DEMO_DIR_PREFIX}{gone.pid}-stale"
    stale.mkdir(exist_ok=True)
    try:
        _until(lambda: not port_free(base_port), "the leftover holds the ports", limit=30)
        term = _demo(tmp_path, model_dir, base_port)
        try:
            _demo_up(term, tmp_path, base_port)
            assert left.wait(10) is not None           # the leftover was stopped
            assert not stale.exists()
            term.proc.send_signal(signal.SIGTERM)
            code, err = term.wait()
        finally:
            if term.proc.poll() is None:
                term.proc.kill()
        assert code == 143, err
        assert f"stopped the daemons (pid {left.pid})".encode() in bytes(term.output)
    finally:
        if left.poll() is None:
            left.kill()
        leftover_file(base_port).unlink(missing_ok=True)


def test_a_stop_latched_from_before_is_named_before_anything_moves(config, model_dir, tmp_path):
    cfg, path = config
    _franka(cfg, "stop")                      # e.g. a station stopped by a signal earlier
    out = subprocess.run(CLI + ["station", "--headless", "--auto-judge", "--config", str(path),
                                "--models", str(model_dir), "--logs", str(tmp_path / "logs"),
                                "--methods", "Fixed-Open-Loop", "--trials", "1"],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "stop is still latched" in out.stderr and "singulate call franka recover" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1
