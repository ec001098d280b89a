"""A yes/no question before anything that cannot be undone (abort a trial, abandon an experiment)."""

from __future__ import annotations

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.screen import ModalScreen
from textual.widgets import Button, Label, Static


class ConfirmScreen(ModalScreen[bool]):
    """Ask ``question``; ``y`` dismisses True, ``n`` (or the E-STOP, or ctrl+g) False.

    Parameters
    ----------
    title : str
    question : str
        What will happen, in the lab's words.
    yes : str
        The button's word for yes (``Abort the trial``).
    """

    BINDINGS = [Binding("y", "yes", "Yes"), Binding("n", "no", "No"),
                Binding("ctrl+g", "no", "No", show=False)]

    def __init__(self, title: str, question: str, yes: str = "Yes") -> None:
        super().__init__()
        self.title_text, self.question, self.yes_word = title, question, yes

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog", id="confirm-dialog"):
            yield Label(self.title_text, classes="dialog-title")
            yield Static(self.question)
            yield Static(f"y: {self.yes_word.lower()}    n: no, go back    ctrl+q: quit the station",
                         classes="hint")
            with Horizontal(classes="dialog-buttons"):
                yield Button(f"{self.yes_word} (y)", variant="error", id="confirm-yes")
                yield Button("No (n)", id="confirm-no")

    def on_mount(self) -> None:
        self.query_one("#confirm-no", Button).focus()   # Enter on its own never confirms

    def action_yes(self) -> None:
        self.dismiss(True)

    def action_no(self) -> None:
        self.dismiss(False)

    @on(Button.Pressed, "#confirm-yes")
    def _yes(self) -> None:
        self.dismiss(True)

    @on(Button.Pressed, "#confirm-no")
    def _no(self) -> None:
        self.dismiss(False)
