"""A first classifier for a newcomer's simulated lab.

Where no model file exists yet, ``ensure_model`` collects a short simulated
training set (15 episodes per label on the gray towel, by default), labels it
from the world's ground truth (allowed only because this is the simulator:
on a real robot the operator labels every episode), trains the analysis
package's kNN on it and saves the model under ``models_dir``. The episodes are
a normal session under ``logs_dir``, so they can be inspected, relabelled and
used again like any other.

An episode aimed at two layers often pinches one or three (the paper's
protocol draws the height within ±2 mm), so the count that matters is by the
recorded label: after the planned batch the bootstrap keeps collecting
episodes aimed at the labels still short until each has its count, at most
``max_episodes`` in all, and says in its report when one fell short.

``ensure_image_model`` does the same for the image classifier (the image
methods): its simulated episodes keep the camera's frames beside the log and
it trains ResNet-18 on them with a budget this machine can afford, the same
for the station's ``ctrl+o`` ``i``, ``--headless`` and ``--study``
(``IMAGE_EPISODES_PER_LABEL`` episodes a label, ``bootstrap_image_config``: 64
px, 5 epochs; the paper's 224 px, 30 epochs is ``singulate analysis
train-image``). A model whose validation score is below ``POOR_IMAGE_SCORE``
is loaded but said to be poor.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from analysis.vocabulary import LABELS
from station.rig import NotSimulated, Rig, RigInterrupted
from station.run_control import RunControl

#: The model file ``ensure_model`` writes and looks for first.
DEFAULT_MODEL_NAME = "tactile_knn.skops"
#: The image model file ``ensure_image_model`` writes.
DEFAULT_IMAGE_MODEL_NAME = "image_resnet18_bootstrap.safetensors"
#: Image model files (``singulate analysis train-image`` writes ``image_resnet18_*.safetensors``).
IMAGE_MODEL_SUFFIX = ".safetensors"
#: Episodes per label the image bootstrap collects: the station's ctrl+o ``i``, --headless and
#: --study alike (with fewer, 8 a label, the validation split holds 2 episodes a label and the
#: model is a lottery: 0.33 seen in the TUI)
IMAGE_EPISODES_PER_LABEL = 15
#: The image bootstrap's input (px: the small configuration's) and epochs (``bootstrap_image_config``;
#: here so the dialog can say them without importing torch).
IMAGE_SIZE, IMAGE_EPOCHS = 64, 5
#: A bootstrap image model whose validation balanced accuracy is below this is reported as poor.
POOR_IMAGE_SCORE = 0.8


def bootstrap_image_config():
    """The image bootstrap's training budget (the TUI's, --headless's and --study's alike): the
    small configuration's 64 px input, ``IMAGE_EPOCHS`` epochs, every frame of an episode.
    ``bench/bench_image_bootstrap.py`` measures what it gives (docs/station.md, "Training")."""
    from dataclasses import replace

    from analysis.image_model import SMALL

    return replace(SMALL, size=IMAGE_SIZE, epochs=IMAGE_EPOCHS, val_fraction=0.2)


@dataclass
class BootstrapReport:
    """What ``ensure_model`` did.

    ``trained`` is False when an existing model was loaded; then ``session``
    is None and the counts are empty. ``episodes_per_label`` counts the kept
    episodes by their recorded label; ``short`` names the labels that have
    fewer than the episodes asked for (the message then warns).
    """

    model_path: Path
    trained: bool
    session: str | None = None
    episodes: int = 0
    readings: int = 0
    episodes_per_label: dict = field(default_factory=dict)
    short: dict = field(default_factory=dict)
    message: str = ""
    #: The image model's validation balanced accuracy (None: tactile, or no validation episodes) ...
    score: float | None = None
    #: ... and whether it is below ``POOR_IMAGE_SCORE`` (the message then says so plainly).
    poor: bool = False


def _newest_first(models_dir: str | Path, suffix: str) -> list[Path]:
    models_dir = Path(models_dir)
    if not models_dir.is_dir():
        return []
    return sorted((p for p in models_dir.glob(f"*{suffix}") if p.is_file()),
                  key=lambda p: p.stat().st_mtime, reverse=True)


def model_files(models_dir: str | Path) -> list[Path]:
    """The model files in ``models_dir``, newest first (``singulate analysis train`` writes
    ``knn_all_<time>.skops``, the bootstrap ``tactile_knn.skops``)."""
    from analysis.classifier import MODEL_SUFFIX

    return _newest_first(models_dir, MODEL_SUFFIX)


def find_model(models_dir: str | Path) -> Path | None:
    """The newest model file in ``models_dir``, else None (the operator can choose another)."""
    files = model_files(models_dir)
    return files[0] if files else None


def image_model_files(models_dir: str | Path) -> list[Path]:
    """The image model files in ``models_dir``, newest first."""
    return _newest_first(models_dir, IMAGE_MODEL_SUFFIX)


def find_image_model(models_dir: str | Path) -> Path | None:
    """The newest image model file in ``models_dir``, else None."""
    files = image_model_files(models_dir)
    return files[0] if files else None


def is_image_model(path: str | Path) -> bool:
    """Whether a model file is the image classifier's (by its suffix: safetensors)."""
    return Path(path).suffix == IMAGE_MODEL_SUFFIX


