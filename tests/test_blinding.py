"""Blinding that holds: the log and the engine's views tell no method before the experiment
ends, the reveal is checkable, make-ups keep every method at its n, and a guesser given
what was revealed does no better than chance.

The screens' part (every widget's text before each outcome) is in test_station_ui_blinding.py.
"""

from __future__ import annotations

import json
import random
import subprocess
import sys
from collections import Counter

import pytest

from analysis import allocation as sealing
from analysis.logs import read_logs
from analysis.session_state import fold_session
from station.engine import Engine
from station.experiments import run_experiment
from station.policies import TACTILE_METHODS
from tests.helpers import REPO, shows_number
from tests.test_engine_fakes import FakeModel, FakeRig


def _engine(tmp_path, name="s", wrong=None):
    return Engine.create(tmp_path / "logs", FakeRig(), cloth="gray_towel", operator="t",
                         model=FakeModel(wrong=wrong or {1: 2, 2: 1}), seed=3, session_id=name)


def _auto(eng):
    def outcome_of(view):
        j = eng.experiments.auto_judge()
        return j.outcome, j.failure_type, "", "auto"
    return outcome_of


def _names_and_heights(text: str, heights, mm: bool = False) -> list[str]:
    """Method names, and heights as the log writes them (or in mm as a screen would)."""
    found = [m for m in TACTILE_METHODS if m in text]
    for h in heights:
        for shown in (repr(h),) + ((f"{h * 1000:.1f}",) if mm else ()):
            if shows_number(text, shown):
                found.append(shown)
    return found


def test_log_bytes_and_views_before_each_outcome_tell_no_method_and_no_height(tmp_path):
    eng = _engine(tmp_path)
    trials = eng.experiments
    trials.start_experiment(1, "gray_towel", TACTILE_METHODS, 10, seed=5)
    file = eng.log.path / "session.jsonl"
    after_experiment = len(file.read_bytes())          # its record lists the methods compared
    snapshots = []                                      # (log bytes, views' text) before each outcome
    while not trials.current.finished:
        trials.begin_trial()
        view = trials.run_trial()
        snapshots.append((view.trial_id, file.read_bytes()[after_experiment:].decode(),
                          repr(view) + repr(trials.current_trial) + repr(trials.trials())))
        j = trials.auto_judge()
        trials.record_outcome(j.outcome, j.failure_type)
        trials.release()
    state = fold_session(eng.log.records, eng.session_id)
    by_method = Counter(t.method for t in state.trials)
    assert by_method == {m: 10 for m in TACTILE_METHODS}
    heights = {a["height_m"] for t in state.trials for a in t.attempts}
    assert len(heights) > 5                             # the test has heights to look for
    for trial_id, log_text, views in snapshots:
        assert _names_and_heights(log_text, heights) == [], trial_id
        assert _names_and_heights(views, heights, mm=True) == [], trial_id
    # after the end every method, height and decision is there for the analysis
    assert all(t.method and not t.sealed for t in state.trials)
    assert {a.get("action") for t in state.trials for a in t.attempts} >= {"lift", "redraw"}


def _block_guesser(history: list[str], methods) -> str:
    """The best guess from the revealed history of a permuted-block schedule: a method not yet
    seen in the current block (what the old per-trial reveal let a person do)."""
    block = history[len(history) - len(history) % len(methods):]
    left = [m for m in methods if m not in block]
    return left[0]


def test_a_guesser_given_the_revealed_history_does_no_better_than_chance(tmp_path):
    methods, rng = TACTILE_METHODS, random.Random(0)
    hits = old_hits = n = 0
    for e in range(8):
        eng = _engine(tmp_path, f"g{e}")
        trials = eng.experiments
        # a fixed key: the draw is the same every run (a random key made the hit count a
        # binomial draw that crossed the bound ~3 % of the time: 51 of 120 once)
        trials.start_experiment(1, "gray_towel", methods, 5, seed=e, key=sealing.study_key(e))
        guesses = []
        while not trials.current.finished:
            revealed = [t.method for t in trials.trials() if t.method is not None]
            assert revealed == []                   # nothing is revealed before the end
            guesses.append(_block_guesser(revealed, methods) if revealed else rng.choice(methods))
            trials.begin_trial()
            trials.run_trial()
            j = trials.auto_judge()
            trials.record_outcome(j.outcome, j.failure_type)
        actual = [t.method for t in fold_session(eng.log.records, eng.session_id).trials]
        hits += sum(g == m for g, m in zip(guesses, actual))
        # had each method been revealed after its outcome, the same guesser would have had this
        old_hits += sum(_block_guesser(actual[:i], methods) == m for i, m in enumerate(actual))
        n += len(actual)
        eng.close()
    chance = 1 / len(methods)
    assert hits / n < chance + 0.08, (hits, n)
    assert old_hits / n > chance + 0.12, (old_hits, n)     # the test can tell a leak (~0.61)


