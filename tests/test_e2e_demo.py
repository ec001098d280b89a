"""End to end: the simulated daemons as a process, the station through Pilot, then the tables verb.

As ``singulate demo`` does it: ``singulate daemons --sim --config`` in a child
process on free ports (a fast simulated clock), the station connected over
the wire, the bootstrap offer accepted, a short blinded experiment run and
judged with single keys, and ``singulate analysis tables --logs`` (another
process) shows the trials.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from hw_daemons.ports import free_base_port
from station.launch import DaemonProcess, StationStartup, write_demo_config
from tests.station_ui_helpers import SIZE, records, run_trial, screen_shown, start_experiment, until

pytestmark = pytest.mark.timeout(240)


@pytest.fixture
def sim_daemons(tmp_path):
    from hw_daemons.config import load_config

    path = write_demo_config(tmp_path / "demo.toml", None, speed=10.0, base_port=free_base_port())
    from station.rig_daemons import DaemonRig

    config = load_config(path, sim=True)
    daemons = DaemonProcess(path, log_path=tmp_path / "daemons.log").start()
    try:
        with DaemonRig(config, simulated=True) as rig:
            missing = rig.wait_ready(30.0, give_up=lambda: not daemons.running)
        assert not missing, f"daemons did not come up: {missing}; " + \
            (tmp_path / "daemons.log").read_text()[-2000:]
        yield config
    finally:
        assert daemons.stop() is not None


async def test_demo_reaches_trials_and_the_tables_verb_shows_them(tmp_path, sim_daemons):
    from station.app import make_app
    from station.rig_daemons import DaemonRig

    config = sim_daemons
    rig = DaemonRig(config)
    startup = StationStartup(rig, config, logs_dir=tmp_path / "logs", models_dir=tmp_path / "models",
                             session="e2e", operator="e2e", n_per_label=2, ready_timeout=10.0)
    app = make_app(config, rig=rig, on_start=startup, status_interval_s=0.1)
    try:
        async with app.run_test(size=SIZE) as pilot:
            dialog = await screen_shown(pilot, app, "BootstrapScreen")
            await pilot.press("enter")
            await until(pilot, lambda: dialog.state in ("done", "failed"), "bootstrap", limit=20000)
            assert dialog.state == "done", str(dialog.query_one("#bootstrap-text").render())
            await pilot.press("enter")
            await until(pilot, lambda: app.engine is not None, "engine attached")
            engine = app.engine
            # the live status came over the wire
            await until(pilot, lambda: app.plot.readings_shown > 100, "live readings plotted")
            # two methods keep it short: open loop is one attempt, feedback a few
            await start_experiment(pilot, app, trials_per_method=1,
                                   methods=("Fixed-Open-Loop", "Feedback-Tactile"))
            # the keys say what the operator sees: after a lift "s" fits, with the attempts
            # used up "e"; "w" fits both (the drawn method decides which the trial does)
            pressed = []
            for n in range(2):
                await run_trial(pilot, app)
                trial = engine.experiments.current_trial
                assert trial.state == "awaiting_outcome", trial
                pressed.append("w" if n else ("s" if trial.lifted else "e"))
                await pilot.press(pressed[-1])
                await pilot.pause()
            outcomes = records(engine, "outcome")
            first = "success" if pressed[0] == "s" else "prediction_failure"
            assert [r["outcome"] for r in outcomes] == [first, "grasp_failure"]
            assert all(r.get("n_readings", 1) > 0 for r in records(engine, "attempt"))
            assert engine.rig.recorder.missed == 0
    finally:
        if startup.engine is not None:
            startup.engine.close()
        rig.close()

    out = subprocess.run([sys.executable, "-m", "station.cli", "analysis", "tables",
                          "--logs", str(tmp_path / "logs"), "--json"],
                         capture_output=True, text=True, timeout=60, cwd=Path(__file__).parents[1])
    assert out.returncode == 0, out.stderr
    table = json.loads(out.stdout)
    rows = {r["method"]: r for r in table["rows"]}
    assert set(rows) == {"Fixed-Open-Loop", "Feedback-Tactile"}   # revealed at the end
    assert sum(r["n"] for r in rows.values()) == 2
    assert sum(r["successes"] for r in rows.values()) == (pressed[0] == "s")
    # "w" after a lift is a grasp failure for Fixed-Open-Loop, a premature "k" for Feedback
    assert sum(r["successes"] + r["prediction_failures"] + r["grasp_failures"]
               for r in rows.values()) == 2
