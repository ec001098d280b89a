"""A one-line note attached to a trial's outcome."""

from __future__ import annotations

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import Input, Label


class NoteScreen(ModalScreen[str | None]):
    """Ask for a note; Enter keeps it, ctrl+g (or an empty Enter with no note) cancels."""

    BINDINGS = [Binding("ctrl+g", "cancel", "Cancel note", show=True)]

    def __init__(self, title: str = "Note for this trial's outcome", note: str = "") -> None:
        super().__init__()
        self.title_text = title
        self.note = note

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog", id="note-dialog"):
            yield Label(self.title_text, classes="dialog-title")
            yield Input(self.note, placeholder="e.g. second layer folded over", id="note-input")
            yield Label("Enter: keep the note   ctrl+g: cancel", classes="hint")

    def on_mount(self) -> None:
        self.query_one("#note-input", Input).focus()

    @on(Input.Submitted, "#note-input")
    def _submitted(self, event: Input.Submitted) -> None:
        self.dismiss(event.value.strip())

    def action_cancel(self) -> None:
        self.dismiss(None)
