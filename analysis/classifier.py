"""The tactile classifier: one model object from raw readings (and their baseline) to layers, and its file.

A reading is the 15-D ReSkin vector (Bx, By, Bz of chips 0-4, in chip order).
A model is a scikit-learn ``Pipeline`` of three steps, applied the same way by
training, cross-validation, plots, the station and the studies:

- ``tare`` (:class:`Tare`): the reading minus the mean of its attempt's
  baseline readings (taken just before contact), or the reading as it is;
- ``scale``: ``StandardScaler`` fitted on the training readings;
- ``classify``: ``knn`` (k = 10, ``weights="distance"`` as the original lab's
  code), ``svm`` (RBF ``SVC``), ``lr`` (``LogisticRegression``) or ``rf``
  (``RandomForestClassifier``, 100 trees).

The pipeline's input is each reading beside its baseline mean, (n, 30)
(:func:`model_input`). Callers never build it: :class:`TactileModel` takes raw
readings and the attempt's baseline readings, ``model.predict(b, baseline)``
and ``model.decide(b, baseline)``; whether it tares is the model's business
(``model.tares``).

Predictions are the pipeline's own, except kNN's: an exact index over the
standardized training readings (:class:`_ChunkIndex`, for the station's
160-reading windows), whose predictions the tests prove equal to the
pipeline's. Model files are skops archives (no pickle): :func:`load_model`
accepts only the types a model holds (``TRUSTED_TYPES``), see docs/classifiers.md.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import zipfile
from dataclasses import dataclass, field
from importlib import metadata as _metadata
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin

FEATURE_NAMES = tuple(f"{axis}{chip}" for chip in range(5) for axis in ("Bx", "By", "Bz"))
N_FEATURES = len(FEATURE_NAMES)
# Bump when the meaning or order of the 15 features changes: old model files then refuse to load.
FEATURE_LAYOUT_VERSION = 1
LAYER_CLASSES = (0, 1, 2, 3)
MODEL_KINDS = ("knn", "svm", "lr", "rf")
FILE_FORMAT = "singulate-tactile-model"
FILE_FORMAT_VERSION = 2          # 1 was .npz arrays with our own predictors
MODEL_SUFFIX = ".skops"

DEFAULT_PARAMS: dict[str, dict[str, Any]] = {
    "knn": {"n_neighbors": 10, "weights": "distance"},
    "svm": {"C": 1.0, "gamma": "scale"},
    "lr": {"C": 1.0, "max_iter": 1000},
    "rf": {"n_estimators": 100, "max_depth": None, "min_samples_leaf": 1, "random_state": 0},
}

#: Types a model file may hold beyond skops' defaults (scikit-learn's estimators, numpy arrays,
#: builtins): our tare step and the random forest's trees. Anything else refuses to load.
TRUSTED_TYPES = ["analysis.classifier.Tare", "sklearn.tree._tree.Tree"]

# The classifier step of each kind, by class name (checked at load).
_CLASSIFIER_CLASS = {"knn": "KNeighborsClassifier", "svm": "SVC", "lr": "LogisticRegression",
                     "rf": "RandomForestClassifier"}


class ModelFileError(Exception):
    """A model file that is missing, corrupt, not a model, or made for another feature layout."""

    def __init__(self, path: str | os.PathLike, reason: str):
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"model file {self.path}: {reason}")


def software_version() -> str:
    try:
        return _metadata.version("singulate")
    except _metadata.PackageNotFoundError:  # running from a source tree without install
        return "unknown"


def data_hash(X: np.ndarray, y: np.ndarray, groups: np.ndarray | None = None) -> str:
    """sha256 of the training readings, labels and episode groups (in order)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(X, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(y, dtype=np.int64).tobytes())
    if groups is not None:
        h.update(np.ascontiguousarray(groups, dtype=np.int64).tobytes())
    return "sha256:" + h.hexdigest()


def as_readings(B, where: str = "readings") -> np.ndarray:
    """Check a (n, 15) batch of readings and return it as float64."""
    B = np.asarray(B)
    if B.ndim == 1 and B.shape[0] == N_FEATURES:
        B = B[None, :]
    if B.ndim != 2 or B.shape[1] != N_FEATURES:
        raise ValueError(f"{where}: expected shape (n, {N_FEATURES}), got {B.shape}")
    B = B.astype(np.float64, copy=False)
    if not np.isfinite(B).all():
        bad = int(np.flatnonzero(~np.isfinite(B).all(axis=1))[0])
        raise ValueError(f"{where}: reading {bad} is not finite")
    return B


# --------------------------------------------------------------------------- the tare step

