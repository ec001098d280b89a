"""The start-up question: resume the last session or start a new one."""

from __future__ import annotations

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.screen import ModalScreen
from textual.widgets import Button, Label, Static


class ResumeScreen(ModalScreen[bool]):
    """Ask whether to resume ``session`` (dismisses True) or start a new one (False).

    Parameters
    ----------
    session : str
        The session folder's name.
    summary : str
        What it holds (episodes, trials), so the operator knows which one it is.
    """

    BINDINGS = [Binding("enter", "resume", "Resume it"), Binding("n", "new", "New session")]

    #: Nothing moves while this is asked; the emergency stop leaves the question open.
    keeps_on_stop = True

    def __init__(self, session: str, summary: str) -> None:
        super().__init__()
        self.session, self.summary = session, summary

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog", id="resume-dialog"):
            yield Label("Resume the last session?", classes="dialog-title")
            yield Static(f"{self.session}\n{self.summary}")
            yield Static("Enter: resume it (its episodes, labels and experiment continue)\n"
                         "n: start a new session    ctrl+q: quit", classes="hint")
            with Horizontal(classes="dialog-buttons"):
                yield Button("Resume (Enter)", variant="primary", id="resume-yes")
                yield Button("New session (n)", id="resume-new")

    def action_resume(self) -> None:
        self.dismiss(True)

    def action_new(self) -> None:
        self.dismiss(False)

    @on(Button.Pressed, "#resume-yes")
    def _yes(self) -> None:
        self.dismiss(True)

    @on(Button.Pressed, "#resume-new")
    def _new(self) -> None:
        self.dismiss(False)
