"""Blinding: while a trial is open, nothing the station renders names the drawn method."""

from __future__ import annotations

from analysis.results import METHODS
from station.policies import TACTILE_METHODS
from tests.station_ui_helpers import (SIZE, all_rendered_text, fake_engine, records, robot_idle,
                                      run_trial, show_tab, start_experiment, station, until)

NAMES = set(METHODS) | set(TACTILE_METHODS)


def leaked(text: str) -> list[str]:
    low = text.lower()
    return [m for m in NAMES if m.lower() in low]


async def test_no_method_name_anywhere_while_a_trial_runs_or_waits_for_its_outcome(tmp_path):
    engine = fake_engine(tmp_path, step_delay=0.02)   # slow enough to look while it runs
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        # A finished trial first: its method is shown, and must vanish when the next opens.
        await start_experiment(pilot, app, trials_per_method=2)
        await run_trial(pilot, app)
        await pilot.press("s")
        await pilot.pause()
        assert leaked(all_rendered_text(app))       # revealed after the outcome
        await pilot.press("enter")                    # the next trial: method drawn, hidden
        await until(pilot, lambda: engine.experiments.current_trial is not None
                    and engine.experiments.current_trial.state == "running", "trial running")
        for tab in ("f2", "f3", "f1", "f2"):        # every tab while it runs
            await show_tab(pilot, app, tab)
            await pilot.pause()
            assert leaked(all_rendered_text(app)) == [], tab
        await robot_idle(pilot, app)
        assert engine.experiments.current_trial.state == "awaiting_outcome"
        for tab in ("f3", "f2"):
            await show_tab(pilot, app, tab)
            assert leaked(all_rendered_text(app)) == [], tab
        assert app.results_pane.hidden_for_blinding
        await pilot.press("w")
        await pilot.pause()
        method = records(engine, "outcome")[-1]["method"]
        assert method in all_rendered_text(app)      # revealed once recorded


async def test_attempt_lines_use_the_same_words_for_every_method(tmp_path):
    """The policy's own action names ("redraw", "deeper") would tell methods apart."""
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await start_experiment(pilot, app, trials_per_method=1)
        for _ in range(3):
            await run_trial(pilot, app)
            text = all_rendered_text(app).lower()
            assert "redraw" not in text and "shallower" not in text
            await pilot.press("s")
            await pilot.pause()
    assert {r["method"] for r in records(engine, "outcome")} == set(TACTILE_METHODS)