def load_any_model(path: str | Path, image_precision: str = "auto"):
    """``("image", model)`` for an image model file (predicting in ``image_precision``, see
    ``analysis.image_model.PRECISIONS``), ``("tactile", model)`` otherwise."""
    if is_image_model(path):
        from analysis.image_model import load_image_model
        return "image", load_image_model(path, precision=image_precision)
    from analysis.classifier import load_model
    return "tactile", load_model(path)


def describe_image_model(path: str | Path, model=None) -> str:
    """One line about an image model: file, input size, training data, validation score, and (a
    loaded ``model``) how it predicts; without ``model`` from the file's metadata alone."""
    import time

    if model is None:
        from analysis.image_model import read_metadata
        meta = read_metadata(path)
        size = (meta.get("preprocessing") or {}).get("size", "?")
    else:
        meta, size = getattr(model, "metadata", None) or {}, model.config.size
    training = meta.get("training") or {}
    per = training.get("episodes_per_class") or {}
    counts = " ".join(f"{c}:{n}" for c, n in sorted(per.items())) or "?"
    cloths = ", ".join(training.get("cloths") or ()) or "?"
    score = (meta.get("val") or {}).get("balanced_accuracy")
    when = time.strftime("%Y-%m-%d %H:%M", time.localtime(Path(path).stat().st_mtime)) \
        if Path(path).exists() else "?"
    return (f"{Path(path).name} ({when}): image ResNet-18, {size} px; trained on "
            f"{training.get('episodes', '?')} episodes of {cloths} (per label {counts}), "
            f"{training.get('epochs', '?')} epochs"
            + (f"; validation balanced accuracy {score:.2f} ({training.get('val_episodes')} episodes)"
               if isinstance(score, (int, float)) else "; no validation score")
            + ("" if model is None else f"; predicts in {model.precision_note}"))


def describe_model(path: str | Path, model) -> str:
    """One line about a model for the operator: file, kind, tare, training data, CV score."""
    import time

    meta = getattr(model, "metadata", None) or {}
    training = meta.get("training") or {}
    per = training.get("episodes_per_class") or {}
    counts = " ".join(f"{c}:{n}" for c, n in sorted(per.items())) or "?"
    cloths = ", ".join(training.get("by_cloth") or {}) or training.get("cloth") or "?"
    held = training.get("held_out") if isinstance(training.get("held_out"), dict) else {}
    score = held.get("balanced_accuracy")
    when = time.strftime("%Y-%m-%d %H:%M", time.localtime(Path(path).stat().st_mtime)) \
        if Path(path).exists() else "?"
    return (f"{Path(path).name} ({when}): {meta.get('kind', '?')}, "
            f"{'tared' if meta.get('tare') else 'not tared'}; trained on "
            f"{training.get('episodes', '?')} episodes of {cloths} (per label {counts})"
            + (f" from {training['source']}" if training.get("source") else "")
            + (f"; held-out balanced accuracy {score:.2f} ({held.get('episodes')} episodes)"
               if isinstance(score, (int, float))
               else "; no held-out score recorded (singulate analysis cv scores it)"))