def baseline_mean(baseline) -> np.ndarray:
    """Mean (15,) of an attempt's baseline readings (m, 15), over the finite ones; ValueError if none."""
    base = np.asarray(baseline, dtype=np.float64)
    if base.ndim == 1 and base.shape[0] == N_FEATURES:
        base = base[None, :]
    if base.ndim != 2 or base.shape[1] != N_FEATURES:
        raise ValueError(f"baseline: expected shape (m, {N_FEATURES}), got {base.shape}")
    base = base[np.isfinite(base).all(axis=1)]
    if base.shape[0] == 0:
        raise ValueError("baseline: no finite baseline readings to tare with")
    return base.mean(axis=0)


def model_input(readings, baseline_means=None) -> np.ndarray:
    """The pipeline's input (n, 30): each reading beside its baseline mean (NaN where there is none).

    ``baseline_means`` is one mean (15,) for the whole batch, one per reading (n, 15), or None.
    """
    B = as_readings(readings)
    out = np.empty((B.shape[0], 2 * N_FEATURES))
    out[:, :N_FEATURES] = B
    out[:, N_FEATURES:] = np.nan if baseline_means is None else np.asarray(baseline_means, dtype=np.float64)
    return out


class Tare(TransformerMixin, BaseEstimator):
    """The pipeline's first step: (n, 30) reading | baseline mean -> (n, 15) reading minus baseline.

    ``subtract=False`` passes the reading through (an untared model ignores the baseline).
    Stateless: fitting only checks the input.
    """

    def __init__(self, subtract: bool = True):
        self.subtract = subtract

    def fit(self, X, y=None):
        self.n_features_in_ = self._check(X).shape[1]
        return self

    def transform(self, X):
        X = self._check(X)
        if not self.subtract:
            return np.ascontiguousarray(X[:, :N_FEATURES])
        T = X[:, :N_FEATURES] - X[:, N_FEATURES:]
        if not np.isfinite(T).all():
            bad = int(np.flatnonzero(~np.isfinite(T).all(axis=1))[0])
            raise ValueError(f"tare: reading {bad} has no baseline to tare with")
        return T

    @staticmethod
    def _check(X) -> np.ndarray:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != 2 * N_FEATURES:
            raise ValueError(f"tare: expected (n, {2 * N_FEATURES}) readings beside their baseline mean, "
                             f"got {X.shape}")
        return X


def make_params(kind: str, **overrides) -> dict:
    if kind not in MODEL_KINDS:
        raise ValueError(f"unknown model kind {kind!r}; choose one of {', '.join(MODEL_KINDS)}")
    params = dict(DEFAULT_PARAMS[kind])
    for key, value in overrides.items():
        if value is None:
            continue
        if key not in params:
            raise ValueError(f"model kind {kind!r} has no parameter {key!r}")
        params[key] = value
    if kind == "knn":
        if params["weights"] not in ("distance", "uniform"):
            raise ValueError(f"knn weights must be 'distance' or 'uniform', got {params['weights']!r}")
        if not isinstance(params["n_neighbors"], (int, np.integer)) or params["n_neighbors"] < 1:
            raise ValueError(f"knn needs k >= 1 neighbours, got {params['n_neighbors']!r}")
    return params


def model_pipeline(kind: str = "knn", params: dict | None = None, tare: bool = False):
    """The unfitted pipeline ``tare -> scale -> classify`` of a model kind (what ``fit_model`` fits)."""
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.linear_model import LogisticRegression
    from sklearn.neighbors import KNeighborsClassifier
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    p = make_params(kind, **(params or {}))
    est = {
        "knn": lambda: KNeighborsClassifier(n_neighbors=p["n_neighbors"], weights=p["weights"],
                                            algorithm="brute"),
        "svm": lambda: SVC(kernel="rbf", C=p["C"], gamma=p["gamma"]),
        "lr": lambda: LogisticRegression(C=p["C"], max_iter=p["max_iter"]),
        "rf": lambda: RandomForestClassifier(n_estimators=p["n_estimators"], max_depth=p["max_depth"],
                                             min_samples_leaf=p["min_samples_leaf"],
                                             random_state=p["random_state"]),
    }[kind]()
    return Pipeline([("tare", Tare(subtract=bool(tare))), ("scale", StandardScaler()), ("classify", est)])


# --------------------------------------------------------------------------- kNN

