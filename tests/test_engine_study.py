"""Simulation studies: reproducible per condition, same records in one or two processes, saved as a session."""

import pytest

from analysis.logs import read_logs
from analysis.results import results_table
from station.bootstrap import ensure_model
from station.policies import FEEDBACK_TACTILE, FIXED_OPEN_LOOP
from station.rig_sim import SimRig
from station.study import run_study


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    return ensure_model(SimRig(seed=7), root / "logs", root / "models", n_per_label=4)[0]


def strip(records):
    return [{k: v for k, v in r.items() if k != "t_wall"} for r in records[1:]]


def test_workers_do_not_change_the_trials_and_the_session_has_the_same_table(model, tmp_path):
    kw = dict(target_ks=[1, 2], methods=[FIXED_OPEN_LOOP, FEEDBACK_TACTILE], trials_per_method=2,
              seed=3)
    one = run_study(model, **kw)
    two = run_study(model, workers=2, logs_dir=tmp_path, **kw)
    assert one.n_trials == two.n_trials == 8
    assert strip(one.records) == strip(two.records)
    saved = results_table(read_logs(two.session_dir).trials())
    assert [(r.method, r.target_k, r.n, r.successes) for r in saved.rows] == \
        [(r.method, r.target_k, r.n, r.successes) for r in one.table.rows]
    assert all(r.n == 2 for r in one.table.rows)
