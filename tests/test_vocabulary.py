"""One vocabulary: labels, outcomes, failure types, methods, record types and outcome keys are
defined once (analysis.vocabulary) and every writer, reader and screen uses those."""

import pytest

from analysis import vocabulary as v
from analysis.logs import SessionLog, read_logs


def test_the_five_methods_in_the_papers_order_with_their_kinds():
    assert v.METHODS == ("Fixed-Open-Loop", "Random-Image", "Random-Tactile", "Feedback-Image",
                         "Feedback-Tactile")
    assert v.TACTILE | v.IMAGE | v.FIXED == set(v.METHODS)
    assert v.FEEDBACK | v.RANDOM | v.FIXED == set(v.METHODS)
    assert v.TACTILE & v.IMAGE == set() and v.FEEDBACK & v.RANDOM == set()
    assert v.TACTILE_METHODS == ("Fixed-Open-Loop", "Random-Tactile", "Feedback-Tactile")


NAMES = {"LABELS", "OUTCOMES", "FAILURE_TYPES", "OUTCOME_KEYS", "OUTCOME_WORDS", "METHODS", "TACTILE",
         "IMAGE", "FEEDBACK", "RANDOM", "FIXED", "TACTILE_METHODS", "ACTIONS", "RECORD_TYPES",
         "FIXED_OPEN_LOOP", "RANDOM_IMAGE", "RANDOM_TACTILE", "FEEDBACK_IMAGE", "FEEDBACK_TACTILE"}


def test_no_module_defines_its_own_copy():
    """Module-level assignments of the vocabulary's names anywhere but analysis/vocabulary.py."""
    import ast

    from tests.helpers import REPO

    own = []
    for path in sorted((REPO / "analysis").rglob("*.py")) + sorted((REPO / "station").rglob("*.py")):
        if path.name == "vocabulary.py":
            continue
        for node in ast.parse(path.read_text()).body:
            targets = node.targets if isinstance(node, ast.Assign) else (
                [node.target] if isinstance(node, ast.AnnAssign) else [])
            own += [f"{path.relative_to(REPO)}: {t.id}" for t in targets
                    if isinstance(t, ast.Name) and t.id in NAMES]
    assert own == []


def test_the_station_and_analysis_use_the_vocabularys_objects():
    import analysis.results
    import station.headless
    import station.policies
    import station.screens.outcome

    assert analysis.results.METHODS is v.METHODS
    assert station.policies.TACTILE_METHODS is v.TACTILE_METHODS and station.policies.ACTIONS is v.ACTIONS
    assert station.headless.OUTCOME_KEYS is v.OUTCOME_KEYS
    assert station.screens.outcome.OUTCOME_KEYS is v.OUTCOME_KEYS


def test_outcome_keys_name_what_is_seen_and_the_reveal_covers_the_taxonomy():
    pairs = list(v.OUTCOME_KEYS.values())
    assert len(set(pairs)) == len(pairs) and all(len(k) == 1 for k in v.OUTCOME_KEYS)
    assert set(v.KEYS_AFTER_LIFT) | set(v.KEYS_AFTER_STOP) == set(v.OUTCOME_KEYS)
    assert set(v.KEY_WORDS[True]) == set(v.KEYS_AFTER_LIFT) and set(v.KEY_WORDS[False]) == set(v.KEYS_AFTER_STOP)
    # what the keys record, told apart by every method at the reveal, is the whole taxonomy
    paper = {v.paper_outcome(*pair, method, lifted)
             for key, pair in v.OUTCOME_KEYS.items() for method in v.METHODS
             for lifted in (True, False) if key in v.outcome_keys(lifted)}
    assert paper == {(o, f) for o, fs in v.FAILURE_TYPES.items() for f in fs}
    assert set(v.OUTCOME_WORDS) == paper


@pytest.mark.parametrize("outcome", ["prediction_failure", "grasp_failure"])
def test_a_failure_without_a_failure_type_is_refused_by_the_writer_and_reported_by_the_reader(
        tmp_path, outcome):
    from analysis.logs import encode_record

    log = SessionLog.create(tmp_path, cloth="c", operator="o", session_id="s")
    log.append({"type": "trial_start", "trial": "t1", "method": v.FEEDBACK_TACTILE, "target_k": 1,
                "cloth": "c"})
    with pytest.raises(ValueError, match="failure_type None"):
        log.append({"type": "outcome", "trial": "t1", "outcome": outcome, "failure_type": None})
    log.close()
    # A log written by an older version that allowed it: reported, not counted.
    with open(log.file, "ab") as fh:
        fh.write(encode_record({"type": "outcome", "id": 9, "t_wall": 0.0, "trial": "t1",
                                "outcome": outcome, "failure_type": None}))
    logs = read_logs(tmp_path)
    assert [t.outcome for t in logs.trials()] == [None]
    assert any("failure_type None" in p.message for p in logs.problems)


def test_headless_asks_with_the_one_keymap_and_refuses_the_old_two_letter_keys(capsys):
    from station.headless import _ask_outcome

    class View:
        number = 3
        lifted = True

    answers = iter(["pp", "gs", "e", "l fell off"])
    prompts = []

    def ask(prompt):
        prompts.append(prompt)
        return next(answers)

    assert _ask_outcome(ask, View()) == ("grasp_failure", "slipped", "fell off")
    err = capsys.readouterr().err
    # after a lift: s, w or l (e needs the attempts used up; p is not something one can see)
    assert "'pp' is not one of s, w, l" in err and "'gs'" in err and "'e' is not one of" in err
    for key in v.KEYS_AFTER_LIFT:
        assert f"{key}=" in prompts[0]
