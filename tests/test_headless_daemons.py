"""Headless runs against `singulate daemons --sim` in a subprocess (free ports on 127.0.0.1)."""

from __future__ import annotations

import pytest

from analysis.logs import read_logs
from hw_daemons.config import load_config
from station.bootstrap import ensure_model
from station.headless import HeadlessError, run_headless
from station.policies import FEEDBACK_TACTILE, FIXED_OPEN_LOOP
from station.rig_sim import SimRig
from tests.helpers import SimDaemons, free_base_port, write_sim_config
from tests.test_engine_fakes import FakeRig


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("models")
    ensure_model(SimRig(seed=99), root / "logs", root / "models", n_per_label=4)
    return root / "models"


@pytest.fixture
def daemons(tmp_path):
    config = write_sim_config(tmp_path / "sim.toml", free_base_port(), speed=20.0, seed=3)
    d = SimDaemons(config)
    try:
        d.wait_ready()
        yield config
    finally:
        d.stop()


def test_headless_auto_judged_run_over_the_wire(daemons, model_dir, tmp_path):
    config = load_config(daemons)
    lines = []
    table = run_headless(config, methods=[FIXED_OPEN_LOOP, FEEDBACK_TACTILE], trials_per_method=1,
                         seed=5, auto_judge=True, logs_dir=tmp_path / "logs",
                         models_dir=model_dir, session="wire", say=lines.append)
    assert table is not None and sum(r.n for r in table.rows) == 2
    logs = read_logs(tmp_path / "logs")
    trials = logs.trials()
    assert len(trials) == 2 and all(t.status == "done" for t in trials)
    attempts = [a for t in trials for a in t.attempts]
    # decision windows cut by the skin daemon's timestamps: ~0.45 s at 400 Hz
    assert all(150 <= a["n_readings"] <= 200 for a in attempts)
    assert all("layers_pinched" in a["sim_truth"] for a in attempts)
    assert any(FEEDBACK_TACTILE in line for line in lines)  # revealed only after the outcome


def test_auto_judge_is_refused_on_a_real_robot(tmp_path, model_dir):
    with pytest.raises(HeadlessError, match="real robot"):
        run_headless(load_config(None), auto_judge=True, rig=FakeRig(simulated=False),
                     logs_dir=tmp_path, models_dir=model_dir)


def test_no_daemons_is_a_clear_error(tmp_path, model_dir):
    config = load_config(write_sim_config(tmp_path / "none.toml", free_base_port()), sim=True)
    with pytest.raises(HeadlessError, match="singulate daemons --sim"):
        run_headless(config, auto_judge=False, logs_dir=tmp_path, models_dir=model_dir)
