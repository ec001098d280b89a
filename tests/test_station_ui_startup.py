"""Start-up: the first run offers to train a classifier; later runs resume sessions."""

from __future__ import annotations

import re

from analysis.logs import SessionLog
from station.app import make_app
from station.engine import Engine
from station.launch import StationStartup
from station.rig_sim import SimRig
from tests.station_ui_helpers import (SIZE, records, robot_idle, run_trial, screen_shown, screen_text,
                                      start_experiment, until)
from tests.test_engine_fakes import FakeModel, FakeRig


def startup_app(tmp_path, rig, **kwargs):
    startup = StationStartup(rig, {}, logs_dir=tmp_path / "logs", models_dir=tmp_path / "models",
                             operator="test", n_per_label=kwargs.pop("n_per_label", 2),
                             ready_timeout=2.0, **kwargs)
    app = make_app({}, rig=rig, on_start=startup, status_interval_s=0.05)
    return app, startup



async def _start_this_bootstrap(pilot, app, screen) -> None:
    """Swap the startup's own bootstrap dialog for ``screen`` and accept it (enter)."""
    await screen_shown(pilot, app, "BootstrapScreen")
    app.pop_screen()
    app.push_screen(screen)
    await pilot.pause()
    await pilot.press("enter")

async def test_first_run_offers_the_bootstrap_shows_progress_and_says_what_it_did(tmp_path):
    app, startup = startup_app(tmp_path, SimRig(seed=0))
    shown = []
    notify = app.notify
    app.notify = lambda message, **kw: (shown.append(message), notify(message, **kw))
    async with app.run_test(size=SIZE) as pilot:
        dialog = await screen_shown(pilot, app, "BootstrapScreen")
        assert "No classifier yet" in screen_text(app)
        await pilot.press("enter")                       # collect and train
        await until(pilot, lambda: dialog.state == "done", "bootstrap finished", limit=6000)
        assert dialog.query_one("#bootstrap-progress").percentage == 1.0
        await pilot.pause()
        text = screen_text(app)
        # the dialog's title and buttons follow its state; it shows the counts per label
        assert "Classifier ready" in text and "No classifier yet" not in text
        assert "Collect and train" not in text and "Not now" not in text
        per = dialog.report.episodes_per_label
        said = str(dialog.query_one("#bootstrap-text").render())
        assert "Episodes per label" in said and f"0 layers: {per[0]}" in said
        assert f"1 layer: {per[1]}" in said
        await pilot.press("enter")                       # continue to the station
        await until(pilot, lambda: app.engine is not None, "engine attached")
        assert app.engine.model is not None
        assert (tmp_path / "models" / "tactile_knn.skops").is_file()
    # at least the planned 8 (2 a label): it goes on until every label has its 2
    trained = [m for m in shown if re.search(r"trained a kNN on \d+ simulated gray_towel episodes", m)]
    assert trained and int(re.search(r"on (\d+) simulated", trained[0]).group(1)) >= 8, shown
    assert any(m.startswith("New session") for m in shown)


async def test_declining_the_bootstrap_leaves_collection_working(tmp_path):
    app, startup = startup_app(tmp_path, FakeRig())
    async with app.run_test(size=SIZE) as pilot:
        await screen_shown(pilot, app, "BootstrapScreen")
        await pilot.press("q")
        await until(pilot, lambda: app.engine is not None, "engine attached")
        assert app.engine.model is None
        await pilot.press("space")
        await robot_idle(pilot, app)
        assert len(records(app.engine, "episode")) == 1


def _interrupted_session(tmp_path) -> str:
    """A session killed mid-trial: trial_start written, no outcome."""
    engine = Engine.create(tmp_path / "logs", FakeRig(), cloth="gray_towel", operator="test",
                           model=FakeModel(), seed=1, session_id="lab_day")
    engine.collection.collect_episode(1)
    engine.experiments.start_experiment(1, trials_per_method=1)
    engine.experiments.begin_trial()
    engine.experiments.run_trial()
    engine.log.close()          # the station died here (no outcome)
    return "lab_day"


def _model_file(tmp_path) -> None:
    """Any loadable model file, so start-up skips the bootstrap."""
    import numpy as np
    from analysis.classifier import fit_model

    rng = np.random.default_rng(0)
    X = rng.normal(size=(40, 15)).astype(np.float32)
    y = np.repeat([0, 1, 2, 3], 10)
    fit_model(X, y, kind="knn").save(tmp_path / "models" / "tactile_knn.skops")


