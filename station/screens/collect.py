"""The Collect tab: run training episodes and label them with one key.

No text field: the batch size changes with + and -, so no key ever lands in a
box the operator forgot about, or in the episode list when they think they type
into a box (a digit there relabels the selected episode).
"""

from __future__ import annotations

import math

from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.widgets import DataTable, Label, Static

from station import messages
from station.screens.pane import StationPane

LABEL_COLUMNS = (0, 1, 2, 3)
_EPISODE_COLUMNS = (("number", "#"), ("cloth", "cloth"), ("intended", "intended"),
                    ("height", "height mm"), ("readings", "readings"), ("label", "label"),
                    ("status", "status"))


def _label_text(label) -> str:
    return "—" if label is None else f"{label} layer{'s' if label != 1 else ''}"


class CollectPane(StationPane):
    """Training episodes: run one or a batch, label 0–3, relabel, discard, undo."""

    BINDINGS = [
        Binding("space", "run_episode", "Run episode"),
        Binding("b", "run_batch", "Batch"),
        Binding("i", "cycle_intended", "Intended layers", show=False),   # the hint line lists these
        Binding("0", "label(0)", "Label 0", show=False),
        Binding("1", "label(1)", "Label 1", show=False),
        Binding("2", "label(2)", "Label 2", show=False),
        Binding("3", "label(3)", "Label 3", show=False),
        Binding("d", "discard", "Discard/restore", show=False),
        Binding("u", "undo", "Undo", show=False),
        Binding("plus,equals_sign", "batch_size(1)", "Batch +", show=False),
        Binding("minus", "batch_size(-1)", "Batch -", show=False),
    ]

    #: Episodes per label in a batch: the box's bounds.
    BATCH_RANGE = (1, 50)

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.intended_layers = 1
        self.batch_size = 2
        self.batch_running = False
        self._batch_stop = False
        self._ids: dict[str, object] = {}   # row key -> the engine's episode id (an int in the log)

    def compose(self) -> ComposeResult:
        yield Label("Training episodes", classes="pane-title")
        yield Static("", id="collect-hint", classes="hint")
        with Horizontal():
            yield DataTable(id="episodes", cursor_type="row", zebra_stripes=True)
            with Vertical(id="collect-side"):
                yield Label("Kept episodes per cloth and label")
                yield DataTable(id="episode-counts", cursor_type="none", show_cursor=False)
                yield Static("", id="batch-size")
                yield Static("", id="collect-activity")

    def on_mount(self) -> None:
        table = self.query_one("#episodes", DataTable)
        for key, title in _EPISODE_COLUMNS:
            table.add_column(title, key=key)
        counts = self.query_one("#episode-counts", DataTable)
        counts.can_focus = False     # the keyboard stays on the episode list (Tab has nowhere to go)
        counts.add_column("cloth", key="cloth")
        for label in LABEL_COLUMNS:
            counts.add_column(str(label), key=str(label))
        counts.add_column("unlabelled", key="none")
        self._update_hint()
        self._show_batch_size()

    # ------------------------------------------------------------ engine hooks

    def engine_attached(self, engine) -> None:
        super().engine_attached(engine)
        table = self.query_one("#episodes", DataTable)
        table.clear()
        self._ids.clear()
        for ep in engine.collection.episodes():
            self._put_episode(ep)
        if table.row_count:
            table.move_cursor(row=table.row_count - 1)
        self._update_counts()

    def on_episode_recorded(self, message: messages.EpisodeRecorded) -> None:
        self._put_episode(message.event.episode, newest=True)
        self._update_counts()

    def on_episode_updated(self, message: messages.EpisodeUpdated) -> None:
        self._put_episode(message.event.episode)
        self._update_counts()

    def on_step(self, message: messages.Step) -> None:
        if self.batch_running or self.app.robot_busy:
            self.query_one("#collect-activity", Static).update(f"robot: {message.event.step}")

    def on_progress(self, message: messages.Progress) -> None:
        self.query_one("#collect-activity", Static).update(message.event.message)

    def robot_finished(self, message) -> None:
        if message.what.startswith("episode") or message.what.startswith("batch"):
            self.batch_running = False
            done = "stopped" if message.error else "done"
            self.query_one("#collect-activity", Static).update(f"{message.what}: {done}")
            self._update_hint()

    # ------------------------------------------------------------ table upkeep

    def _row_values(self, ep) -> tuple:
        height = "" if ep.height_m is None or math.isnan(ep.height_m) else f"{ep.height_m * 1000:.1f}"
        return (str(ep.number), ep.cloth, str(ep.intended_layers), height, str(ep.n_readings),
                _label_text(ep.label), "discarded" if ep.discarded else "kept")

    def _put_episode(self, ep, newest: bool = False) -> None:
        """Add the episode, or update its changed cells in place."""
        table = self.query_one("#episodes", DataTable)
        values = self._row_values(ep)
        row = str(ep.episode_id)
        if row in table.rows:
            for (key, _), value in zip(_EPISODE_COLUMNS, values):
                if table.get_cell(row, key) != value:
                    table.update_cell(row, key, value, update_width=True)
            return
        follow = table.row_count == 0 or table.cursor_row >= table.row_count - 1
        self._ids[row] = ep.episode_id
        table.add_row(*values, key=row)
        if newest and follow:
            # The operator labels as episodes come: keep the cursor on the newest
            # unless they moved up to relabel an older one.
            table.move_cursor(row=table.row_count - 1)

    def _update_counts(self) -> None:
        if self.engine is None:
            return
        table = self.query_one("#episode-counts", DataTable)
        table.clear()
        counts = self.engine.collection.episode_counts()
        for cloth in sorted(counts):
            per = counts[cloth]
            table.add_row(cloth, *(str(per.get(l, 0)) for l in LABEL_COLUMNS), str(per.get(None, 0)),
                          key=cloth)
        if not counts:
            table.add_row("—", "0", "0", "0", "0", "0")

    def _update_hint(self) -> None:
        hint = (f"space: run one episode (intended {self.intended_layers} layer"
                f"{'s' if self.intended_layers != 1 else ''}; i to change)   b: batch   "
                "0–3: label the selected episode (again to relabel)   d: discard/restore   u: undo")
        self.query_one("#collect-hint", Static).update(hint)

    def focus_main(self) -> None:
        self.query_one("#episodes", DataTable).focus()

    def selected_episode_id(self) -> str | None:
        table = self.query_one("#episodes", DataTable)
        if table.row_count == 0:
            return None
        row_key, _ = table.coordinate_to_cell_key(table.cursor_coordinate)
        return self._ids.get(row_key.value)

    # ------------------------------------------------------------ actions

    def action_cycle_intended(self) -> None:
        self.intended_layers = (self.intended_layers + 1) % 4
        self._update_hint()

    def action_run_episode(self) -> None:
        if self.engine is None:
            return
        layers = self.intended_layers
        if self.app.run_robot(f"episode (intended {layers})",
                              lambda: self.engine.collection.collect_episode(layers)):
            self.query_one("#collect-activity", Static).update("recording an episode…")

    def _show_batch_size(self) -> None:
        n = self.batch_size
        self.query_one("#batch-size", Static).update(
            f"Batch: {n} episode{'s' if n != 1 else ''} per label ({4 * n} in all); + / - to change")

    def action_batch_size(self, step: int) -> None:
        low, high = self.BATCH_RANGE
        self.batch_size = min(high, max(low, self.batch_size + int(step)))
        self._show_batch_size()

    def action_run_batch(self) -> None:
        if self.engine is None:
            return
        n = self.batch_size
        self._batch_stop = False

        def batch():
            done = 0
            for _ in self.engine.collection.collect_batch(n):
                done += 1
                if self._batch_stop:   # the operator pressed abort: stop after this episode
                    break
            return done

        if self.app.run_robot(f"batch of {4 * n} episodes", batch):
            self.batch_running = True
            self.query_one("#collect-activity", Static).update(f"batch of {4 * n} episodes running…")

    def stop_batch(self) -> None:
        """Stop a running batch after the episode being recorded."""
        if self.batch_running:
            self._batch_stop = True
            self.query_one("#collect-activity", Static).update("batch stops after this episode…")

    def action_label(self, label: int) -> None:
        episode_id = self.selected_episode_id()
        if self.engine is None or episode_id is None:
            self.app.notify("No episode to label yet: run one with space.", severity="warning")
            return
        try:
            before = self.engine.collection.episode(episode_id)
            after = self.engine.collection.label_episode(episode_id, int(label))
        except Exception as exc:
            self.app.report_error(f"Label: {exc}")
            return
        # After labelling the newest, stay; after a relabel, the cursor stays too. A relabel
        # is never silent: it says which episode changed, from what, and how to undo it.
        if before.label is not None and before.label != after.label:
            self.app.notify(f"Episode #{after.number} relabelled: {_label_text(before.label)} → "
                            f"{_label_text(after.label)} (u undoes)", title="Relabel")

    def action_discard(self) -> None:
        episode_id = self.selected_episode_id()
        if self.engine is None or episode_id is None:
            return
        try:
            collection = self.engine.collection
            if collection.episode(episode_id).discarded:
                collection.restore_episode(episode_id)
            else:
                collection.discard_episode(episode_id, "operator")
        except Exception as exc:
            self.app.report_error(f"Discard: {exc}")

    def action_undo(self) -> None:
        if self.engine is None:
            return
        try:
            ep = self.engine.collection.undo()
        except Exception as exc:
            self.app.report_error(f"Undo: {exc}")
            return
        if ep is None:
            self.app.notify("Nothing to undo.", severity="warning")
            return
        table = self.query_one("#episodes", DataTable)
        if str(ep.episode_id) in table.rows:
            table.move_cursor(row=table.get_row_index(str(ep.episode_id)))
