"""The Trials tab: blinded trials, the policy's progress, outcomes with single keys.

Blinding: nothing on this pane depends on a drawn method until the
experiment ends (``docs/station.md``, "Blinding"). While it runs, an attempt's
line says its number, the decision and again / lift / stop — no height, no step
size, none of the policy's own words ("redraw", "shallower") — and a lift hides
its decision (Fixed-Open-Loop lifts whatever the classifier says); the
experiment line counts the methods without naming them. When the experiment
ends the methods, heights and decisions are shown.
"""

from __future__ import annotations

from collections.abc import Mapping

from rich.text import Text
from textual.app import ComposeResult
from textual.binding import Binding
from textual.widgets import DataTable, Label, Static

from analysis.vocabulary import KEY_WORDS, OUTCOME_KEYS, OUTCOME_WORDS, outcome_keys
from station.screens.experiment_setup import ExperimentSetupScreen
from station.screens.note import NoteScreen
from station import messages
from station.screens.outcome import OutcomeScreen, describe_outcome
from station.screens.pane import StationPane
from station.views import OPEN_STATES


def describe_next(attempt, next_height_m: float | None) -> str:
    """The next action in words that are the same for every method (with the step size only
    once the experiment ended and the heights are shown)."""
    if attempt.action == "lift":
        return "lift 4 cm (end)"
    if attempt.action == "stop":
        return "stop: attempts exhausted"
    if next_height_m is None or attempt.height_m is None:
        return "open, try again"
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
        for key, title in (("n", "attempt"), ("decision", "decision"),
                           ("counts", "votes 0/1/2/3"), ("next", "next"), ("height", "height mm")):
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
        # said once, on the tab (the abort's own notice, or the E-STOP's banner, says why)
        self.trial = message.event.trial
        self._redraw()

    def on_trial_interrupted(self, message: messages.TrialInterrupted) -> None:
        self.trial = message.event.trial
        self._redraw()

    def on_outcome_recorded(self, message: messages.OutcomeRecorded) -> None:
        self.trial, self.revealed = message.event.trial, message.event.method
        self._redraw()

    def on_experiment_ended(self, message: messages.ExperimentEnded) -> None:
        """The reveal: the trial on screen gets its method and its attempts their heights."""
        shown = self.trial.trial_id if self.trial is not None else None
        for t in message.event.trials:
            if t.trial_id == shown:
                self.trial, self.revealed = t, t.method
        self._reload_attempts(full=True)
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

    def _reload_attempts(self, full: bool = False) -> None:
        table = self.query_one("#trial-attempts", DataTable)
        attempts = tuple(self.trial.attempts) if self.trial is not None else ()
        k = self.trial.target_k if self.trial is not None else None
        # Attempts only ever get appended: add the new rows, keep the old ones (all anew at
        # the reveal, when heights and the lift's decision appear).
        if full or table.row_count > len(attempts):
            table.clear()
        for i, a in enumerate(attempts):
            nxt = attempts[i + 1].height_m if i + 1 < len(attempts) else None
            sealed_lift = a.action == "lift" and a.height_m is None
            # sealed: a lift's votes, and any votes where their count would tell tactile from image
            sealed_votes = sealed_lift or (a.height_m is None and not a.counts and a.decision is not None)
            votes = "sealed" if sealed_votes else "/".join(str(v) for v in _votes(a.counts))
            decision = Text("—" if not sealed_lift else "sealed") if a.decision is None else Text(
                f"{a.decision} layer{'s' if a.decision != 1 else ''}",
                style="bold green" if a.decision == k else "yellow")
            height = "sealed" if a.height_m is None else f"{a.height_m * 1000:.1f}"
            row = (str(a.n), decision, votes, describe_next(a, nxt), height)
            key = str(a.n)
            if key in table.rows:
                table.update_cell(key, "next", row[3], update_width=True)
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
        methods = ", ".join(exp.methods) if exp.ended else f"{len(exp.methods)} methods, sealed"
        makeups = f" + {exp.n_makeups} make-up{'s' if exp.n_makeups != 1 else ''}" \
            if exp.n_makeups else ""
        per = f"{exp.trials_per_method} trial{'s' if exp.trials_per_method != 1 else ''} per method"
        info.update(f"Experiment {exp.experiment_id}: k = {exp.target_k}, cloth {exp.cloth}, "
                    f"{per} ({methods}); {exp.n_started} of {exp.n_trials} started{makeups}")
        prompt.update(self._prompt(exp, trial))
        reveal.update(self._last_word(exp, trial))

    def _prompt(self, exp, trial):
        """What to do now: one thing."""
        if trial is not None and trial.state in ("ready", "running"):
            return (f"Trial {trial.number} of {trial.of} running — method sealed. "
                    "a: abort   Esc: emergency stop")
        if trial is not None and trial.state == "paused":
            return f"Trial {trial.number} paused — press r when the daemon is back."
        if trial is not None and trial.state == "awaiting_outcome":
            note = f"   note: {self.pending_note}" if self.pending_note else ""
            seen = ""
            if self.sim_truth:
                held = self.sim_truth.get("layers_held")
                seen = (f"\nThe simulator shows (what you would see on the robot): {held} layer"
                        f"{'s' if held != 1 else ''} held, k = {trial.target_k}"
                        + (", layers slipped" if self.sim_truth.get("slipped") else ""))
            lifted = trial.lifted
            ended = "after the lift" if lifted else "with the attempts used up"
            return Text.assemble(
                (f"Trial {trial.number}: {len(trial.attempts)} attempt(s) done, {ended}. "
                 "Record the outcome, as you see it:\n", "bold"),
                *(part for key, words in KEY_WORDS[lifted].items()
                  for part in ((key, "bold"), f" {words}     ")),
                "\n", ("n", "bold"), " note first   ", ("a", "bold"), " abort (asks)", note, seen)
        if exp.ended == "abandoned":
            return "This experiment was abandoned; its methods are revealed. ctrl+n for a new experiment."
        if exp.finished:
            return "This experiment is finished. See Results (F3); ctrl+n for a new experiment."
        return (f"Trial {exp.n_started + 1} of {exp.n_trials}: lay the {exp.cloth} stack "
                f"for k = {exp.target_k}, then press Enter to confirm and run the trial.")

    def _last_word(self, exp, trial):
        """What happened to the trial on screen (never a second instruction)."""
        if trial is None or trial.state in OPEN_STATES:
            return ""
        if trial.state == "done":
            seen = None if self.revealed else trial.lifted   # sealed: what was seen, not the paper's name
            parts = [("Outcome recorded: ", "bold"),
                     describe_outcome(trial.outcome, trial.failure_type, seen)]
            if self.revealed:
                parts += [("    method was: ", "bold"), (self.revealed, "bold magenta")]
            elif not exp.ended:
                parts += ["   (methods stay sealed until the experiment ends; c corrects)"]
            if trial.note:
                parts += [f"   note: {trial.note}"]
            return Text.assemble(*parts)
        what = "aborted" if trial.state == "aborted" else \
            "interrupted (the station stopped before its outcome)"
        return (f"Trial {trial.number} was {what}: it does not count; a make-up trial of the "
                "same sealed method comes later in the schedule.")

    # ------------------------------------------------------------ actions

    def action_new_experiment(self) -> None:
        if self.engine is None:
            return
        if self.trial is not None and self.trial.state in OPEN_STATES:
            self.app.report_error("Finish or abort the current trial before a new experiment.")
            return
        methods = self.engine.experiments.methods   # what can run now (tactile needs a classifier)
        current = self.engine.experiments.current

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
            if len(setup.methods) == 1:
                self.app.notify("One method only: every trial runs it, so this experiment is not "
                                "blinded.", title="Not blinded", severity="warning", timeout=10)

        def set_up() -> None:
            self.app.push_screen(ExperimentSetupScreen(methods, cloth=self.engine.cloth), started)

        if current is None or current.finished:
            set_up()
            return

        def abandon(yes) -> None:
            if not yes:
                return
            try:
                self.engine.experiments.abandon_experiment("operator started a new experiment")
            except Exception as exc:
                self.app.report_error(f"Abandon: {exc}")
                return
            set_up()

        from station.screens.confirm import ConfirmScreen
        left = current.n_trials - current.n_started
        self.app.push_screen(ConfirmScreen(
            "Abandon this experiment?",
            f"Experiment {current.experiment_id} has {left} of its {current.n_trials} trials still "
            f"to run. Abandoning it ends it now (logged as abandoned) and reveals its methods; "
            "its trials so far keep their outcomes, and a new experiment starts from scratch.",
            "Abandon it"), abandon)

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
        fits = outcome_keys(self.trial.lifted)
        if key not in fits:
            ended = "After the lift" if self.trial.lifted else "With the attempts used up"
            self.app.notify(f"{ended} the outcome is {' or '.join(fits)}.", severity="warning")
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