async def test_session_option_resumes_after_a_kill_and_the_next_trial_runs(tmp_path):
    name = _interrupted_session(tmp_path)
    (tmp_path / "models").mkdir()
    _model_file(tmp_path)
    app, startup = startup_app(tmp_path, FakeRig(), session=name)
    async with app.run_test(size=SIZE) as pilot:
        await until(pilot, lambda: app.engine is not None, "engine attached")
        engine = app.engine
        assert engine.log.path.name == name
        assert len(engine.collection.episodes()) == 1
        assert "interrupted" in [t.state for t in engine.experiments.trials()]
        assert any("Resumed session lab_day" in m for m in startup.said)
        await start_experiment(pilot, app, trials_per_method=1) if engine.experiments.current is None else None
        await pilot.press("f2")
        await run_trial(pilot, app)
        await pilot.press("w")   # fits a lift and a stop alike (the fake rig may do either)
        await pilot.pause()
    engine.close()
    log = SessionLog.open(tmp_path / "logs" / name)
    kinds = [r["type"] for r in log.records]
    assert kinds.count("trial_interrupted") == 1 and kinds.count("outcome") == 1
    assert kinds.count("session") == 1            # the same session, appended to


async def test_without_session_option_the_last_session_is_offered(tmp_path):
    name = _interrupted_session(tmp_path)
    (tmp_path / "models").mkdir()
    _model_file(tmp_path)
    app, startup = startup_app(tmp_path, FakeRig())
    async with app.run_test(size=SIZE) as pilot:
        await screen_shown(pilot, app, "ResumeScreen")
        assert "lab_day" in screen_text(app) and "1 episode," in screen_text(app)
        await pilot.press("enter")
        await until(pilot, lambda: app.engine is not None, "engine attached")
        assert app.engine.log.path.name == name


async def test_new_session_instead_of_resuming(tmp_path):
    _interrupted_session(tmp_path)
    (tmp_path / "models").mkdir()
    _model_file(tmp_path)
    app, startup = startup_app(tmp_path, FakeRig())
    async with app.run_test(size=SIZE) as pilot:
        await screen_shown(pilot, app, "ResumeScreen")
        await pilot.press("n")
        await until(pilot, lambda: app.engine is not None, "engine attached")
        assert app.engine.log.path.name != "lab_day" and app.engine.collection.episodes() == []


async def test_an_arm_stop_latched_from_before_shows_the_stop_until_released(tmp_path):
    rig = FakeRig()
    rig.stop_latched = lambda: True          # the franka daemon still says "stopped"
    app, startup = startup_app(tmp_path, rig)
    async with app.run_test(size=SIZE) as pilot:
        await until(pilot, lambda: app.control.stopped, "the stop engaged at start-up")
        await until(pilot, lambda: "EMERGENCY STOP" in str(app.banner.render()), "banner")
        await screen_shown(pilot, app, "BootstrapScreen")
        await pilot.press("q")
        await until(pilot, lambda: app.engine is not None, "engine attached")
        await pilot.press("r")
        await until(pilot, lambda: not app.control.stopped, "released")
        assert rig.calls[-1] == "recover"


async def test_a_short_label_is_warned_about_and_a_stopped_bootstrap_can_be_redone(tmp_path):
    from station.bootstrap import BootstrapReport
    from station.screens.bootstrap import BootstrapScreen

    report = BootstrapReport(tmp_path / "m.skops", True, "s", 31, 100,
                             {0: 9, 1: 10, 2: 1, 3: 12}, {2: 1})
    screen = BootstrapScreen(lambda progress: (FakeModel(), report), "models", 8)
    app, _ = startup_app(tmp_path, FakeRig())
    async with app.run_test(size=(80, 24)) as pilot:
        await _start_this_bootstrap(pilot, app, screen)
        await until(pilot, lambda: screen.state == "done", "done")
        await pilot.pause()
        text = str(screen.query_one("#bootstrap-text").render())
        assert "2 layers: 1" in text and "Warning: fewer than 8 episodes of 2 layers (1)" in text
    # a bootstrap cut short says so in the lab's words, and ctrl+o offers it again
    from station.rig import RigInterrupted

    def stopped(progress):
        raise RigInterrupted("delta.close interrupted")
    app, startup = startup_app(tmp_path / "b", SimRig(seed=0))
    async with app.run_test(size=(80, 24)) as pilot:
        dialog = await screen_shown(pilot, app, "BootstrapScreen")
        dialog._run = stopped
        await pilot.press("enter")
        await until(pilot, lambda: dialog.state == "failed", "failed")
        await pilot.pause()
        text = screen_text(app) + str(dialog.query_one("#bootstrap-text").render())
        assert "delta.close" not in text and "emergency stop or abort" in text and "ctrl+o" in text
        await pilot.press("enter")
        await until(pilot, lambda: len(app.screen_stack) == 1 or app.engine is not None,
                    f"bootstrap dialog closed {app.screen_stack}")
        await until(pilot, lambda: app.engine is not None, f"engine attached {app.screen_stack}")
        await pilot.press("ctrl+o")
        chooser = await screen_shown(pilot, app, "ModelScreen")
        assert "b: collect a simulated training set" in screen_text(app)
        await pilot.press("b")
        await screen_shown(pilot, app, "BootstrapScreen")


