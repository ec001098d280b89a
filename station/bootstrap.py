"""A first classifier for a newcomer's simulated lab.

Where no model file exists yet, ``ensure_model`` collects a short simulated
training set (15 episodes per label on the gray towel, by default), labels it
from the world's ground truth (allowed only because this is the simulator:
on a real robot the operator labels every episode), trains the analysis
package's kNN on it and saves the model under ``models_dir``. The episodes are
a normal session under ``logs_dir``, so they can be inspected, relabelled and
used again like any other.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from station.rig import NotSimulated, Rig, RigInterrupted

#: The model file ``ensure_model`` writes and looks for first.
DEFAULT_MODEL_NAME = "tactile_knn.npz"


@dataclass
class BootstrapReport:
    """What ``ensure_model`` did.

    ``trained`` is False when an existing model was loaded; then ``session``
    is None and the counts are empty.
    """

    model_path: Path
    trained: bool
    session: str | None = None
    episodes: int = 0
    readings: int = 0
    episodes_per_label: dict = field(default_factory=dict)
    message: str = ""


def find_model(models_dir: str | Path) -> Path | None:
    """``models_dir/tactile_knn.npz`` if it exists, else the newest ``*.npz`` there, else None."""
    models_dir = Path(models_dir)
    preferred = models_dir / DEFAULT_MODEL_NAME
    if preferred.is_file():
        return preferred
    files = sorted(models_dir.glob("*.npz"), key=lambda p: p.stat().st_mtime, reverse=True)
    return files[0] if files else None


def ensure_model(rig: Rig, logs_dir: str | Path, models_dir: str | Path,
                 progress: Callable[[int, int, str], None] | None = None, *,
                 n_per_label: int = 15, cloth: str = "gray_towel", seed: int = 0,
                 operator: str = "bootstrap", tare: bool = True,
                 cancel: threading.Event | None = None):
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
        Episodes per label 0–3.
    tare : bool
        Train on tared readings (the engine then tares each attempt's window
        with the readings just before its close).
    cancel : threading.Event, optional
        Set it (from any thread) to stop collecting; ``RigInterrupted`` is
        raised and no model is written. Defaults to the rig's current
        ``cancel`` (the station engine's abort/stop event), which is given
        back to the rig afterwards.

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
    existing = find_model(models_dir)
    if existing is not None:
        model = load_model(existing)
        say(1, 1, f"loaded the classifier {existing}")
        return model, BootstrapReport(existing, False, message=f"loaded {existing}")
    if not rig.simulated:
        raise NotSimulated(f"no classifier in {models_dir}: on a real robot, collect and label "
                           "training episodes first, then train one (singulate analysis train)")

    from station.engine import Engine

    previous = rig.cancel
    cancel = cancel if cancel is not None else previous
    engine = Engine.create(logs_dir, rig, cloth=cloth, operator=operator, seed=seed,
                           session_id=f"bootstrap_{cloth}")
    done = threading.Event()

    def watch():  # the caller's stop reaches the bootstrap's own engine
        while cancel is not None and not done.wait(0.05):
            if cancel.is_set():
                engine.stop_collection("bootstrap stopped")
                return
    threading.Thread(target=watch, name="bootstrap-watch", daemon=True).start()
    total = 4 * n_per_label + 1
    try:
        rig.set_cloth(cloth)
        engine.cloth = cloth
        for i, view in enumerate(engine.collect_batch(n_per_label, label_from_truth=True)):
            say(i + 1, total, f"episode {i + 1} of {total - 1}: intended {view.intended_layers}, "
                f"labelled {view.label} from the simulator's ground truth")
        if cancel is not None and cancel.is_set():
            raise RigInterrupted("bootstrap stopped before the training set was complete")
        counts = engine.episode_counts().get(cloth, {})
        session_dir = Path(engine.log.path)
    finally:
        done.set()
        engine.close()
        rig.cancel = previous
    # tared (each episode minus its pre-contact baseline): the skin's slow drift
    # then does not shift every reading away from the training set
    dataset = load_dataset(session_dir, cloth=cloth, tare=tare)
    model = fit_model(dataset.X, dataset.y, kind="knn",
                      training={**dataset.summary(), "source": "simulated bootstrap",
                                "session": session_dir.name})
    path = model.save(Path(models_dir) / DEFAULT_MODEL_NAME)
    message = (f"trained a kNN on {dataset.n_episodes} simulated {cloth} episodes "
               f"({dataset.n_readings} readings) from session {session_dir.name}; saved {path}")
    say(total, total, message)
    return model, BootstrapReport(path, True, session_dir.name, dataset.n_episodes,
                                  dataset.n_readings,
                                  {k: v for k, v in counts.items() if k is not None}, message)
