"""Tactile classifiers: behaviour, equality with the scikit-learn pipeline, model files, the window decision."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from analysis.classifier import (FEATURE_NAMES, MODEL_KINDS, TRUSTED_TYPES, Decision, ModelFileError, fit_model,
                                 load_model, model_input, model_pipeline)


def sklearn_predict(kind, X, y, Xq, params=None):
    """What the model's scikit-learn pipeline itself predicts (fitted from scratch)."""
    return model_pipeline(kind, params).fit(model_input(X), y).predict(model_input(Xq))


def gaussian_classes(rng, n_per_class, centres, sd):
    X = np.concatenate([rng.normal(c, sd, (n_per_class, 15)) for c in centres])
    y = np.repeat(np.arange(len(centres)), n_per_class)
    return X.astype(np.float32), y


@pytest.fixture(scope="module")
def overlapping():
    """Four classes, 2 and 3 overlapping, offsets of hundreds of µT like real readings."""
    rng = np.random.default_rng(7)
    centres = [np.full(15, 500.0) + d for d in (0.0, 40.0, 70.0, 75.0)]
    X, y = gaussian_classes(rng, 150, centres, 12.0)
    Xq, yq = gaussian_classes(rng, 60, centres, 12.0)
    return X, y, Xq, yq


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_well_separated_classes_are_recognized(kind):
    rng = np.random.default_rng(0)
    centres = [np.full(15, 100.0 * c) for c in range(4)]
    X, y = gaussian_classes(rng, 60, centres, 3.0)
    Xq, yq = gaussian_classes(rng, 30, centres, 3.0)
    model = fit_model(X, y, kind)
    assert (model.predict(Xq) == yq).mean() == 1.0


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_predictions_equal_sklearn(kind, overlapping):
    X, y, Xq, _ = overlapping
    model = fit_model(X, y, kind)
    ours = model.predict(Xq)
    theirs = sklearn_predict(kind, X, y, Xq)
    np.testing.assert_array_equal(ours, theirs)
    np.testing.assert_array_equal(ours, model.pipeline.predict(model_input(Xq)))
    assert (model._index is not None) == (kind in ("knn", "rf"))      # the index answered for these


@pytest.mark.parametrize("weights", ["distance", "uniform"])
@pytest.mark.parametrize("order", [0, 1, 2])
def test_knn_equal_distances_break_by_training_index_as_sklearn(weights, order):
    # Copies of one reading are at exactly the same distance whatever the scaling: the 10th
    # neighbour falls inside a group of 4 copies with different labels, so the index decides.
    rng = np.random.default_rng(order)
    base = rng.normal(0, 10, (3, 15))
    X = np.concatenate([np.repeat(base[:1], 3, 0), np.repeat(base[1:2], 4, 0), np.repeat(base[2:3], 4, 0),
                        rng.normal(300, 10, (6, 15))])
    y = np.array([1, 0, 2] + [0, 1, 1, 0] + list(rng.permutation([2, 2, 3, 3])) + [3] * 6)
    q = base[0] + 0.3 * (base[1] - base[0]) + 0.1 * (base[2] - base[0])
    Xq = q[None, :]
    ours = fit_model(X, y, "knn", {"weights": weights}).predict(Xq)
    theirs = sklearn_predict("knn", X, y, Xq, {"weights": weights})
    np.testing.assert_array_equal(ours, theirs)


@pytest.mark.parametrize("weights", ["distance", "uniform"])
def test_knn_window_search_on_a_large_quantized_training_set_equals_sklearn(weights):
    # big enough for the chunk index (the station's path); coarse quantization makes many
    # training readings exact copies with different labels, so ties decide votes
    rng = np.random.default_rng(9)
    X = np.round(rng.normal(0, 3, (3000, 15)) + np.repeat(rng.normal(0, 6, (100, 15)), 30, axis=0))
    y = rng.integers(0, 4, 3000)
    window = np.round(rng.normal(0, 3, (160, 15)) + X[rng.integers(0, 3000)])
    model = fit_model(X, y, "knn", {"weights": weights})
    expected = sklearn_predict("knn", X, y, window, {"weights": weights})
    np.testing.assert_array_equal(model.predict(window), expected)
    assert model._knn.chunks is not None      # the chunk index answered


@pytest.mark.parametrize("weights", ["distance", "uniform"])
def test_knn_window_with_the_fingers_still_closing_equals_sklearn(weights, monkeypatch):
    # the window's first readings ramp in from far away (the contact building up): they leave
    # most chunks as candidates and are searched by brute force, the rest by the chunk index
    import analysis.classifier as clf

    rng = np.random.default_rng(4)
    centres = rng.normal(0, 6, (100, 15))
    X = rng.normal(0, 0.5, (3000, 15)) + np.repeat(centres, 30, axis=0)   # episodes: tight chunks
    y = np.repeat(rng.integers(0, 4, 100), 30)
    settled = rng.normal(0, 0.5, (160, 15)) + centres[7]
    ramp = np.linspace(1.0, 0.0, 20)[:, None]
    window = settled.copy()
    window[:20] = settled[:20] + ramp * 60.0
    model = fit_model(X, y, "knn", {"weights": weights})
    brute_rows = []
    real = clf.knn_neighbors
    monkeypatch.setattr(clf, "knn_neighbors", lambda t, q, *a, **kw: brute_rows.append(len(q)) or real(t, q, *a, **kw))
    expected = sklearn_predict("knn", X, y, window, {"weights": weights})
    np.testing.assert_array_equal(model.predict(window), expected)
    assert brute_rows and 0 < sum(brute_rows) < 160      # some readings, not the whole window