async def test_the_newest_model_is_loaded_and_ctrl_o_lists_them_with_what_they_are(tmp_path):
    import os
    import time

    (tmp_path / "models").mkdir()
    _model_file(tmp_path)
    newer = tmp_path / "models" / "knn_all_20261215T1200.skops"
    newer.write_bytes((tmp_path / "models" / "tactile_knn.skops").read_bytes())
    os.utime(newer, (time.time() + 5, time.time() + 5))
    app, startup = startup_app(tmp_path, FakeRig())
    async with app.run_test(size=(120, 40)) as pilot:
        await until(pilot, lambda: app.engine is not None, "engine attached")
        assert startup.model_name == newer.name             # analysis train's model is used
        await pilot.press("ctrl+o")
        await screen_shown(pilot, app, "ModelScreen")
        text = screen_text(app)
        assert newer.name in text and "tactile_knn.skops" in text and "knn" in text
        assert "per label" in text
        await pilot.press("down", "enter")                   # the older one
        await until(pilot, lambda: startup.model_name == "tactile_knn.skops", "loaded")
        assert app.engine.model is startup.model


async def test_the_newest_image_classifier_is_loaded_beside_the_tactile_one_and_ctrl_o_lists_both(tmp_path):
    from analysis.image_model import SMALL, ImageModel, resnet18_4
    from analysis.vocabulary import IMAGE

    (tmp_path / "models").mkdir()
    _model_file(tmp_path)
    ImageModel(resnet18_4(), SMALL).save(tmp_path / "models" / "image_resnet18_gray.safetensors")
    rig = FakeRig()
    rig.has_camera = True                  # the camera daemon runs: the image methods can
    app, startup = startup_app(tmp_path, rig)
    async with app.run_test(size=SIZE) as pilot:
        await until(pilot, lambda: app.engine is not None, "engine attached")
        assert app.engine.image_model is startup.image_model is not None
        assert any(m.startswith("Image classifier loaded: image_resnet18_gray.safetensors")
                   for m in startup.said)
        # the same line says how it predicts: this file has no check frames, so not in bf16
        line = next(m for m in startup.said if m.startswith("Image classifier loaded"))
        assert "predicts in float32 (bf16 refused" in line and "no check frames" in line
        assert startup.image_model.precision == "float32"
        assert IMAGE <= set(app.engine.experiments.methods)
        await pilot.press("ctrl+o")
        await screen_shown(pilot, app, "ModelScreen")
        text = screen_text(app)
        assert "tactile_knn.skops" in text and "image_resnet18_gray.safetensors" in text
        assert "image: image_resnet18_gray.safetensors" in text      # the loaded line names both


def _small_camera_rig(seed: int = 2):
    from hw_daemons.config import load_config

    cfg = load_config(sim=True)
    cfg.set("daemons.camera.width", 160)
    cfg.set("daemons.camera.height", 120)
    return SimRig(seed=seed, config=cfg, camera=True)


