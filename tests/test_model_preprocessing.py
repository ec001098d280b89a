"""A model owns its preprocessing: raw readings and their baseline in, layers out, the same for every caller.

Episodes here sit on a large per-episode offset (the skin's drift), so a model that is
trained tared but asked on raw readings (or the reverse) gets them wrong: the skew shows.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from analysis import cli
from analysis.classifier import MODEL_KINDS, ModelFileError, fit_model, load_model, model_pipeline
from analysis.logs import SessionLog
from tests.helpers import REPO


def drifting_episodes(rng, n_per_class=6, n=30):
    """(readings, baseline, label): the press adds 40 µT per layer on top of an offset of up to ±300 µT."""
    out = []
    for label in range(4):
        for _ in range(n_per_class):
            offset = rng.uniform(-300, 300, 15)
            base = offset + rng.normal(0, 1.0, (8, 15))
            b = offset + 40.0 * label + rng.normal(0, 1.0, (n, 15))
            out.append((b.astype(np.float32), base.astype(np.float32), label))
    return out


def write_logs(root, episodes):
    with SessionLog.create(root, cloth="gray_towel", operator="test") as log:
        for b, base, label in episodes:
            n, m = len(b), len(base)
            log.append({"type": "episode", "cloth": "gray_towel", "intended_layers": label, "label": label,
                        "height_m": 0.235, "t_close": 0.0, "t_open": 1.0,
                        "readings": {"b": b, "temp": np.full((n, 5), 25, np.float32),
                                     "t_mono": np.arange(n, dtype=float), "t_wall": np.arange(n, dtype=float)},
                        "baseline": {"b": base, "temp": np.full((m, 5), 25, np.float32),
                                     "t_mono": np.arange(m, dtype=float), "t_wall": np.arange(m, dtype=float)}})
    return root


def training_set(episodes):
    X = np.concatenate([b for b, _, _ in episodes])
    base = np.concatenate([np.repeat(bl.astype(np.float64).mean(axis=0)[None], len(b), 0) for b, bl, _ in episodes])
    y = np.concatenate([np.full(len(b), lab) for b, _, lab in episodes])
    return X, base, y


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(21)
    return drifting_episodes(rng), drifting_episodes(rng, n_per_class=2)


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_a_tared_model_takes_raw_readings_and_their_baseline(kind, data, tmp_path):
    train, test = data
    X, base, y = training_set(train)
    model = load_model(fit_model(X, y, kind, tare=True, baseline=base).save(tmp_path / f"{kind}.skops"))
    assert model.tares
    for b, bl, label in test:
        d = model.decide(b, baseline=bl)
        assert d.mode == label and d.counts[label] >= 0.9 * len(b)
        np.testing.assert_array_equal(model.predict(b, baseline=bl), d.predictions)
    with pytest.raises(ValueError, match="baseline"):
        model.decide(test[0][0])                      # a tared model without the attempt's baseline


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_predictions_are_the_scikit_learn_pipelines_own(kind, data):
    train, test = data
    X, base, y = training_set(train)
    model = fit_model(X, y, kind, tare=True, baseline=base)
    ref = model_pipeline(kind, tare=True)
    assert [name for name, _ in ref.steps] == ["tare", "scale", "classify"]
    ref.fit(np.hstack([X.astype(np.float64), base]), y)
    for b, bl, _ in test:
        inputs = np.hstack([b.astype(np.float64), np.repeat(bl.astype(np.float64).mean(axis=0)[None], len(b), 0)])
        np.testing.assert_array_equal(model.predict(b, baseline=bl), ref.predict(inputs))


def test_an_untared_model_ignores_the_baseline(data):
    train, test = data
    X, _, y = training_set(train)
    model = fit_model(X, y, "knn")
    assert not model.tares
    b, bl, _ = test[0]
    np.testing.assert_array_equal(model.predict(b), model.predict(b, baseline=bl))


def test_train_tares_by_default_like_the_station_bootstrap(data, tmp_path, capsys):
    logs = write_logs(tmp_path / "logs", data[0])
    out = tmp_path / "m.skops"
    assert cli.main(["train", "--logs", str(logs), "--out", str(out), "--train-fraction", "1"]) == 0
    assert load_model(out).tares
    assert cli.main(["train", "--logs", str(logs), "--out", str(out), "--train-fraction", "1", "--no-tare"]) == 0
    assert not load_model(out).tares


def test_plot_confusion_of_a_tared_model_evaluates_it_on_raw_readings_and_baselines(data, tmp_path, capsys):
    train, test = data
    logs = write_logs(tmp_path / "logs", test)
    X, base, y = training_set(train)
    path = fit_model(X, y, "knn", tare=True, baseline=base).save(tmp_path / "tared.skops")
    assert cli.main(["plot", "confusion", "--model", str(path), "--logs", str(logs), "--json"]) == 0
    counts = np.array(json.loads(capsys.readouterr().out)["counts"])
    assert (np.diagonal(counts) >= 0.9 * counts.sum(axis=1)).all(), counts


def test_cv_tares_inside_each_fold_and_the_fast_knn_folds_equal_the_pipeline(data, tmp_path, capsys):
    from analysis.cv import episode_folds, knn_cv_predictions, knn_cv_predictions_plain
    from analysis.dataset import load_dataset

    logs = write_logs(tmp_path / "logs", data[0])
    ds = load_dataset(logs)
    folds = episode_folds(ds.episode_labels, 4, seed=3)
    for tare in (False, True):
        fast = knn_cv_predictions(ds.inputs(), ds.y, ds.groups, folds, tare=tare, compiled=False)
        plain = knn_cv_predictions_plain(ds.inputs(), ds.y, ds.groups, folds, tare=tare)
        for a, b in zip(fast, plain):
            np.testing.assert_array_equal(a, b)
    assert cli.main(["cv", "--logs", str(logs), "--folds", "4", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["tared"] is True and out["balanced_accuracy"]["mean"] > 0.95


def test_a_file_that_is_not_a_model_says_so_and_never_mentions_pickle(tmp_path):
    for name, content in (("README.md", b"# hello\n"), ("empty.skops", b"")):
        path = tmp_path / name
        path.write_bytes(content)
        with pytest.raises(ModelFileError) as err:
            load_model(path)
        assert "not a model file" in str(err.value) and "pickle" not in str(err.value)
    r = subprocess.run([sys.executable, "-m", "analysis.cli", "plot", "confusion", "--model", str(REPO / "README.md")],
                       cwd=REPO, capture_output=True, text=True)
    assert r.returncode != 0 and "not a model file" in r.stderr and "pickle" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_a_model_file_holding_a_foreign_type_is_refused_before_anything_runs(data, tmp_path):
    import skops.io as sio

    train, _ = data
    X, _, y = training_set(train)
    good = fit_model(X, y, "lr").save(tmp_path / "good.skops")
    state = sio.load(good, trusted=["analysis.classifier.Tare"])
    state["pipeline"].steps.append(("extra", subprocess.Popen))   # a type no model file holds
    sio.dump(state, tmp_path / "evil.skops")
    with pytest.raises(ModelFileError, match="evil.skops: refused"):
        load_model(tmp_path / "evil.skops")
