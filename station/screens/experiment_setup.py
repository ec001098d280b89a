"""The modal where the operator sets up a blinded experiment."""

from __future__ import annotations

from dataclasses import dataclass

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Button, Input, Label, RadioButton, RadioSet, Select, SelectionList

from hw_daemons.world.cloth import CLOTHS as _KNOWN

CLOTHS = tuple(_KNOWN)   # the cloths the lab (and its simulator) knows


@dataclass(frozen=True)
class ExperimentSetup:
    """What the operator chose: passed to the engine to start the experiment."""

    target_k: int
    cloth: str
    methods: tuple[str, ...]
    trials_per_method: int


class ExperimentSetupScreen(ModalScreen[ExperimentSetup | None]):
    """Target k, cloth, methods and trials per method (default 10).

    Dismisses with an :class:`ExperimentSetup`, or ``None`` when cancelled.
    """

    BINDINGS = [Binding("ctrl+s", "start", "Start experiment", show=True),
                Binding("ctrl+g", "cancel", "Cancel", show=True),
                Binding("q", "cancel", "Cancel", show=False)]

    def __init__(self, methods: tuple[str, ...], cloth: str = "gray_towel",
                 trials_per_method: int = 10, cloths: tuple[str, ...] = CLOTHS) -> None:
        super().__init__()
        self.methods = tuple(methods)
        self.cloth = cloth
        self.trials_per_method = trials_per_method
        self.cloths = tuple(dict.fromkeys((*cloths, cloth)))

    def compose(self) -> ComposeResult:
        # scrolls on a small terminal: Tab brings every field and button into view
        with VerticalScroll(id="setup-dialog", classes="dialog"):
            yield Label("New blinded experiment", classes="dialog-title")
            yield Label("ctrl+s start   ctrl+g cancel   Tab next field   Esc E-STOP",
                        classes="hint")
            yield Label("Target layers k")
            with RadioSet(id="setup-k", classes="horizontal"):
                yield RadioButton("1 layer", value=True, id="k1")
                yield RadioButton("2 layers", id="k2")
            yield Label("Cloth")
            yield Select([(c, c) for c in self.cloths], value=self.cloth, allow_blank=False, id="setup-cloth")
            yield Label("Trials per method")
            yield Input(str(self.trials_per_method), type="integer", id="setup-trials")
            yield Label("Methods (drawn in random, balanced order; sealed until the experiment ends)")
            methods = SelectionList[str](*[(m, m, True) for m in self.methods], id="setup-methods")
            methods.styles.height = len(self.methods) + 2   # every method visible, no scrolling
            yield methods
            yield Label("", id="setup-error", classes="error")
            with Horizontal(classes="dialog-buttons"):
                yield Button("Start (ctrl+s)", variant="primary", id="setup-start")
                yield Button("Cancel", id="setup-cancel")

    def _read(self) -> ExperimentSetup | str:
        k = 2 if self.query_one("#k2", RadioButton).value else 1
        cloth = self.query_one("#setup-cloth", Select).value
        methods = tuple(self.query_one("#setup-methods", SelectionList).selected)
        text = self.query_one("#setup-trials", Input).value.strip()
        if not methods:
            return "choose at least one method"
        try:
            n = int(text)
        except ValueError:
            return f"trials per method must be a whole number, got {text!r}"
        if n < 1:
            return f"trials per method must be at least 1, got {n}"
        # Keep the configured order of methods whatever the click order was.
        methods = tuple(m for m in self.methods if m in methods)
        return ExperimentSetup(k, str(cloth), methods, n)

    def action_start(self) -> None:
        result = self._read()
        if isinstance(result, str):
            self.query_one("#setup-error", Label).update(result)
            return
        self.dismiss(result)

    def action_cancel(self) -> None:
        self.dismiss(None)

    @on(Button.Pressed, "#setup-start")
    def _start_pressed(self) -> None:
        self.action_start()

    @on(Button.Pressed, "#setup-cancel")
    def _cancel_pressed(self) -> None:
        self.action_cancel()
