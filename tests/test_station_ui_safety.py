"""Abort and emergency stop from any screen; a daemon that stops answering pauses the run."""

from __future__ import annotations

from station.rig import RigUnavailable
from tests.station_ui_helpers import (SIZE, fake_engine, keyboard_ready, records, robot_idle, run_trial,
                                      screen_shown,
                                      show_tab, start_experiment, station, until)


def banner_text(app) -> str:
    return str(app.banner.render()) if app.banner.has_class("-shown") else ""


async def test_abort_key_aborts_a_running_trial_and_logs_it(tmp_path):
    # slow steps, so a loaded machine's test loop sees the trial running (0.05 s a step let a
    # whole trial pass between two looks under load 15); an abort cuts the step short anyway
    engine = fake_engine(tmp_path, step_delay=0.5)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await start_experiment(pilot, app, trials_per_method=1)
        await pilot.press("enter")
        await until(pilot, lambda: engine.experiments.current_trial is not None
                    and engine.experiments.current_trial.state == "running", "trial running")
        await pilot.press("a")                           # asks first (a sits next to s)
        await screen_shown(pilot, app, "ConfirmScreen")
        await pilot.press("y")
        await robot_idle(pilot, app)
        engine.steps.rig.step_delay = 0.05
        (rec,) = records(engine, "trial_aborted")
        assert "operator" in rec["reason"]
        assert records(engine, "outcome") == []
        said = str(app.trials_pane.query_one("#method-reveal").render())
        assert "aborted" in said and "make-up" in said
        assert "finished" not in str(app.trials_pane.query_one("#trial-prompt").render())
        assert engine.experiments.current.n_trials == 4  # 3 planned + its make-up
        await run_trial(pilot, app)                      # the next trial runs normally
        assert engine.experiments.current_trial.state == "awaiting_outcome"


async def test_abort_before_running_aborts_the_waiting_trial_too(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await start_experiment(pilot, app, trials_per_method=1)
        await run_trial(pilot, app)                      # awaiting its outcome
        await pilot.press("a")
        await screen_shown(pilot, app, "ConfirmScreen")
        await pilot.press("n")                           # no: the finished trial stays
        await pilot.pause()
        assert records(engine, "trial_aborted") == []
        assert engine.experiments.current_trial.state == "awaiting_outcome"
        await pilot.press("a")
        await screen_shown(pilot, app, "ConfirmScreen")
        await pilot.press("y")
        await pilot.pause()
        assert len(records(engine, "trial_aborted")) == 1 and engine.experiments.current_trial is None


async def test_escape_stops_the_arm_and_opens_the_gripper_from_any_screen(tmp_path):
    engine = fake_engine(tmp_path, step_delay=0.3)     # a trial of several seconds
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await start_experiment(pilot, app, trials_per_method=1)
        await pilot.press("enter")
        await until(pilot, lambda: engine.experiments.current_trial is not None
                    and engine.experiments.current_trial.state == "running", "trial running")
        await pilot.press("n")                           # a dialog is open...
        await screen_shown(pilot, app, "NoteScreen")
        assert engine.experiments.current_trial.state == "running"
        await pilot.press("escape")                      # ...the panic key still works
        await robot_idle(pilot, app)
        assert engine.rig.stops >= 1 and not engine.rig.closed
        assert engine.state == "stopped"
        assert len(app.screen_stack) == 1
        assert "EMERGENCY STOP" in banner_text(app)
        assert len(records(engine, "trial_aborted")) == 1
        await pilot.press("enter")                       # nothing moves while stopped
        await pilot.pause()
        assert engine.experiments.current_trial is None and not app.robot_busy
        await pilot.press("r")                           # the operator releases the stop
        await until(pilot, lambda: engine.state == "idle" and banner_text(app) == "", "released")
        engine.rig.step_delay = 0.0
        await run_trial(pilot, app)
        assert engine.experiments.current_trial.state == "awaiting_outcome"


async def test_escape_during_collection_stops_too(tmp_path):
    engine = fake_engine(tmp_path, step_delay=0.3)      # an episode of a few seconds
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await keyboard_ready(pilot, app)
        await pilot.press("space")
        await until(pilot, lambda: app.robot_busy, "episode started")
        await pilot.press("escape")
        await robot_idle(pilot, app)
        assert engine.rig.stops == 1 and engine.state == "stopped"
        assert records(engine, "episode") == []          # its readings never completed
        (cut,) = records(engine, "episode_interrupted")
        assert "emergency stop" in cut["reason"] and cut["intended_layers"] == 1


async def test_a_daemon_that_stops_answering_pauses_until_resumed(tmp_path):
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await start_experiment(pilot, app, trials_per_method=1)
        engine.rig.fail_next = RigUnavailable("franka", "no reply after 3 tries")
        await pilot.press("enter")
        await until(pilot, lambda: engine.state == "paused", "run paused")
        await until(pilot, lambda: "PAUSED" in banner_text(app), "pause banner")
        assert "franka" in banner_text(app)
        moves = len(engine.rig.calls)
        await pilot.pause(0.1)
        assert len(engine.rig.calls) == moves           # nothing moves while paused
        await show_tab(pilot, app, "f1")                 # resume works from any tab
        await pilot.press("r")
        await robot_idle(pilot, app)
        assert engine.experiments.current_trial.state == "awaiting_outcome"
        assert banner_text(app) == ""


async def test_resume_refuses_while_the_daemon_is_still_gone(tmp_path):
    from station.rig import DaemonState

    engine = fake_engine(tmp_path)
    gone = [DaemonState("franka", "gone")]
    engine.rig.health = lambda: gone
    app = station(engine)
    shown = []
    app.notify = lambda message, **kw: shown.append(message)
    async with app.run_test(size=SIZE) as pilot:
        await start_experiment(pilot, app, trials_per_method=1)
        engine.rig.fail_next = RigUnavailable("franka", "heartbeat gone")
        await pilot.press("enter")
        await until(pilot, lambda: engine.state == "paused", "run paused")
        await pilot.press("r")
        await pilot.pause()
        assert engine.state == "paused"
        assert any("still gone" in m for m in shown)
        gone[:] = [DaemonState("franka", "alive")]       # it is back
        await pilot.press("r")
        await robot_idle(pilot, app)
        assert engine.experiments.current_trial.state == "awaiting_outcome"


async def test_the_app_reads_the_engines_one_busy_flag(tmp_path):
    # a robot call started outside the UI (a headless caller, the bootstrap) holds the robot:
    # the station sees it busy and starts nothing of its own
    import threading

    engine = fake_engine(tmp_path, step_delay=0.1)
    app = station(engine)
    shown = []
    app.notify = lambda message, **kw: shown.append(message)
    async with app.run_test(size=SIZE) as pilot:
        await keyboard_ready(pilot, app)
        worker = threading.Thread(target=lambda: engine.collection.collect_episode(1))
        worker.start()
        await until(pilot, lambda: engine.control.busy, "the other call claimed the robot")
        assert app.robot_busy
        await pilot.press("space")
        await pilot.pause()
        assert any("busy" in m for m in shown)
        worker.join(10)
        await until(pilot, lambda: not app.robot_busy, "robot free again")
        assert len(records(engine, "episode")) == 1


async def test_a_stop_before_the_session_is_open_recovers_the_arm_when_released(tmp_path):
    from station.app import make_app
    from tests.test_engine_fakes import FakeRig

    rig = FakeRig()
    app = make_app({}, rig=rig, status_interval_s=0.2, plot_hz=4.0)   # no engine yet
    async with app.run_test(size=SIZE) as pilot:
        await pilot.press("escape")
        await until(pilot, lambda: "EMERGENCY STOP" in banner_text(app), "stop banner")
        assert rig.stops == 1 and app.control.stopped
        await pilot.press("r")
        await until(pilot, lambda: not app.control.stopped and banner_text(app) == "", "released")
        assert rig.calls[-1] == "recover"      # the arm's stop latch is cleared, not only the banner


async def test_closing_the_station_ends_a_paused_run_instead_of_waiting_for_it(tmp_path):
    import time

    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=SIZE) as pilot:
        await start_experiment(pilot, app, trials_per_method=1)
        engine.rig.fail_next = RigUnavailable("franka", "no reply after 3 tries")
        await pilot.press("enter")
        await until(pilot, lambda: engine.state == "paused", "run paused")
    # the robot worker must not wait for a continue that will never come
    deadline = time.monotonic() + 5
    while not records(engine, "trial_aborted") and time.monotonic() < deadline:
        time.sleep(0.05)
    (rec,) = records(engine, "trial_aborted")
    assert "station closed" in rec["reason"]


