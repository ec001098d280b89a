"""The Results tab: progress per method and the live results table.

Blinding: while an experiment runs its trials count under "(sealed)" (no
per-method numbers, which would tell which method each trial had), and the
tab shows nothing while a trial is open; the methods appear when it ends.
"""

from __future__ import annotations

from textual.app import ComposeResult
from textual.widgets import DataTable, Label, Static

from station import messages
from station.screens.pane import StationPane
from station.views import OPEN_STATES

_RESULT_COLUMNS = (("cloth", "cloth"), ("k", "k"), ("method", "method"), ("success", "success"),
                   ("pred", "prediction failures"), ("grasp", "grasp failures"),
                   ("attempts", "attempts"), ("ci", "success 95 % CI"), ("p", "p vs reference"))


def _attempts_text(row) -> str:
    if row.fixed:
        return "1 (fixed)"
    if row.attempts_mean is None:
        return "—"
    if row.attempts_std is None:
        return f"{row.attempts_mean:.1f}"
    return f"{row.attempts_mean:.1f} ± {row.attempts_std:.1f}"


def result_cells(row) -> tuple[str, ...]:
    """One results-table row as text, the same numbers as ``singulate analysis tables``."""
    p = "ref" if row.method == row.reference else ("—" if row.p_vs_reference is None
                                                   else f"{row.p_vs_reference:.3f}")
    return (row.cloth, "—" if row.target_k is None else str(row.target_k), row.method,
            f"{row.successes}/{row.n}", f"{row.prediction_failures}/{row.n}",
            f"{row.grasp_failures}/{row.n}", _attempts_text(row),
            f"{row.wilson_low:.2f}–{row.wilson_high:.2f}", p)


class ResultsPane(StationPane):
    """Progress per method in the current experiment, and the session's results table."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self._dirty = True
        self.hidden_for_blinding = False

    def compose(self) -> ComposeResult:
        yield Label("Results", classes="pane-title")
        yield Static("", id="results-note", classes="hint")
        yield Label("Progress per method (trials with an outcome / planned)")
        yield DataTable(id="method-progress", cursor_type="none")
        yield Label("Results table (as `singulate analysis tables`)")
        yield DataTable(id="results-table", cursor_type="row")

    def on_mount(self) -> None:
        progress = self.query_one("#method-progress", DataTable)
        for key, title in (("method", "method"), ("done", "done"), ("success", "success"),
                           ("aborted", "aborted/interrupted")):
            progress.add_column(title, key=key)
        progress.styles.height = "auto"
        table = self.query_one("#results-table", DataTable)
        for key, title in _RESULT_COLUMNS:
            table.add_column(title, key=key)

    def focus_main(self) -> None:
        self.query_one("#results-table", DataTable).focus()

    def engine_attached(self, engine) -> None:
        super().engine_attached(engine)
        self._dirty = True
        self.refresh_results()

    def on_trial_started(self, message: messages.TrialStarted) -> None:
        self._dirty = True
        self.refresh_results(force=True)   # hide at once, even while the tab is not shown

    def on_outcome_recorded(self, message: messages.OutcomeRecorded) -> None:
        self._changed()

    def on_trial_aborted(self, message: messages.TrialAborted) -> None:
        self._changed()

    def on_trial_interrupted(self, message: messages.TrialInterrupted) -> None:
        self._changed()

    def on_experiment_started(self, message: messages.ExperimentStarted) -> None:
        self._changed()

    def on_experiment_ended(self, message: messages.ExperimentEnded) -> None:
        self._changed()

    def _changed(self) -> None:
        self._dirty = True
        self.refresh_results()

    def on_show(self) -> None:
        self.refresh_results()

    def _trial_open(self) -> bool:
        trial = self.engine.experiments.current_trial if self.engine is not None else None
        return trial is not None and trial.state in OPEN_STATES

    def refresh_results(self, force: bool = False) -> None:
        """Redraw if something changed and the tab is visible (hidden tabs skip redraws)."""
        if self.engine is None or not (self._dirty or force):
            return
        if not force and not self.is_on_screen and not self._trial_open():
            return
        progress = self.query_one("#method-progress", DataTable)
        table = self.query_one("#results-table", DataTable)
        note = self.query_one("#results-note", Static)
        if self._trial_open():
            progress.clear()
            table.clear()
            self.hidden_for_blinding = True
            note.update("Hidden while a trial is open (blinding): the numbers come back "
                        "once its outcome is recorded.")
            self._dirty = True
            return
        self.hidden_for_blinding = False
        self._dirty = False
        note.update(f"Session {getattr(self.app, 'session_id', '')}")
        progress.clear()
        exp = self.engine.experiments.current
        if exp is not None and not exp.ended:
            # sealed: per-method numbers would tell which method each trial had
            trials = self.engine.experiments.trials()
            planned = exp.trials_per_method * len(exp.methods)
            success = sum(t.state == "done" and t.outcome == "success" for t in trials)
            progress.add_row("(sealed until the end)", f"{exp.n_outcomes}/{planned}", str(success),
                             str(sum(t.state in ("aborted", "interrupted") for t in trials)),
                             key="_sealed")
        elif exp is not None:
            trials = self.engine.experiments.trials()
            for method in exp.methods:
                mine = [t for t in trials if t.method == method]
                done = [t for t in mine if t.state == "done"]
                success = sum(t.outcome == "success" for t in done)
                progress.add_row(method, f"{len(done)}/{exp.trials_per_method}", f"{success}",
                                 "", key=method)
            lost = sum(t.state in ("aborted", "interrupted") for t in trials)
            progress.add_row("(not counted)", "", "", str(lost), key="_lost")
        try:
            results = self.engine.experiments.results()
        except Exception as exc:  # the table is a view: show why, keep the station up
            note.update(f"Results unavailable: {exc}")
            return
        with self.app.batch_update():
            table.clear()
            for row in results.rows:
                table.add_row(*result_cells(row))
