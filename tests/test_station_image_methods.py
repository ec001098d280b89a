"""The image methods in the station, end to end in the simulator: the station's own episodes
record camera frames, an image classifier trained on them steers Random-Image and
Feedback-Image trials, blinded like the tactile ones, and the results include them.

Small on purpose (160 x 120 frames, the 64 px test configuration): the whole module takes
well under a minute of CPU.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from analysis import allocation as sealing
from analysis.classifier import fit_model
from analysis.dataset import load_dataset
from analysis.frames import FramesError, load_frame_set, read_frames
from analysis.image_model import SMALL, prepare_frames, train_image_model
from analysis.logs import read_logs
from analysis.results import results_from_records
from analysis.session_state import fold_session
from analysis.vocabulary import FEEDBACK_IMAGE, FEEDBACK_TACTILE, METHODS, RANDOM_IMAGE
from hw_daemons.config import load_config
from station.engine import Engine
from station.experiments import run_experiment
from station.rig_sim import SimRig
from tests.helpers import shows_number

# one epoch on two frames an episode: the test needs a trained model, not a good one
TINY = replace(SMALL, epochs=1, batch=8, val_fraction=0.0, threads=1)
METHODS_HERE = (RANDOM_IMAGE, FEEDBACK_IMAGE, FEEDBACK_TACTILE)


def _config():
    cfg = load_config(sim=True)
    cfg.set("daemons.camera.width", 160)
    cfg.set("daemons.camera.height", 120)
    return cfg


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A session of the station's own training episodes (with frames), both classifiers on it."""
    logs = tmp_path_factory.mktemp("logs")
    rig = SimRig(seed=11, config=_config(), camera=True)
    eng = Engine.create(logs, rig, cloth="gray_towel", operator="t", seed=11, session_id="train")
    views = list(eng.collection.collect_batch(3, label_from_truth=True))
    eng.close()
    fs = load_frame_set(logs, every=5, prepare=lambda f: prepare_frames(f, TINY))
    image_model, _ = train_image_model(fs, TINY)
    data = load_dataset(logs / "train").with_baselines()
    tactile = fit_model(data.X, data.y, kind="knn", tare=True, baseline=data.baseline_rows())
    return logs, views, fs, image_model, tactile


def test_the_stations_episodes_keep_camera_frames_beside_the_log(trained):
    logs, views, fs, _, _ = trained
    assert len(views) == 12 and fs.n_episodes == 12
    eps = read_logs(logs).episodes()
    for ep in eps:
        ref = ep.record["frames"]
        frames, t = read_frames(logs / "train", ref)
        # the classifier's crop by default ([daemons.camera] record_crop): 120 x 120 of 160 x 120
        assert frames.shape == (10, 120, 120, 3) and ref["n"] == 10 and not ref.get("sealed")
        # the frames are of the recorded second, the gripper closed
        assert ep.record["t_close"] <= t[0] and t[-1] < ep.record["t_open"]