async def test_the_stop_can_be_released_from_every_focus_and_tab_never_relabels(tmp_path):
    """Esc from any tab or dialog; r releases it; Tab and digits never act behind the operator."""
    engine = fake_engine(tmp_path)
    app = station(engine)
    async with app.run_test(size=(80, 24)) as pilot:
        await keyboard_ready(pilot, app)
        await pilot.press("space")
        await robot_idle(pilot, app)
        await pilot.press("3")                               # label the episode 3
        for where in ("f1", "f2", "f3"):
            await show_tab(pilot, app, where)
            await pilot.press("tab", "tab")                  # wherever the focus went
            await pilot.press("escape")
            await until(pilot, lambda: app.control.stopped, "stopped")
            await pilot.press("r")
            await robot_idle(pilot, app)
            assert not app.control.stopped, where
        # a dialog open: Esc closes it and stops; r then releases
        await show_tab(pilot, app, "f2")
        await pilot.press("ctrl+n")
        await screen_shown(pilot, app, "ExperimentSetupScreen")
        await pilot.press("tab", "tab", "escape")
        await until(pilot, lambda: app.control.stopped and len(app.screen_stack) == 1, "stopped")
        await pilot.press("r")
        await robot_idle(pilot, app)
        assert not app.control.stopped
        await show_tab(pilot, app, "f1")
        await pilot.press("tab")                             # Tab has nowhere else to go
        assert app.focused is app.collect_pane.query_one("#episodes")
        await pilot.press("1")                               # a relabel, and it says so
        await pilot.pause()
        assert engine.collection.episodes()[0].label == 1
        said = [str(n.message) for n in app._notifications]
        assert any("Episode #1 relabelled: 3 layers → 1 layer (u undoes)" in m for m in said), said


async def test_ctrl_q_quits_from_every_dialog(tmp_path):
    from station.screens.confirm import ConfirmScreen
    from station.screens.resume import ResumeScreen

    for make in (lambda: ResumeScreen("s", "cloth gray_towel"),
                 lambda: ConfirmScreen("Abort?", "really?")):
        engine = fake_engine(tmp_path / str(id(make)))
        app = station(engine)
        async with app.run_test(size=(80, 24)) as pilot:
            await keyboard_ready(pilot, app)
            app.push_screen(make())
            await pilot.pause()
            await pilot.press("ctrl+q")
            await pilot.pause()
            assert app.return_code is not None or not app.is_running
