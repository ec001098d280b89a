"""The Trials tab: set up, confirm the cloth, the policy's progress, every outcome key, corrections."""

from __future__ import annotations

import pytest
from textual.widgets import DataTable

from analysis.vocabulary import FEEDBACK_TACTILE, RANDOM_TACTILE
from tests.test_engine_fakes import FakeModel
from tests.station_ui_helpers import (SIZE, fake_engine, records, run_trial, screen_shown,
                                      show_tab,
                                      start_experiment, station, until)


async def test_setup_dialog_starts_an_experiment_with_ten_trials_per_method_by_default(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await show_tab(pilot, app, "f2")
        await pilot.press("ctrl+n")
        dialog = await screen_shown(pilot, app, "ExperimentSetupScreen")
        assert dialog.query_one("#setup-trials").value == "10"
        await pilot.press("ctrl+s")
        await until(pilot, lambda: engine.experiments.current is not None, "experiment")
    (exp,) = records(engine, "experiment")
    assert exp["target_k"] == 1 and exp["trials_per_method"] == 10 and exp["cloth"] == "gray_towel"
    assert len(exp["methods"]) == 3


async def test_setup_dialog_refuses_zero_trials_and_names_the_field(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await show_tab(pilot, app, "f2")
        await pilot.press("ctrl+n")
        dialog = await screen_shown(pilot, app, "ExperimentSetupScreen")
        dialog.query_one("#setup-trials").value = "0"
        await pilot.press("ctrl+s")
        await pilot.pause()
        assert "trials per method must be at least 1" in str(app.screen.query_one("#setup-error").render())
        assert engine.experiments.current is None


async def test_a_trial_shows_each_attempt_and_waits_for_the_outcome(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await start_experiment(pilot, app, trials_per_method=1)
        await run_trial(pilot, app)
        trial = engine.experiments.current_trial
        assert trial.state == "awaiting_outcome"
        table = app.trials_pane.query_one("#trial-attempts", DataTable)
        assert table.row_count == len(trial.attempts) >= 1
        last = table.get_row_at(table.row_count - 1)
        assert last[4] == "sealed"                   # heights are shown after the reveal
        assert last[3] in ("lift 4 cm (end)", "stop: attempts exhausted")
        assert "Record the outcome" in str(app.trials_pane.query_one("#trial-prompt").render())


@pytest.mark.parametrize("key, outcome, failure, never_says_k", [
    ("s", "success", None, False),
    ("w", "grasp_failure", "wrong_layers", False),
    ("l", "grasp_failure", "slipped", False),
    ("e", "prediction_failure", "exhausted", True),     # the attempts used up
    ("w", "grasp_failure", "wrong_layers", True),
])
async def test_each_outcome_key_records_it_and_the_end_reveals_the_method(tmp_path, key, outcome,
                                                                          failure, never_says_k):
    engine = fake_engine(tmp_path)
    methods = None                                  # all three: every trial lifts
    if never_says_k:                                # the classifier methods use up their attempts
        engine.model = FakeModel(wrong={1: 0})
        methods = [RANDOM_TACTILE, FEEDBACK_TACTILE]
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await start_experiment(pilot, app, trials_per_method=1, methods=methods)
        await run_trial(pilot, app)
        await pilot.press(key)
        await pilot.pause()
        (rec,) = records(engine, "outcome")
        assert (rec["outcome"], rec["failure_type"]) == (outcome, failure)
        reveal = str(app.trials_pane.query_one("#method-reveal").render())
        assert "sealed until the experiment ends" in reveal and "method was" not in reveal
        for _ in range(engine.experiments.current.n_trials - 1):   # the last outcome ends it: revealed
            await run_trial(pilot, app)
            await pilot.press(key)
            await pilot.pause()
        await until(pilot, lambda: records(engine, "experiment_end"), "the reveal")
        await pilot.pause()
        (end,) = records(engine, "experiment_end")
        reveal = str(app.trials_pane.query_one("#method-reveal").render())
        assert f"method was: {end['trials'][-1]['method']}" in reveal


async def test_note_then_outcome_then_correction_of_the_last_outcome(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await start_experiment(pilot, app, trials_per_method=1)
        await run_trial(pilot, app)
        await pilot.press("n")
        await screen_shown(pilot, app, "NoteScreen")
        await pilot.press(*"folded", "enter")
        await pilot.pause()
        await pilot.press("s")
        await pilot.pause()
        assert records(engine, "outcome")[0]["note"] == "folded"
        await pilot.press("c")                       # correct the last outcome
        await screen_shown(pilot, app, "OutcomeScreen")
        await pilot.press("l")                       # grasp failure: slipped
        await pilot.pause()
        (fix,) = records(engine, "outcome_correction")
        assert (fix["outcome"], fix["failure_type"], fix["note"]) == ("grasp_failure", "slipped", "folded")
        assert "slipped" in str(app.trials_pane.query_one("#method-reveal").render())


async def test_only_the_keys_that_fit_how_the_trial_ended_are_taken(tmp_path):
    # after the final lift the operator sees what came up (s / w / l); whether a wrong
    # count was the classifier's premature "k" is the method's, sealed until the end
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await start_experiment(pilot, app, trials_per_method=1)
        await run_trial(pilot, app)
        prompt = str(app.trials_pane.query_one("#trial-prompt").render())
        assert "after the lift" in prompt and "wrong number of layers held" in prompt
        assert "premature" not in prompt
        await pilot.press("e", "p")
        await pilot.pause()
        assert records(engine, "outcome") == []
        await pilot.press("w")
        await pilot.pause()
        # and the screen says what was seen: "grasp failure" would be the paper's name for
        # Fixed-Open-Loop only (for the others it is a premature prediction), so it is not shown
        said = str(app.trials_pane.query_one("#method-reveal").render())
        assert "Outcome recorded: the wrong number of layers held" in said, said
        assert "grasp failure" not in said and "premature" not in said
    assert [r["failure_type"] for r in records(engine, "outcome")] == ["wrong_layers"]


async def test_outcome_keys_do_nothing_before_a_trial_finished(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await start_experiment(pilot, app, trials_per_method=1)
        await pilot.press("s", "p")
        await pilot.pause()
    assert records(engine, "outcome") == []


async def test_next_trial_after_the_outcome_and_results_tab_counts_it(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await start_experiment(pilot, app, trials_per_method=1)
        for _ in range(2):
            await run_trial(pilot, app)
            await pilot.press("s")
            await pilot.pause()
        await show_tab(pilot, app, "f3")
        table = app.results_pane.query_one("#results-table", DataTable)
        assert [table.get_row_at(i)[2:4] for i in range(table.row_count)] == [["(sealed)", "2/2"]]
        progress = app.results_pane.query_one("#method-progress", DataTable)
        assert progress.get_row("_sealed")[1] == "2/3"
        await show_tab(pilot, app, "f2")
        await run_trial(pilot, app)
        await pilot.press("s")
        await until(pilot, lambda: records(engine, "experiment_end"), "the reveal")
        await show_tab(pilot, app, "f3")
        await pilot.pause()
        methods = {t["method"] for t in records(engine, "experiment_end")[0]["trials"]}
        shown = {table.get_row_at(i)[2] for i in range(table.row_count)}
        assert shown == methods
        assert all(table.get_row_at(i)[3] == "1/1" for i in range(table.row_count))
        assert {progress.get_row(m)[1] for m in methods} == {"1/1"}


async def test_without_a_classifier_the_setup_dialog_offers_the_methods_that_can_run(tmp_path):
    engine = fake_engine(tmp_path, model=False)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await show_tab(pilot, app, "f2")
        await pilot.press("ctrl+n")
        dialog = await screen_shown(pilot, app, "ExperimentSetupScreen")
        offered = [o.value for o in dialog.query_one("#setup-methods")._options]
        assert offered == ["Fixed-Open-Loop"]    # the tactile methods need a classifier
        await pilot.press("ctrl+s")
        await until(pilot, lambda: engine.experiments.current is not None, "experiment")
    assert records(engine, "experiment")[0]["methods"] == ["Fixed-Open-Loop"]


async def test_ctrl_n_on_an_unfinished_experiment_asks_and_abandoning_is_logged(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await start_experiment(pilot, app, trials_per_method=2)
        await run_trial(pilot, app)
        await pilot.press("s")
        await pilot.pause()
        await pilot.press("ctrl+n")
        await screen_shown(pilot, app, "ConfirmScreen")
        await pilot.press("n")                               # keep it
        await until(pilot, lambda: len(app.screen_stack) == 1, "dialog closed")
        assert records(engine, "experiment_end") == []
        await pilot.press("ctrl+n")
        await screen_shown(pilot, app, "ConfirmScreen")
        await pilot.press("y")
        await screen_shown(pilot, app, "ExperimentSetupScreen")
        (end,) = records(engine, "experiment_end")
        assert end["reason"] == "abandoned" and len(end["trials"]) == 1


async def test_a_one_method_experiment_says_it_is_not_blinded(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await start_experiment(pilot, app, trials_per_method=1, methods=["Feedback-Tactile"])
        await pilot.pause()
        said = " ".join(str(n.message) for n in app._notifications)
        assert "not blinded" in said
