"""Engine: episodes and labels, blinded trials, outcomes, abort and emergency stop."""

from __future__ import annotations

import threading
import time

import pytest

from analysis.logs import SessionLog
from station import events as ev
from station.engine import Engine
from analysis.session_state import fold_session
from analysis.vocabulary import paper_outcome
from station.judge import judge
from station.run_control import EngineError, EngineStopped
from station.policies import FEEDBACK_TACTILE, FIXED_OPEN_LOOP, RANDOM_TACTILE, TACTILE_METHODS
from station.rig import NotSimulated, RigUnavailable
from tests import test_engine_fakes as fakes
from tests.test_engine_fakes import FakeModel, FakeRig


@pytest.fixture
def engine(tmp_path):
    rig = FakeRig()
    eng = Engine.create(tmp_path / "logs", rig, cloth="gray_towel", operator="test",
                        model=FakeModel(), seed=1)
    yield eng
    eng.close()


def records(eng, kind):
    return [r for r in eng.log.records if r["type"] == kind]


# ------------------------------------------------------------ episodes


def test_episode_is_logged_at_once_unlabelled_with_readings_and_baseline(engine):
    view = engine.collection.collect_episode(2)
    (rec,) = records(engine, "episode")
    assert rec["id"] == view.episode_id and rec["label"] is None
    assert abs(rec["height_m"] - 0.235) <= 0.002 + 1e-9
    assert rec["readings"]["b"].shape == (400, 15) and rec["baseline"]["b"].shape[1] == 15
    assert rec["intended_layers"] == 2 and rec["cloth"] == "gray_towel"
    assert engine.rig.calls[-2:] == ["open", "start_pose"]  # released and returned


def test_labels_are_records_and_undo_writes_the_inverse(engine):
    ep = engine.collection.collect_episode(1)
    engine.collection.label_episode(ep.episode_id, 1)
    engine.collection.label_episode(ep.episode_id, 2)          # relabel
    engine.collection.discard_episode(ep.episode_id, "crumpled")
    assert engine.collection.episode_counts() == {}
    assert engine.collection.undo().discarded is False         # -> restore record
    assert engine.collection.undo().label == 1                 # -> label record with the previous label
    assert engine.collection.undo().label is None
    assert engine.collection.undo() is None
    kinds = [r["type"] for r in engine.log.records[2:]]
    assert kinds == ["label", "label", "discard", "restore", "label", "label"]
    assert [r["label"] for r in records(engine, "label")] == [1, 2, 1, None]
    assert records(engine, "episode")[0]["label"] is None  # never edited


def test_counts_per_cloth_and_label(engine):
    for layers in (0, 1, 1):
        ep = engine.collection.collect_episode(layers)
        engine.collection.label_episode(ep.episode_id, layers)
    engine.collection.collect_episode(3)
    assert engine.collection.episode_counts() == {"gray_towel": {0: 1, 1: 2, 2: 0, 3: 0, None: 1}}


def test_batch_is_shuffled_balanced_and_labels_from_truth(engine):
    views = list(engine.collection.collect_batch(2, label_from_truth=True))
    assert sorted(v.intended_layers for v in views) == [0, 0, 1, 1, 2, 2, 3, 3]
    assert all(v.label is not None for v in views)
    assert all(r["by"] == "ground_truth" for r in records(engine, "label"))


def test_label_out_of_range_is_refused(engine):
    ep = engine.collection.collect_episode(1)
    with pytest.raises(ValueError, match="0-3"):
        engine.collection.label_episode(ep.episode_id, 4)
    with pytest.raises(EngineError, match="no episode"):
        engine.collection.label_episode("nope", 1)


# ------------------------------------------------------------ trials and blinding


