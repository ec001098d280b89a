"""After Ctrl-C in the station: the robot is already stopped; quit, or stay?"""

from __future__ import annotations

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.screen import ModalScreen
from textual.widgets import Button, Label, Static


class QuitScreen(ModalScreen[bool]):
    """Ctrl-C stopped the robot (the E-STOP); dismisses True to quit, False to stay."""

    BINDINGS = [Binding("y", "quit", "Quit"), Binding("n", "stay", "Stay"),
                Binding("ctrl+c", "quit", "Quit", show=False)]

    #: Shown after the emergency stop: a further E-STOP leaves the question open.
    keeps_on_stop = True

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog", id="quit-dialog"):
            yield Label("Ctrl-C: emergency stop engaged", classes="dialog-title")
            yield Static("The arm stopped and the gripper opened. Quit the station?\n"
                         "Everything recorded is in the session log; a trial without an "
                         "outcome does not count.")
            yield Static("y (or Ctrl-C again): quit    n: stay (press r to release the stop)",
                         classes="hint")
            with Horizontal(classes="dialog-buttons"):
                yield Button("Quit (y)", variant="error", id="quit-yes")
                yield Button("Stay (n)", id="quit-no")

    def action_quit(self) -> None:
        self.dismiss(True)

    def action_stay(self) -> None:
        self.dismiss(False)

    @on(Button.Pressed, "#quit-yes")
    def _yes(self) -> None:
        self.dismiss(True)

    @on(Button.Pressed, "#quit-no")
    def _no(self) -> None:
        self.dismiss(False)