def test_an_image_method_trial_runs_end_to_end_blinded_and_the_results_include_it(trained, tmp_path):
    logs, _, _, image_model, tactile = trained
    rig = SimRig(seed=12, config=_config(), camera=True)
    eng = Engine.create(tmp_path, rig, cloth="gray_towel", operator="t", seed=12,
                        model=tactile, image_model=image_model, session_id="exp")
    trials = eng.experiments
    assert set(trials.methods) == set(METHODS)
    trials.start_experiment(1, "gray_towel", METHODS_HERE, 2, seed=4)
    file = eng.log.path / "session.jsonl"
    after_experiment = len(file.read_bytes())            # its record lists the methods compared
    before_outcome = []

    def judge(view):
        text = file.read_bytes()[after_experiment:].decode()
        shown = repr(view) + repr(trials.current_trial) + repr(trials.trials())
        before_outcome.append((text, shown, view))
        j = trials.auto_judge()
        return j.outcome, j.failure_type, "", "auto"

    run_experiment(trials, judge, release=True)
    state = fold_session(eng.log.records, eng.session_id)
    (exp,) = state.experiments
    assert sealing.verify_experiment(exp) == ("verified", [])
    heights = {repr(a["height_m"]) for t in state.trials for a in t.attempts}
    for text, shown, view in before_outcome:
        for secret in METHODS + ("image", "tactile", "height_m", "n_frames"):
            assert secret not in text, secret
        for height in heights:
            assert not shows_number(text, height), height
        assert not any(m in shown for m in METHODS)
        # an image window counts ~22 frames, a tactile one ~180 readings: no votes while sealed
        assert all(a.height_m is None and a.counts == () for a in view.attempts)
    # after the end: the image methods decided on the camera's frames, every frame counted
    image_attempts = [a for t in state.trials if t.method in (RANDOM_IMAGE, FEEDBACK_IMAGE)
                      for a in t.attempts]
    assert image_attempts and all(a["classifier"] == "image" for a in image_attempts)
    for a in image_attempts:
        assert a["n_frames"] == sum(a["counts"]) == len(a["predictions"]) >= 20   # 0.45 s at 50/s
    tactile_attempts = [a for t in state.trials if t.method == FEEDBACK_TACTILE for a in t.attempts]
    assert all(a["classifier"] == "tactile" and "n_frames" not in a for a in tactile_attempts)
    # every attempt's frames are beside the log, sealed with its trial until the end
    secrets = {t.trial: t.revealed["secret"] for t in state.trials}
    for t in state.trials:
        for a in t.attempts:
            ref = a["frames"]
            assert ref["sealed"] and len(ref["file"]) > 20
            with pytest.raises(FramesError, match="sealed"):
                read_frames(eng.log.path, ref)
            frames, times = read_frames(eng.log.path, ref, secret=secrets[t.trial])
            assert frames.shape[1:] == (120, 120, 3) and len(frames) == ref["n"]   # the crop kept
            if a["classifier"] == "image":
                assert len(frames) == a["n_frames"]
    table = results_from_records(eng.log.records)
    rows = {r.method for r in table.rows}
    assert {RANDOM_IMAGE, FEEDBACK_IMAGE} <= rows
    eng.close()


def test_image_methods_are_refused_without_a_camera_or_an_image_classifier(trained, tmp_path):
    from station.run_control import EngineError

    _, _, _, image_model, tactile = trained
    no_camera = SimRig(seed=1, config=_config())
    eng = Engine(no_camera, _memory(), model=tactile, image_model=image_model)
    assert FEEDBACK_IMAGE not in eng.experiments.methods
    with pytest.raises(EngineError, match="camera"):
        eng.experiments.start_experiment(1, "gray_towel", [FEEDBACK_IMAGE], 1)
    eng = Engine(SimRig(seed=1, config=_config(), camera=True), _memory(), model=tactile)
    with pytest.raises(EngineError, match="image classifier"):
        eng.experiments.start_experiment(1, "gray_towel", [RANDOM_IMAGE, FEEDBACK_TACTILE], 1)


def _memory():
    from analysis.logs import MemoryLog

    return MemoryLog.create(cloth="gray_towel", operator="t", session_id="m")


def test_a_study_runs_image_methods_on_several_cloths(trained):
    from station.study import run_study

    _, _, _, image_model, tactile = trained
    result = run_study(tactile, image_model=image_model, trials_per_method=2, seed=3, config=_config(),
                       conditions=[("gray_towel", 1, (FEEDBACK_IMAGE, FEEDBACK_TACTILE)),
                                   ("white_towel", 2, (RANDOM_IMAGE,))])
    assert result.n_trials == 6
    cells = {(r.cloth, r.target_k, r.method): r.n for r in result.table.rows}
    assert cells == {("gray_towel", 1, FEEDBACK_IMAGE): 2, ("gray_towel", 1, FEEDBACK_TACTILE): 2,
                     ("white_towel", 2, RANDOM_IMAGE): 2}


