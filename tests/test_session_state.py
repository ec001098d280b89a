"""The one reducer: a session's records folded into episodes, labels, undo history,
experiments, trials and their status — the rules of both readers it replaced."""

import argparse
import json

import numpy as np

from analysis.logs import SessionLog, read_logs
from analysis.session_state import INTERRUPTED_REASON, fold, fold_session, interrupted_records
from analysis.verbs import summary


class Records(list):
    """Records as a writer would give them: ids in order."""

    def add(self, **rec):
        self.append({"id": len(self), "t_wall": 0.0, **rec})
        return self[-1]["id"]


def _session():
    r = Records()
    r.add(type="session", session_id="s", cloth="gray_towel")
    return r


def test_a_first_label_is_not_a_relabel_an_undone_one_neither():
    r = _session()
    a = r.add(type="episode", label=None)
    b = r.add(type="episode", label=None)
    c = r.add(type="episode", label=2)
    r.add(type="label", episode=a, label=1)                  # first label
    r.add(type="label", episode=b, label=3)
    second = r.add(type="label", episode=b, label=2)         # a relabel ...
    r.add(type="label", episode=b, label=3, undo_of=second)  # ... undone
    r.add(type="label", episode=c, label=0)                  # a relabel of its own label
    eps = {e.id: e for e in fold_session(r, "s").episodes}
    assert [(eps[i].label, eps[i].relabeled) for i in (a, b, c)] == [(1, False), (3, False), (0, True)]


def test_summary_counts_only_real_relabels(tmp_path, capsys):
    """The issue: '38 relabeled' where about 2 were — every first label counted."""
    with SessionLog.create(tmp_path, cloth="gray_towel", operator="o", session_id="s") as log:
        ids = [log.append({"type": "episode", "cloth": "gray_towel", "label": None,
                           "readings": {"b": np.zeros((3, 15), np.float32)}}) for _ in range(38)]
        for i, eid in enumerate(ids):
            log.append({"type": "label", "episode": eid, "label": i % 4})
        log.append({"type": "label", "episode": ids[0], "label": 3})
        log.append({"type": "label", "episode": ids[5], "label": 0})
    assert summary.run(argparse.Namespace(logs=tmp_path, json=True, max_problems=50)) == 0
    assert json.loads(capsys.readouterr().out)["episodes"]["relabeled"] == 2
    assert summary.run(argparse.Namespace(logs=tmp_path, json=False, max_problems=50)) == 0
    assert "2 relabeled" in capsys.readouterr().out


def test_the_undo_stack_is_the_stations():
    r = _session()
    e = r.add(type="episode", label=None)
    l1 = r.add(type="label", episode=e, label=2)
    l2 = r.add(type="label", episode=e, label=3)
    r.add(type="label", episode=e, label=2, by="undo", undo_of=l2)
    d = r.add(type="discard", episode=e, reason="slipped")
    state = fold_session(r, "s")
    assert [(u.id, u.kind, u.previous, u.episode.id) for u in state.undo] == [
        (l1, "label", None, e), (d, "discard", False, e)]
    assert state.episodes[0].label == 2 and state.episodes[0].discarded
    assert state.episodes[0].number == 1


def test_corrections_may_point_into_another_session_even_a_later_one():
    a, b = Records(), Records()
    a.add(type="session", session_id="a")
    a.add(type="label", session="b", episode=1, label=3)        # before b's own records
    a.add(type="label", session="b", episode=7, label=3)        # no such episode
    b.add(type="session", session_id="b")
    b.add(type="episode", label=0)
    b.add(type="label", episode=1, label=2)
    state = fold([("a", a), ("b", b)])
    ep = state.episode("b", 1)
    assert ep.label == 2 and ep.relabeled
    assert [(n.session_id, n.index, "in session b which does not exist" in n.message)
            for n in state.notes] == [("a", 2, True)]


def test_trial_status_open_awaiting_done_aborted_interrupted():
    r = _session()
    r.add(type="experiment", experiment="e", target_k=1, cloth="gray_towel",
          methods=["Feedback-Tactile"], trials_per_method=5, seed=3)
    for i, tid in enumerate(["never", "running", "waiting", "judged", "stopped"]):
        r.add(type="trial_start", trial=tid, experiment="e", index=i, method="Feedback-Tactile")
    r.add(type="attempt", trial="running", n=1, action="deeper")
    r.add(type="attempt", trial="waiting", n=1, action="lift", sim_truth={"layers_pinched": 1},
          sim_truth_after_lift={"layers_held": 1})
    r.add(type="attempt", trial="judged", n=2, action="stop")
    r.add(type="attempt", trial="judged", n=1, action="deeper")
    r.add(type="outcome", trial="judged", outcome="grasp_failure", failure_type="wrong_layers")
    r.add(type="outcome_correction", trial="judged", outcome="success", failure_type=None)
    r.add(type="trial_aborted", trial="stopped", reason="cloth fell")
    state = fold_session(r, "s")
    status = {t.trial: t.status for t in state.trials}
    assert status == {"never": "open", "running": "open", "waiting": "awaiting", "judged": "done",
                      "stopped": "aborted"}
    judged = state.trial("s", "judged")
    assert [a["n"] for a in judged.attempts] == [1, 2] and judged.outcome == "success" and judged.corrected
    assert state.last_judged is judged and state.current.trial == "stopped"
    waiting = state.trial("s", "waiting")
    assert waiting.lifted and waiting.final_truth == {"layers_held": 1} and waiting.truths == [{"layers_pinched": 1}]
    exp = state.experiments[0]
    assert [t.trial for t in exp.trials] == list(status) and exp.next_index == 5
    # resume: every trial started without an outcome, also the one with no attempt yet
    assert [t.trial for t in state.unfinished()] == ["never", "running", "waiting"]
    assert interrupted_records(state) == [
        {"type": "trial_interrupted", "trial": t, "reason": INTERRUPTED_REASON}
        for t in ("never", "running", "waiting")]


