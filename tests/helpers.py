"""Shared test helpers: free ports, the shared data folder, simulated daemons in a subprocess."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

from hw_daemons.ports import free_base_port, free_port  # noqa: F401  (tests import them from here)

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REAL_DATA = SHARED / "data" / "reskin_indentation_real.npz"


def shows_number(text: str, number: str) -> bool:
    """Whether ``text`` holds ``number`` as a whole number, not as digits inside another
    (a timestamp's ...10.2371 holds "0.237"): how a blinding test looks for a height."""
    return re.search(rf"(?<![\d.]){re.escape(number)}(?![\d])", text) is not None


def write_sim_config(path: Path, base_port: int, speed: float = 1.0, seed: int = 0, extra: str = "") -> Path:
    path.write_text(
        f"[network]\nbase_port = {base_port}\n\n[sim]\nseed = {seed}\nspeed = {speed}\n{extra}\n"
    )
    return path


class SimDaemons:
    """``singulate daemons --sim`` as a child process, stopped with SIGINT like an operator would."""

    def __init__(self, config: Path, env: dict | None = None):
        self.config = config
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "station.cli", "daemons", "--sim", "--config", str(config)],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, **(env or {})},
        )

    def wait_ready(self, timeout: float = 20.0) -> None:
        from hw_daemons.cli import collect_status
        from hw_daemons.config import load_config

        cfg = load_config(self.config, sim=True)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"daemons exited {self.proc.returncode}: {self.proc.stderr.read()}")
            rows = collect_status(cfg, 0.6)
            if rows and all(r["liveness"] == "alive" for r in rows):
                return
        raise RuntimeError("daemons did not come up")

    def stop(self) -> tuple[int, str]:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode, self.proc.stderr.read()
