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


class _StuckOnceImageModel:
    """An image classifier whose first window decision finds it stuck (``TimeoutError``, as
    ``WindowDecider.decide`` raises when no frame got classified for its timeout); every later
    one says "1 layer"."""

    def __init__(self, stuck_windows=1):
        self.windows, self.stuck_windows = 0, stuck_windows

    def window(self):
        self.windows += 1
        return _Decider(stuck=self.windows <= self.stuck_windows)


class _Decider:
    def __init__(self, stuck):
        self.stuck, self.n = stuck, 0

    def add(self, frames, t_mono=None):
        self.n += len(frames)

    def close(self):
        pass

    def decide(self, t0=None, t1=None, timeout=None):
        from analysis.classifier import Decision
        import numpy as np

        if self.stuck:
            raise TimeoutError(f"no frame classified for {timeout:g} s ({self.n} frames waiting)")
        return Decision(1, (0, self.n, 0, 0), np.ones(self.n, np.int64))


def test_a_stuck_image_decision_redoes_the_grasp_and_the_study_goes_on(model):
    """Session 5's study died when one image decision timed out (EngineError); now the grasp
    is redone (a pause, which a study continues itself) and the trial ends as usual."""
    from station.policies import FEEDBACK_IMAGE
    from station.study import run_condition

    image = _StuckOnceImageModel()
    records, _, _ = run_condition(model, "gray_towel", 1, [FEEDBACK_IMAGE], 1, seed=5,
                                  image_model=image)
    assert image.windows >= 2                        # the stuck window's grasp was done again
    outcomes = [r for r in records if r["type"] == "outcome"]
    assert len(outcomes) == 1 and not [r for r in records if r["type"] == "trial_aborted"]


def test_a_classifier_stuck_for_good_aborts_the_trial_after_three_redos(model):
    from station.policies import FEEDBACK_IMAGE
    from station.study import run_condition

    image = _StuckOnceImageModel(stuck_windows=4)
    records, _, _ = run_condition(model, "gray_towel", 1, [FEEDBACK_IMAGE], 1, seed=5,
                                  image_model=image)
    aborted = [r for r in records if r["type"] == "trial_aborted"]
    assert image.windows >= 5 and len(aborted) == 1
    assert "image classifier" in aborted[0]["reason"] and "3 times" in aborted[0]["reason"]
