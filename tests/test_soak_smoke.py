"""bench/soak.py end to end for ~20 s, so the hour-long soak does not rot.

The timing checks (memory slopes, late heartbeats) are the benchmark's to judge
on a real run; here every check that a short run can decide must pass: nothing
missed, no thread died, every trial logged, the summary reads every record.
"""

from __future__ import annotations

import json
import subprocess
import sys

from tests.helpers import REPO
from station.bootstrap import ensure_model, find_model
from station.rig_sim import SimRig

#: the checks a 10 s run can decide (the others are timing: slopes, late heartbeats, stale looks)
DECIDED = ("readings missed", "none missed", "no daemon thread died", "recorder thread alive",
           "never imported torch", "every trial logged", "summary reads every record")


def test_a_short_soak_passes_every_check_it_can_judge(tmp_path):
    ensure_model(SimRig(seed=99), tmp_path / "boot", tmp_path / "models", n_per_label=4)
    out = subprocess.run(
        [sys.executable, "bench/soak.py", "--minutes", "0.15", "--sample-s", "2", "--trials", "1",
         "--methods", "Feedback-Tactile",
         "--model", str(find_model(tmp_path / "models")), "--out", str(tmp_path / "soak"),
         "--json", "--quiet"],
        cwd=REPO, capture_output=True, text=True, timeout=150)
    result = json.loads(out.stdout)
    checks = {c["check"]: c for c in result["checks"]}
    for key in DECIDED:
        [c] = [c for name, c in checks.items() if key in name]
        assert c["ok"] is True, (key, c["figure"], out.stderr[-2000:])
    memory = [c for name, c in checks.items() if "memory flat" in name]
    assert len(memory) == 2 and all(c["ok"] is None for c in memory)   # too short to judge a slope
    assert result["station_exit"] == 0 and result["daemons_exit"] == 0
    samples = result["samples"]
    assert len(samples) >= 3 and all(s["daemons"]["rss_mb"] > 0 for s in samples)
    assert result["summary"]["problems"] == 0
    assert result["summary"]["records"] == result["log"]["records"] > 0
    assert result["log"]["by_type"]["outcome"] == result["log"]["by_type"]["trial_start"] >= 1
    assert (tmp_path / "soak" / "soak.json").exists()
