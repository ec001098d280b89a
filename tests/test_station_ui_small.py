"""Every control reachable at 80×24, and all 10 attempts of a trial on screen at 120×40."""

from __future__ import annotations

from textual.widgets import DataTable

from tests.station_ui_helpers import (fake_engine, keyboard_ready, records, robot_idle, run_trial,
                                      screen_shown, show_tab, start_experiment, station, until)
from tests.test_engine_fakes import FakeModel


def on_screen(app, widget) -> bool:
    """The widget is shown and lies inside the terminal (at least one row of it)."""
    region = widget.region
    return widget.display and region.height > 0 and app.screen.region.contains_region(region)


def rows_shown(table: DataTable) -> int:
    """Table rows visible at once (its height less the header)."""
    return max(0, table.scrollable_content_region.height - (1 if table.show_header else 0))


async def test_setup_dialog_fields_and_buttons_reachable_at_80x24(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=(80, 24)) as pilot:
        await show_tab(pilot, app, "f2")
        await pilot.press("ctrl+n")
        dialog = await screen_shown(pilot, app, "ExperimentSetupScreen")
        seen = set()
        for _ in range(12):                       # Tab through the dialog: each field in view
            await pilot.press("tab")
            await pilot.pause()
            focused = app.focused
            if focused is not None and focused.id:
                await pilot.pause()
                assert on_screen(app, focused), focused.id
                seen.add(focused.id)
        assert {"setup-trials", "setup-methods", "setup-start", "setup-cancel"} <= seen, seen
        dialog.query_one("#setup-trials").value = "1"
        dialog.query_one("#setup-start").focus()
        await pilot.pause()
        assert on_screen(app, dialog.query_one("#setup-start"))
        await pilot.press("enter")
        await until(pilot, lambda: engine.experiments.current is not None, "started")


async def test_setup_dialog_texts_are_whole_at_120x40_and_80x24(tmp_path):
    """No label runs past the dialog's edge (the methods' line was cut at "sealed until the experim")."""
    from textual.widgets import Label

    for size in ((120, 40), (80, 24)):
        app = station(fake_engine(tmp_path / f"{size[0]}"))
        async with app.run_test(size=size) as pilot:
            await show_tab(pilot, app, "f2")
            await pilot.press("ctrl+n")
            dialog = await screen_shown(pilot, app, "ExperimentSetupScreen")
            await pilot.pause()
            inside = dialog.query_one("#setup-dialog").scrollable_content_region
            for label in dialog.query(Label):
                text = str(label.render())
                assert label.region.right <= inside.right, (size, text)
                assert label.region.width * label.region.height >= len(text), (size, text)


async def test_trials_and_results_tabs_show_their_tables_at_80x24(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=(80, 24)) as pilot:
        await start_experiment(pilot, app, trials_per_method=1)
        await run_trial(pilot, app)
        table = app.trials_pane.query_one("#trial-attempts", DataTable)
        assert on_screen(app, table) and rows_shown(table) >= 2
        prompt = app.trials_pane.query_one("#trial-prompt")
        assert on_screen(app, prompt)
        await pilot.press("s")
        await pilot.pause()
        await show_tab(pilot, app, "f3")
        await pilot.pause()
        results = app.results_pane.query_one("#results-table", DataTable)
        assert results.row_count >= 1 and on_screen(app, results) and rows_shown(results) >= 1


async def test_all_ten_attempts_on_screen_at_120x40(tmp_path):
    # a classifier that never says 1: the tactile methods use all 10 attempts
    engine = fake_engine(tmp_path)
    engine.model = FakeModel(wrong={0: 3, 1: 3, 2: 3, 3: 3})
    app = station(engine)
    async with app.run_test(size=(120, 40)) as pilot:
        await start_experiment(pilot, app, trials_per_method=1, methods=["Random-Tactile"])
        await run_trial(pilot, app)
        table = app.trials_pane.query_one("#trial-attempts", DataTable)
        assert table.row_count == 10
        assert on_screen(app, table) and rows_shown(table) >= 10
        assert on_screen(app, app.trials_pane.query_one("#trial-prompt"))


async def test_collect_controls_at_80x24(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=(80, 24)) as pilot:
        await keyboard_ready(pilot, app)
        await pilot.press("space")
        await robot_idle(pilot, app)
        pane = app.collect_pane
        for wid in ("#episodes", "#batch-size", "#episode-counts"):
            assert on_screen(app, pane.query_one(wid)), wid
        assert rows_shown(pane.query_one("#episodes", DataTable)) >= 2
        assert len(records(engine, "episode")) == 1