def run_experiment(engine, k=1, n=2, seed=11):
    events = []
    engine.subscribe(events.append)
    engine.experiments.start_experiment(k, "gray_towel", TACTILE_METHODS, n, seed=seed)
    revealed = []
    for _ in range(n * 3):
        view = engine.experiments.begin_trial()
        assert view.method is None
        done = engine.experiments.run_trial()
        assert done.state == "awaiting_outcome" and done.method is None
        j = engine.experiments.auto_judge()
        revealed.append(engine.experiments.record_outcome(j.outcome, j.failure_type, judged_by="auto"))
    return events, revealed


def test_no_view_or_event_names_the_method_before_the_experiment_ends(engine):
    events, revealed = run_experiment(engine)
    # every outcome but the last keeps the method sealed; the last ends the experiment
    assert revealed[:-1] == [None] * 5 and revealed[-1] in TACTILE_METHODS
    in_trial = [e for e in events if not isinstance(e, (ev.ExperimentStarted, ev.ExperimentEnded))]
    assert {type(e) for e in in_trial} >= {ev.TrialStarted, ev.Step, ev.AttemptMade, ev.TrialFinished}
    for e in in_trial:  # the experiment's own method list is not a draw
        text = repr(e) + e.message
        for m in TACTILE_METHODS:
            assert m not in text, text
    (end,) = [e for e in events if isinstance(e, ev.ExperimentEnded)]
    assert end.reason == "finished"
    assert sorted(t.method for t in end.trials) == sorted(TACTILE_METHODS * 2)
    assert end.trials[-1].method == revealed[-1]
    # the log holds only commitments until the end, which reveals each method and block
    starts = records(engine, "trial_start")
    assert all("method" not in r and "block" not in r and r["commitment"] for r in starts)
    (rec,) = records(engine, "experiment_end")
    assert [t["method"] for t in rec["trials"]] == [t.method for t in end.trials]
    assert [t["block"] for t in rec["trials"]] == [0, 0, 0, 1, 1, 1]


def test_trial_records_attempts_with_decisions_and_actions(engine):
    engine.experiments.start_experiment(2, "gray_towel", [FEEDBACK_TACTILE], 1, seed=0)
    engine.experiments.begin_trial()
    view = engine.experiments.run_trial()
    # sealed while the experiment runs: no heights, again / lift, a lift without its decision
    assert [a.height_m for a in view.attempts] == [None, None, None]
    assert [a.decision for a in view.attempts] == [1, 1, None]
    assert [a.action for a in view.attempts] == ["again", "again", "lift"]
    att = records(engine, "attempt")
    assert [r["n"] for r in att] == [1, 2, 3] and [r["next"] for r in att] == ["again", "again", "lift"]
    assert not {"height_m", "counts", "decision", "action", "predictions"} & set(att[0])
    assert engine.experiments.auto_judge().outcome == "success"
    assert engine.experiments.record_outcome("success") == FEEDBACK_TACTILE   # the last: revealed
    assert records(engine, "outcome")[0]["attempts"] == 3
    (shown,) = engine.experiments.trials()
    assert [a.height_m for a in shown.attempts] == [0.239, 0.237, 0.235]
    assert [a.action for a in shown.attempts] == ["deeper", "deeper", "lift"]
    from analysis.session_state import fold_session
    (trial,) = fold_session(engine.log.records).trials
    assert trial.method == FEEDBACK_TACTILE and trial.attempts[0]["counts"] == [0, 180, 0, 0]
    assert len(trial.attempts[0]["predictions"]) == 180 and trial.attempts[2]["decision"] == 2


def test_each_outcome_type_and_a_correction(engine):
    engine.experiments.start_experiment(1, "gray_towel", [FIXED_OPEN_LOOP], 5, seed=0)
    cases = [("success", None), ("prediction_failure", "premature"),
             ("prediction_failure", "exhausted"), ("grasp_failure", "wrong_layers"),
             ("grasp_failure", "slipped")]
    for i, (outcome, ftype) in enumerate(cases):
        engine.experiments.begin_trial()
        engine.experiments.run_trial()
        revealed = engine.experiments.record_outcome(outcome, ftype, note=f"n {ftype}")
        assert revealed == (FIXED_OPEN_LOOP if i == 4 else None)
    assert [(r["outcome"], r["failure_type"]) for r in records(engine, "outcome")] == cases
    view = engine.experiments.correct_outcome("success", None, "looked again")
    assert view.outcome == "success" and view.number == 5
    (corr,) = records(engine, "outcome_correction")
    assert corr["trial"] == records(engine, "trial_start")[-1]["trial"]
    with pytest.raises(ValueError, match="failure_type"):
        engine.experiments.correct_outcome("grasp_failure", "premature")
    assert engine.experiments.current.finished
    with pytest.raises(EngineError, match="finished"):
        engine.experiments.begin_trial()


