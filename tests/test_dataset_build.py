"""Datasets from episodes and from session logs: labels, groups, corrections, baselines, bad episodes."""

from __future__ import annotations

import numpy as np
import pytest

from analysis.dataset import DatasetError, EpisodeData, dataset_from_episodes, load_dataset
from analysis.logs import SessionLog


def episode(key, label, n=5, value=0.0, cloth="gray_towel", baseline=None):
    b = np.full((n, 15), value, dtype=np.float32) + np.arange(n, dtype=np.float32)[:, None]
    return EpisodeData(key, cloth, label, b, baseline)


def test_every_reading_gets_its_episode_label_and_group():
    ds = dataset_from_episodes([episode("s/1", 2, 3), episode("s/2", 0, 4), episode("s/3", 3, 2)])
    assert ds.X.shape == (9, 15) and ds.X.dtype == np.float32
    np.testing.assert_array_equal(ds.y, [2, 2, 2, 0, 0, 0, 0, 3, 3])
    np.testing.assert_array_equal(ds.groups, [0, 0, 0, 1, 1, 1, 1, 2, 2])
    assert ds.episode_ids == ("s/1", "s/2", "s/3")
    np.testing.assert_array_equal(ds.episode_labels, [2, 0, 3])
    s = ds.summary()
    assert s["episodes_per_class"] == {"0": 1, "2": 1, "3": 1}
    assert s["readings_per_class"] == {"0": 4, "2": 3, "3": 2}


def test_unusable_episodes_are_skipped_and_counted_good_ones_kept():
    bad_shape = EpisodeData("s/4", "gray_towel", 1, np.zeros((3, 14)), None)
    nonfinite = episode("s/5", 1, 4)
    nonfinite.b[1, 3] = np.nan
    ds = dataset_from_episodes([episode("s/1", None), episode("s/2", 1, 0), episode("s/3", 7), bad_shape,
                                nonfinite, episode("s/6", 2, 2)])
    assert ds.episode_ids == ("s/5", "s/6")
    assert ds.n_readings == 3 + 2
    assert ds.skipped == {"unlabelled": 1, "no_readings": 1, "bad_label": 1, "bad_shape": 1,
                          "nonfinite_readings": 1}
    assert any("s/4" in p and "shape" in p for p in ds.problems)
    assert any("s/5" in p and "non-finite" in p for p in ds.problems)


def test_nothing_usable_is_a_clear_error():
    with pytest.raises(DatasetError, match="no usable labelled episodes.*unlabelled: 1"):
        dataset_from_episodes([episode("s/1", None)])
    with pytest.raises(DatasetError, match="of cloth white_towel"):
        dataset_from_episodes([episode("s/1", 1)], cloth="white_towel")


def test_each_episode_keeps_its_baseline_mean_and_a_tared_model_skips_those_without():
    base = np.stack([np.full(15, 100.0), np.full(15, 300.0)]).astype(np.float32)   # mean 200
    ds = dataset_from_episodes([episode("s/1", 1, 2, value=250.0, baseline=base),
                                episode("s/2", 2, 2, value=10.0, baseline=None),
                                episode("s/3", 3, 2, value=5.0, baseline=np.zeros((0, 15)))])
    np.testing.assert_allclose(ds.X[:, 0], [250.0, 251.0, 10.0, 11.0, 5.0, 6.0])     # readings stay raw
    np.testing.assert_allclose(ds.episode_baseline[0], 200.0)
    assert np.isnan(ds.episode_baseline[1:]).all()
    inputs = ds.inputs()
    assert inputs.shape == (6, 30)
    np.testing.assert_allclose(inputs[:2, 15:], 200.0)
    with_base = ds.with_baselines()
    assert with_base.episode_ids == ("s/1",) and with_base.skipped == {"no_baseline": 2}
    assert any("s/2" in p and "baseline" in p for p in with_base.problems)
    with pytest.raises(DatasetError, match="no episode has baseline readings"):
        dataset_from_episodes([episode("s/2", 2, 2)]).with_baselines()


def test_select_cloth_and_episodes():
    ds = dataset_from_episodes([episode("a/1", 1, cloth="gray_towel"), episode("a/2", 2, cloth="white_towel"),
                                episode("a/3", 3, cloth="gray_towel")])
    g = ds.select_cloth("gray_towel")
    assert g.episode_ids == ("a/1", "a/3") and set(g.cloth) == {"gray_towel"}
    np.testing.assert_array_equal(np.unique(g.groups), [0, 1])
    with pytest.raises(DatasetError, match="cloths present: gray_towel, white_towel"):
        ds.select_cloth("patterned")


def write_log(root, cloth="gray_towel"):
    log = SessionLog.create(root, cloth=cloth, operator="test")
    ids = []
    rng = np.random.default_rng(0)
    for i, label in enumerate([0, 1, 2, 3, 1]):
        b = (rng.normal(100 * label, 1, (6, 15))).astype(np.float32)
        rec = {"type": "episode", "cloth": cloth, "intended_layers": label, "height_m": 0.235, "label": label,
               "readings": {"b": b, "temp": np.full((6, 5), 25, np.float32),
                            "t_mono": np.arange(6.0), "t_wall": np.arange(6.0)},
               "baseline": {"b": np.full((3, 15), 7.0, np.float32), "temp": np.full((3, 5), 25, np.float32),
                            "t_mono": np.arange(3.0), "t_wall": np.arange(3.0)},
               "t_close": 0.0, "t_open": 1.0}
        ids.append(log.append(rec))
    log.append({"type": "label", "episode": ids[4], "label": 2})          # relabel: the last one wins
    log.append({"type": "discard", "episode": ids[0], "reason": "no contact"})
    log.close()
    return ids


def test_load_dataset_uses_effective_labels_and_leaves_out_discarded(tmp_path):
    write_log(tmp_path)
    ds = load_dataset(tmp_path)
    assert ds.n_episodes == 4
    np.testing.assert_array_equal(ds.episode_labels, [1, 2, 3, 2])
    assert ds.n_readings == 24
    np.testing.assert_allclose(ds.episode_baseline, 7.0)          # the log's baseline readings, averaged
    assert load_dataset(tmp_path, cloth="gray_towel").n_episodes == 4
    with pytest.raises(DatasetError):
        load_dataset(tmp_path, cloth="white_towel")


def test_load_dataset_missing_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothere"):
        load_dataset(tmp_path / "nothere")
