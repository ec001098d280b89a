"""The Collect tab: run an episode, label with one key, relabel, discard, undo, batches."""

from __future__ import annotations

from textual.widgets import DataTable

from tests.station_ui_helpers import SIZE, fake_engine, keyboard_ready, records, robot_idle, station


async def test_space_runs_an_episode_and_a_digit_labels_it(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await keyboard_ready(pilot, app)
        await pilot.press("space")
        await robot_idle(pilot, app)
        table = app.collect_pane.query_one("#episodes", DataTable)
        assert table.row_count == 1
        await pilot.press("2")
        await pilot.pause()
        assert [r["label"] for r in records(engine, "label")] == [2]
        row = table.get_row_at(0)
        assert row[5] == "2 layers" and row[6] == "kept"
        counts = app.collect_pane.query_one("#episode-counts", DataTable)
        assert counts.get_row("gray_towel")[1:] == ["0", "0", "1", "0", "0"]


async def test_relabel_discard_and_undo_are_new_records_and_show_at_once(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await keyboard_ready(pilot, app)
        for _ in range(2):
            await pilot.press("space")
            await robot_idle(pilot, app)
        table = app.collect_pane.query_one("#episodes", DataTable)
        assert table.cursor_row == 1                 # the cursor follows the newest episode
        await pilot.press("1")
        await pilot.press("up")                      # back to the first one
        await pilot.press("3")
        await pilot.press("0")                       # relabel: the last one wins
        await pilot.press("d")                       # discard it
        await pilot.pause()
        assert table.get_row_at(0)[5:] == ["0 layers", "discarded"]
        assert table.get_row_at(1)[5] == "1 layer"
        await pilot.press("u")                       # undo the discard
        await pilot.pause()
        assert table.get_row_at(0)[6] == "kept"
        await pilot.press("u")                       # undo the relabel to 0: back to 3
        await pilot.pause()
        assert table.get_row_at(0)[5] == "3 layers"
        kinds = [r["type"] for r in engine.log.records if r["type"] in ("label", "discard", "restore")]
        assert kinds == ["label", "label", "label", "discard", "restore", "label"]
        assert [e.label for e in engine.collection.episodes()] == [3, 1]
        assert records(engine, "episode")[0]["label"] is None   # never edited


async def test_intended_layers_key_and_a_batch_with_counts(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await keyboard_ready(pilot, app)
        await pilot.press("i", "i")                  # 1 -> 2 -> 3
        await pilot.press("space")
        await robot_idle(pilot, app)
        assert records(engine, "episode")[0]["intended_layers"] == 3
        await pilot.press("minus", "minus")          # 2 -> 1 (and never below 1)
        assert app.collect_pane.batch_size == 1
        await pilot.press("b")
        await robot_idle(pilot, app)
        assert len(records(engine, "episode")) == 5
        counts = app.collect_pane.query_one("#episode-counts", DataTable)
        assert counts.get_row("gray_towel")[-1] == "5"      # all unlabelled so far


async def test_label_without_episodes_says_why_and_the_batch_size_has_no_text_field(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    shown = []
    app.notify = lambda message, **kw: shown.append((message, kw.get("severity")))
    async with app.run_test(size=SIZE) as pilot:
        await keyboard_ready(pilot, app)
        await pilot.press("1")
        await pilot.press("plus", "plus")
        assert app.collect_pane.batch_size == 4
        assert "4 episodes per label" in str(app.collect_pane.query_one("#batch-size").render())
        from textual.widgets import Input
        assert not app.collect_pane.query(Input)     # nothing to type into, nothing to trap keys
    assert any("No episode to label" in m for m, _ in shown)
    assert records(engine, "label") == [] and records(engine, "episode") == []
