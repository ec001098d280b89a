"""Outcome keys, and the modal that corrects the last recorded outcome."""

from __future__ import annotations

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import Input, Label, Static

from analysis.vocabulary import KEY_WORDS, outcome_keys
from analysis.vocabulary import OUTCOME_KEYS  # the one keymap (also the headless prompt's)
from analysis.vocabulary import OUTCOME_WORDS as _WORDS


def describe_outcome(outcome: str | None, failure_type: str | None,
                     lifted: bool | None = None) -> str:
    """The operator's words for an outcome (short enough for one line).

    With ``lifted`` (the method still sealed): what the operator saw, in the key's
    words — the paper's name for a wrong count after the lift depends on the method.
    """
    if outcome is None:
        return "no outcome"
    if lifted is not None:
        for key, words in KEY_WORDS[lifted].items():
            if OUTCOME_KEYS[key] == (outcome, failure_type):
                return words
    return _WORDS.get((outcome, failure_type), f"{outcome} ({failure_type})" if failure_type else outcome)


class OutcomeScreen(ModalScreen[tuple[str, str | None, str] | None]):
    """Correct a trial's outcome: the same single keys, with the note editable.

    Dismisses with ``(outcome, failure_type, note)`` or ``None`` (ctrl+g).
    """

    AUTO_FOCUS = None

    BINDINGS = [Binding(key, f"choose('{key}')", _WORDS[o].split(":")[0], show=False)
                for key, o in OUTCOME_KEYS.items()] + [Binding("n", "edit_note", "Edit note"),
                                               Binding("ctrl+g", "cancel", "Cancel")]

    def __init__(self, trial) -> None:
        super().__init__()
        self.trial = trial

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog", id="outcome-dialog"):
            yield Label(f"Correct the outcome of trial {self.trial.number}", classes="dialog-title")
            yield Static(f"Recorded: {describe_outcome(self.trial.outcome, self.trial.failure_type)}")
            ended = "after the lift" if self.trial.lifted else "with the attempts used up"
            yield Static(f"It ended {ended}:\n"
                         + "\n".join(f"{key}: {words}" for key, words in KEY_WORDS[self.trial.lifted].items()))
            yield Label("Note (n to edit, Enter when done):")
            note = Input(self.trial.note or "", id="outcome-note")
            # Not focusable until asked for: the outcome letters must reach the dialog.
            note.can_focus = False
            yield note
            yield Label("ctrl+g: cancel", classes="hint")

    def action_choose(self, key: str) -> None:
        fits = outcome_keys(self.trial.lifted)
        if key not in fits:
            self.app.notify(f"This trial's outcome is {' or '.join(fits)}.", severity="warning")
            return
        outcome, failure = OUTCOME_KEYS[key]
        self.dismiss((outcome, failure, self.query_one("#outcome-note", Input).value.strip()))

    def action_cancel(self) -> None:
        self.dismiss(None)

    def action_edit_note(self) -> None:
        note = self.query_one("#outcome-note", Input)
        note.can_focus = True
        note.focus()

    @on(Input.Submitted, "#outcome-note")
    def _leave_note(self) -> None:
        note = self.query_one("#outcome-note", Input)
        note.can_focus = False
        self.set_focus(None)