def knn_neighbors(train: np.ndarray, query: np.ndarray, k: int,
                  train_sqnorm: np.ndarray | None = None, block: int = 512):
    """Exact k nearest training points of each query point.

    Distances are Euclidean in float64 computed from coordinate differences;
    a BLAS pass (``|a|^2 + |b|^2 - 2ab``) only pre-selects candidates, with a
    margin wider than its rounding error, so the result is exact. Equal
    distances are ordered by training index (sklearn's brute force keeps the
    earlier index at the k-th place too).

    Returns
    -------
    dist : (n_query, k) float64, ascending
    idx : (n_query, k) int64 indices into ``train``
    """
    n_train = train.shape[0]
    if n_train < k:
        raise ValueError(f"kNN needs at least k={k} training readings, got {n_train}")
    if train_sqnorm is None:
        train_sqnorm = np.einsum("ij,ij->i", train, train)
    tmax = float(train_sqnorm.max()) if n_train else 0.0
    n_q = query.shape[0]
    out_d = np.empty((n_q, k))
    out_i = np.empty((n_q, k), dtype=np.int64)
    for s in range(0, n_q, block):
        q = query[s:s + block]
        qn = np.einsum("ij,ij->i", q, q)
        approx = q @ train.T
        approx *= -2.0
        approx += qn[:, None]
        approx += train_sqnorm[None, :]
        if k < n_train:
            kth = np.partition(approx, k - 1, axis=1)[:, k - 1]
        else:
            kth = approx.max(axis=1)
        # rounding error of the BLAS form is ~ eps * (|a|^2 + |b|^2) per term; be generous
        slack = 1e-9 * (qn + tmax) + 1e-300
        rows, cols = np.nonzero(approx <= (kth + 2.0 * slack)[:, None])
        d2 = q[rows] - train[cols]
        d2 = np.einsum("ij,ij->i", d2, d2)
        order = np.lexsort((cols, d2, rows))
        rows, cols, d2 = rows[order], cols[order], d2[order]
        starts = np.searchsorted(rows, np.arange(q.shape[0]))
        take = (starts[:, None] + np.arange(k)[None, :])
        out_d[s:s + block] = np.sqrt(d2[take])
        out_i[s:s + block] = cols[take]
    return out_d, out_i


def knn_vote(neigh_dist: np.ndarray, neigh_label_idx: np.ndarray, n_classes: int,
             weights: str) -> np.ndarray:
    """Class index per row from its neighbours, as sklearn's ``KNeighborsClassifier`` votes.

    ``distance``: each neighbour weighs 1/d; a row with a neighbour at distance
    0 counts only those. ``uniform``: plain counts. Ties go to the lowest class.
    """
    if weights == "uniform":
        w = np.ones_like(neigh_dist)
    else:
        with np.errstate(divide="ignore"):
            w = 1.0 / neigh_dist
        inf = np.isinf(w)
        inf_row = inf.any(axis=1)
        w[inf_row] = inf[inf_row]
    scores = np.stack([np.sum(w * (neigh_label_idx == c), axis=1) for c in range(n_classes)], axis=1)
    return np.argmax(scores, axis=1)


_BLAS = None


def _blas_controller():
    """One threadpoolctl controller per process (finding the BLAS libraries takes tens of ms).

    The window search makes small products: one BLAS thread is faster than two
    fighting over a shared machine, so searches run with BLAS limited to one thread.
    """
    global _BLAS
    if _BLAS is None:
        from threadpoolctl import ThreadpoolController

        _BLAS = ThreadpoolController()
    return _BLAS