def test_knn_reading_equal_to_a_training_reading_takes_its_class():
    rng = np.random.default_rng(3)
    X, y = gaussian_classes(rng, 40, [np.zeros(15), np.full(15, 1.0)], 5.0)
    model = fit_model(X, y, "knn")
    np.testing.assert_array_equal(model.predict(X[:5]), y[:5])


def test_window_predictions_use_all_training_points_when_the_window_is_spread(overlapping):
    X, y, Xq, _ = overlapping
    model = fit_model(X, y, "knn")
    spread = np.concatenate([Xq[:80], Xq[-80:]])     # two different classes in one window
    expected = sklearn_predict("knn", X, y, spread)
    np.testing.assert_array_equal(model.predict(spread), expected)


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_save_load_round_trip_predicts_the_same(kind, overlapping, tmp_path):
    X, y, Xq, _ = overlapping
    model = fit_model(X, y, kind, training={"note": "test"})
    path = model.save(tmp_path / f"{kind}.skops")
    loaded = load_model(path)
    np.testing.assert_array_equal(loaded.predict(Xq), model.predict(Xq))
    meta = loaded.metadata
    assert meta["kind"] == kind and meta["classes"] == [0, 1, 2, 3]
    assert meta["feature_names"] == list(FEATURE_NAMES)
    assert meta["training"]["readings"] == len(X) and meta["training"]["data_hash"].startswith("sha256:")
    assert meta["training"]["note"] == "test"
    assert "software_version" in meta and meta["params"] == model.params
    import skops.io as sio

    assert set(sio.get_untrusted_types(file=path)) <= set(TRUSTED_TYPES)   # nothing else to trust


def test_decision_is_the_mode_and_ties_go_to_fewer_layers():
    rng = np.random.default_rng(1)
    centres = [np.full(15, 100.0 * c) for c in range(4)]
    X, y = gaussian_classes(rng, 30, centres, 2.0)
    model = fit_model(X, y, "knn")
    window = np.concatenate([rng.normal(centres[2], 2.0, (90, 15)), rng.normal(centres[1], 2.0, (70, 15))])
    d = model.decide(window)
    assert isinstance(d, Decision)
    assert d.mode == 2 and d.counts == (0, 70, 90, 0) and d.predictions.shape == (160,)
    tie = np.concatenate([rng.normal(centres[3], 2.0, (5, 15)), rng.normal(centres[1], 2.0, (5, 15))])
    assert model.decide(tie).mode == 1
    rec = d.to_record()
    assert rec["decision"] == 2 and rec["counts"] == [0, 70, 90, 0] and len(rec["predictions"]) == 160
    json.dumps(rec)


def test_empty_window_and_bad_readings_are_refused(overlapping):
    X, y, _, _ = overlapping
    model = fit_model(X, y, "lr")
    with pytest.raises(ValueError, match="no readings"):
        model.decide(np.empty((0, 15)))
    with pytest.raises(ValueError, match=r"shape \(n, 15\)"):
        model.predict(np.zeros((3, 14)))
    bad = np.zeros((3, 15))
    bad[1, 4] = np.nan
    with pytest.raises(ValueError, match="reading 1 is not finite"):
        model.predict(bad)


def test_fit_refuses_a_single_class():
    with pytest.raises(ValueError, match="at least 2"):
        fit_model(np.zeros((20, 15)), np.zeros(20, dtype=int), "knn")


# ---------------------------------------------------------------- bad model files

@pytest.fixture
def model_file(overlapping, tmp_path):
    X, y, _, _ = overlapping
    return fit_model(X, y, "knn").save(tmp_path / "good.skops")


def _rewrite(src, dst, change):
    import skops.io as sio

    state = sio.load(src, trusted=TRUSTED_TYPES)
    change(state)
    sio.dump(state, dst)
    return dst


def test_missing_file(tmp_path):
    with pytest.raises(ModelFileError, match="nope.skops: does not exist"):
        load_model(tmp_path / "nope.skops")


def test_corrupt_file(model_file, tmp_path):
    bad = tmp_path / "corrupt.skops"
    bad.write_bytes(model_file.read_bytes()[:500])
    with pytest.raises(ModelFileError, match="corrupt.skops: not a model file"):
        load_model(bad)
    junk = tmp_path / "junk.skops"
    junk.write_bytes(b"hello")
    with pytest.raises(ModelFileError, match="junk.skops: not a model file"):
        load_model(junk)


