"""The paper's k = 1 finding in the simulated lab, as issue 5 asks it to show.

100 trials per method on the gray towel with the station's bootstrap
classifier (what a newcomer's `singulate demo` trains): Feedback-Tactile
succeeds >= 90 % of the time and beats both Fixed-Open-Loop and
Random-Tactile by Fisher's exact test. The world and the classifier are
seeded, so this guards the world's calibration (docs/simulator.md) against
changes that would erase the finding. About 5 s.
"""

from station.bootstrap import ensure_model
from station.policies import FEEDBACK_TACTILE, FIXED_OPEN_LOOP, RANDOM_TACTILE, TACTILE_METHODS
from station.rig_sim import SimRig
from station.study import run_study


def test_feedback_tactile_beats_open_loop_and_random_heights_at_one_layer(tmp_path):
    model = ensure_model(SimRig(seed=1000), tmp_path / "logs", tmp_path / "models")[0]
    study = run_study(model, target_ks=[1], cloths=["gray_towel"], methods=TACTILE_METHODS,
                      trials_per_method=100, seed=0)
    rows = {r.method: r for r in study.table.rows}
    assert all(r.n == 100 for r in rows.values())
    feedback = rows[FEEDBACK_TACTILE]
    assert feedback.success_rate >= 0.9
    for other in (FIXED_OPEN_LOOP, RANDOM_TACTILE):
        assert rows[other].success_rate < feedback.success_rate
        assert rows[other].p_vs_reference < 0.05, other
    # Random-Tactile fails as in the paper: mostly by ending on a wrong "1 layer"
    assert rows[RANDOM_TACTILE].prediction_failures > rows[RANDOM_TACTILE].grasp_failures