class _ChunkIndex:
    """Exact kNN over training readings kept in recording order, for windows of a few hundred readings.

    Consecutive training readings (one episode's) sit close together: they are
    grouped in chunks of 8 with a centre and a radius. For each query reading,
    the exact distances to the chunks nearest the window bound its k-th
    neighbour distance (any k training points do); the triangle inequality
    then rules out every chunk whose centre is farther than that bound plus
    its radius. The remaining readings get exact float64 distances, ordered by
    (distance, training index). Bounds carry a margin for rounding, so the
    answer is the brute-force one, only faster when the data are clustered.
    """

    def __init__(self, train: np.ndarray, sqnorm: np.ndarray, chunk: int = 8):
        n = train.shape[0]
        self.train, self.sqnorm = train, sqnorm
        self.start = np.arange(0, n, chunk)
        size = np.diff(np.r_[self.start, n])
        self.slots = self.start[:, None] + np.arange(chunk)[None, :]
        self.ok = self.slots < n
        self.slots = np.where(self.ok, self.slots, 0)
        self.centre = np.add.reduceat(train, self.start, axis=0) / size[:, None]
        off = train - np.repeat(self.centre, size, axis=0)
        self.radius = np.sqrt(np.maximum.reduceat(np.einsum("ij,ij->i", off, off), self.start))
        self.c_sq = np.einsum("ij,ij->i", self.centre, self.centre)
        self.c_aug = np.hstack([-2.0 * self.centre, self.c_sq[:, None]])
        self.t_aug = np.hstack([-2.0 * train, sqnorm[:, None]])
        r = self.radius
        self.c_filter = np.hstack([-2.0 * self.centre, (self.c_sq - r * r)[:, None], np.ones((r.size, 1)),
                                   -2.0 * r[:, None]])
        self.r_max = float(r.max()) if r.size else 0.0
        self._blas = _blas_controller()

    def neighbors(self, Z: np.ndarray, k: int, probe: int = 8):
        with self._blas.limit(limits=1, user_api="blas"):
            return self._neighbors(Z, k, probe)

    def _neighbors(self, Z, k, probe):
        zq = np.einsum("ij,ij->i", Z, Z)
        q_aug = np.hstack([Z, np.ones((Z.shape[0], 1))])
        # window level: its centre w and radius R; the chunks nearest w are the probe
        w = np.median(Z, axis=0)
        dw = self.centre - w
        dw = np.sqrt(np.einsum("ij,ij->i", dw, dw))
        R = float(np.sqrt(((Z - w) ** 2).sum(axis=1).max()))
        n_probe = min(probe, dw.size)
        pc = np.argpartition(dw, n_probe - 1)[:n_probe] if dw.size > n_probe else np.arange(dw.size)
        prow = self.slots[pc][self.ok[pc]]
        if prow.size < k:
            return knn_neighbors(self.train, Z, k, self.sqnorm)
        diff = Z[:, None, :] - self.train[prow][None, :, :]
        pd2 = np.einsum("abc,abc->ab", diff, diff)
        ub2 = np.partition(pd2, k - 1, axis=1)[:, k - 1] if prow.size > k else pd2.max(axis=1)
        ub = np.sqrt(ub2) * (1 + 1e-9) + 1e-12
        # a chunk can hold a neighbour of some reading only if |w - c_t| - R - r_t <= max bound
        tc = np.flatnonzero(dw - R - self.radius <= (float(ub.max()) + R * 1e-9) * (1 + 1e-9) + 1e-9)
        # per reading: |z - c_t|^2 - (ub + r_t)^2 <= 0, written as one product
        za = np.hstack([Z, np.ones((Z.shape[0], 1)), (zq - ub * ub)[:, None], ub[:, None]])
        slack = 1e-9 * (zq.max() + self.c_sq.max() + float(ub.max()) ** 2 + self.r_max ** 2) + 1e-12
        near = (za @ self.c_filter[tc].T) <= slack                  # (readings, chunks) that may hold one
        # readings far from the window's probe (the fingers still closing) keep most chunks: they
        # go to brute force alone, instead of making every reading compare against all of them
        hard = near.sum(axis=1) > max(self.HARD_FRACTION * self.start.size, 4 * probe)
        if hard.any():
            easy = np.flatnonzero(~hard)
            d_out = np.empty((Z.shape[0], k))
            i_out = np.empty((Z.shape[0], k), dtype=np.int64)
            d_out[hard], i_out[hard] = knn_neighbors(self.train, Z[hard], k, self.sqnorm)
            if easy.size:
                d_out[easy], i_out[easy] = self._exact(Z[easy], zq[easy], q_aug[easy], ub2[easy], k,
                                                       tc[near[easy].any(axis=0)])
            return d_out, i_out
        return self._exact(Z, zq, q_aug, ub2, k, tc[near.any(axis=0)])

    #: A reading whose bound leaves more than this fraction of the chunks is searched by brute force.
    HARD_FRACTION = 0.25    # with probe 8: tared windows 4.8 -> 2.5 ms median (bench_predict data)

    def _exact(self, Z, zq, q_aug, ub2, k, tc):
        """Exact k nearest of each reading among the readings of chunks ``tc`` (which hold them)."""
        cand = self.slots[tc][self.ok[tc]]
        part = q_aug @ self.t_aug[cand].T
        lim = ub2 - zq + 1e-9 * (zq + self.sqnorm[cand].max()) + 1e-300
        hit = np.flatnonzero(part <= lim[:, None])
        r, c = hit // cand.size, cand[hit % cand.size]
        d = Z[r] - self.train[c]
        d2 = np.einsum("ij,ij->i", d, d)
        # hits come row by row, each row in increasing training index (cand is sorted), so a
        # stable sort by distance within rows orders equal distances by index
        first = np.searchsorted(r, np.arange(Z.shape[0]))
        count = np.diff(np.r_[first, r.size])
        D = np.full((Z.shape[0], int(count.max())), np.inf)
        C = np.zeros(D.shape, dtype=np.int64)
        pos = np.arange(r.size) - first[r]
        D[r, pos] = d2
        C[r, pos] = c
        o = np.argsort(D, axis=1, kind="stable")[:, :k]
        return np.sqrt(np.take_along_axis(D, o, 1)), np.take_along_axis(C, o, 1)