def test_other_feature_layout(model_file, tmp_path):
    def change(state):
        meta = json.loads(state["metadata_json"])
        meta["feature_layout_version"] = 99
        state["metadata_json"] = json.dumps(meta)
    bad = _rewrite(model_file, tmp_path / "layout.skops", change)
    with pytest.raises(ModelFileError, match="layout.skops: made for feature layout 99"):
        load_model(bad)


def test_file_without_metadata_or_with_missing_arrays(model_file, tmp_path):
    bad = _rewrite(model_file, tmp_path / "nometa.skops", lambda s: s.pop("metadata_json"))
    with pytest.raises(ModelFileError, match="metadata is not valid JSON"):
        load_model(bad)
    bad = _rewrite(model_file, tmp_path / "noarr.skops", lambda s: s.pop("knn_train"))
    with pytest.raises(ModelFileError, match="inconsistent knn model.*knn_train"):
        load_model(bad)
    bad = _rewrite(model_file, tmp_path / "shape.skops", lambda s: s.update(knn_train=s["knn_train"][:, :14]))
    with pytest.raises(ModelFileError, match="inconsistent knn model"):
        load_model(bad)
    bad = _rewrite(model_file, tmp_path / "other.skops", lambda s: s.update(knn_train=s["knn_train"][:-3],
                                                                                 knn_label_idx=s["knn_label_idx"][:-3]))
    with pytest.raises(ModelFileError, match="different training sets"):
        load_model(bad)


def test_a_pickle_is_refused_without_running_it(tmp_path):
    import pickle

    class Touch:
        def __reduce__(self):
            return (Path.touch, (tmp_path / "ran",))

    bad = tmp_path / "pickle.skops"
    bad.write_bytes(pickle.dumps(Touch()))
    with pytest.raises(ModelFileError, match="pickle.skops: not a model file"):
        load_model(bad)
    assert not (tmp_path / "ran").exists()


def test_an_old_npz_model_file_says_to_retrain(tmp_path):
    old = tmp_path / "tactile_knn.npz"
    with open(old, "wb") as f:
        np.savez(f, metadata_json=np.array("{}"), knn_train=np.zeros((3, 15)))
    with pytest.raises(ModelFileError, match="older Singulate.*retrain"):
        load_model(old)


def test_zip_with_a_damaged_member(model_file, tmp_path):
    bad = tmp_path / "member.skops"
    with zipfile.ZipFile(model_file) as src, zipfile.ZipFile(bad, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            dst.writestr(info, data[:40] if info.filename.endswith(".npy") else data)
    with pytest.raises(ModelFileError, match="member.skops: damaged model file"):
        load_model(bad)


def test_a_forest_with_a_tree_pointing_outside_itself_is_refused(overlapping, tmp_path):
    X, y, _, _ = overlapping
    path = fit_model(X[::3], y[::3], "rf", {"n_estimators": 3}).save(tmp_path / "rf.skops")

    def change(state):
        tree = state["pipeline"].named_steps["classify"].estimators_[1].tree_
        st = tree.__getstate__()
        nodes = st["nodes"].copy()
        nodes["left_child"][0] = 10 ** 6
        st["nodes"] = nodes
        tree.__setstate__(st)
    bad = _rewrite(path, tmp_path / "tree.skops", change)
    with pytest.raises(ModelFileError, match="tree.skops: inconsistent rf model: tree node indices"):
        load_model(bad)


def test_forest_window_search_equals_sklearn_where_the_trees_tie():
    # 4 trees on overlapping, coarsely quantized classes: many readings get 2-2 votes, and
    # equal feature values sit on the thresholds, so the comparisons and the sum order decide
    rng = np.random.default_rng(12)
    X = np.round(rng.normal(0, 2, (800, 15)) + np.repeat(rng.integers(0, 3, (8, 15)), 100, axis=0))
    y = np.repeat(rng.integers(0, 4, 8), 100)
    Xq = np.round(rng.normal(0, 2, (2000, 15)) + X[rng.integers(0, 800, 2000)])
    model = fit_model(X, y, "rf", {"n_estimators": 4, "min_samples_leaf": 3})
    np.testing.assert_array_equal(model.predict(Xq), model.pipeline.predict(model_input(Xq)))


def test_loading_and_saving_a_model_do_not_import_torch(model_file, tmp_path):
    """skops builds its trusted-type list by walking every scikit-learn package, torch's
    array-API shim included: torch (~0.5 GB, seconds with the GIL held) must stay out of a
    station that only uses a tactile model -- and importable by one that wants it."""
    import importlib.util
    import subprocess
    import sys

    if importlib.util.find_spec("torch") is None:
        pytest.skip("torch is not installed here (the test extra installs it): nothing could import it")
    script = (
        "import sys\n"
        "from analysis.classifier import load_model\n"
        f"model = load_model({str(model_file)!r})\n"
        "after_load = 'torch' in sys.modules\n"
        f"model.save({str(tmp_path / 'again.skops')!r})\n"
        "after_save = 'torch' in sys.modules\n"
        "import sklearn.externals.array_api_compat.torch\n"   # the shim is importable again
        "print(after_load, after_save, 'torch' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                         cwd=Path(__file__).resolve().parents[1])
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["False", "False", "True"], "torch imported by load/save: " + out.stdout