def ensure_model(rig: Rig, logs_dir: str | Path, models_dir: str | Path,
                 progress: Callable[[int, int, str], None] | None = None, *,
                 n_per_label: int = 15, cloth: str = "gray_towel", seed: int = 0,
                 operator: str = "bootstrap", tare: bool = True,
                 control: RunControl | None = None, max_episodes: int | None = None,
                 retrain: bool = False):
    """Load the classifier, or collect simulated episodes and train one.

    Parameters
    ----------
    rig : Rig
        Must be simulated when no model exists (labels come from ground truth).
    logs_dir, models_dir : path
        Where the training session and the model file go.
    progress : callable, optional
        ``progress(done, total, message)`` after each episode and step.
    n_per_label : int
        Episodes per label 0–3, counted by the recorded label: labels still
        short after the planned batch get more episodes aimed at them.
    max_episodes : int, optional
        Stop topping up after this many episodes in all (default: three times
        the planned ``4 * n_per_label``); the report warns about short labels.
    retrain : bool
        Collect and train even when a model file exists (the operator asked for a new one).
    tare : bool
        Train a model that tares (it then tares each attempt's window itself
        with the readings just before its close).
    control : RunControl, optional
        The rig's run control (the station's, so its E-STOP stops the
        collection); an emergency stop or ``control.cancel`` from any thread
        ends it with ``RigInterrupted`` and no model is written.

    Returns
    -------
    (model, BootstrapReport)

    Raises
    ------
    NotSimulated
        No model exists and the rig is a real robot: collect and label real
        episodes, then ``singulate analysis train``.
    """
    from analysis.classifier import fit_model, load_model
    from analysis.dataset import load_dataset

    say = progress or (lambda done, total, message: None)
    existing = None if retrain else find_model(models_dir)
    if existing is not None:
        model = load_model(existing)
        say(1, 1, f"loaded the classifier {existing}")
        return model, BootstrapReport(existing, False, message=f"loaded {existing}")
    if not rig.simulated:
        raise NotSimulated(f"no classifier in {models_dir}: on a real robot, collect and label "
                           "training episodes first, then train one (singulate analysis train)")

    max_episodes = 3 * len(LABELS) * n_per_label if max_episodes is None else int(max_episodes)
    session_dir, counts = _bootstrap_session(rig, logs_dir, f"bootstrap_{cloth}", cloth, operator,
                                             seed, control, n_per_label, max_episodes, say)
    # tared (each episode minus its pre-contact baseline): the skin's slow drift
    # then does not shift every reading away from the training set
    dataset = load_dataset(session_dir, cloth=cloth)
    if tare:
        dataset = dataset.with_baselines()
    model = fit_model(dataset.X, dataset.y, kind="knn", tare=tare, baseline=dataset.baseline_rows(),
                      training={**dataset.summary(), "source": "simulated bootstrap",
                                "session": session_dir.name})
    path = model.save(Path(models_dir) / DEFAULT_MODEL_NAME)
    short = _short(counts, n_per_label)
    message = (f"trained a kNN on {dataset.n_episodes} simulated {cloth} episodes "
               f"({dataset.n_readings} readings; labels 0/1/2/3: "
               f"{'/'.join(str(counts[label]) for label in LABELS)}) from session "
               f"{session_dir.name}; saved {path}")
    message += _short_warning(short, n_per_label, max_episodes)
    total = progress_total(n_per_label)
    say(total, total, message)
    return model, BootstrapReport(path, True, session_dir.name, dataset.n_episodes,
                                  dataset.n_readings, counts, short, message)


