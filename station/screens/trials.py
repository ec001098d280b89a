"""The Trials tab: blinded trials, the policy's progress, outcomes with single keys.

Blinding: nothing on this pane depends on the drawn method until its outcome
is recorded. Attempts are described in method-neutral words ("again, 1.3 mm
deeper"), never by the policy's own action names ("redraw", "shallower"),
which would tell Random-* from Feedback-*; the experiment line counts the
methods without naming them while a trial is open.
"""

from __future__ import annotations

from collections.abc import Mapping

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.widgets import DataTable, Label, Static

from analysis.vocabulary import OUTCOME_KEYS, OUTCOME_WORDS
from station.screens.experiment_setup import ExperimentSetupScreen
from station.screens.note import NoteScreen
from station import messages
from station.screens.outcome import OutcomeScreen, describe_outcome
from station.screens.pane import StationPane
from station.views import OPEN_STATES


def describe_next(attempt, next_height_m: float | None) -> str:
    """The next action in words that are the same for every method."""
    if attempt.action == "lift":
        return "lift 4 cm (end)"
    if attempt.action == "stop" or next_height_m is None:
        return "stop: attempts exhausted" if attempt.action == "stop" else "open, try again"
    diff_mm = (next_height_m - attempt.height_m) * 1000.0
    if abs(diff_mm) < 0.05:
        return "open, again at the same height"
    return f"open, again {abs(diff_mm):.1f} mm {'higher' if diff_mm > 0 else 'deeper'}"


def _votes(counts) -> tuple[int, ...]:
    """Readings predicted 0, 1, 2, 3 layers, from a tuple or a {class: n} mapping."""
    if isinstance(counts, Mapping):
        return tuple(int(counts.get(c, counts.get(str(c), 0))) for c in range(4))
    return tuple(int(v) for v in (counts or (0, 0, 0, 0)))


