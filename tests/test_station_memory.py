"""station.memory: the free pages glibc keeps inside its arenas go back to the system."""

from __future__ import annotations

import subprocess
import sys

import pytest

from station.memory import malloc_figures
from tests.helpers import REPO

# The station's pattern in small: camera frames through a 2 s ring, and between them the window's
# temporaries and small records that stay. After the first large free glibc carves frames out of the
# arena; once the stream stops, the freed frames stay resident there unless trimmed.
FRAMES_THEN_QUIET = """
import collections, sys
import numpy as np
from station.memory import return_free_memory

def rss_mb():
    return int(open('/proc/self/statm').read().split()[1]) * 4096 / 2**20

rng = np.random.default_rng(0)
ring = collections.deque(maxlen=100)
keep = []
for i in range(600):
    ring.append(np.ones((480, 640, 3), np.uint8))
    t = np.ones(int(rng.integers(20_000, 600_000)))
    keep.append(np.ones(int(rng.integers(10, 3000))))
    del t
ring.clear()                      # the stream stopped: ~90 MB of frames freed
before = rss_mb()
if sys.argv[1] == "trim":
    assert return_free_memory()
print(round(before - rss_mb()))
"""


@pytest.mark.skipif(malloc_figures() is None, reason="malloc is not glibc's (>= 2.33) here")
def test_freed_frames_leave_the_resident_memory_once_trimmed():
    def released_mb(mode):
        out = subprocess.run([sys.executable, "-c", FRAMES_THEN_QUIET, mode], cwd=REPO, capture_output=True,
                             text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        return int(out.stdout)
    assert released_mb("none") < 10       # glibc alone keeps the freed frames resident in its arena
    assert released_mb("trim") > 60


@pytest.mark.skipif(malloc_figures() is None, reason="malloc is not glibc's (>= 2.33) here")
def test_the_trimming_thread_runs_beside_the_station():
    from station.memory import start_returning_free_memory

    thread = start_returning_free_memory(every_s=0.01)
    assert thread is not None and thread.daemon and thread.is_alive()


def test_a_closed_session_frees_its_classifier_without_waiting_for_the_cycle_collector(tmp_path, monkeypatch):
    # A session's parts refer to each other (callbacks), so only the cycle collector frees them;
    # in a long-lived station CPython runs a full collection rarely, and the soak's station kept
    # each past experiment's classifier (~19 MB) until one ran (docs/reliability.md "Soak").
    import gc
    import weakref

    import numpy as np

    import analysis.classifier as classifier
    from hw_daemons.config import load_config
    from station.headless import run_headless
    from station.policies import FEEDBACK_TACTILE
    from tests.test_engine_fakes import FakeRig

    rng = np.random.default_rng(0)
    classifier.fit_model(rng.normal(size=(40, 15)), np.repeat([0, 1, 2, 3], 10)).save(tmp_path / "x.skops")
    loaded = []
    load = classifier.load_model
    monkeypatch.setattr(classifier, "load_model", lambda path: loaded.append(load(path)) or loaded[-1])
    gc.collect()
    gc.disable()      # as between the rare full collections of a long-lived process
    try:
        run_headless(load_config(None), methods=[FEEDBACK_TACTILE], trials_per_method=1, seed=0,
                     auto_judge=True, rig=FakeRig(), logs_dir=tmp_path / "logs", models_dir=tmp_path,
                     model_path=tmp_path / "x.skops", say=lambda line: None)
        model = weakref.ref(loaded.pop())
        assert model() is None, "the closed session's classifier is still in memory"
    finally:
        gc.enable()