def test_live_results_match_the_analysis_tables(engine):
    run_experiment(engine, n=2)
    table = engine.experiments.results()
    assert sum(r.n for r in table.rows) == 6
    assert {r.method for r in table.rows} == set(TACTILE_METHODS)


def test_live_results_do_not_name_the_running_trials_method(engine):
    engine.experiments.start_experiment(1, "gray_towel", TACTILE_METHODS, 1, seed=4)
    engine.experiments.begin_trial()
    engine.experiments.run_trial()
    live = engine.experiments.results().to_dict()
    assert live["rows"] == [] and live["not_completed"] == []  # the row would name the method
    assert engine.experiments.record_outcome("success") is None
    assert [r.method for r in engine.experiments.results().rows] == ["(sealed)"]


def test_outcome_needs_a_finished_trial_and_method_needs_a_model(tmp_path):
    eng = Engine.create(tmp_path, FakeRig(), cloth="gray_towel", operator="t")
    with pytest.raises(EngineError, match="classifier"):
        eng.experiments.start_experiment(1, methods=TACTILE_METHODS, trials_per_method=1, seed=0)
    eng.experiments.start_experiment(1, methods=[FIXED_OPEN_LOOP], trials_per_method=1, seed=0)
    eng.experiments.begin_trial()
    with pytest.raises(EngineError, match="waiting for an outcome"):
        eng.experiments.record_outcome("success")
    with pytest.raises(EngineError, match="not finished"):
        eng.experiments.begin_trial()
    eng.close()


def test_operator_sets_the_cloth_before_the_draw(engine):
    engine.experiments.start_experiment(1, "gray_towel", [FIXED_OPEN_LOOP], 2, seed=0)
    n_records = len(engine.log.records)
    assert engine.rig.resets == 0
    engine.experiments.begin_trial()
    assert engine.rig.resets == 1                  # stack re-laid (simulator) ...
    assert len(engine.log.records) == n_records + 1  # ... then trial_start written


# ------------------------------------------------------------ auto judge


SEEN_OK, WRONG, SLIP = ("success", None), ("grasp_failure", "wrong_layers"), ("grasp_failure", "slipped")
EXHAUSTED, PREMATURE = ("prediction_failure", "exhausted"), ("prediction_failure", "premature")


@pytest.mark.parametrize("k, method, lifted, pinched, held, slipped, seen, paper", [
    (1, FEEDBACK_TACTILE, True, [1], 1, False, SEEN_OK, SEEN_OK),
    (1, FEEDBACK_TACTILE, True, [2], 2, False, WRONG, PREMATURE),     # its classifier chose the lift
    (1, RANDOM_TACTILE, True, [0, 2], 2, False, WRONG, PREMATURE),
    (1, FEEDBACK_TACTILE, True, [1], 0, True, SLIP, SLIP),
    (1, FEEDBACK_TACTILE, False, [0, 1, 2], None, False, EXHAUSTED, EXHAUSTED),
    (1, FEEDBACK_TACTILE, False, [0, 0, 2], None, False, WRONG, WRONG),
    (2, FIXED_OPEN_LOOP, True, [1], 1, False, WRONG, WRONG),          # it lifts whatever is pinched
    (2, FIXED_OPEN_LOOP, True, [2], 1, True, SLIP, SLIP),
    (2, FIXED_OPEN_LOOP, True, [2], 2, False, SEEN_OK, SEEN_OK),
])
def test_auto_judge_records_what_is_seen_and_the_reveal_gives_the_paper_taxonomy(
        k, method, lifted, pinched, held, slipped, seen, paper):
    # what is recorded cannot depend on the (sealed) method; the paper's failure type can
    j = judge(k, lifted, pinched, held, slipped)
    assert (j.outcome, j.failure_type) == seen and j.reason
    assert paper_outcome(j.outcome, j.failure_type, method, lifted) == paper
    assert paper_outcome(j.outcome, j.failure_type, None, lifted) == seen   # sealed: as recorded


