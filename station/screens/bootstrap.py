"""The first-run dialog: no classifier yet, so offer to train one in the simulator."""

from __future__ import annotations

from textual import on, work
from textual.app import ComposeResult
from textual.binding import Binding
from textual.containers import Horizontal, Vertical
from textual.message import Message
from textual.screen import ModalScreen
from rich.text import Text
from textual.widgets import Button, Label, ProgressBar, Static


class BootstrapScreen(ModalScreen[object]):
    """Offer, run and report the engine's bootstrap (``station.bootstrap.ensure_model``).

    Parameters
    ----------
    run : callable
        ``run(progress) -> (model, report)``; called in a worker thread,
        ``progress(done, total, message)`` after each step.
    models_dir : str
        Shown in the offer.
    n_per_label : int
        Shown in the offer (episodes per label 0–3).
    kind : str
        ``"tactile"`` (the kNN, ``ensure_model``) or ``"image"`` (ResNet-18 on the camera's
        frames, ``ensure_image_model``): what the texts say.
    training : (px, epochs), optional
        The image classifier's input size and epochs, said in the offer and while it trains
        (default: the bootstrap's budget, ``station.bootstrap.IMAGE_SIZE`` / ``IMAGE_EPOCHS``).

    Dismisses with the model, or ``None`` when the operator declined or it failed.
    """

    # Enter is the dialog's, whichever button has the focus (a focused button that was
    # hidden while the collection ran would otherwise swallow it)
    BINDINGS = [Binding("enter", "accept", "Train one", show=True, priority=True),
                Binding("q", "decline", "Not now", show=True)]

    TITLES = {"offer": "No classifier yet", "running": "Collecting a training set…",
              "training": "Training the classifier…",
              "done": "Classifier ready", "failed": "No classifier: the bootstrap stopped"}
    IMAGE_TITLES = {"offer": "No image classifier yet", "running": "Collecting episodes with frames…",
                    "training": "Training the image classifier…",
                    "done": "Image classifier ready", "poor": "Image classifier trained, but poor",
                    "failed": "No image classifier: the bootstrap stopped"}

    class Progress(Message):
        def __init__(self, done: int, total: int, text: str) -> None:
            super().__init__()
            self.done, self.total, self.text = done, total, text

    class Finished(Message):
        def __init__(self, model=None, report=None, error: BaseException | None = None) -> None:
            super().__init__()
            self.model, self.report, self.error = model, report, error

    def __init__(self, run, models_dir: str, n_per_label: int, kind: str = "tactile",
                 training: tuple[int, int] | None = None) -> None:
        super().__init__()
        self._run = run
        self.models_dir = models_dir
        self.n_per_label = n_per_label
        self.kind = kind
        from station.bootstrap import IMAGE_EPOCHS, IMAGE_SIZE

        self.training = (IMAGE_SIZE, IMAGE_EPOCHS) if training is None else training
        self.titles = self.IMAGE_TITLES if kind == "image" else self.TITLES
        self.state = "offer"      # offer -> running -> training -> done | failed
        self.model = None
        self.report = None

    #: The emergency stop leaves this dialog open: while it runs it reports how it
    #: ended, and before it runs the question still stands.
    keeps_on_stop = True

    def compose(self) -> ComposeResult:
        with Vertical(classes="dialog", id="bootstrap-dialog"):
            yield Label(self.titles["offer"], classes="dialog-title", id="bootstrap-title")
            yield Static(self._offer(), id="bootstrap-text")
            yield ProgressBar(total=4 * n + 1 if (n := self.n_per_label) else 1, id="bootstrap-progress",
                              show_eta=True)
            yield Static("", id="bootstrap-step", classes="hint")
            with Horizontal(classes="dialog-buttons"):
                yield Button("Collect and train (Enter)", variant="primary", id="bootstrap-go")
                yield Button("Not now (q)", id="bootstrap-no")

    def _offer(self) -> str:
        if self.kind == "image":
            return (f"The station can collect simulated episodes with the camera's frames now "
                    f"({self.n_per_label} episodes for each of 0, 1, 2 and 3 layers on the gray "
                    "towel, labelled from the simulator's ground truth), train an image classifier "
                    f"on them (ResNet-18, {self.training[0]} px, {self.training[1]} epochs: minutes on "
                    f"a CPU) and save it in "
                    f"{self.models_dir}/, so the image methods can run.\n\n"
                    "Enter: collect and train    q: not now    ctrl+q: quit")
        return (f"There is no trained tactile classifier in {self.models_dir}/. The station can "
                f"collect a short simulated training set now ({self.n_per_label} episodes for each "
                "of 0, 1, 2 and 3 layers on the gray towel, labelled from the simulator's ground "
                "truth), train a kNN on it and save it, so trials can run.\n\n"
                "Enter: collect and train    q: not now (training episodes and the "
                "Fixed-Open-Loop method still work)    ctrl+q: quit")

    def action_accept(self) -> None:
        if self.state == "offer":
            self._set_state("running")
            self.query_one("#bootstrap-text", Static).update(
                "Collecting simulated training episodes… the robot moves.\n"
                "Esc: emergency stop (ends the collection)")
            # nothing to choose while it runs: the offer's buttons go
            self.query_one("#bootstrap-go", Button).display = False
            self.query_one("#bootstrap-no", Button).display = False
            self._work()
        elif self.state in ("done", "failed"):
            self.dismiss(self.model)

    def action_decline(self) -> None:
        if self.state in ("offer", "done", "failed"):
            self.dismiss(self.model)

    @on(Button.Pressed, "#bootstrap-go")
    def _go(self) -> None:
        self.action_accept()

    @on(Button.Pressed, "#bootstrap-no")
    def _no(self) -> None:
        self.action_decline()

    @work(thread=True, exit_on_error=False)
    def _work(self) -> None:
        def progress(done, total, text):
            self.post_message(self.Progress(done, total, text))
        try:
            model, report = self._run(progress)
        except BaseException as exc:   # shown in the dialog; the station stays up
            self.post_message(self.Finished(error=exc))
        else:
            self.post_message(self.Finished(model, report))

    def on_bootstrap_screen_progress(self, message: Progress) -> None:
        bar = self.query_one("#bootstrap-progress", ProgressBar)
        bar.update(total=message.total, progress=message.done)
        self.query_one("#bootstrap-step", Static).update(message.text)
        # the bootstrap's progress: each label's episodes first, then the training steps
        # (station.bootstrap.progress_total), so past the episodes the robot is still
        if self.state == "running" and message.done >= 4 * self.n_per_label:
            self._set_state("training")
            what = (f"the image classifier (ResNet-18, {self.training[0]} px, {self.training[1]} "
                    "epochs) on the collected frames" if self.kind == "image" else "the classifier")
            self.query_one("#bootstrap-text", Static).update(
                f"Training {what}… the robot is still.\n"
                "Esc: emergency stop (ends the training; no model is written)")

    def _set_state(self, state: str) -> None:
        self.state = state
        self.query_one("#bootstrap-title", Label).update(self.titles[state])

    def on_bootstrap_screen_finished(self, message: Finished) -> None:
        from station.screens.words import operator_message

        text = self.query_one("#bootstrap-text", Static)
        go = self.query_one("#bootstrap-go", Button)
        go.display = True
        go.label = "Continue (Enter)"
        if message.error is not None:
            self._set_state("failed")
            why = operator_message(message.error)
            text.update(f"The bootstrap {why[0].lower() + why[1:]}.\n\nEnter: continue without "
                        "a classifier. Later, ctrl+o loads a model or bootstraps again.")
            self.app.notify(f"{self.titles['failed'].split(':')[0]}: the bootstrap "
                            f"{why[0].lower() + why[1:]}.", severity="error")
            return
        self._set_state("done")
        if getattr(message.report, "poor", False):      # trained, loaded, and said to be poor
            self.query_one("#bootstrap-title", Label).update(self.titles.get("poor", self.titles["done"]))
        self.query_one("#bootstrap-step", Static).update("")   # the report says it all, once
        self.model, self.report = message.model, message.report
        text.update(Text.assemble(*self._report_lines(message.report),
                                  "\n\nEnter: continue to the station."))

    def _report_lines(self, report):
        """Episodes per recorded label, and a warning for any label short of its count."""
        per = getattr(report, "episodes_per_label", None) or {}
        short = getattr(report, "short", None) or {}
        lines = [("Image classifier trained and saved" if self.kind == "image"
                  else "Classifier trained and saved", "bold"),
                 f" ({getattr(report, 'model_path', '')}).\nEpisodes per label (from the "
                 "simulator's ground truth): "
                 + "   ".join(f"{label} layer{'' if label == 1 else 's'}: {n}"
                            for label, n in sorted(per.items()))]
        score = getattr(report, "score", None)
        if self.kind == "image":
            lines.append("\nValidation balanced accuracy: "
                         + (f"{score:.2f}" if score is not None else "unknown (no validation episodes)"))
        if getattr(report, "poor", False):
            from station.bootstrap import POOR_IMAGE_SCORE

            lines.append((f"\nWarning: a poor model (validation balanced accuracy {score:.2f}, below "
                          f"{POOR_IMAGE_SCORE:.2f}): the image methods may misjudge the layers. It is loaded; ctrl+o then "
                          "i bootstraps again, or train a bigger one (singulate analysis train-image).",
                          "bold yellow"))
        if short:
            lines.append(("\nWarning: fewer than " + f"{self.n_per_label} episodes of "
                          + ", ".join(f"{label} layers ({n})" for label, n in sorted(short.items()))
                          + ": the classifier knows them poorly.", "bold yellow"))
        return lines
