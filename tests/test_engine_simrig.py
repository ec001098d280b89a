"""The in-process simulated rig: the engine's protocol against the real simulated world."""

import numpy as np
import pytest

from station.engine import Engine
from station.policies import FEEDBACK_TACTILE, FIXED_OPEN_LOOP
from station.rig_sim import SimRig


def test_record_is_a_window_on_the_simulated_clock():
    rig = SimRig(seed=1)
    t0 = rig.clock.now()
    r = rig.record(0.45)
    assert r.b.shape == (180, 15) and r.temp.shape == (180, 5)
    assert r.t_start == pytest.approx(t0) and r.t_end == pytest.approx(t0 + 0.45)
    assert np.all(np.diff(r.t_mono) > 0) and r.t_mono[0] >= t0 and r.t_mono[-1] < t0 + 0.45
    assert rig.clock.now() == pytest.approx(t0 + 0.45)


def test_closing_on_cloth_changes_the_readings_and_truth_follows_the_height():
    rig = SimRig(seed=2)
    open_b = rig.record(0.2).b.mean(axis=0)
    rig.start_pose()
    rig.move(0, 0, 0.237 - rig.start_z())
    rig.move(0.04, 0, 0)
    rig.move(0, 0, 0.02)
    rig.close_gripper()
    closed_b = rig.record(0.2).b.mean(axis=0)
    truth = rig.ground_truth()
    assert truth["gripper_closed"] and truth["layers_pinched"] in (0, 1, 2, 3)
    assert np.abs(closed_b - open_b).max() > 20  # µT: the pinch shows on the skin
    rig.open_gripper()
    assert rig.ground_truth()["holding"] == 0


def test_episodes_and_trials_run_in_process(tmp_path):
    rig = SimRig(seed=3)
    eng = Engine.create(tmp_path, rig, cloth="gray_towel", operator="sim", seed=3)
    views = list(eng.collection.collect_batch(1, label_from_truth=True))
    assert len(views) == 4 and all(v.n_readings == 400 for v in views)
    eng.experiments.start_experiment(1, methods=[FIXED_OPEN_LOOP], trials_per_method=2, seed=0)
    for i in range(2):
        eng.experiments.begin_trial()
        view = eng.experiments.run_trial()
        assert len(view.attempts) == 1 and view.attempts[0].height_m is None   # sealed
        j = eng.experiments.auto_judge()
        revealed = eng.experiments.record_outcome(j.outcome, j.failure_type)
        assert revealed == (FIXED_OPEN_LOOP if i == 1 else None)    # the last one ends it
    assert all(a.height_m == 0.237 for t in eng.experiments.trials() for a in t.attempts)
    from analysis.session_state import fold_session
    att = [a for t in fold_session(eng.log.records).trials for a in t.attempts]
    assert all("layers_pinched" in r["sim_truth"] for r in att)
    assert all("layers_held" in r["sim_truth_after_lift"] for r in att)
    eng.close()


def test_the_in_process_arm_is_held_to_the_daemons_safety_limits():
    # the arm is built by the arm daemon's own builder: a study cannot do what the daemon refuses
    from station.rig import RigRefused

    rig = SimRig(seed=1, config={"limits": {"max_step": 0.01}})   # no single move over 1 cm
    rig.start_pose()
    with pytest.raises(RigRefused, match="max_step"):
        rig.move(0.0, 0.0, 0.237 - rig.start_z())              # down to the 1-layer height
    assert rig.world.ground_truth()["ee_position"][2] == pytest.approx(rig.start_z())
    rig.stop()                                                  # the stop latches, as the daemon's
    with pytest.raises(RigRefused, match="recover"):
        rig.move(0.0, 0.0, -0.001)
    rig.recover()
    rig.move(0.0, 0.0, -0.001)
