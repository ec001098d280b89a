"""Datasets for the tactile classifiers: readings, labels and episode groups from the logs.

Every reading of an episode gets the episode's *effective* label (the last
relabel wins; discarded episodes are left out — both resolved by
``analysis.logs``). ``groups`` holds each reading's episode index, so
cross-validation can split by episode.

Readings stay raw: each episode keeps the mean of its own pre-contact
``baseline`` readings beside them (``episode_baseline``), and a model that
tares subtracts it inside its pipeline (``analysis.classifier``), exactly as
the station's attempts are tared. A tared model needs episodes with a
baseline: ``Dataset.with_baselines()`` leaves the others out and **counts**
them (``skipped["no_baseline"]``) rather than failing: an imported dataset may
have a few presses without rest rows, and one such episode should not block
training on the others. If nothing is left, it is an error.
"""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from analysis.classifier import LAYER_CLASSES, N_FEATURES, data_hash, model_input


class DatasetError(Exception):
    """No usable readings, or a request the data cannot satisfy (names what is missing)."""


@dataclass(frozen=True)
class EpisodeData:
    """One labelled episode as the dataset builder needs it."""

    key: str
    cloth: str
    label: int | None
    b: np.ndarray                 # (n, 15) readings while closed
    baseline: np.ndarray | None   # (m, 15) readings just before contact, or None


@dataclass(frozen=True)
class Dataset:
    """Readings with labels and episode groups.

    Attributes
    ----------
    X : (n, 15) float32, raw readings in µT
    y : (n,) int64, layers 0-3
    groups : (n,) int64, index into ``episode_ids``
    cloth : (n,) str
    episode_ids : episode keys (``SESSION/ID``), one per group
    episode_labels : (n_episodes,) int64
    episode_cloth : cloth per episode
    episode_baseline : (n_episodes, 15) float64, mean of each episode's baseline
        readings; a NaN row for an episode without any
    skipped : episodes left out, by reason (``unlabelled``, ``no_readings``,
        ``no_baseline``, ``bad_shape``, ``bad_label``) and ``nonfinite_readings``
        (readings dropped from kept episodes)
    problems : one line per skipped episode or dropped reading, naming the episode
    """

    X: np.ndarray
    y: np.ndarray
    groups: np.ndarray
    cloth: np.ndarray
    episode_ids: tuple[str, ...]
    episode_labels: np.ndarray
    episode_cloth: tuple[str, ...]
    episode_baseline: np.ndarray
    skipped: dict = field(default_factory=dict)
    problems: tuple[str, ...] = ()

    @property
    def n_readings(self) -> int:
        return int(self.X.shape[0])

    @property
    def n_episodes(self) -> int:
        return len(self.episode_ids)

    @property
    def classes(self) -> np.ndarray:
        return np.unique(self.y)

    def data_hash(self) -> str:
        return data_hash(self.X, self.y, self.groups)

    def baseline_rows(self) -> np.ndarray:
        """(n, 15) each reading's episode baseline mean (NaN rows where the episode has none)."""
        return self.episode_baseline[self.groups]

    def inputs(self) -> np.ndarray:
        """The model pipeline's input (n, 30): each reading beside its episode's baseline mean."""
        return model_input(self.X, self.baseline_rows())

    def with_baselines(self) -> "Dataset":
        """Only the episodes with baseline readings (what a tared model needs); the others counted."""
        have = np.isfinite(self.episode_baseline).all(axis=1)
        if have.all():
            return self
        lost = [self.episode_ids[i] for i in np.flatnonzero(~have)]
        if not have.any():
            raise DatasetError(f"no episode has baseline readings to tare with ({len(lost)} episodes); "
                               "train without tare (--no-tare)")
        ds = self.select_episodes(np.flatnonzero(have))
        skipped = dict(ds.skipped)
        skipped["no_baseline"] = skipped.get("no_baseline", 0) + len(lost)
        problems = ds.problems + tuple(f"episode {k}: no baseline readings to tare with; skipped" for k in lost)
        return Dataset(**{**ds.__dict__, "skipped": skipped, "problems": problems})

    def select_episodes(self, episodes: Sequence[int] | np.ndarray) -> "Dataset":
        """The dataset restricted to the given episode indices, renumbered in index order."""
        keep = np.unique(np.asarray(episodes, dtype=np.int64))
        rows = np.flatnonzero(np.isin(self.groups, keep))
        remap = np.full(self.n_episodes, -1, dtype=np.int64)
        remap[keep] = np.arange(keep.size)
        return Dataset(self.X[rows], self.y[rows], remap[self.groups[rows]], self.cloth[rows],
                       tuple(self.episode_ids[i] for i in keep), self.episode_labels[keep],
                       tuple(self.episode_cloth[i] for i in keep), self.episode_baseline[keep],
                       dict(self.skipped), self.problems)

    def select_cloth(self, cloth: str | Iterable[str]) -> "Dataset":
        wanted = {cloth} if isinstance(cloth, str) else set(cloth)
        eps = [i for i, c in enumerate(self.episode_cloth) if c in wanted]
        if not eps:
            have = ", ".join(sorted(set(self.episode_cloth))) or "none"
            raise DatasetError(f"no episodes of cloth {', '.join(sorted(wanted))} (cloths present: {have})")
        return self.select_episodes(eps)

    def summary(self) -> dict:
        """Episodes and readings per class, overall and per cloth (JSON-ready)."""
        def count(labels, weights=None):
            c = Counter()
            for lab, w in zip(labels, weights if weights is not None else [1] * len(labels)):
                c[int(lab)] += int(w)
            return {str(k): c[k] for k in sorted(c)}

        per_ep = np.bincount(self.groups, minlength=self.n_episodes)
        by_cloth = {}
        for name in sorted(set(self.episode_cloth)):
            eps = [i for i, c in enumerate(self.episode_cloth) if c == name]
            by_cloth[name] = {"episodes": count(self.episode_labels[eps]),
                              "readings": count(self.episode_labels[eps], per_ep[eps])}
        return {"episodes": self.n_episodes, "readings": self.n_readings,
                "episodes_per_class": count(self.episode_labels),
                "readings_per_class": count(self.episode_labels, per_ep),
                "by_cloth": by_cloth,
                "episodes_without_baseline": int((~np.isfinite(self.episode_baseline).all(axis=1)).sum()),
                "skipped": dict(self.skipped), "data_hash": self.data_hash()}


