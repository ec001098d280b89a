"""The station's command line as a new user tries it: --base-port, a study's --logs and
--session, and the words of the resume prompt."""

from __future__ import annotations

import subprocess
import sys

import pytest

from station.bootstrap import ensure_model
from station.rig_sim import SimRig
from tests.helpers import REPO


def singulate(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "station.cli", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    root = tmp_path_factory.mktemp("model")
    ensure_model(SimRig(seed=7), root / "logs", root / "models", n_per_label=3)
    (path,) = (root / "models").glob("*.skops")
    return path


def test_station_takes_base_port_and_refuses_a_bad_one():
    out = singulate("station", "--help")
    assert "--base-port" in out.stdout
    bad = singulate("station", "--base-port", "70000")
    assert bad.returncode == 2 and "--base-port" in bad.stderr and "70000" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) <= 2


def test_a_study_with_logs_and_session_writes_that_session_and_says_where(tmp_path, model_file):
    logs = tmp_path / "logs"
    out = singulate("station", "--study", "--model", str(model_file), "--trials", "1",
                    "--methods", "Fixed-Open-Loop", "Feedback-Tactile", "--logs", str(logs),
                    "--session", "lab_study")
    assert out.returncode == 0, out.stderr
    assert (logs / "lab_study" / "session.jsonl").is_file()
    assert f"{logs / 'lab_study'}" in out.stderr
    verify = subprocess.run([sys.executable, "-m", "analysis.cli", "verify", "--logs", str(logs)],
                            cwd=REPO, capture_output=True, text=True)
    assert verify.returncode == 0 and "verified" in verify.stdout, verify.stdout + verify.stderr


def test_a_study_without_logs_says_it_stayed_in_memory(tmp_path, model_file):
    out = singulate("station", "--study", "--model", str(model_file), "--trials", "1",
                    "--methods", "Fixed-Open-Loop", "Feedback-Tactile", "--models", str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert "stayed in memory" in out.stderr and "--logs" in out.stderr


def test_resume_prompt_words(tmp_path):
    from station.engine import Engine
    from station.launch import describe_session
    from tests.test_engine_fakes import FakeRig

    eng = Engine.create(tmp_path, FakeRig(), cloth="gray_towel", operator="operator",
                        session_id="s")
    eng.collection.collect_episode(1)
    eng.close()
    said = describe_session(tmp_path / "s")
    assert "operator operator" not in said and "1 episode," in said and "0 trials" in said