async def test_ctrl_o_bootstraps_an_image_classifier_with_progress_and_says_what_it_did(tmp_path):
    from dataclasses import replace

    from analysis.image_model import SMALL
    from analysis.vocabulary import IMAGE

    (tmp_path / "models").mkdir()
    _model_file(tmp_path)                         # a tactile classifier: no first-run dialog
    tiny = replace(SMALL, epochs=2, batch=8, val_fraction=0.0, threads=1)
    app, startup = startup_app(tmp_path, _small_camera_rig(), image_n_per_label=1, image_config=tiny)
    async with app.run_test(size=SIZE) as pilot:
        await until(pilot, lambda: app.engine is not None, "engine attached")
        assert startup.image_model is None and not IMAGE & set(app.engine.experiments.methods)
        await pilot.press("ctrl+o")
        await screen_shown(pilot, app, "ModelScreen")
        hint = str(app.screen.query_one(".hint").render())
        assert "i: collect simulated episodes with camera frames" in hint
        await pilot.press("i")
        dialog = await screen_shown(pilot, app, "BootstrapScreen")
        assert "No image classifier yet" in screen_text(app) and "ResNet-18" in screen_text(app)
        await pilot.press("enter")
        await until(pilot, lambda: dialog.state in ("done", "failed"), "image bootstrap", limit=12000)
        assert dialog.state == "done", str(dialog.query_one("#bootstrap-text").render())
        bar = dialog.query_one("#bootstrap-progress")
        assert bar.total == 4 * 1 + tiny.epochs and bar.percentage == 1.0   # episodes, then epochs
        assert "Image classifier trained and saved" in screen_text(app)
        await pilot.press("enter")
        await until(pilot, lambda: startup.image_model is not None, "image classifier in use")
        assert app.engine.image_model is startup.image_model
        assert IMAGE <= set(app.engine.experiments.methods)             # the image methods now run
        line = next(m for m in startup.said if "trained an image ResNet-18" in m)
        assert "\n" not in line and "predicts in" in line
        assert (tmp_path / "models" / "image_resnet18_bootstrap.safetensors").is_file()
        assert "image: image_resnet18_bootstrap.safetensors" in app.options.classifier


def test_the_tuis_image_bootstrap_uses_the_same_budget_as_headless_and_study(tmp_path):
    """ctrl+o then i collects and trains as --headless / --study do (15 episodes a label, not the
    tactile dialog's 8: with 8 the validation split holds 2 episodes a label and the model was a
    lottery, 0.33), and its offer says that budget."""
    import inspect

    from station.bootstrap import (IMAGE_EPISODES_PER_LABEL, IMAGE_EPOCHS, IMAGE_SIZE, bootstrap_image_config,
                                   ensure_image_model)
    from station.screens.bootstrap import BootstrapScreen

    startup = StationStartup(FakeRig(), {}, logs_dir=tmp_path / "logs", models_dir=tmp_path / "models",
                             n_per_label=8)
    default = inspect.signature(ensure_image_model).parameters["n_per_label"].default
    assert startup.image_n_per_label == default == IMAGE_EPISODES_PER_LABEL >= 15
    config = bootstrap_image_config()
    assert (config.size, config.epochs) == (IMAGE_SIZE, IMAGE_EPOCHS)
    offer = BootstrapScreen(None, "models", IMAGE_EPISODES_PER_LABEL, "image")._offer()
    assert f"{IMAGE_EPISODES_PER_LABEL} episodes for each" in offer
    assert f"{IMAGE_SIZE} px, {IMAGE_EPOCHS} epochs" in offer


async def test_the_image_bootstrap_dialog_says_it_trains_and_says_plainly_when_the_model_is_poor(tmp_path):
    import threading

    from station.bootstrap import BootstrapReport
    from station.screens.bootstrap import BootstrapScreen

    training, finish = threading.Event(), threading.Event()
    report = BootstrapReport(tmp_path / "m.safetensors", True, "s", 60, 600, {0: 15, 1: 15, 2: 15, 3: 15}, {},
                             "trained ...; warning: a poor model", score=0.33, poor=True)

    def run(progress):
        progress(30, 70, "episode 40: aimed at 1 layer")
        progress(60, 70, "training the image classifier on 600 frames (10 epochs, 64 px)")
        training.set()
        finish.wait(10)
        return FakeModel(), report
    screen = BootstrapScreen(run, "models", 15, "image", training=(64, 10))
    app, _ = startup_app(tmp_path, FakeRig())
    async with app.run_test(size=(120, 40)) as pilot:
        await _start_this_bootstrap(pilot, app, screen)
        await until(pilot, training.is_set, "training")
        await until(pilot, lambda: screen.state == "training", "the dialog knows it trains")
        body = str(screen.query_one("#bootstrap-text").render())
        title = str(screen.query_one("#bootstrap-title").render())
        assert "Training the image classifier (ResNet-18, 64 px, 10 epochs)" in body
        assert "robot moves" not in body and "Collecting" not in body and "Training" in title
        finish.set()
        await until(pilot, lambda: screen.state == "done", "done")
        await pilot.pause()
        text = str(screen.query_one("#bootstrap-text").render())
        assert "Validation balanced accuracy: 0.33" in text and "Warning: a poor model" in text
        assert "poor" in str(screen.query_one("#bootstrap-title").render())