def test_a_wrong_count_after_the_lift_is_told_apart_by_the_method_at_the_reveal(tmp_path, monkeypatch):
    # The operator sees the wrong number of layers come up and presses w, whichever method
    # ran: Fixed-Open-Loop's is a grasp failure, Feedback-Tactile's a premature prediction.
    monkeypatch.setattr(fakes, "layers_at", lambda z: 2)   # every grasp pinches 2, k = 1
    rig = FakeRig()
    eng = Engine.create(tmp_path, rig, cloth="gray_towel", operator="t",
                        model=FakeModel(wrong={2: 1}))   # ... which the classifier reads as 1
    eng.experiments.start_experiment(1, methods=[FIXED_OPEN_LOOP, FEEDBACK_TACTILE],
                                     trials_per_method=1, seed=0)
    for _ in range(2):
        eng.experiments.begin_trial()
        view = eng.experiments.run_trial()
        assert view.lifted and view.method is None
        assert eng.experiments.auto_judge().failure_type == "wrong_layers"
        eng.experiments.record_outcome("grasp_failure", "wrong_layers")
    recorded = {r["failure_type"] for r in records(eng, "outcome")}
    assert recorded == {"wrong_layers"}                       # the log holds what was seen
    state = fold_session(eng.log.records, eng.log.session_id)
    paper = {t.method: (t.outcome, t.failure_type) for t in state.trials}
    assert paper == {FIXED_OPEN_LOOP: WRONG, FEEDBACK_TACTILE: PREMATURE}
    shown = {t.method: (t.outcome, t.failure_type) for t in eng.experiments.trials()}
    assert shown == paper                                     # the screen after the reveal too
    eng.close()


def test_auto_judge_on_the_fake_world(tmp_path):
    rig = FakeRig(slip=True)
    eng = Engine.create(tmp_path, rig, cloth="gray_towel", operator="t", model=FakeModel())
    eng.experiments.start_experiment(1, methods=[FEEDBACK_TACTILE], trials_per_method=2, seed=0)
    eng.experiments.begin_trial()
    eng.experiments.run_trial()
    assert (eng.experiments.auto_judge().outcome, eng.experiments.auto_judge().failure_type) == ("grasp_failure", "slipped")
    eng.experiments.record_outcome("grasp_failure", "slipped")
    eng.model = FakeModel(wrong={1: 0})   # never says 1: exhausted though 1 was pinched
    rig.slip = False
    eng.experiments.begin_trial()
    view = eng.experiments.run_trial()
    assert len(view.attempts) == 10
    assert eng.experiments.auto_judge().failure_type == "exhausted"
    eng.close()


def test_auto_judge_refused_on_a_real_robot(tmp_path):
    eng = Engine.create(tmp_path, FakeRig(simulated=False), cloth="gray_towel", operator="t",
                        model=FakeModel())
    eng.experiments.start_experiment(1, methods=[FIXED_OPEN_LOOP], trials_per_method=1, seed=0)
    eng.experiments.begin_trial()
    eng.experiments.run_trial()
    with pytest.raises(NotSimulated):
        eng.experiments.auto_judge()
    eng.close()


# ------------------------------------------------------------ abort, stop, pause


def _run_in_thread(engine):
    result = {}

    def work():
        try:
            result["view"] = engine.experiments.run_trial()
        except Exception as exc:  # pragma: no cover - reported by the assertion
            result["error"] = exc
    th = threading.Thread(target=work)
    th.start()
    return th, result


