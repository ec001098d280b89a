"""Episode-grouped cross-validation: splits, metrics, the fast kNN path, the cv/train verbs."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from analysis import cli
from analysis.classifier import load_model
from analysis.cv import (confusion_counts, cross_validate, episode_folds, knn_cv_predictions,
                         knn_cv_predictions_plain, make_folds, row_normalized, rows_of)
from analysis.dataset import EpisodeData, dataset_from_episodes
from analysis.logs import SessionLog


def episodes(rng, n_per_class=5, n=40, centres=(0.0, 60.0, 120.0, 180.0), noise=4.0, drift=0.5,
             cloth="gray_towel", quantum=None):
    """Episodes like real grasps: per-episode offset, a slow drift, noise, optional quantization."""
    out = []
    for c, centre in enumerate(centres):
        for e in range(n_per_class):
            offset = centre + rng.normal(0, 8, 15)
            b = offset + np.cumsum(rng.normal(0, drift, (n, 15)), axis=0) + rng.normal(0, noise, (n, 15))
            if quantum:
                b = np.round(b / quantum) * quantum
            out.append(EpisodeData(f"{cloth}/{c}-{e}", cloth, c, b.astype(np.float32),
                                   (offset + rng.normal(0, noise, (5, 15))).astype(np.float32)))
    return out


def assert_same_predictions(fast, plain, folds, ds):
    """Fold by fold equal, one array per fold, each holding every test reading of its fold."""
    assert len(fast) == len(plain) == len(folds) > 0
    for a, b, f in zip(fast, plain, folds):
        assert len(a) == len(b) == rows_of(ds.groups, f.test).size > 0
        np.testing.assert_array_equal(a, b)


@pytest.fixture(scope="module")
def ds():
    return dataset_from_episodes(episodes(np.random.default_rng(0)))


def test_no_episode_on_both_sides_and_every_class_tested(ds):
    folds = episode_folds(ds.episode_labels, 30, 0.2, seed=1)
    for f in folds:
        assert np.intersect1d(f.train, f.test).size == 0
        assert np.union1d(f.train, f.test).size == ds.n_episodes
        tr, te = rows_of(ds.groups, f.train), rows_of(ds.groups, f.test)
        assert np.intersect1d(ds.groups[tr], ds.groups[te]).size == 0
        assert set(ds.episode_labels[f.test]) == {0, 1, 2, 3}
        assert f.test.size == 4    # 20 % of 5 episodes per class
    assert len({tuple(f.test) for f in folds}) > 20      # random, not the same split repeated


def test_folds_are_reproducible_by_seed(ds):
    a = episode_folds(ds.episode_labels, 5, seed=3)
    b = episode_folds(ds.episode_labels, 5, seed=3)
    c = episode_folds(ds.episode_labels, 5, seed=4)
    assert len(a) == len(b) == len(c) == 5
    assert all((x.test == y.test).all() for x, y in zip(a, b))
    assert any((x.test != y.test).any() for x, y in zip(a, c))


def test_confusion_is_row_normalized_and_absent_rows_are_nan():
    counts = confusion_counts(np.array([0, 0, 0, 1]), np.array([0, 1, 1, 1]), [0, 1, 2])
    np.testing.assert_array_equal(counts, [[1, 2, 0], [0, 1, 0], [0, 0, 0]])
    norm = row_normalized(counts)
    np.testing.assert_allclose(norm[:2], [[1 / 3, 2 / 3, 0], [0, 1, 0]])
    assert np.isnan(norm[2]).all()


def test_separable_classes_give_recall_one(ds):
    r = cross_validate(ds, "knn", n_folds=10, seed=0)
    assert r.balanced_accuracy_mean == 1.0
    np.testing.assert_allclose(np.diagonal(r.confusion), 1.0)
    d = r.to_dict()
    assert d["classes"] == [0, 1, 2, 3] and d["folds"] == 10
    assert d["balanced_accuracy"] == {"mean": 1.0, "std": 0.0}


def test_an_indistinguishable_class_is_confused_where_expected():
    rng = np.random.default_rng(5)
    data = dataset_from_episodes(episodes(rng, n_per_class=6, centres=(0.0, 60.0, 120.0, 120.0), noise=6.0,
                                          drift=0.0))
    for kind in ("knn", "lr"):
        r = cross_validate(data, kind, n_folds=12, seed=0)
        assert r.recall[0] > 0.95 and r.recall[1] > 0.95
        # 2 and 3 are the same cloud: a good part of each goes to the other, and only there
        assert r.confusion[2, 3] > 0.15 and r.confusion[3, 2] > 0.15
        assert r.confusion[2, 3] + r.confusion[3, 2] > 0.5
        assert r.confusion[2, 0] + r.confusion[2, 1] < 0.05
        assert 0.6 < r.balanced_accuracy_mean < 0.9


@pytest.mark.parametrize("quantum", [None, 2.0])
@pytest.mark.parametrize("weights", ["distance", "uniform"])
def test_fast_knn_folds_equal_the_plain_sklearn_loop(quantum, weights):
    # overlapping classes, so neighbours really come from several episodes and classes;
    # coarse quantization makes equal distances common
    rng = np.random.default_rng(11)
    data = dataset_from_episodes(episodes(rng, n_per_class=5, n=50, centres=(0.0, 10.0, 20.0, 25.0), noise=6.0,
                                          quantum=quantum))
    folds = episode_folds(data.episode_labels, 6, seed=2)
    fast = knn_cv_predictions(data.inputs(), data.y, data.groups, folds, 10, weights, chunk=8, compiled=False)
    plain = knn_cv_predictions_plain(data.inputs(), data.y, data.groups, folds, 10, weights)
    assert_same_predictions(fast, plain, folds, data)


def test_compiled_knn_folds_equal_the_plain_sklearn_loop():
    pytest.importorskip("numba")
    rng = np.random.default_rng(12)
    data = dataset_from_episodes(episodes(rng, n_per_class=5, n=50, centres=(0.0, 10.0, 20.0, 25.0), noise=6.0,
                                          quantum=2.0))
    folds = episode_folds(data.episode_labels, 4, seed=5)
    for tare in (False, True):
        fast = knn_cv_predictions(data.inputs(), data.y, data.groups, folds, 10, "distance", compiled=True,
                                  tare=tare)
        plain = knn_cv_predictions_plain(data.inputs(), data.y, data.groups, folds, 10, "distance", tare=tare)
        assert_same_predictions(fast, plain, folds, data)


def test_cross_cloth_folds_draw_each_side_from_its_cloth():
    rng = np.random.default_rng(2)
    data = dataset_from_episodes(episodes(rng, cloth="gray_towel") + episodes(rng, cloth="white_towel"))
    folds = make_folds(data, 5, 0.2, 0, train_cloth="gray_towel", test_cloth="white_towel")
    cloth = np.asarray(data.episode_cloth)
    for f in folds:
        assert set(cloth[f.train]) == {"gray_towel"} and set(cloth[f.test]) == {"white_towel"}
        assert f.train.size == 16 and f.test.size == 4
    with pytest.raises(Exception, match="patterned"):
        make_folds(data, 5, 0.2, 0, train_cloth="patterned")


# ---------------------------------------------------------------- the verbs

@pytest.fixture
def logs(tmp_path):
    rng = np.random.default_rng(4)
    log = SessionLog.create(tmp_path / "logs", cloth="gray_towel", operator="test")
    for ep in episodes(rng, n_per_class=5, n=30, centres=(0.0, 40.0, 80.0, 90.0), noise=6.0):
        n = ep.b.shape[0]
        log.append({"type": "episode", "cloth": ep.cloth, "intended_layers": ep.label, "height_m": 0.235,
                    "label": ep.label,
                    "readings": {"b": ep.b, "temp": np.full((n, 5), 25, np.float32),
                                 "t_mono": np.arange(n, dtype=float), "t_wall": np.arange(n, dtype=float)},
                    "baseline": {"b": ep.baseline, "temp": np.full((5, 5), 25, np.float32),
                                 "t_mono": np.arange(5.0), "t_wall": np.arange(5.0)},
                    "t_close": 0.0, "t_open": 1.0})
    log.close()
    return tmp_path / "logs"


def test_cv_verb_json(logs, capsys):
    assert cli.main(["cv", "--logs", str(logs), "--folds", "5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["classes"] == [0, 1, 2, 3] and out["folds"] == 5
    assert len(out["confusion"]) == 4 and set(out["balanced_accuracy"]) == {"mean", "std"}
    assert set(out["recall"]) == {"0", "1", "2", "3"} and out["model"] == "knn"


def test_cv_verb_compare_runs_every_model_on_the_same_folds(logs, capsys):
    assert cli.main(["cv", "--logs", str(logs), "--folds", "3", "--compare", "--tare", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["models"]) == {"knn", "svm", "lr", "rf"}
    assert all(m["tared"] for m in out["models"].values())
    assert cli.main(["cv", "--logs", str(logs), "--folds", "3", "--compare"]) == 0
    text = capsys.readouterr().out
    assert "balanced accuracy" in text and "rf" in text


def test_cv_verb_ctrl_c_stops_with_130_and_one_line(logs, capsys, monkeypatch):
    import analysis.cv as cv

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(cv, "cross_validate", interrupted)
    assert cli.main(["cv", "--logs", str(logs), "--folds", "3"]) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "cv: interrupted by Ctrl-C, stopped; nothing was written"


def test_cv_verb_errors_are_one_line(tmp_path, capsys):
    assert cli.main(["cv", "--logs", str(tmp_path / "none")]) == 1
    assert "no such logs folder" in capsys.readouterr().err


@pytest.mark.parametrize("kind", ["knn", "rf"])
def test_train_verb_writes_a_loadable_model(logs, tmp_path, capsys, kind):
    out = tmp_path / "models" / f"{kind}.skops"
    out.parent.mkdir()              # --out names a file in a folder that exists (no folder made behind a typo)
    assert cli.main(["train", "--logs", str(logs), "--model", kind, "--out", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    model = load_model(out)
    assert model.kind == kind and report["model_file"] == str(out)
    tr = model.metadata["training"]
    assert tr["episodes"] == 19 and len(tr["held_out_episodes"]) == 1     # 95 % of 20 episodes
    per_class = tr["episodes_per_class"]
    assert sorted(per_class.values()) == [4, 5, 5, 5]
    assert tr["by_cloth"]["gray_towel"]["readings"] == {c: 30 * n for c, n in per_class.items()}
    assert tr["readings"] == 19 * 30 and report["held_out"]["episodes"] == 1
    assert tr["data_hash"].startswith("sha256:")
    # the held-out score is kept in the file, and the station's model line shows it
    assert tr["held_out"] == report["held_out"]
    from station.bootstrap import describe_model
    line = describe_model(out, model)
    assert f"held-out balanced accuracy {report['held_out']['balanced_accuracy']:.2f}" in line
    assert kind in line and "per label" in line


def test_train_verb_default_name_in_models(logs, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.main(["train", "--logs", str(logs), "--train-fraction", "1", "--tare"]) == 0
    files = list((tmp_path / "models").glob("knn_all_tare_*.skops"))
    assert len(files) == 1 and load_model(files[0]).tares
    assert "wrote models/knn_all_tare_" in capsys.readouterr().out


@pytest.mark.parametrize("compiled", [False, True])
def test_ctrl_c_during_the_folds_stops_them_without_running_the_rest(compiled, monkeypatch):
    if compiled:
        pytest.importorskip("numba")
    import analysis.cv as cv

    rng = np.random.default_rng(6)
    data = dataset_from_episodes(episodes(rng, n_per_class=5, n=50))
    folds = episode_folds(data.episode_labels, 60, seed=1)
    fitted = []
    real_scaled = cv.fold_scaled

    def slow_scaled(X, rows):             # a fold takes >= 20 ms, so the count does not race the workers
        fitted.append(1)
        time.sleep(0.02)
        return real_scaled(X, rows)
    monkeypatch.setattr(cv, "fold_scaled", slow_scaled)

    def ctrl_c():
        raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        knn_cv_predictions(data.inputs(), data.y, data.groups, folds, workers=2, compiled=compiled, on_fold=ctrl_c)
    assert 1 <= len(fitted) <= 6          # the first folds and those already running, not all 60
