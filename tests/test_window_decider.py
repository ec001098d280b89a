"""The image window decision waits for a classifier that is slow but working, and gives up only
on one that is stuck: its timeout counts time without progress, in the station's own running time.

Session 5's seed-2 study died of ``EngineError: ... 12 frames still unclassified``: under load the
decision took longer than 30 s of wall clock although the classifier was classifying all along,
and a study stopped with SIGSTOP for minutes died the same way on its resume.
"""

import threading
import time

import numpy as np
import pytest

import analysis.image_model as image_model
from analysis.image_model import WindowDecider


class SlowModel:
    """Classifies every frame as 1 layer, taking ``seconds`` a batch; ``hold`` blocks it."""

    def __init__(self, seconds=0.0):
        self.seconds = seconds
        self.hold = threading.Event()
        self.hold.set()
        self.batches = 0

    def predict(self, frames):
        self.batches += 1
        self.hold.wait()
        time.sleep(self.seconds)
        return np.ones(len(frames), np.int64)


FRAMES = np.zeros((12, 4, 4, 3), np.uint8)


def test_a_slow_classifier_that_keeps_classifying_is_waited_for():
    model = SlowModel(seconds=0.15)                  # 12 batches of 1: ~1.8 s, longer than the timeout
    w = WindowDecider(model, max_batch=1)
    w.add(FRAMES)
    d = w.decide(timeout=0.6)
    assert d.mode == 1 and sum(d.counts) == len(FRAMES)


def test_time_the_station_was_stopped_does_not_count(monkeypatch):
    """A clock that jumps 10 minutes while the decision waits (the process was SIGSTOPped, the
    machine suspended): the classifier then finishes, and the window is decided."""
    jump = [0.0]
    real = time.monotonic
    monkeypatch.setattr(image_model.time, "monotonic", lambda: real() + jump[0])
    model = SlowModel(seconds=0.05)
    w = WindowDecider(model, max_batch=1)           # 12 batches: decide() wakes after each
    w.add(FRAMES)
    threading.Timer(0.1, lambda: jump.__setitem__(0, 600.0)).start()   # while decide() waits
    d = w.decide(timeout=30)
    assert sum(d.counts) == len(FRAMES)
    # and within one batch: a decide() that wakes mid-batch after the jump counts its slice only
    jump[0] = 0.0
    long = WindowDecider(SlowModel(seconds=1.5), max_batch=12)
    long.add(FRAMES)
    threading.Timer(0.2, lambda: jump.__setitem__(0, 1200.0)).start()
    assert sum(long.decide(timeout=30).counts) == len(FRAMES)


def test_a_stuck_classifier_times_out_saying_how_many_frames_wait():
    model = SlowModel()
    model.hold.clear()                               # the first batch never finishes
    w = WindowDecider(model, max_batch=2)
    w.add(FRAMES)
    t0 = time.monotonic()
    with pytest.raises(TimeoutError, match=r"no frame classified for 0.5 s \(12 frames waiting\)"):
        w.decide(timeout=0.5)
    assert time.monotonic() - t0 < 3.0
    model.hold.set()