class _KnnIndex:
    """The kNN window search: exact neighbours among the standardized training readings, voted as sklearn.

    Holds its own copy of the standardized training readings (the pipeline's
    kNN keeps them in private attributes, which we do not read); predictions
    equal the pipeline's (tests/test_classifier_models.py).
    """

    def __init__(self, train: np.ndarray, label_idx: np.ndarray, n_neighbors: int, weights: str,
                 n_classes: int):
        self.train = np.ascontiguousarray(train, dtype=np.float64)
        self.label_idx = np.asarray(label_idx, dtype=np.int64)
        self.k = int(n_neighbors)
        self.weights = weights
        self.n_classes = int(n_classes)
        self.sqnorm = np.einsum("ij,ij->i", self.train, self.train)
        # built at load, so the first trial waits for nothing
        self.chunks = _ChunkIndex(self.train, self.sqnorm) if self.train.shape[0] >= 8 * self.k else None

    def predict_index(self, Z: np.ndarray) -> np.ndarray:
        if self.chunks is None or Z.shape[0] * self.train.shape[0] < 200_000:
            d, nb = knn_neighbors(self.train, Z, self.k, self.sqnorm)
        else:
            d, nb = self.chunks.neighbors(Z, self.k)
        return knn_vote(d, self.label_idx[nb], self.n_classes, self.weights)


