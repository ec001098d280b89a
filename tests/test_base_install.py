"""The base install is the robot PC's: daemons, status, tap and call work without the extras,
and the verbs that need an extra say which one to install instead of a traceback.

A fresh venv is too slow for the suite; an import blocker stands in for the missing packages
(the real `pip install -e .` check is in docs/architecture.md, "Install extras").
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.helpers import REPO, SimDaemons, free_base_port, write_sim_config

EXTRAS = ("textual", "rich", "sklearn", "scipy", "skops", "matplotlib", "plotext", "numba", "threadpoolctl",
          "torch", "torchvision", "franky", "cv2")
BASE_ONLY = f"""
import importlib.abc, sys
class Missing(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {EXTRAS!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
sys.meta_path.insert(0, Missing())
from station.cli import main
sys.exit(main(sys.argv[1:]))
"""


def base_install(*args, timeout=60):
    return subprocess.run([sys.executable, "-c", BASE_ONLY, *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


class BaseInstallDaemons(SimDaemons):
    def __init__(self, config):
        self.config = config
        self.proc = subprocess.Popen([sys.executable, "-c", BASE_ONLY, "daemons", "--sim", "--config", str(config)],
                                     cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_daemons_status_tap_and_call_need_no_extra(tmp_path):
    cfg = write_sim_config(tmp_path / "sim.toml", free_base_port())
    daemons = BaseInstallDaemons(cfg)
    try:
        daemons.wait_ready()
        r = base_install("status", "--config", cfg)
        assert r.returncode == 0 and "reskin" in r.stdout, r.stderr
        r = base_install("tap", "reskin", "--count", "1", "--config", cfg)
        assert r.returncode == 0 and r.stdout.strip(), r.stderr
        r = base_install("call", "reskin", "status", "--config", cfg)
        assert r.returncode == 0, r.stderr
    finally:
        code, err = daemons.stop()
    assert "Traceback" not in err


@pytest.mark.parametrize("argv, extra", [
    (["demo"], "station"), (["station"], "station"),
    (["analysis", "train"], "analysis"), (["analysis", "cv"], "analysis"), (["analysis", "tables"], "analysis"),
    (["analysis", "plot", "success"], "analysis"),
])
def test_a_verb_that_needs_an_extra_names_it(argv, extra, tmp_path):
    r = base_install(*argv, "--logs", tmp_path)
    assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"pip install -e '.[{extra}]'" in lines[0], r.stderr
