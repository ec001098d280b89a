"""The classifier dialog: which model is loaded, the others in the models folder, and a
fresh simulated bootstrap (the simulator only)."""

from __future__ import annotations

from pathlib import Path

from textual import on
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Vertical
from textual.screen import ModalScreen
from textual.widgets import Label, OptionList, Static
from textual.widgets.option_list import Option


class ModelScreen(ModalScreen[tuple | None]):
    """Choose the classifier. Dismisses with ``("load", path)``, ``("bootstrap", None)``,
    ``("bootstrap-image", None)`` or ``None`` (ctrl+g: keep the one loaded).

    Parameters
    ----------
    models : list of (path, description or error)
        The model files, newest first.
    loaded : str
        The file loaded now ("" when none).
    can_bootstrap : bool
        The daemons are simulated: offer to collect a training set and train one.
    can_bootstrap_image : bool
        ... and the camera films: offer the same for the image classifier.
    """

    BINDINGS = [Binding("enter", "load", "Load it"), Binding("b", "bootstrap", "Bootstrap"),
                Binding("i", "bootstrap_image", "Image bootstrap"),
                Binding("ctrl+g", "cancel", "Keep")]

    def __init__(self, models: list[tuple[Path, str]], loaded: str = "",
                 can_bootstrap: bool = False, models_dir: str = "models",
                 can_bootstrap_image: bool = False) -> None:
        super().__init__()
        self.models, self.loaded, self.can_bootstrap = models, loaded, can_bootstrap
        self.can_bootstrap_image = can_bootstrap_image
        self.models_dir = models_dir

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog", id="model-dialog"):
            yield Label("Classifier", classes="dialog-title")
            yield Static(f"Loaded: {self.loaded or 'none'}", id="model-loaded")
            if self.models:
                yield OptionList(*(Option(f"{text}", id=str(i))
                                   for i, (_, text) in enumerate(self.models)), id="model-list")
            else:
                yield Static(f"No model files in {self.models_dir}/ (singulate analysis train "
                             "writes them there).")
            keys = ["Enter: load the highlighted one"] if self.models else []
            if self.can_bootstrap:
                keys.append("b: collect a simulated training set and train a new one")
            if self.can_bootstrap_image:
                keys.append("i: collect simulated episodes with camera frames and train an image "
                            "classifier")
            keys += ["ctrl+g: keep the one loaded", "ctrl+q: quit"]
            yield Static("    ".join(keys), classes="hint")

    def on_mount(self) -> None:
        if self.models:
            self.query_one("#model-list", OptionList).focus()

    def action_load(self) -> None:
        if not self.models:
            return
        index = self.query_one("#model-list", OptionList).highlighted
        self.dismiss(("load", self.models[index or 0][0]))

    @on(OptionList.OptionSelected, "#model-list")
    def _chosen(self, event: OptionList.OptionSelected) -> None:
        self.dismiss(("load", self.models[int(event.option.id)][0]))

    def action_bootstrap(self) -> None:
        if self.can_bootstrap:
            self.dismiss(("bootstrap", None))

    def action_bootstrap_image(self) -> None:
        if self.can_bootstrap_image:
            self.dismiss(("bootstrap-image", None))

    def action_cancel(self) -> None:
        self.dismiss(None)
