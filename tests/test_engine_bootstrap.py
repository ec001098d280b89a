"""Bootstrap: a newcomer without a classifier gets one trained on simulated episodes."""

import pytest

from analysis.logs import read_logs
from station.bootstrap import DEFAULT_MODEL_NAME, ensure_model
from station.rig import NotSimulated
from station.rig_sim import SimRig
from tests.test_engine_fakes import FakeRig


def test_trains_once_then_loads(tmp_path):
    seen = []
    model, report = ensure_model(SimRig(seed=4), tmp_path / "logs", tmp_path / "models",
                                 lambda done, total, msg: seen.append((done, total)), n_per_label=3)
    n = report.episodes   # at least 3 of each label: short labels were topped up
    assert report.trained and n >= 12 and report.readings == n * 400
    assert (tmp_path / "models" / DEFAULT_MODEL_NAME).is_file()
    assert seen[-1][0] == seen[-1][1] and len(seen) == n + 1
    assert model.tares and model.metadata["tare"] is True
    eps = read_logs(tmp_path / "logs").episodes()
    assert len(eps) == n and all(e.label is not None for e in eps)
    again, report2 = ensure_model(SimRig(seed=4), tmp_path / "logs", tmp_path / "models")
    assert not report2.trained and report2.model_path == report.model_path
    assert len(read_logs(tmp_path / "logs").episodes()) == n  # nothing collected the second time


def test_real_robot_without_a_model_is_told_what_to_do(tmp_path):
    with pytest.raises(NotSimulated, match="label"):
        ensure_model(FakeRig(simulated=False), tmp_path / "logs", tmp_path / "models")


def test_the_stations_emergency_stop_ends_the_bootstrap_and_writes_no_model(tmp_path):
    from station.rig import RigInterrupted
    from station.run_control import RunControl

    rig = SimRig(seed=5)
    control = RunControl(rig)            # the station's, shared with the bootstrap's engine

    def progress(done, total, msg):
        if done == 3:
            control.emergency_stop("operator pressed E-STOP")
    with pytest.raises(RigInterrupted):
        ensure_model(rig, tmp_path / "logs", tmp_path / "models", progress, n_per_label=5,
                     control=control)
    assert not (tmp_path / "models" / DEFAULT_MODEL_NAME).exists()
    assert len(read_logs(tmp_path / "logs").episodes()) == 3
    assert control.stopped and rig.stops == 1 and not control.busy


def test_collects_until_every_label_has_its_count_by_the_recorded_label(tmp_path):
    # issue 11: "8 episodes for each of 0-3 layers" by intended height gave
    # ground-truth labels 0:9, 1:10, 2:1, 3:12; the bootstrap tops up short labels
    seen = []
    model, report = ensure_model(SimRig(seed=1000), tmp_path / "logs", tmp_path / "models",
                                 lambda done, total, msg: seen.append((done, total, msg)),
                                 n_per_label=8)
    eps = [e for e in read_logs(tmp_path / "logs").episodes() if not e.discarded]
    by_label = {label: sum(e.label == label for e in eps) for label in (0, 1, 2, 3)}
    assert all(n >= 8 for n in by_label.values()), by_label
    assert report.episodes_per_label == by_label and report.episodes == len(eps) > 32
    assert not report.short
    assert "0/1/2/3: " + "/".join(str(by_label[label]) for label in range(4)) in report.message
    assert seen[-1][0] == seen[-1][1]                     # the progress ends full
    assert all(a[0] <= b[0] for a, b in zip(seen, seen[1:]))


def test_warns_when_a_label_falls_short(tmp_path):
    # at most 6 episodes cannot give 3 of each of four labels
    model, report = ensure_model(SimRig(seed=4), tmp_path / "logs", tmp_path / "models",
                                 n_per_label=3, max_episodes=6)
    assert report.trained and report.episodes == 6
    assert report.short and all(report.episodes_per_label[label] < 3 for label in report.short)
    assert "warning" in report.message and "fewer than 3" in report.message


def test_the_progress_bar_counts_what_the_bootstrap_waits_for(tmp_path):
    # The bar planned 4 x 8 episodes but the collection goes on until every label has 8
    # (~42 here), so it sat near 90 % for a while. Its total is now fixed (each label's 8,
    # then the training) and an episode moves it only when its label was still short.
    seen = []
    model, report = ensure_model(SimRig(seed=1000), tmp_path / "logs", tmp_path / "models",
                                 lambda done, total, msg: seen.append((done, total, msg)),
                                 n_per_label=8)
    assert report.episodes > 32                            # it topped up short labels
    assert {total for _, total, _ in seen} == {4 * 8 + 1}  # the total never moves
    labels = [e.label for e in read_logs(tmp_path / "logs").episodes()]
    have, expected = {0: 0, 1: 0, 2: 0, 3: 0}, []
    for label in labels:
        have[label] += 1
        expected.append(sum(min(n, 8) for n in have.values()))
    assert [done for done, _, _ in seen[:len(labels)]] == expected
    assert seen[-1][0] == seen[-1][1]
    # the step line says what is still missing
    assert any("still short" in msg for _, _, msg in seen[:len(labels)])


def test_the_image_bootstrap_reports_its_training_epochs_as_progress(tmp_path):
    from dataclasses import replace

    from analysis.image_model import SMALL
    from hw_daemons.config import load_config
    from station.bootstrap import ensure_image_model

    cfg = load_config(sim=True)
    cfg.set("daemons.camera.width", 160)
    cfg.set("daemons.camera.height", 120)
    tiny = replace(SMALL, epochs=3, batch=8, val_fraction=0.0, threads=1)
    seen = []
    model, report = ensure_image_model(SimRig(seed=6, config=cfg, camera=True), tmp_path / "logs",
                                       tmp_path / "models", lambda d, t, m: seen.append((d, t, m)),
                                       n_per_label=1, config=tiny)
    assert report.trained and {t for _, t, _ in seen} == {4 + 3}    # 4 labels x 1, then 3 epochs
    epochs = [(d, m) for d, _, m in seen if "training the image classifier: epoch" in m]
    assert [d for d, _ in epochs] == [5, 6, 7] and "epoch 3 of 3" in epochs[-1][1]
    assert seen[-1][0] == seen[-1][1] and "trained an image ResNet-18" in seen[-1][2]


def test_a_poor_image_bootstrap_model_is_said_plainly(tmp_path, monkeypatch):
    """Below ``POOR_IMAGE_SCORE`` the result line says the model is poor and what to do, rather than
    just load it (the bar is raised past any score, so the tiny model here is poor for sure)."""
    from dataclasses import replace

    import station.bootstrap as bootstrap
    from analysis.image_model import SMALL
    from hw_daemons.config import load_config

    cfg = load_config(sim=True)
    cfg.set("daemons.camera.width", 160)
    cfg.set("daemons.camera.height", 120)
    tiny = replace(SMALL, epochs=1, batch=8, val_fraction=0.5, threads=1)
    monkeypatch.setattr(bootstrap, "POOR_IMAGE_SCORE", 1.01)
    model, report = bootstrap.ensure_image_model(SimRig(seed=6, config=cfg, camera=True), tmp_path / "logs",
                                                 tmp_path / "models", n_per_label=2, config=tiny)
    assert report.poor and report.score is not None and report.score < 1.01
    assert "\n" not in report.message
    assert f"warning: a poor model (validation balanced accuracy {report.score:.2f}" in report.message
    assert "bootstrap again (ctrl+o, i)" in report.message and (tmp_path / "models").is_dir()