def test_attempts_after_a_trial_ended_do_not_join_it():
    """A trial killed before its first attempt and marked interrupted: later attempts with its
    id (a resumed run reusing it) must not become its attempts."""
    r = _session()
    r.add(type="trial_start", trial="t1", method="Random-Tactile")
    r.add(type="trial_interrupted", trial="t1", reason=INTERRUPTED_REASON)
    r.add(type="attempt", trial="t1", n=1, action="lift")
    state = fold_session(r, "s")
    t = state.trials[0]
    assert t.status == "interrupted" and t.attempts == []
    assert len(state.notes) == 1 and "after the trial ended" in state.notes[0].message


def test_the_reducer_agrees_with_the_engine_on_a_real_session(tmp_path):
    from station.engine import Engine
    from station.policies import TACTILE_METHODS
    from tests.test_engine_fakes import FakeModel, FakeRig

    eng = Engine.create(tmp_path, FakeRig(), cloth="gray_towel", operator="t", model=FakeModel(wrong={1: 2}),
                        seed=4, session_id="s")
    col, trials = eng.collection, eng.experiments
    views = [col.collect_episode(k) for k in (0, 1, 2, 3)]
    col.label_episode(views[0].episode_id, 0)
    col.label_episode(views[1].episode_id, 1)
    col.label_episode(views[1].episode_id, 2)
    col.undo()
    col.discard_episode(views[2].episode_id, "slipped")
    trials.start_experiment(1, "gray_towel", TACTILE_METHODS, 2, seed=11)
    for _ in range(4):
        trials.begin_trial()
        trials.run_trial()
        j = trials.auto_judge()
        trials.record_outcome(j.outcome, j.failure_type)
    trials.correct_outcome("grasp_failure", "slipped", "looked again")
    trials.begin_trial()
    state = fold_session(eng.log.records, "s")
    assert [(e.id, e.number, e.label, e.discarded) for e in state.episodes] == [
        (v.episode_id, v.number, v.label, v.discarded) for v in col.episodes()]
    assert [(u.episode.id, u.kind, u.previous) for u in state.undo] == [
        (views[0].episode_id, "label", None), (views[1].episode_id, "label", None),
        (views[2].episode_id, "discard", False)]
    exp = state.experiments[0]
    assert (exp.seed, exp.next_index, len(exp.trials)) == (11, trials.current.n_started, 5)
    for t, view in zip(exp.trials, trials.trials()):
        assert (t.trial, len(t.attempts), t.outcome, t.failure_type) == (
            view.trial_id, len(view.attempts), view.outcome, view.failure_type)
    assert state.last_judged.trial == trials.trials()[3].trial_id
    assert [t.trial for t in state.unfinished()] == [trials.current_trial.trial_id]
    eng.close()
    assert [e.label for e in read_logs(tmp_path).episodes(include_discarded=True)] == [0, 1, None, None]


KILLED_BEFORE_ITS_FIRST_ATTEMPT = """
import sys, time
from station.engine import Engine
from tests.test_engine_fakes import FakeModel, FakeRig
eng = Engine.create(sys.argv[1], FakeRig(step_delay=0.2), cloth="gray_towel", operator="t",
                    model=FakeModel(), seed=2, session_id="killed")
eng.experiments.start_experiment(1, "gray_towel", ["Feedback-Tactile"], 3, seed=42)
eng.experiments.begin_trial()
print("STARTED", flush=True)
eng.experiments.run_trial()      # slow steps: killed before its first attempt is logged
"""


def test_a_trial_killed_before_its_first_attempt_is_interrupted_on_resume_and_keeps_no_attempts(tmp_path):
    import os
    import signal
    import subprocess
    import sys

    from station.engine import Engine
    from tests.helpers import REPO
    from tests.test_engine_fakes import FakeModel, FakeRig

    child = subprocess.Popen([sys.executable, "-c", KILLED_BEFORE_ITS_FIRST_ATTEMPT, str(tmp_path)],
                             cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                             stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "STARTED"
        os.kill(child.pid, signal.SIGKILL)
        child.wait(10)
    finally:
        if child.poll() is None:
            child.kill()
    before = fold_session(read_logs(tmp_path).sessions[0].records, "killed")
    assert [(t.trial, t.status, len(t.attempts)) for t in before.trials] == [("exp1-t1", "open", 0)]
    eng = Engine.resume(tmp_path / "killed", FakeRig(), model=FakeModel())
    trials = eng.experiments
    trials.begin_trial()
    trials.run_trial()
    trials.record_outcome("success")
    eng.close()
    after = read_logs(tmp_path).trials()
    assert [(t.trial, t.status) for t in after] == [("exp1-t1", "interrupted"), ("exp1-t2", "done")]
    assert len(after[0].attempts) == 0 and len(after[1].attempts) >= 1