def ensure_image_model(rig: Rig, logs_dir: str | Path, models_dir: str | Path,
                       progress: Callable[[int, int, str], None] | None = None, *,
                       n_per_label: int = IMAGE_EPISODES_PER_LABEL, cloth: str = "gray_towel", seed: int = 0,
                       operator: str = "bootstrap", control: RunControl | None = None,
                       max_episodes: int | None = None, retrain: bool = False, config=None,
                       precision: str = "auto"):
    """Load the newest image classifier, or (simulator) collect episodes with camera frames and
    train one, as ``ensure_model`` does for the tactile one.

    The rig must film (``rig.has_camera``). ``config`` is the ``analysis.image_model.ImageConfig``
    to train with (default: the bootstrap's budget, ``bootstrap_image_config``); ``precision``
    how the model then predicts (``analysis.image_model.PRECISIONS``; the report's message says it).
    Returns ``(model, BootstrapReport)``; ``NotSimulated`` on a real robot without a model.
    """
    from analysis.image_model import load_frames, load_image_model, train_image_model

    say = progress or (lambda done, total, message: None)
    existing = None if retrain else find_image_model(models_dir)
    if existing is not None:
        model = load_image_model(existing, precision=precision)
        message = f"loaded the image classifier {existing}; predicts in {model.precision_note}"
        say(1, 1, message)
        return model, BootstrapReport(existing, False, message=message)
    if not rig.simulated:
        raise NotSimulated(f"no image classifier in {models_dir}: on a real robot, collect and label "
                           "training episodes with the camera on, then train one "
                           "(singulate analysis train-image)")
    if not rig.has_camera:
        raise NotSimulated("the image classifier needs camera frames: enable [daemons.camera]")
    config = bootstrap_image_config() if config is None else config
    max_episodes = 3 * len(LABELS) * n_per_label if max_episodes is None else int(max_episodes)
    total = progress_total(n_per_label, config.epochs)
    session_dir, counts = _bootstrap_session(rig, logs_dir, f"bootstrap_images_{cloth}", cloth,
                                             operator, seed, control, n_per_label, max_episodes, say,
                                             total)
    frame_set = load_frames(session_dir, config, cloth=cloth)
    collected = total - config.epochs
    say(collected, total, f"training the image classifier on {len(frame_set.labels)} frames "
                          f"({config.epochs} epochs, {config.size} px)")

    def epoch_done(row) -> None:
        say(collected + row["epoch"], total,
            f"training the image classifier: epoch {row['epoch']} of {config.epochs}, "
            f"loss {row['train_loss']:.3f} ({row['seconds']:.0f} s)")
    stop = _Stopped(control)
    model, train = train_image_model(frame_set, config, progress=epoch_done, stop=stop)
    if stop.is_set():          # the E-STOP (or cancel) during training: no model is written
        raise RigInterrupted("bootstrap stopped while the image classifier was training")
    path = model.save(Path(models_dir) / DEFAULT_IMAGE_MODEL_NAME)
    model.use_precision(precision, source=path.name)
    score = train.val_balanced_accuracy
    poor = score is not None and score < POOR_IMAGE_SCORE
    message = (f"trained an image ResNet-18 ({config.size} px, {config.epochs} epochs, "
               f"{train.seconds:.0f} s) on {frame_set.n_episodes} simulated {cloth} episodes "
               f"({len(frame_set.labels)} frames; labels 0/1/2/3: "
               f"{'/'.join(str(counts[label]) for label in LABELS)}) from session {session_dir.name}"
               + (f"; validation balanced accuracy {score:.2f}" if score is not None else
                  "; no validation episodes, so its accuracy is unknown")
               + f"; saved {path}; predicts in {model.precision_note}")
    if poor:
        message += (f"; warning: a poor model (validation balanced accuracy {score:.2f} on "
                    f"{len(train.val_episodes)} episodes, below {POOR_IMAGE_SCORE:.2f}): the image "
                    "methods may misjudge the layers; bootstrap again (ctrl+o, i) or train a bigger "
                    "one (singulate analysis train-image)")
    short = _short(counts, n_per_label)
    message += _short_warning(short, n_per_label, max_episodes)
    say(total, total, message)
    return model, BootstrapReport(path, True, session_dir.name, frame_set.n_episodes,
                                  len(frame_set.labels), counts, short, message, score, poor)