def test_abort_from_another_thread_ends_the_running_trial(tmp_path):
    rig = FakeRig(step_delay=0.02)
    eng = Engine.create(tmp_path, rig, cloth="gray_towel", operator="t", model=FakeModel(wrong={1: 0}))
    eng.experiments.start_experiment(1, methods=[RANDOM_TACTILE], trials_per_method=2, seed=0)
    eng.experiments.begin_trial()
    th, result = _run_in_thread(eng)
    while not records(eng, "attempt"):
        time.sleep(0.005)
    eng.experiments.abort_trial("cloth fell")
    th.join(2.0)
    assert not th.is_alive()
    assert result["view"].state == "aborted"
    (ab,) = records(eng, "trial_aborted")
    assert "cloth fell" in ab["reason"]
    assert len(records(eng, "attempt")) < 10
    eng.experiments.begin_trial()  # the next one may start
    eng.close()


def test_emergency_stop_from_another_thread_stops_rig_and_run(tmp_path):
    rig = FakeRig(step_delay=0.02)
    eng = Engine.create(tmp_path, rig, cloth="gray_towel", operator="t", model=FakeModel(wrong={1: 0}))
    eng.experiments.start_experiment(1, methods=[FEEDBACK_TACTILE], trials_per_method=2, seed=0)
    eng.experiments.begin_trial()
    th, result = _run_in_thread(eng)
    time.sleep(0.1)
    eng.control.emergency_stop("hand in the workspace")
    th.join(2.0)
    assert not th.is_alive() and rig.stops == 1
    assert result["view"].state == "aborted"
    assert "emergency" in records(eng, "trial_aborted")[0]["reason"]
    assert eng.state == "stopped"
    with pytest.raises(EngineStopped):
        eng.experiments.begin_trial()
    with pytest.raises(EngineStopped):
        eng.collection.collect_episode(1)
    eng.control.clear_stop()
    assert rig.calls[-1] == "recover" and eng.state == "idle"
    eng.experiments.begin_trial()
    eng.close()


def test_daemon_gone_pauses_until_the_operator_continues(tmp_path):
    rig = FakeRig()
    eng = Engine.create(tmp_path, rig, cloth="gray_towel", operator="t", model=FakeModel())
    events = []
    eng.control.subscribe(events.append)
    eng.experiments.start_experiment(1, methods=[FEEDBACK_TACTILE], trials_per_method=1, seed=0)
    eng.experiments.begin_trial()
    rig.fail_next = RigUnavailable("franka", "no reply after 2 tries")
    th, result = _run_in_thread(eng)
    while eng.state != "paused":
        time.sleep(0.005)
    n_calls = len(rig.calls)
    time.sleep(0.1)
    assert len(rig.calls) == n_calls        # nothing moves while paused
    assert "franka" in eng.control.pause_reason
    eng.control.continue_run()
    th.join(2.0)
    assert result["view"].state == "awaiting_outcome"
    assert [type(e) for e in events] == [ev.Paused, ev.Resumed]
    assert len(records(eng, "attempt")) == 1  # the interrupted attempt was redone, logged once
    eng.close()


def test_refused_motion_aborts_the_trial_with_the_reason(tmp_path):
    from station.rig import RigRefused

    rig = FakeRig()
    eng = Engine.create(tmp_path, rig, cloth="gray_towel", operator="t", model=FakeModel())
    eng.experiments.start_experiment(1, methods=[FEEDBACK_TACTILE], trials_per_method=2, seed=0)
    eng.experiments.begin_trial()
    rig.fail_next = RigRefused("franka", "refused", "move: z below limits.z_min")
    with pytest.raises(RigRefused):
        eng.experiments.run_trial()
    (ab,) = records(eng, "trial_aborted")
    assert "z_min" in ab["reason"]
    assert eng.state == "idle"
    eng.experiments.begin_trial()  # the run goes on with the next trial
    eng.close()