def _study_args(argv):
    from station.cli import build_parser
    from station.options import normalize

    args = build_parser("station").parse_args(["station", "--study", *argv])
    return normalize(args, operator="study", logs=None)


def test_the_study_command_takes_several_cloths_and_the_papers_plan():
    from station.study import study_conditions

    assert study_conditions(_study_args(["--cloth", "gray_towel", "white_towel", "--k", "1", "2"])) == [
        (c, k, tuple(_study_args([]).methods)) for c in ("gray_towel", "white_towel") for k in (1, 2)]
    plan = study_conditions(_study_args(["--preset", "paper"]))
    assert [(c, k) for c, k, _ in plan] == [(c, k) for c in ("gray_towel", "white_towel", "patterned_cloth")
                                            for k in (1, 2)]
    assert plan[0][2] == METHODS and plan[1][2] == METHODS
    assert all(m == (FEEDBACK_IMAGE, FEEDBACK_TACTILE) for _, _, m in plan[2:])
    assert sum(len(m) for _, _, m in plan) == 18          # the paper's Tables II and III
    assert {k for _, k, _ in study_conditions(_study_args(["--preset", "paper", "--k", "2"]))} == {2}
    with pytest.raises(ValueError, match="--preset paper sets the cloths and methods itself"):
        study_conditions(_study_args(["--preset", "paper", "--cloth", "white_towel"]))
    with pytest.raises(ValueError, match="unknown cloth 'silk'"):
        study_conditions(_study_args(["--cloth", "silk"]))
    with pytest.raises(ValueError, match="unknown method 'Feedback-Sonar'"):
        study_conditions(_study_args(["--methods", "Feedback-Sonar"]))


def test_frames_that_cannot_be_written_pause_the_run_and_are_written_on_continue(tmp_path, monkeypatch):
    import threading
    import time

    import analysis.frames as frames_module

    rig = SimRig(seed=5, config=_config(), camera=True)
    eng = Engine.create(tmp_path, rig, cloth="gray_towel", operator="t", seed=5, session_id="full")
    real, failures = frames_module.write_frames, [1]

    def disk_full_once(*args, **kwargs):
        if failures:
            failures.pop()
            raise FramesError("cannot write frames to frames/x.npz: No space left on device")
        return real(*args, **kwargs)
    monkeypatch.setattr(frames_module, "write_frames", disk_full_once)
    done = []
    worker = threading.Thread(target=lambda: done.append(eng.collection.collect_episode(1)))
    worker.start()
    deadline = time.monotonic() + 60
    while not eng.control.paused and time.monotonic() < deadline:
        time.sleep(0.02)
    assert eng.control.paused and "No space left" in eng.control.pause_reason
    assert "r writes them" in eng.control.pause_reason and not done     # held, nothing lost
    eng.control.continue_run()
    worker.join(60)
    (ep,) = [r for r in eng.log.records if r["type"] == "episode"]
    frames, _ = read_frames(eng.log.path, ep["frames"])
    assert len(frames) == 10
    eng.close()


def test_the_image_precision_option_reaches_the_loaded_model_and_is_said_in_one_line(trained, tmp_path,
                                                                                      monkeypatch):
    """``--image-precision``: bf16 when the model's check frames agree with float32, said at start."""
    from station.cli import build_parser
    from station.headless import _image_model
    from station.options import normalize
    from station.study import _study_image_model

    _, _, _, image_model, _ = trained
    # the check on the frames this tiny model is sure of: on a near-tie (top two logits within
    # bf16's rounding) the class may flip, and with 24 check frames none may (1/32 of them)
    frames, logits = image_model.check
    top2 = np.sort(logits, axis=1)[:, -2:]
    sure = (top2[:, 1] - top2[:, 0]) > 0.1
    assert sure.sum() >= 8
    monkeypatch.setattr(image_model, "check", (frames[sure], logits[sure]))
    path = image_model.save(tmp_path / "image.safetensors")
    said = []
    model = _image_model(SimRig(seed=1), [RANDOM_IMAGE], path, tmp_path, tmp_path, None, said.append,
                         precision="bf16")
    assert model.precision == "bf16"
    assert len(said) == 1 and f"image classifier {path}" in said[0] and "predicts in bf16" in said[0]
    model = _image_model(SimRig(seed=1), [RANDOM_IMAGE], path, tmp_path, tmp_path, None, said.append,
                         precision="float32")
    assert model.precision == "float32" and said[-1].endswith("predicts in float32")
    args = normalize(build_parser("station").parse_args(
        ["station", "--study", "--image-model", str(path), "--image-precision", "float32"]),
        operator="study", logs=None)
    assert args.image_precision == "float32" and _study_image_model(args).precision == "float32"
    default = build_parser("station").parse_args(["station", "--headless"])
    assert default.image_precision == "auto"
    with pytest.raises(SystemExit):
        build_parser("station").parse_args(["station", "--image-precision", "fp8"])