def _bootstrap_session(rig: Rig, logs_dir, session_id: str, cloth: str, operator: str, seed: int,
                       control, n_per_label: int, max_episodes: int, say,
                       total: int | None = None) -> tuple[Path, dict]:
    """Collect a bootstrap's labelled episodes in a session of their own; (its folder, counts)."""
    from station.engine import Engine

    engine = Engine.create(logs_dir, rig, cloth=cloth, operator=operator, seed=seed,
                           session_id=session_id, control=control)
    try:
        rig.set_cloth(cloth)
        counts = _collect(engine, cloth, n_per_label, max_episodes, say, total)
        return Path(engine.log.path), counts
    finally:
        engine.close()


class _Stopped:
    """The run control's stop as the ``threading.Event``-like ``stop`` that training polls."""

    def __init__(self, control) -> None:
        self.control = control

    def is_set(self) -> bool:
        return bool(self.control is not None and self.control.stopped)


def _short(counts: dict, n_per_label: int) -> dict:
    return {label: n for label, n in counts.items() if n < n_per_label}


def _short_warning(short: dict, n_per_label: int, max_episodes: int) -> str:
    if not short:
        return ""
    return (f"; warning: fewer than {n_per_label} episodes of "
            + ", ".join(f"{label} layers ({n})" for label, n in short.items())
            + f" after {max_episodes} episodes, so the classifier knows them poorly")


def _layers(n) -> str:
    return f"{n} layer" + ("" if n == 1 else "s")


def progress_total(n_per_label: int, training_steps: int = 1) -> int:
    """The bootstrap's progress steps: each label's ``n_per_label`` episodes, then the training
    (one step for the kNN, one per epoch for the image classifier)."""
    return len(LABELS) * n_per_label + training_steps


def _collect(engine, cloth: str, n_per_label: int, max_episodes: int, say,
             total: int | None = None) -> dict[int, int]:
    """The planned batch, then one episode per short label a round until none is short.

    Progress counts what the collection waits for: the episodes that filled a label still
    short (``sum(min(count, n_per_label))`` of ``progress_total``), so an episode whose label
    is full already (an aim at 2 layers that pinched 3) does not move the bar, and the bar
    never sits near its end while labels are still short. Returns the kept episodes per
    recorded label. Raises ``RigInterrupted`` when the run control's stop ended the
    collection early.
    """
    def have() -> dict[int, int]:
        c = engine.collection.episode_counts().get(cloth, {})
        return {label: c.get(label, 0) for label in LABELS}

    collected, batch, aim = 0, n_per_label, list(LABELS)
    total = progress_total(n_per_label) if total is None else total
    while aim and collected < max_episodes:
        before = collected
        for view in engine.collection.collect_batch(batch, aim, label_from_truth=True):
            collected += 1
            counts = have()
            short = [f"{_layers(label)} ({counts[label]} of {n_per_label})"
                     for label in LABELS if counts[label] < n_per_label]
            say(sum(min(n, n_per_label) for n in counts.values()), total,
                f"episode {collected}: aimed at {_layers(view.intended_layers)}, "
                f"labelled {view.label} from the simulator's ground truth; "
                + (f"still short: {', '.join(short)}" if short else f"every label has its {n_per_label}"))
            if collected >= max_episodes:
                break
        if engine.control.stopped or collected == before:   # the batch ended at once: stopped
            raise RigInterrupted("bootstrap stopped before the training set was complete")
        counts = have()
        aim = [label for label in LABELS if counts[label] < n_per_label]
        batch = 1
    return have()
