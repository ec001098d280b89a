"""Resume: a station killed mid-trial loses nothing; the schedule continues from the logged seed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from analysis.logs import read_logs
from station.engine import Engine
from station.policies import TACTILE_METHODS
from analysis.schedule import TrialSchedule
from tests.test_engine_fakes import FakeModel, FakeRig

REPO = Path(__file__).resolve().parents[1]

CHILD = textwrap.dedent("""
    import sys
    from station.engine import Engine
    from tests.test_engine_fakes import FakeModel, FakeRig
    logs = sys.argv[1]
    eng = Engine.create(logs, FakeRig(step_delay=0.01), cloth="gray_towel", operator="t",
                        model=FakeModel(wrong={1: 0}), seed=2, session_id="killed")
    ep = eng.collection.collect_episode(1)
    eng.collection.label_episode(ep.episode_id, 1)
    eng.experiments.start_experiment(1, "gray_towel", %r, 3, seed=42)
    for _ in range(2):
        eng.experiments.begin_trial()
        eng.experiments.run_trial()
        j = eng.experiments.auto_judge()
        eng.experiments.record_outcome(j.outcome, j.failure_type)
    eng.experiments.begin_trial()
    eng.subscribe(lambda ev: type(ev).__name__ == "AttemptMade" and print("ATTEMPT", flush=True))
    eng.experiments.run_trial()          # never says 1: runs 10 slow attempts; killed during them
    print("FINISHED", flush=True)
""" % (list(TACTILE_METHODS),))


def test_sigkill_mid_trial_then_resume(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(tmp_path)], cwd=REPO, env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = child.stdout.readline()
        assert line.strip() == "ATTEMPT", child.stderr.read()
        os.kill(child.pid, signal.SIGKILL)
        child.wait(10)
    finally:
        if child.poll() is None:
            child.kill()
    session = tmp_path / "killed"
    events = []
    rig = FakeRig()
    eng = Engine.resume(session, rig, model=FakeModel())
    eng.subscribe(events.append)
    recs = eng.log.records
    # everything before the kill is there
    assert [r["type"] for r in recs].count("outcome") == 2
    assert eng.collection.episodes()[0].label == 1
    interrupted = [r for r in recs if r["type"] == "trial_interrupted"]
    assert len(interrupted) == 1
    assert interrupted[0]["trial"] == [r for r in recs if r["type"] == "trial_start"][2]["trial"]
    exp = eng.experiments.current
    # 9 planned and one make-up for the interrupted trial
    assert (exp.seed, exp.n_started, exp.n_trials, exp.n_makeups) == (42, 3, 10, 1)
    # the schedule continues at trial 4 with the method the key put there; run it to the end
    view = eng.experiments.begin_trial()
    assert view.number == 4 and view.method is None
    eng.experiments.run_trial()
    j = eng.experiments.auto_judge()
    eng.experiments.record_outcome(j.outcome, j.failure_type)
    eng.experiments.release()
    from station.experiments import run_experiment

    def auto(view):
        j = eng.experiments.auto_judge()
        return j.outcome, j.failure_type, "", "auto"
    assert run_experiment(eng.experiments, auto)
    eng.close()
    logs = read_logs(tmp_path)
    # every method reached its 3; the reveal checks out against the key's schedule
    done = [t for t in logs.trials() if t.status == "done"]
    assert sorted(t.method for t in done) == sorted(TACTILE_METHODS * 3)
    from analysis.allocation import verify_experiment
    assert verify_experiment(logs.folded().experiments[0]) == ("verified", [])
    interrupted = [t for t in logs.trials() if t.status == "interrupted"]
    (makeup,) = [t for t in done if t.makeup_of is not None]
    assert makeup.makeup_of == interrupted[0].trial and makeup.method == interrupted[0].method


def test_resume_restores_undo_history_and_last_outcome(tmp_path):
    eng = Engine.create(tmp_path, FakeRig(), cloth="gray_towel", operator="t", model=FakeModel(),
                        session_id="s")
    ep = eng.collection.collect_episode(2)
    eng.collection.label_episode(ep.episode_id, 2)
    eng.collection.label_episode(ep.episode_id, 3)
    eng.collection.undo()                                  # back to 2
    eng.experiments.start_experiment(1, "gray_towel", TACTILE_METHODS, 1, seed=1)
    eng.experiments.begin_trial()
    eng.experiments.run_trial()
    eng.experiments.record_outcome("success")
    eng.close()
    again = Engine.resume(tmp_path / "s", FakeRig(), model=FakeModel())
    assert again.collection.episodes()[0].label == 2
    assert again.collection.undo().label is None           # the remaining history: the first label
    view = again.experiments.correct_outcome("grasp_failure", "slipped")
    assert view.number == 1 and view.method is None   # sealed until the experiment ends
    assert not [r for r in again.log.records if r["type"] == "trial_interrupted"]
    again.close()


def test_resume_folds_the_log_with_the_analysis_reducer(tmp_path):
    # the station's resume and the analysis read a session by the same rules
    # (analysis.session_state): a late attempt after the trial was aborted does not reopen
    # it, and a trial killed before its first attempt is marked interrupted
    eng = Engine.create(tmp_path, FakeRig(), cloth="gray_towel", operator="t", model=FakeModel(),
                        session_id="s")
    trials = eng.experiments
    trials.start_experiment(1, "gray_towel", TACTILE_METHODS, 2, seed=3)
    first = trials.begin_trial()
    trials.abort_trial("cloth fell")
    eng.log.append({"type": "attempt", "trial": first.trial_id, "n": 1, "height_m": 0.237,
                    "predictions": [], "counts": [0, 0, 0, 0], "decision": None, "action": "stop",
                    "n_readings": 0})
    second = trials.begin_trial()                # killed before its first attempt
    eng.log.close()
    again = Engine.resume(tmp_path / "s", FakeRig(), model=FakeModel())
    ended = [(r["type"], r["trial"]) for r in again.log.records
             if r["type"] in ("trial_aborted", "trial_interrupted")]
    assert ended == [("trial_aborted", first.trial_id), ("trial_interrupted", second.trial_id)]
    views = again.experiments.trials()
    assert [v.state for v in views] == ["aborted", "interrupted"]
    assert views[0].attempts == ()
    assert again.experiments.current.n_started == 2
    again.close()
