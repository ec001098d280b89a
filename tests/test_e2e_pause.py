"""End to end: the daemons die mid-trial, the run pauses, nothing moves until they are back and r is pressed."""

from __future__ import annotations

import pytest

from station.launch import DaemonProcess, write_demo_config
from tests.station_ui_helpers import SIZE, records, robot_idle, start_experiment, station, until
from tests.test_e2e_demo import free_base_port

pytestmark = pytest.mark.timeout(240)


async def test_daemons_gone_mid_trial_pause_the_run_until_back_and_resumed(tmp_path):
    from hw_daemons.config import load_config
    from station.engine import Engine
    from station.rig_daemons import DaemonRig

    path = write_demo_config(tmp_path / "demo.toml", None, speed=1.0, base_port=free_base_port())
    config = load_config(path, sim=True)
    daemons = DaemonProcess(path, log_path=tmp_path / "daemons.log").start()
    rig = engine = None
    try:
        rig = DaemonRig(config, simulated=True)
        assert not rig.wait_ready(30.0, give_up=lambda: not daemons.running)
        engine = Engine.create(tmp_path / "logs", rig, cloth="gray_towel", operator="e2e")
        app = station(engine)
        shown = []
        notify = app.notify
        app.notify = lambda message, **kw: (shown.append(message), notify(message, **kw))
        async with app.run_test(size=SIZE) as pilot:
            await until(pilot, lambda: rig.health() and all(d.liveness == "alive" for d in rig.health()),
                        "daemons alive", limit=3000)
            # open loop needs no classifier: one attempt, then the lift
            await start_experiment(pilot, app, trials_per_method=1, methods=("Fixed-Open-Loop",))
            await pilot.press("enter")
            await until(pilot, lambda: engine.experiments.current_trial is not None
                        and engine.experiments.current_trial.state == "running", "trial running")
            daemons.proc.kill()                                  # the robot PC's daemons die
            daemons.stop()                                       # (a SIGTERM would halt the arm first)
            await until(pilot, lambda: engine.state == "paused", "run paused", limit=6000)
            # the banner is redrawn by the UI after the engine paused: wait for it, don't race it
            await until(pilot, lambda: "PAUSED" in str(app.banner.render()), "pause banner")
            await pilot.press("r")                               # refused: still gone
            await pilot.pause()
            assert engine.state == "paused"
            assert any("still" in m and "nothing moves" in m for m in shown)
            daemons = DaemonProcess(path, log_path=tmp_path / "daemons2.log").start()
            await until(pilot, lambda: all(d.liveness == "alive" for d in rig.health()),
                        "daemons back", limit=3000)
            await pilot.press("r")                               # the operator continues
            await robot_idle(pilot, app)
            assert engine.experiments.current_trial.state == "awaiting_outcome"
            await pilot.press("s")
            await pilot.pause()
        assert [r["outcome"] for r in records(engine, "outcome")] == ["success"]
        assert records(engine, "trial_aborted") == []
    finally:
        if engine is not None:
            engine.close()
        if rig is not None:
            rig.close()
        daemons.stop()