def test_the_config_chooses_how_big_recorded_frames_are(tmp_path):
    """``[daemons.camera] record_crop`` / ``record_compress``: what the station keeps of a frame."""
    import zipfile

    from hw_daemons.config import ConfigError

    def episode_frames(name, **keys):
        cfg = _config()
        for key, value in keys.items():
            cfg.set(f"daemons.camera.{key}", value)
        eng = Engine.create(tmp_path / name, SimRig(seed=3, config=cfg, camera=True), cloth="gray_towel",
                            operator="t", seed=3, session_id="s", config=cfg)
        list(eng.collection.collect_batch(1, label_from_truth=True))
        eng.close()
        ep = read_logs(tmp_path / name).episodes()[0]
        return ep.record["frames"], tmp_path / name / "s"

    ref, session = episode_frames("default")               # the classifier's crop: 120 of 160 x 120
    assert ref["shape"] == [120, 120, 3] and ref["crop"] == {"side": 120, "of": [120, 160], "origin": [20, 0]}
    assert read_frames(session, ref)[0].shape[1:] == (120, 120, 3)
    ref, _ = episode_frames("small", record_crop=64)
    assert ref["shape"] == [64, 64, 3]
    ref, session = episode_frames("whole", record_crop=0, record_compress=True)
    assert ref["shape"] == [120, 160, 3] and "crop" not in ref
    with zipfile.ZipFile(session / ref["file"]) as z:
        assert {i.compress_type for i in z.infolist()} == {zipfile.ZIP_DEFLATED}
    bad = tmp_path / "bad.toml"
    bad.write_text("[daemons.camera]\nrecord_crop = 8\n")
    with pytest.raises(ConfigError, match="record_crop"):
        load_config(bad)


def test_the_station_records_the_crop_around_the_sensor_its_image_classifier_names(tmp_path):
    """An image classifier trained with ``--centre U V`` (a sensor off the frame's centre): the
    station keeps the square around that pixel, and its origin, so training on the recorded
    frames reads the pixels the live classifier crops."""
    from analysis.image_model import ImageModel, load_frames, resnet18_4

    cfg = replace(TINY, crop=80, centre=(40, 50))
    eng = Engine.create(tmp_path, SimRig(seed=5, config=_config(), camera=True), cloth="gray_towel",
                        operator="t", seed=5, session_id="s", config=_config(),
                        image_model=ImageModel(resnet18_4(), cfg))
    list(eng.collection.collect_batch(1, label_from_truth=True))
    eng.close()
    eps = read_logs(tmp_path).episodes()
    # record_crop 360 of a 160 x 120 frame: the 120 px square around (40, 50), moved inside the
    # frame (the frame's centre would give (20, 0))
    assert {tuple(ep.record["frames"]["crop"]["origin"]) for ep in eps} == {(0, 0)}
    assert all(ep.record["frames"]["shape"] == [120, 120, 3] for ep in eps)
    assert load_frames(tmp_path, cfg).n_episodes == len(eps)    # the classifier's square is inside
