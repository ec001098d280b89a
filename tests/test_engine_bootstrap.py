"""Bootstrap: a newcomer without a classifier gets one trained on simulated episodes."""

import pytest

from analysis.logs import read_logs
from station.bootstrap import DEFAULT_MODEL_NAME, ensure_model
from station.rig import NotSimulated
from station.rig_sim import SimRig
from tests.test_engine_fakes import FakeRig


def test_trains_once_then_loads(tmp_path):
    seen = []
    model, report = ensure_model(SimRig(seed=4), tmp_path / "logs", tmp_path / "models",
                                 lambda done, total, msg: seen.append((done, total)), n_per_label=3)
    assert report.trained and report.episodes == 12 and report.readings == 12 * 400
    assert (tmp_path / "models" / DEFAULT_MODEL_NAME).is_file()
    assert seen[-1][0] == seen[-1][1] and len(seen) == 13
    assert model.metadata["training"]["tared"] is True
    eps = read_logs(tmp_path / "logs").episodes()
    assert len(eps) == 12 and all(e.label is not None for e in eps)
    again, report2 = ensure_model(SimRig(seed=4), tmp_path / "logs", tmp_path / "models")
    assert not report2.trained and report2.model_path == report.model_path
    assert len(read_logs(tmp_path / "logs").episodes()) == 12  # nothing collected the second time


def test_real_robot_without_a_model_is_told_what_to_do(tmp_path):
    with pytest.raises(NotSimulated, match="label"):
        ensure_model(FakeRig(simulated=False), tmp_path / "logs", tmp_path / "models")


def test_stopping_the_bootstrap_writes_no_model_and_gives_the_rig_back(tmp_path):
    import threading

    from station.rig import RigInterrupted

    rig = SimRig(seed=5)
    station_cancel = threading.Event()
    rig.cancel = station_cancel

    def progress(done, total, msg):
        if done == 3:
            station_cancel.set()   # the operator pressed stop in the station
    with pytest.raises(RigInterrupted):
        ensure_model(rig, tmp_path / "logs", tmp_path / "models", progress, n_per_label=5)
    assert not (tmp_path / "models" / DEFAULT_MODEL_NAME).exists()
    assert rig.cancel is station_cancel
    assert len(read_logs(tmp_path / "logs").episodes()) < 20