class _ForestIndex:
    """The random forest's trees in flat arrays (from their public ``tree_`` attributes), walked all at once.

    sklearn's own ``predict`` walks the 100 trees one call each (~5 ms for a
    160-reading window); this walks every (reading, tree) pair together. Same
    float32 comparisons, same per-leaf normalization, probabilities summed
    tree by tree in order: the tests prove the predictions equal the pipeline's.
    Children indices are global (-1 = leaf).
    """

    def __init__(self, forest):
        feats, thrs, lefts, rights, probas, roots = [], [], [], [], [], []
        offset = 0
        n_cls = len(forest.classes_)
        for tree in forest.estimators_:
            t = tree.tree_
            leaf = t.children_left == -1
            roots.append(offset)
            feats.append(np.where(leaf, 0, t.feature))
            thrs.append(t.threshold)
            lefts.append(np.where(leaf, -1, t.children_left + offset))
            rights.append(np.where(leaf, -1, t.children_right + offset))
            # the same normalization DecisionTreeClassifier.predict_proba applies
            v = t.value[:, 0, :n_cls].astype(np.float64)
            norm = v.sum(axis=1)[:, None]
            norm[norm == 0.0] = 1.0
            probas.append(v / norm)
            offset += t.node_count
        self.feature = np.concatenate(feats).astype(np.int64)
        self.threshold = np.concatenate(thrs).astype(np.float64)
        self.left = np.concatenate(lefts).astype(np.int64)
        self.right = np.concatenate(rights).astype(np.int64)
        self.proba = np.concatenate(probas)
        self.roots = np.asarray(roots, dtype=np.int64)

    def leaves(self, Z: np.ndarray) -> np.ndarray:
        # sklearn's trees compare float32 features against float64 thresholds
        Xf = np.asarray(Z, dtype=np.float32)
        n, n_trees = Xf.shape[0], self.roots.size
        node = np.tile(self.roots, n)                    # (reading, tree) pairs, flat
        # only the pairs still inside a tree move on, and the list of them shrinks as they reach leaves
        at = np.flatnonzero(self.left[node] != -1)
        x_at = Xf.ravel()
        n_feat = Xf.shape[1]
        while at.size:
            nd = node[at]
            go_left = x_at[(at // n_trees) * n_feat + self.feature[nd]] <= self.threshold[nd]
            nxt = np.where(go_left, self.left[nd], self.right[nd])
            node[at] = nxt
            at = at[self.left[nxt] != -1]
        return node.reshape(n, n_trees)

    def predict_index(self, Z: np.ndarray) -> np.ndarray:
        node = self.leaves(Z)
        acc = np.zeros((Z.shape[0], self.proba.shape[1]))
        for t in range(node.shape[1]):  # summed tree by tree, in order, as sklearn does
            acc += self.proba[node[:, t]]
        acc /= node.shape[1]
        return np.argmax(acc, axis=1)


# --------------------------------------------------------------------------- the model

@dataclass(frozen=True)
class Decision:
    """The window decision of one grasp attempt.

    ``mode`` is the most frequent per-reading prediction; a tie goes to the
    fewest layers among the tied classes (deterministic, and the cautious
    choice: the policy then goes deeper rather than lifting on a guess).
    ``counts[c]`` is how many readings were predicted c layers (c = 0..3).
    """

    mode: int
    counts: tuple[int, ...]
    predictions: np.ndarray = field(repr=False)

    def to_record(self) -> dict:
        """The fields of an ``attempt`` log record this decision fills."""
        return {"predictions": [int(p) for p in self.predictions], "counts": list(self.counts),
                "decision": int(self.mode)}


class TactileModel:
    """A fitted tactile classifier: raw readings and their baseline in, layers out.

    ``pipeline`` is the fitted scikit-learn pipeline (tare, scale, classify);
    ``metadata`` the JSON-ready description of the model and its training data.
    """

    def __init__(self, pipeline, metadata: dict, knn_index: _KnnIndex | None = None):
        self.pipeline = pipeline
        self.metadata = metadata
        self.kind = metadata["kind"]
        self.classes = np.asarray(pipeline.classes_, dtype=np.int64)
        self._features = pipeline[:-1]          # tare + scale, the pipeline's own fitted steps
        self._knn = knn_index
        # the window searches proven equal to the pipeline: kNN's (its own copy of the training
        # set) and the forest's (its trees' public arrays); SVM and LR predict through the pipeline
        self._index = knn_index if knn_index is not None else \
            _ForestIndex(pipeline.named_steps["classify"]) if self.kind == "rf" else None

    @property
    def params(self) -> dict:
        return dict(self.metadata.get("params", {}))

    @property
    def tares(self) -> bool:
        """Whether the model subtracts the attempt's baseline mean (its pipeline's tare step)."""
        return bool(self.pipeline.named_steps["tare"].subtract)

    def _inputs(self, readings, baseline) -> np.ndarray:
        if not self.tares:
            return model_input(readings)
        if baseline is None:
            raise ValueError("this model tares: give the attempt's baseline readings (taken just before contact)")
        return model_input(readings, baseline_mean(baseline))

    def predict(self, readings, baseline=None) -> np.ndarray:
        """Class (number of layers) of each reading (n, 15), given the attempt's baseline readings (m, 15)."""
        X = self._inputs(readings, baseline)
        if X.shape[0] == 0:
            return np.empty(0, dtype=np.int64)
        if self._index is not None:
            return self.classes[self._index.predict_index(self._features.transform(X))]
        return np.asarray(self.pipeline.predict(X), dtype=np.int64)

    def decide(self, readings, baseline=None) -> Decision:
        """The window decision: mode of the per-reading predictions (see ``Decision``)."""
        pred = self.predict(readings, baseline)
        if pred.size == 0:
            raise ValueError("decide: the window holds no readings")
        counts = np.bincount(pred, minlength=len(LAYER_CLASSES))
        return Decision(int(np.argmax(counts)), tuple(int(c) for c in counts), pred)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the model as a skops archive (no pickle); readers never see a half-written file."""
        sio = _skops_io()
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        state = {"format": FILE_FORMAT, "format_version": FILE_FORMAT_VERSION,
                 "metadata_json": json.dumps(self.metadata, sort_keys=True), "pipeline": self.pipeline}
        if self._knn is not None:
            state["knn_train"] = self._knn.train
            state["knn_label_idx"] = self._knn.label_idx
        tmp = path.with_name(path.name + ".tmp")
        sio.dump(state, tmp)
        os.replace(tmp, path)
        return path


def fit_model(X, y, kind: str = "knn", params: dict | None = None, training: dict | None = None, *,
              tare: bool = False, baseline=None) -> TactileModel:
    """Fit a tactile classifier on raw readings.

    Parameters
    ----------
    X : (n, 15) raw readings (µT); y : (n,) classes (layers).
    kind : one of ``MODEL_KINDS``; params : overrides of ``DEFAULT_PARAMS[kind]``.
    training : summary of the training data for the metadata (episodes and
        readings per class and cloth, data hash, ...).
    tare : subtract each reading's baseline mean (then ``baseline`` is required).
    baseline : (n, 15) each reading's baseline mean (its episode's), or None.
    """
    params = make_params(kind, **(params or {}))
    X = as_readings(X, "training readings")
    y = np.asarray(y).astype(np.int64)
    if y.shape != (X.shape[0],):
        raise ValueError(f"training labels: expected shape ({X.shape[0]},), got {y.shape}")
    classes = np.unique(y)
    if classes.size < 2:
        raise ValueError(f"training data holds {classes.size} class(es); a classifier needs at least 2")
    if kind == "knn" and X.shape[0] < params["n_neighbors"]:
        raise ValueError(f"kNN with k={params['n_neighbors']} needs at least that many training readings, "
                         f"got {X.shape[0]}")
    if tare and baseline is None:
        raise ValueError("a tared model needs each training reading's baseline mean")
    inputs = model_input(X, baseline if tare else None)
    pipe = model_pipeline(kind, params, tare).fit(inputs, y)
    knn = None
    if kind == "knn":
        knn = _KnnIndex(pipe[:-1].transform(inputs), np.searchsorted(classes, y), params["n_neighbors"],
                        params["weights"], classes.size)
    import sklearn

    meta = {
        "format": FILE_FORMAT,
        "format_version": FILE_FORMAT_VERSION,
        "feature_layout_version": FEATURE_LAYOUT_VERSION,
        "feature_names": list(FEATURE_NAMES),
        "kind": kind,
        "params": params,
        "tare": bool(tare),
        "classes": [int(c) for c in classes],
        "pipeline": "tare (reading minus its attempt's baseline mean) -> StandardScaler -> "
                    f"{_CLASSIFIER_CLASS[kind]}" if tare else
                    f"tare (off: the reading as it is) -> StandardScaler -> {_CLASSIFIER_CLASS[kind]}",
        "software_version": software_version(),
        "sklearn_version": sklearn.__version__,
        "training": dict(training or {}),
    }
    meta["training"].setdefault("readings", int(X.shape[0]))
    meta["training"].setdefault("data_hash", data_hash(X, y))
    return TactileModel(pipe, meta, knn)


# --------------------------------------------------------------------------- loading

# scikit-learn's array-API shims for other array libraries: importing one imports that library.
_OTHER_ARRAY_SHIMS = tuple(f"sklearn.externals.array_api_compat.{lib}" for lib in ("torch", "cupy", "dask"))


def _skops_io():
    """``skops.io``, imported without importing torch (or cupy, dask) along with it.

    On its first import skops lists scikit-learn's estimators (``all_estimators()``), whose
    ``pkgutil.walk_packages`` imports every sklearn package, the torch shim above included: where
    torch is installed (the image and test extras) that cost the station ~0.5 GB and seconds with
    the GIL held at its first model load. No estimator lives in those shims and the walk skips a
    package whose import raises ImportError, so while skops imports they are marked unimportable
    (None in ``sys.modules``), and afterwards importable again.
    """
    if "skops.io" in sys.modules:
        return sys.modules["skops.io"]
    blocked = [name for name in _OTHER_ARRAY_SHIMS if name not in sys.modules]
    for name in blocked:
        sys.modules[name] = None
    try:
        import skops.io
    finally:
        for name in blocked:
            if name in sys.modules and sys.modules[name] is None:
                del sys.modules[name]
    return skops.io


def load_model(path: str | os.PathLike) -> TactileModel:
    """Load a model file written by ``TactileModel.save``; only ``TRUSTED_TYPES`` are rebuilt.

    Raises
    ------
    ModelFileError
        The file does not exist, is not a model file, holds types a model
        never holds, is damaged, or was made for another feature layout or
        file format (the message says which).
    """
    sio = _skops_io()
    from skops.io.exceptions import UntrustedTypesFoundException

    path = Path(path)
    if not path.exists():
        raise ModelFileError(path, "does not exist")
    if path.is_dir():
        raise ModelFileError(path, "is a directory, not a model file")
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
    except (zipfile.BadZipFile, OSError, ValueError):
        raise ModelFileError(path, "not a model file (a model is a .skops file written by "
                                   "`singulate analysis train`)") from None
    if "metadata_json.npy" in names:
        raise ModelFileError(path, "written by an older Singulate (model file format 1, .npz arrays): "
                                   "retrain it with `singulate analysis train`")
    if "schema.json" not in names:
        raise ModelFileError(path, "not a model file (a zip archive without a skops schema)")
    try:
        state = sio.load(path, trusted=TRUSTED_TYPES)
    except UntrustedTypesFoundException as exc:
        raise ModelFileError(path, f"refused: it holds types a model file never holds ({exc})") from None
    except Exception as exc:  # noqa: BLE001 - any damage inside the archive: one clear line, never a traceback
        raise ModelFileError(path, f"damaged model file ({exc.__class__.__name__}: {exc})") from None
    if not isinstance(state, dict) or state.get("format") != FILE_FORMAT:
        raise ModelFileError(path, "not a model file (it does not describe a Singulate tactile model)")
    if state.get("format_version") != FILE_FORMAT_VERSION:
        raise ModelFileError(path, f"file format version {state.get('format_version')!r}, "
                                   f"this software reads version {FILE_FORMAT_VERSION}")
    try:
        meta = json.loads(state.get("metadata_json", ""))
    except (TypeError, json.JSONDecodeError) as exc:
        raise ModelFileError(path, f"metadata is not valid JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise ModelFileError(path, "metadata is not a JSON object")
    if meta.get("feature_layout_version") != FEATURE_LAYOUT_VERSION or \
            meta.get("feature_names") != list(FEATURE_NAMES):
        raise ModelFileError(path, f"made for feature layout {meta.get('feature_layout_version')!r} "
                                   f"({meta.get('feature_names')}), this software uses layout "
                                   f"{FEATURE_LAYOUT_VERSION}: retrain the model")
    kind = meta.get("kind")
    if kind not in MODEL_KINDS:
        raise ModelFileError(path, f"unknown model kind {kind!r}")
    try:
        params = make_params(kind, **(meta.get("params") or {}))
        pipe = state.get("pipeline")
        _check_pipeline(pipe, kind)
        knn = None
        if kind == "knn":
            classes = np.asarray(pipe.classes_)
            knn = _KnnIndex(state["knn_train"], state["knn_label_idx"], params["n_neighbors"],
                            params["weights"], classes.size)
            _check_knn(knn, pipe, classes.size)
        model = TactileModel(pipe, meta, knn)
        model.predict(pipe.named_steps["scale"].mean_, np.zeros(N_FEATURES))   # fails here, not mid-trial
    except (ValueError, KeyError, TypeError, IndexError, AttributeError) as exc:
        raise ModelFileError(path, f"inconsistent {kind} model: {exc}") from None
    return model


def _check_pipeline(pipe, kind: str) -> None:
    """Structure and shapes through public attributes, so a damaged file fails at load, not mid-trial."""
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler

    if not isinstance(pipe, Pipeline) or [n for n, _ in pipe.steps] != ["tare", "scale", "classify"]:
        raise ValueError("not a tare -> scale -> classify pipeline")
    tare, scale, clf = (s for _, s in pipe.steps)
    if type(tare) is not Tare or type(scale) is not StandardScaler or \
            type(clf).__name__ != _CLASSIFIER_CLASS[kind]:
        raise ValueError(f"steps {[type(s).__name__ for _, s in pipe.steps]}, expected Tare, StandardScaler, "
                         f"{_CLASSIFIER_CLASS[kind]}")
    if np.shape(scale.mean_) != (N_FEATURES,) or np.shape(scale.scale_) != (N_FEATURES,) or \
            clf.n_features_in_ != N_FEATURES:
        raise ValueError("not made for 15 features")
    classes = np.asarray(clf.classes_)
    if classes.ndim != 1 or classes.size < 2 or not set(classes.tolist()) <= set(LAYER_CLASSES):
        raise ValueError(f"classes {classes.tolist()}, expected two or more of {list(LAYER_CLASSES)}")
    if kind == "rf":
        for tree in clf.estimators_:
            t = tree.tree_
            n = t.node_count
            left, right, feat = np.asarray(t.children_left), np.asarray(t.children_right), np.asarray(t.feature)
            inner = left != -1
            if left.shape != (n,) or right.shape != (n,) or feat.shape != (n,) or \
                    ((right == -1) != ~inner).any() or (feat[inner] < 0).any() or \
                    (feat[inner] >= N_FEATURES).any() or (left[inner] >= n).any() or \
                    (right[inner] >= n).any() or (left[inner] <= np.flatnonzero(inner)).any() or \
                    (right[inner] <= np.flatnonzero(inner)).any():
                raise ValueError("tree node indices out of range")
    elif kind == "svm":
        sv, ns = np.asarray(clf.support_vectors_), np.asarray(clf.n_support_)
        if sv.ndim != 2 or sv.shape[1] != N_FEATURES or ns.shape != (classes.size,) or ns.sum() != sv.shape[0] or \
                np.shape(clf.dual_coef_) != (classes.size - 1, sv.shape[0]):
            raise ValueError("support vectors / dual coefficients do not match")
    elif kind == "lr":
        rows = 1 if classes.size == 2 else classes.size
        if np.shape(clf.coef_) != (rows, N_FEATURES) or np.shape(clf.intercept_) != (rows,):
            raise ValueError(f"coef {np.shape(clf.coef_)}, intercept {np.shape(clf.intercept_)}")


def _check_knn(knn: _KnnIndex, pipe, n_classes: int) -> None:
    if knn.train.ndim != 2 or knn.train.shape[1] != N_FEATURES or knn.label_idx.shape != (knn.train.shape[0],):
        raise ValueError(f"training readings {knn.train.shape}, labels {knn.label_idx.shape}")
    if knn.train.shape[0] != pipe.named_steps["classify"].n_samples_fit_:
        raise ValueError("the window index and the pipeline hold different training sets")
    if knn.train.shape[0] < knn.k or knn.label_idx.min() < 0 or knn.label_idx.max() >= n_classes:
        raise ValueError("too few training readings or labels out of range")