def test_aborted_and_interrupted_trials_are_made_up_blindly_and_the_reveal_verifies(tmp_path):
    eng = _engine(tmp_path)
    trials = eng.experiments
    trials.start_experiment(1, "gray_towel", TACTILE_METHODS, 2, seed=1)
    trials.begin_trial()
    trials.run_trial()
    trials.abort_trial("operator")                     # waiting for its outcome: aborted
    assert trials.current.n_trials == 7 and trials.current.n_makeups == 1
    trials.begin_trial()
    trials.abort_trial("operator")                     # before it ran
    assert trials.current.n_trials == 8
    assert run_experiment(trials, _auto(eng))
    logs = read_logs(tmp_path / "logs")
    trials_ = logs.trials()
    done = [t for t in trials_ if t.status == "done"]
    assert Counter(t.method for t in done) == {m: 2 for m in TACTILE_METHODS}
    cut = [t for t in trials_ if t.status == "aborted"]
    assert len(cut) == 2
    # every aborted trial is made up by the same method; a make-up that is itself aborted
    # (the schedule may put it next) is made up in turn, so follow the chain to a done trial
    by_id = {t.trial: t for t in trials_}
    makeup = {t.makeup_of: t.trial for t in trials_ if t.makeup_of is not None}
    for t in cut:
        last = t
        while last.status == "aborted":
            last = by_id[makeup[last.trial]]
            assert last.method == t.method
    (exp,) = logs.folded().experiments
    assert sealing.verify_experiment(exp) == ("verified", [])
    # the verb says so too, and exits 0
    out = subprocess.run([sys.executable, "-m", "analysis.cli", "verify", "--logs",
                          str(tmp_path / "logs")], cwd=REPO, capture_output=True, text=True)
    assert out.returncode == 0 and "verified" in out.stdout, out.stdout + out.stderr


def test_verify_finds_a_swapped_method_a_wrong_key_and_a_tampered_attempt(tmp_path):
    import copy

    eng = _engine(tmp_path)
    eng.experiments.start_experiment(1, "gray_towel", TACTILE_METHODS, 1, seed=2)
    assert run_experiment(eng.experiments, _auto(eng))
    records = eng.log.records
    eng.close()
    end = next(i for i, r in enumerate(records) if r["type"] == "experiment_end")

    def verdict(edit):
        recs = copy.deepcopy(records)
        edit(recs)
        (exp,) = fold_session(recs, "s").experiments
        return sealing.verify_experiment(exp)

    assert verdict(lambda recs: None) == ("verified", [])

    def swap(recs):
        t = recs[end]["trials"]
        t[0]["method"], t[1]["method"] = t[1]["method"], t[0]["method"]
    v, problems = verdict(swap)
    assert v == "FAILED" and any("not the one committed" in p for p in problems), problems

    def other_key(recs):
        recs[end]["key"] = sealing.new_key().hex()
    assert verdict(other_key)[0] == "FAILED"

    def tamper(recs):
        att = next(r for r in recs if r["type"] == "attempt")
        body = bytearray(__import__("base64").b64decode(att["sealed"]))
        body[-1] ^= 1
        att["sealed"] = __import__("base64").b64encode(bytes(body)).decode()
    v, problems = verdict(tamper)
    assert v == "FAILED" and any("does not unseal" in p for p in problems), problems


def test_a_sealed_experiment_resumes_with_its_key_and_without_it_cannot_go_on(tmp_path):
    eng = _engine(tmp_path)
    eng.experiments.start_experiment(1, "gray_towel", TACTILE_METHODS, 2, seed=1)
    eng.experiments.begin_trial()
    eng.experiments.run_trial()
    eng.close()                                          # killed while awaiting its outcome
    again = Engine.resume(tmp_path / "logs" / "s", FakeRig(), model=FakeModel())
    exp = again.experiments.current
    assert exp.n_makeups == 1 and exp.n_trials == 7 and not exp.finished
    assert run_experiment(again.experiments, _auto(again))
    again.close()
    (e,) = read_logs(tmp_path / "logs").folded().experiments
    assert sealing.verify_experiment(e)[0] == "verified"
    # the key file is the sealed envelope: without it the experiment cannot continue
    eng2 = _engine(tmp_path, "s2")
    eng2.experiments.start_experiment(1, "gray_towel", TACTILE_METHODS, 2, seed=1)
    eng2.close()
    for key in (tmp_path / "sealed-allocations").rglob("s2/*.key"):
        key.unlink()
    lost = Engine.resume(tmp_path / "logs" / "s2", FakeRig(), model=FakeModel())
    with pytest.raises(Exception, match="key is missing"):
        lost.experiments.begin_trial()
    lost.close()


def test_analysis_tables_beside_a_running_trial_show_no_method(tmp_path):
    eng = _engine(tmp_path)
    eng.experiments.start_experiment(1, "gray_towel", TACTILE_METHODS, 1, seed=4)
    for _ in range(2):
        eng.experiments.begin_trial()
        eng.experiments.run_trial()
        j = eng.experiments.auto_judge()
        eng.experiments.record_outcome(j.outcome, j.failure_type)
    eng.experiments.begin_trial()
    eng.experiments.run_trial()                       # the third waits for its outcome
    for verb in (["tables"], ["tables", "--format", "csv"], ["summary"], ["tables", "--json"]):
        out = subprocess.run([sys.executable, "-m", "analysis.cli", *verb, "--logs",
                              str(tmp_path / "logs")], cwd=REPO, capture_output=True, text=True)
        text = out.stdout + out.stderr
        # the reference method the others are tested against is a setting, not a trial's method
        text = text.replace("vs Feedback-Tactile", "vs the reference")
        if "--json" in verb:
            table = json.loads(out.stdout)
            text = json.dumps([[r["method"] for r in table["rows"]], table["not_completed"]])
        if "csv" in verb:
            import csv
            import io
            text = " ".join(r["method"] for r in csv.DictReader(io.StringIO(out.stdout)))
        assert [m for m in TACTILE_METHODS if m in text] == [], (verb, text)
        assert "sealed" in text, (verb, text)
    eng.close()