def dataset_from_episodes(episodes: Iterable[EpisodeData], cloth: str | Iterable[str] | None = None
                          ) -> Dataset:
    """Build a dataset from labelled episodes (the array-level core of ``load_dataset``).

    Unusable episodes are skipped and counted by reason; non-finite readings
    are dropped and counted; everything good is kept.
    """
    wanted = None if cloth is None else ({cloth} if isinstance(cloth, str) else set(cloth))
    skipped: Counter = Counter()
    problems: list[str] = []
    Xs, ys, gs, keys, labels, cloths, bases = [], [], [], [], [], [], []
    for ep in episodes:
        if wanted is not None and ep.cloth not in wanted:
            continue
        if ep.label is None:
            skipped["unlabelled"] += 1
            continue
        if int(ep.label) not in LAYER_CLASSES:
            skipped["bad_label"] += 1
            problems.append(f"episode {ep.key}: label {ep.label!r} is not one of {LAYER_CLASSES}; skipped")
            continue
        b = np.asarray(ep.b) if ep.b is not None else np.empty((0, N_FEATURES))
        if b.ndim != 2 or b.shape[1] != N_FEATURES:
            skipped["bad_shape"] += 1
            problems.append(f"episode {ep.key}: readings have shape {b.shape}, expected (n, {N_FEATURES}); skipped")
            continue
        finite = np.isfinite(b).all(axis=1)
        if not finite.all():
            skipped["nonfinite_readings"] += int((~finite).sum())
            problems.append(f"episode {ep.key}: dropped {int((~finite).sum())} non-finite reading(s)")
            b = b[finite]
        if b.shape[0] == 0:
            skipped["no_readings"] += 1
            continue
        b = b.astype(np.float32)
        base = np.asarray(ep.baseline, dtype=np.float64) if ep.baseline is not None else np.empty((0, N_FEATURES))
        if base.ndim == 2 and base.shape[1] == N_FEATURES:
            base = base[np.isfinite(base).all(axis=1)]
        have_base = base.ndim == 2 and base.shape[1] == N_FEATURES and base.shape[0] > 0
        bases.append(base.mean(axis=0) if have_base else np.full(N_FEATURES, np.nan))
        gi = len(keys)
        keys.append(ep.key)
        labels.append(int(ep.label))
        cloths.append(str(ep.cloth))
        Xs.append(b)
        ys.append(np.full(b.shape[0], int(ep.label), dtype=np.int64))
        gs.append(np.full(b.shape[0], gi, dtype=np.int64))
    if not keys:
        what = "" if wanted is None else f" of cloth {', '.join(sorted(wanted))}"
        detail = ", ".join(f"{k}: {v}" for k, v in sorted(skipped.items())) or "no episodes found"
        raise DatasetError(f"no usable labelled episodes{what} ({detail})")
    X = np.concatenate(Xs)
    groups = np.concatenate(gs)
    return Dataset(X=X, y=np.concatenate(ys), groups=groups,
                   cloth=np.asarray(cloths, dtype=str)[groups], episode_ids=tuple(keys),
                   episode_labels=np.asarray(labels, dtype=np.int64), episode_cloth=tuple(cloths),
                   episode_baseline=np.stack(bases), skipped=dict(skipped), problems=tuple(problems))


def load_dataset(logs_dir: str | os.PathLike, cloth: str | Iterable[str] | None = None) -> Dataset:
    """Readings of every labelled, not discarded episode under ``logs_dir``.

    Parameters
    ----------
    logs_dir : a logs folder (or one session folder).
    cloth : keep only episodes of this cloth (or these cloths).

    Raises
    ------
    FileNotFoundError : ``logs_dir`` does not exist.
    DatasetError : no usable episode.
    """
    from analysis.logs import read_logs

    logs = read_logs(logs_dir)
    eps = (EpisodeData(key=e.key, cloth=e.cloth, label=e.label, b=e.readings.get("b"),
                       baseline=e.baseline.get("b")) for e in logs.episodes())
    ds = dataset_from_episodes(eps, cloth=cloth)
    log_problems = tuple(str(p) for p in logs.problems)
    if log_problems:
        ds = Dataset(**{**ds.__dict__, "problems": log_problems + ds.problems})
    return ds