class TrialsPane(StationPane, can_focus=True):
    """Set up an experiment, run its trials blinded, record each outcome."""

    BINDINGS = [
        Binding("ctrl+n", "new_experiment", "New experiment"),
        Binding("enter", "confirm_cloth", "Run trial"),
        *(Binding(key, f"outcome('{key}')", OUTCOME_WORDS[pair], show=False)
          for key, pair in OUTCOME_KEYS.items()),
        Binding("n", "note", "Note", show=False),          # the prompt lists these
        Binding("c", "correct", "Correct last", show=False),
    ]

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.pending_note = ""
        self.trial = None               # the TrialView on screen
        self.revealed: str | None = None
        self.sim_truth: dict | None = None   # simulator only: what the operator would see

    def compose(self) -> ComposeResult:
        yield Label("Blinded trials", classes="pane-title")
        yield Static("", id="experiment-info")
        yield Static("", id="trial-prompt")
        yield Static("", id="method-reveal")
        yield Static("", id="trial-step", classes="hint")
        attempts = DataTable(id="trial-attempts", cursor_type="none", zebra_stripes=True)
        attempts.can_focus = False   # keys stay with the pane (Enter, outcome keys)
        yield attempts

    def on_mount(self) -> None:
        table = self.query_one("#trial-attempts", DataTable)
        for key, title in (("n", "attempt"), ("height", "height mm"), ("decision", "decision"),
                           ("counts", "votes 0/1/2/3"), ("next", "next action")):
            table.add_column(title, key=key)
        self._redraw()

    # ------------------------------------------------------------ engine hooks

    def engine_attached(self, engine) -> None:
        super().engine_attached(engine)
        self.trial = engine.experiments.current_trial
        self._reload_attempts()
        self._redraw()

    def on_trial_started(self, message: messages.TrialStarted) -> None:
        self.trial, self.revealed = message.event.trial, None
        self.pending_note = ""
        self._reload_attempts()
        self._redraw()

    def on_attempt_made(self, message: messages.AttemptMade) -> None:
        self.trial = message.event.trial
        self._reload_attempts()
        self._redraw()

    def on_trial_finished(self, message: messages.TrialFinished) -> None:
        self.trial = message.event.trial
        self._redraw()

    def on_trial_aborted(self, message: messages.TrialAborted) -> None:
        self.trial = message.event.trial
        self.app.notify(f"Trial {self.trial.number} aborted: {message.event.reason}",
                        severity="warning")
        self._redraw()

    def on_trial_interrupted(self, message: messages.TrialInterrupted) -> None:
        self.trial = message.event.trial
        self._redraw()

    def on_outcome_recorded(self, message: messages.OutcomeRecorded) -> None:
        self.trial, self.revealed = message.event.trial, message.event.method
        self._redraw()

    def on_step(self, message: messages.Step) -> None:
        if self.trial is not None and self.trial.state in OPEN_STATES:
            self.query_one("#trial-step", Static).update(f"robot: {message.event.step}")

    def on_experiment_started(self, message: messages.ExperimentStarted) -> None:
        self._redraw()

    def on_emergency_stop(self, message: messages.EmergencyStop) -> None:
        self._redraw()

    def on_paused(self, message: messages.Paused) -> None:
        self._redraw()

    def on_resumed(self, message: messages.Resumed) -> None:
        self._redraw()

    def robot_finished(self, message) -> None:
        if message.what.startswith("trial"):
            if isinstance(message.result, tuple):
                self.sim_truth = message.result[1]
            self.query_one("#trial-step", Static).update("")
            if self.engine is not None:
                self.trial = self.engine.experiments.current_trial or self.trial
            self._redraw()

    # ------------------------------------------------------------ drawing

    def _reload_attempts(self) -> None:
        table = self.query_one("#trial-attempts", DataTable)
        attempts = tuple(self.trial.attempts) if self.trial is not None else ()
        k = self.trial.target_k if self.trial is not None else None
        # Attempts only ever get appended: add the new rows, keep the old ones.
        if table.row_count > len(attempts):
            table.clear()
        for i, a in enumerate(attempts):
            nxt = attempts[i + 1].height_m if i + 1 < len(attempts) else None
            votes = "/".join(str(v) for v in _votes(a.counts))
            decision = Text("—") if a.decision is None else Text(
                f"{a.decision} layer{'s' if a.decision != 1 else ''}",
                style="bold green" if a.decision == k else "yellow")
            row = (str(a.n), f"{a.height_m * 1000:.1f}", decision, votes, describe_next(a, nxt))
            key = str(a.n)
            if key in table.rows:
                table.update_cell(key, "next", row[-1], update_width=True)
            else:
                table.add_row(*row, key=key)

    def _redraw(self) -> None:
        engine = self.engine
        info = self.query_one("#experiment-info", Static)
        prompt = self.query_one("#trial-prompt", Static)
        reveal = self.query_one("#method-reveal", Static)
        exp = engine.experiments.current if engine is not None else None
        trial = self.trial
        if exp is None:
            info.update("No experiment yet.")
            prompt.update("Press ctrl+n to set up a blinded experiment "
                          "(target k, cloth, methods, trials per method).")
            reveal.update("")
            return
        blinded = trial is not None and trial.state in OPEN_STATES
        methods = f"{len(exp.methods)} methods" if blinded else ", ".join(exp.methods)
        info.update(f"Experiment {exp.experiment_id}: k = {exp.target_k}, cloth {exp.cloth}, "
                    f"{exp.trials_per_method} trials per method ({methods}); "
                    f"{exp.n_started} of {exp.n_trials} started")
        note = f"   note: {self.pending_note}" if self.pending_note else ""
        if trial is None or trial.state in ("done", "aborted", "interrupted"):
            if exp.finished:
                text = "This experiment is finished. See Results (F3); ctrl+n for a new experiment."
            else:
                text = (f"Trial {exp.n_started + 1} of {exp.n_trials}: lay the {exp.cloth} stack "
                        f"for k = {exp.target_k}, then press Enter to confirm and run the trial.")
            if trial is not None and trial.state == "done":
                text += "   (c corrects the last outcome)"
            prompt.update(text)
        elif trial.state in ("ready", "running"):
            prompt.update(f"Trial {trial.number} of {trial.of} running — method hidden. "
                          "a: abort   Esc: emergency stop")
        elif trial.state == "paused":
            prompt.update(f"Trial {trial.number} paused — press r when the daemon is back.")
        elif trial.state == "awaiting_outcome":
            seen = ""
            if self.sim_truth:
                held = self.sim_truth.get("layers_held")
                seen = (f"\nThe simulator shows (what you would see on the robot): {held} layer"
                        f"{'s' if held != 1 else ''} held, k = {trial.target_k}"
                        + (", layers slipped" if self.sim_truth.get("slipped") else ""))
            prompt.update(Text.assemble(
                (f"Trial {trial.number}: {len(trial.attempts)} attempt(s) done. Record the outcome:\n",
                 "bold"),
                *(part for i, (key, pair) in enumerate(OUTCOME_KEYS.items())
                  for part in ((key, "bold"), f" {OUTCOME_WORDS[pair]}" + ("\n" if i == 2 else "     "))),
                ("n", "bold"), " note first", note, seen))
        if trial is not None and trial.state == "done" and self.revealed:
            reveal.update(Text.assemble(
                ("Outcome recorded: ", "bold"), describe_outcome(trial.outcome, trial.failure_type),
                ("    method was: ", "bold"), (self.revealed, "bold magenta"),
                f"   note: {trial.note}" if trial.note else ""))
        elif trial is not None and trial.state == "aborted":
            reveal.update("Trial aborted; it will not count. Enter runs the next trial.")
        elif trial is not None and trial.state == "interrupted":
            reveal.update("This trial was interrupted (the station stopped before its outcome); "
                          "it will not count. Enter runs the next trial.")
        else:
            reveal.update("")

    # ------------------------------------------------------------ actions

    def action_new_experiment(self) -> None:
        if self.engine is None:
            return
        if self.trial is not None and self.trial.state in OPEN_STATES:
            self.app.report_error("Finish or abort the current trial before a new experiment.")
            return
        methods = self.engine.experiments.methods   # what can run now (tactile needs a classifier)

        def started(setup) -> None:
            if setup is None:
                return
            try:
                self.engine.experiments.start_experiment(setup.target_k, setup.cloth, setup.methods,
                                                         setup.trials_per_method)
            except Exception as exc:
                self.app.report_error(f"Experiment: {exc}")
                return
            self.trial, self.revealed = None, None
            self._reload_attempts()
            self._redraw()

        self.app.push_screen(ExperimentSetupScreen(methods, cloth=self.engine.cloth), started)

    def action_confirm_cloth(self) -> None:
        """The operator has laid the cloth: draw the method (hidden) and run the trial."""
        engine = self.engine
        if engine is None:
            return
        trials = engine.experiments
        if trials.current is None:
            self.action_new_experiment()
            return
        if self.trial is not None and self.trial.state == "awaiting_outcome":
            self.app.notify(f"Record this trial's outcome first ({'/'.join(OUTCOME_KEYS)}).", severity="warning")
            return

        def trial():
            trials.begin_trial()
            view = trials.run_trial()
            truth = None
            if getattr(engine.rig, "simulated", False) and view.state == "awaiting_outcome":
                try:   # the layers now in the gripper, as the operator would see them
                    truth = dict(engine.rig.ground_truth())
                except Exception:
                    truth = None
            return view, truth

        self.sim_truth = None
        if self.app.run_robot("trial", trial):
            self.query_one("#trial-step", Static).update("robot: starting")

    def action_outcome(self, key: str) -> None:
        engine = self.engine
        if engine is None or self.trial is None or self.trial.state != "awaiting_outcome":
            self.app.notify("No trial is waiting for an outcome.", severity="warning")
            return
        outcome, failure = OUTCOME_KEYS[key]
        try:
            method = engine.experiments.record_outcome(outcome, failure, self.pending_note)
        except Exception as exc:
            self.app.report_error(f"Outcome: {exc}")
            return
        self.pending_note = ""
        self.revealed = method
        self.trial = next((t for t in engine.experiments.trials()
                           if t.trial_id == self.trial.trial_id), self.trial)
        self._redraw()

    def action_note(self) -> None:
        def noted(note) -> None:
            if note is not None:
                self.pending_note = note
                self._redraw()

        self.app.push_screen(NoteScreen(note=self.pending_note), noted)

    def action_correct(self) -> None:
        engine = self.engine
        if engine is None:
            return
        done = [t for t in engine.experiments.trials() if t.state == "done"]
        if not done:
            self.app.notify("No outcome to correct yet.", severity="warning")
            return
        last = done[-1]

        def corrected(choice) -> None:
            if choice is None:
                return
            outcome, failure, note = choice
            try:
                view = engine.experiments.correct_outcome(outcome, failure, note)
            except Exception as exc:
                self.app.report_error(f"Correction: {exc}")
                return
            if self.trial is not None and self.trial.trial_id == view.trial_id:
                self.trial = view
            self._redraw()
            self.app.notify(f"Trial {view.number} corrected: {describe_outcome(outcome, failure)}.")

        self.app.push_screen(OutcomeScreen(last), corrected)
