"""Daemons that die mid-trial pause the run: nothing moves until the operator continues or aborts."""

from __future__ import annotations

import threading
import time

from analysis.logs import SessionLog
from hw_daemons.config import load_config
from station.engine import Engine
from station.policies import FIXED_OPEN_LOOP
from station.events import Paused, Step
from station.rig_daemons import DaemonRig
from tests.helpers import SimDaemons, free_base_port, write_sim_config


def test_killed_daemons_pause_the_trial_then_abort(tmp_path):
    cfg_path = write_sim_config(tmp_path / "sim.toml", free_base_port(), speed=2.0, seed=1)
    daemons = SimDaemons(cfg_path)
    try:
        daemons.wait_ready()
        rig = DaemonRig(load_config(cfg_path), stream_timeout=1.0)
        assert rig.simulated  # found the world daemon
        log = SessionLog.create(tmp_path / "logs", cloth="gray_towel", operator="t")
        eng = Engine(rig, log)
        events, slid, paused = [], threading.Event(), threading.Event()

        def on_event(ev):
            events.append(ev)
            if isinstance(ev, Step) and ev.step == "slide":
                slid.set()
            if isinstance(ev, Paused):
                paused.set()
        eng.subscribe(on_event)
        eng.control.subscribe(on_event)
        eng.experiments.start_experiment(1, methods=[FIXED_OPEN_LOOP], trials_per_method=1, seed=0)
        eng.experiments.begin_trial()
        result = {}
        worker = threading.Thread(target=lambda: result.setdefault("view", eng.experiments.run_trial()))
        worker.start()
        assert slid.wait(20)
        daemons.proc.kill()                       # the whole lab goes away mid-attempt
        assert paused.wait(30), events[-5:]
        assert eng.state == "paused" and eng.control.pause_reason
        n_steps = sum(isinstance(e, Step) for e in events)
        time.sleep(0.3)
        assert sum(isinstance(e, Step) for e in events) == n_steps  # nothing moves while paused
        eng.experiments.abort_trial("lab gone")
        worker.join(10)
        assert not worker.is_alive() and result["view"].state == "aborted"
        assert [r for r in log.records if r["type"] == "trial_aborted"]
        eng.close()
        rig.close()
    finally:
        daemons.stop()
