"""Blinding on screen: until the experiment ends nothing the station renders names a method or
a height — on every tab, at 80×24 and at 120×40, before each outcome of an experiment of every
method (an abort and its make-up included); after the end the methods and heights are shown."""

from __future__ import annotations

import pytest

from analysis.session_state import fold_session
from analysis.vocabulary import METHODS
from tests.station_ui_helpers import (all_rendered_text, fake_engine, records, robot_idle,
                                      run_trial, screen_shown, show_tab, start_experiment,
                                      station, until)


def leaked(text: str, heights=()) -> list[str]:
    low = text.lower()
    found = [m for m in METHODS if m.lower() in low]
    found += [f"{h * 1000:.1f}" for h in heights if f"{h * 1000:.1f}" in text]
    return found


# the fake rig's heights: Fixed 237.0, Feedback 239.0 / 237.0 / 235.0 ..., Random 233.0-239.0
ANY_HEIGHT = [round(0.228 + i * 0.0001, 4) for i in range(0, 130)]


@pytest.mark.parametrize("size", [(80, 24), (120, 40)])
async def test_no_method_or_height_on_any_tab_before_the_experiment_ends(tmp_path, size):
    engine = fake_engine(tmp_path, step_delay=0.01)
    app = station(engine)
    async with app.run_test(size=size) as pilot:
        await start_experiment(pilot, app, trials_per_method=2)
        n = 0
        aborted = False
        while not engine.experiments.current.finished:
            await pilot.press("enter")
            await until(pilot, lambda: engine.experiments.current_trial is not None,
                        "trial began")
            await robot_idle(pilot, app)
            for tab in ("f2", "f3", "f1", "f2"):          # every tab, the trial waiting
                await show_tab(pilot, app, tab)
                await pilot.pause()
                assert leaked(all_rendered_text(app), ANY_HEIGHT) == [], (tab, n)
            if n == 1 and not aborted:                    # one abort: it is made up later
                await pilot.press("a")
                await screen_shown(pilot, app, "ConfirmScreen")
                assert leaked(all_rendered_text(app), ANY_HEIGHT) == []
                await pilot.press("y")
                await until(pilot, lambda: records(engine, "trial_aborted"), "aborted")
                aborted = True
            else:
                await pilot.press("s")
            await pilot.pause()
            if not engine.experiments.current.finished:
                assert leaked(all_rendered_text(app), ANY_HEIGHT) == [], n
            n += 1
        await until(pilot, lambda: records(engine, "experiment_end"), "the reveal")
        await pilot.pause()
        state = fold_session(engine.log.records)
        assert len([t for t in state.trials if t.status == "done"]) == 6 and n == 7
        last = state.trials[-1]
        text = all_rendered_text(app)
        assert f"method was: {last.method}" in text
        assert f"{last.attempts[-1]['height_m'] * 1000:.1f}" in text     # heights after the end
        await show_tab(pilot, app, "f3")
        await pilot.pause()
        assert {m for m in METHODS if m in all_rendered_text(app)} == {t.method for t in state.trials}


async def test_attempt_lines_use_the_same_words_for_every_method(tmp_path):
    """The policy's own action names ("redraw", "deeper") would tell methods apart."""
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=(120, 40)) as pilot:
        await start_experiment(pilot, app, trials_per_method=2)
        for _ in range(5):
            await run_trial(pilot, app)
            text = all_rendered_text(app).lower()
            for word in ("redraw", "shallower", "deeper", "higher"):
                assert word not in text
            await pilot.press("s")
            await pilot.pause()
