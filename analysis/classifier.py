"""The tactile classifiers: fit, predict, the window decision, and model files.

A reading is the 15-D ReSkin vector (Bx, By, Bz of chips 0-4, in chip order).
Every model standardizes each feature on its training set (sklearn's
``StandardScaler``) and then classifies one reading at a time:

- ``knn``: k nearest neighbours (k = 10, ``weights="distance"`` as the
  original lab's code; ``uniform`` is an option), exact Euclidean distances in
  float64, equal distances ordered by training index (as sklearn's brute force);
- ``svm``: RBF support vector machine (sklearn ``SVC`` defaults, one-vs-one votes);
- ``lr``: multinomial logistic regression;
- ``rf``: random forest (100 trees), predicted by our own vectorized traversal.

sklearn is used to *fit*; prediction is plain numpy on arrays, so a model
file is just arrays plus JSON metadata and loads without running code (no
pickle). ``load_model(path)`` and ``TactileModel.predict/decide`` are what the
station uses during trials.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from dataclasses import dataclass, field
from importlib import metadata as _metadata
from pathlib import Path
from typing import Any

import numpy as np

FEATURE_NAMES = tuple(f"{axis}{chip}" for chip in range(5) for axis in ("Bx", "By", "Bz"))
# Bump when the meaning or order of the 15 features changes: old model files then refuse to load.
FEATURE_LAYOUT_VERSION = 1
LAYER_CLASSES = (0, 1, 2, 3)
MODEL_KINDS = ("knn", "svm", "lr", "rf")
FILE_FORMAT = "singulate-tactile-model"
FILE_FORMAT_VERSION = 1

DEFAULT_PARAMS: dict[str, dict[str, Any]] = {
    "knn": {"n_neighbors": 10, "weights": "distance"},
    "svm": {"C": 1.0, "gamma": "scale"},
    "lr": {"C": 1.0, "max_iter": 1000},
    "rf": {"n_estimators": 100, "max_depth": None, "min_samples_leaf": 1, "random_state": 0},
}


class ModelFileError(Exception):
    """A model file that is missing, corrupt, or made for another feature layout."""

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
    if B.ndim == 1 and B.shape[0] == len(FEATURE_NAMES):
        B = B[None, :]
    if B.ndim != 2 or B.shape[1] != len(FEATURE_NAMES):
        raise ValueError(f"{where}: expected shape (n, {len(FEATURE_NAMES)}), got {B.shape}")
    B = B.astype(np.float64, copy=False)
    if not np.isfinite(B).all():
        bad = int(np.flatnonzero(~np.isfinite(B).all(axis=1))[0])
        raise ValueError(f"{where}: reading {bad} is not finite")
    return B


# --------------------------------------------------------------------------- standardization

@dataclass(frozen=True)
class Standardizer:
    """Per-feature affine map fitted on the training set, identical to sklearn's ``StandardScaler``."""

    mean: np.ndarray
    scale: np.ndarray

    @classmethod
    def fit(cls, X: np.ndarray) -> "Standardizer":
        from sklearn.preprocessing import StandardScaler

        sc = StandardScaler().fit(np.asarray(X, dtype=np.float64))
        return cls(sc.mean_.astype(np.float64), sc.scale_.astype(np.float64))

    def transform(self, B: np.ndarray) -> np.ndarray:
        # Same operations, same order as StandardScaler.transform: subtract, then divide.
        Z = np.array(B, dtype=np.float64, copy=True)
        Z -= self.mean
        Z /= self.scale
        return Z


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


class _KnnPredictor:
    kind = "knn"

    def __init__(self, train: np.ndarray, label_idx: np.ndarray, n_neighbors: int, weights: str):
        self.train = np.ascontiguousarray(train, dtype=np.float64)
        self.label_idx = np.asarray(label_idx, dtype=np.int64)
        self.k = int(n_neighbors)
        self.weights = weights
        self.sqnorm = np.einsum("ij,ij->i", self.train, self.train)
        self.n_classes = int(self.label_idx.max()) + 1 if self.label_idx.size else 0

    @classmethod
    def fit(cls, Z, y_idx, params):
        return cls(Z, y_idx, params["n_neighbors"], params["weights"])

    def arrays(self):
        return {"knn_train": self.train, "knn_label_idx": self.label_idx}

    @classmethod
    def from_arrays(cls, a, params, n_classes):
        p = cls(a["knn_train"], a["knn_label_idx"], params["n_neighbors"], params["weights"])
        p.n_classes = n_classes
        if p.train.shape[0] >= 8 * p.k and p.train.shape[1] == len(FEATURE_NAMES):
            p._index = _ChunkIndex(p.train, p.sqnorm)   # built at load, so the first trial waits for nothing
        return p

    def predict_index(self, Z: np.ndarray) -> np.ndarray:
        if Z.shape[0] * self.train.shape[0] < 200_000 or self.train.shape[0] < 8 * self.k:
            d, nb = knn_neighbors(self.train, Z, self.k, self.sqnorm)
        else:
            if self._index is None:
                self._index = _ChunkIndex(self.train, self.sqnorm)
            d, nb = self._index.neighbors(Z, self.k)
        return knn_vote(d, self.label_idx[nb], self.n_classes, self.weights)

    _index = None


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

    def neighbors(self, Z: np.ndarray, k: int, probe: int = 4):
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
    HARD_FRACTION = 0.125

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


# --------------------------------------------------------------------------- SVM

class _SvmPredictor:
    kind = "svm"

    def __init__(self, support, dual_coef, intercept, n_support, gamma):
        self.support = np.ascontiguousarray(support, dtype=np.float64)
        self.dual_coef = np.asarray(dual_coef, dtype=np.float64)
        self.intercept = np.asarray(intercept, dtype=np.float64)
        self.n_support = np.asarray(n_support, dtype=np.int64)
        self.gamma = float(gamma)
        self.sv_sqnorm = np.einsum("ij,ij->i", self.support, self.support)

    @classmethod
    def fit(cls, Z, y_idx, params):
        from sklearn.svm import SVC

        est = SVC(kernel="rbf", C=params["C"], gamma=params["gamma"]).fit(Z, y_idx)
        return cls(est.support_vectors_, est._dual_coef_, est._intercept_, est._n_support, est._gamma), est

    def arrays(self):
        return {"svm_support": self.support, "svm_dual_coef": self.dual_coef,
                "svm_intercept": self.intercept, "svm_n_support": self.n_support,
                "svm_gamma": np.array(self.gamma)}

    @classmethod
    def from_arrays(cls, a, params, n_classes):
        return cls(a["svm_support"], a["svm_dual_coef"], a["svm_intercept"], a["svm_n_support"],
                   float(a["svm_gamma"]))

    def decision_ovo(self, Z: np.ndarray) -> np.ndarray:
        """libsvm's one-vs-one decision values, pairs (0,1), (0,2), ..., positive = first class."""
        zn = np.einsum("ij,ij->i", Z, Z)
        d2 = zn[:, None] + self.sv_sqnorm[None, :] - 2.0 * (Z @ self.support.T)
        np.maximum(d2, 0.0, out=d2)
        K = np.exp(-self.gamma * d2)
        n_cls = len(self.n_support)
        start = np.concatenate([[0], np.cumsum(self.n_support)])
        dec = []
        p = 0
        for i in range(n_cls):
            for j in range(i + 1, n_cls):
                si, sj = slice(start[i], start[i + 1]), slice(start[j], start[j + 1])
                v = K[:, si] @ self.dual_coef[j - 1, si] + K[:, sj] @ self.dual_coef[i, sj]
                dec.append(v + self.intercept[p])  # sklearn stores -rho here
                p += 1
        return np.stack(dec, axis=1)

    def predict_index(self, Z):
        dec = self.decision_ovo(Z)
        n_cls = len(self.n_support)
        votes = np.zeros((Z.shape[0], n_cls), dtype=np.int64)
        p = 0
        for i in range(n_cls):
            for j in range(i + 1, n_cls):
                win_i = dec[:, p] > 0
                votes[:, i] += win_i
                votes[:, j] += ~win_i
                p += 1
        return np.argmax(votes, axis=1)  # libsvm: first class with the most votes


# --------------------------------------------------------------------------- logistic regression

class _LrPredictor:
    kind = "lr"

    def __init__(self, coef, intercept):
        self.coef = np.asarray(coef, dtype=np.float64)
        self.intercept = np.asarray(intercept, dtype=np.float64)

    @classmethod
    def fit(cls, Z, y_idx, params):
        from sklearn.linear_model import LogisticRegression

        est = LogisticRegression(C=params["C"], max_iter=params["max_iter"]).fit(Z, y_idx)
        return cls(est.coef_, est.intercept_), est

    def arrays(self):
        return {"lr_coef": self.coef, "lr_intercept": self.intercept}

    @classmethod
    def from_arrays(cls, a, params, n_classes):
        return cls(a["lr_coef"], a["lr_intercept"])

    def predict_index(self, Z):
        scores = Z @ self.coef.T + self.intercept
        if scores.shape[1] == 1:  # two classes: one score, positive = second class
            return (scores[:, 0] > 0).astype(np.int64)
        return np.argmax(scores, axis=1)


# --------------------------------------------------------------------------- random forest

class _RfPredictor:
    """All trees in flat arrays; children indices are global (-1 = leaf)."""

    kind = "rf"

    def __init__(self, feature, threshold, left, right, proba, roots):
        self.feature = np.asarray(feature, dtype=np.int64)
        self.threshold = np.asarray(threshold, dtype=np.float64)
        self.left = np.asarray(left, dtype=np.int64)
        self.right = np.asarray(right, dtype=np.int64)
        self.proba = np.asarray(proba, dtype=np.float64)
        self.roots = np.asarray(roots, dtype=np.int64)

    @classmethod
    def fit(cls, Z, y_idx, params):
        from sklearn.ensemble import RandomForestClassifier

        est = RandomForestClassifier(n_estimators=params["n_estimators"], max_depth=params["max_depth"],
                                     min_samples_leaf=params["min_samples_leaf"],
                                     random_state=params["random_state"]).fit(Z, y_idx)
        feats, thrs, lefts, rights, probas, roots = [], [], [], [], [], []
        offset = 0
        n_cls = len(est.classes_)
        for tree in est.estimators_:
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
        return cls(np.concatenate(feats), np.concatenate(thrs), np.concatenate(lefts),
                   np.concatenate(rights), np.concatenate(probas), np.array(roots)), est

    def arrays(self):
        return {"rf_feature": self.feature.astype(np.int16), "rf_threshold": self.threshold,
                "rf_left": self.left.astype(np.int32), "rf_right": self.right.astype(np.int32),
                "rf_proba": self.proba, "rf_roots": self.roots.astype(np.int32)}

    @classmethod
    def from_arrays(cls, a, params, n_classes):
        return cls(a["rf_feature"], a["rf_threshold"], a["rf_left"], a["rf_right"], a["rf_proba"],
                   a["rf_roots"])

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

    def predict_proba(self, Z):
        node = self.leaves(Z)
        acc = np.zeros((Z.shape[0], self.proba.shape[1]))
        for t in range(node.shape[1]):  # summed tree by tree, in order, as sklearn does
            acc += self.proba[node[:, t]]
        acc /= node.shape[1]
        return acc

    def predict_index(self, Z):
        return np.argmax(self.predict_proba(Z), axis=1)


_PREDICTORS = {"knn": _KnnPredictor, "svm": _SvmPredictor, "lr": _LrPredictor, "rf": _RfPredictor}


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
    """A fitted tactile classifier: standardize, then predict one reading at a time."""

    def __init__(self, kind: str, classes: np.ndarray, standardizer: Standardizer, predictor,
                 metadata: dict):
        self.kind = kind
        self.classes = np.asarray(classes, dtype=np.int64)
        self.standardizer = standardizer
        self._predictor = predictor
        self.metadata = metadata

    @property
    def params(self) -> dict:
        return dict(self.metadata.get("params", {}))

    @property
    def tared(self) -> bool:
        """Trained on tared readings: tare the window (minus its baseline mean) before predicting."""
        return bool((self.metadata.get("training") or {}).get("tared", False))

    def predict(self, B) -> np.ndarray:
        """Class (number of layers) of each reading in ``B`` (n, 15)."""
        B = as_readings(B)
        if B.shape[0] == 0:
            return np.empty(0, dtype=np.int64)
        return self.classes[self._predictor.predict_index(self.standardizer.transform(B))]

    def decide(self, B) -> Decision:
        """The window decision: mode of the per-reading predictions (see ``Decision``)."""
        pred = self.predict(B)
        if pred.size == 0:
            raise ValueError("decide: the window holds no readings")
        counts = np.bincount(pred, minlength=len(LAYER_CLASSES))
        return Decision(int(np.argmax(counts)), tuple(int(c) for c in counts), pred)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the model as an ``.npz`` of plain arrays plus a JSON metadata string."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {"metadata_json": np.array(json.dumps(self.metadata, sort_keys=True)),
                  "classes": self.classes, "scaler_mean": self.standardizer.mean,
                  "scaler_scale": self.standardizer.scale}
        arrays.update(self._predictor.arrays())
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:  # a file object keeps numpy from appending ".npz"
            np.savez(f, **arrays)
        os.replace(tmp, path)  # readers never see a half-written model
        return path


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
    if kind == "knn" and params["weights"] not in ("distance", "uniform"):
        raise ValueError(f"knn weights must be 'distance' or 'uniform', got {params['weights']!r}")
    return params


def fit_model(X, y, kind: str = "knn", params: dict | None = None,
              training: dict | None = None) -> TactileModel:
    """Fit a tactile classifier.

    Parameters
    ----------
    X : (n, 15) readings (µT); y : (n,) classes (layers).
    kind : one of ``MODEL_KINDS``.
    params : overrides of ``DEFAULT_PARAMS[kind]``.
    training : summary of the training data for the metadata (episodes and
        readings per class and cloth, data hash, ...).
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
    y_idx = np.searchsorted(classes, y)
    std = Standardizer.fit(X)
    Z = std.transform(X)
    fitted = _PREDICTORS[kind].fit(Z, y_idx, params)
    predictor = fitted[0] if isinstance(fitted, tuple) else fitted
    meta = {
        "format": FILE_FORMAT,
        "format_version": FILE_FORMAT_VERSION,
        "feature_layout_version": FEATURE_LAYOUT_VERSION,
        "feature_names": list(FEATURE_NAMES),
        "kind": kind,
        "params": params,
        "classes": [int(c) for c in classes],
        "standardization": "per-feature mean/std of the training set (sklearn StandardScaler)",
        "software_version": software_version(),
        "training": dict(training or {}),
    }
    meta["training"].setdefault("readings", int(X.shape[0]))
    meta["training"].setdefault("data_hash", data_hash(X, y))
    return TactileModel(kind, classes, std, predictor, meta)


def sklearn_estimator(kind: str, params: dict | None = None):
    """The sklearn pipeline equivalent to ``fit_model(kind, params)`` (for checks and the plain CV loop)."""
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.linear_model import LogisticRegression
    from sklearn.neighbors import KNeighborsClassifier
    from sklearn.pipeline import make_pipeline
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
    return make_pipeline(StandardScaler(), est)


# --------------------------------------------------------------------------- loading

_REQUIRED = {
    "knn": ("knn_train", "knn_label_idx"),
    "svm": ("svm_support", "svm_dual_coef", "svm_intercept", "svm_n_support", "svm_gamma"),
    "lr": ("lr_coef", "lr_intercept"),
    "rf": ("rf_feature", "rf_threshold", "rf_left", "rf_right", "rf_proba", "rf_roots"),
}


def load_model(path: str | os.PathLike) -> TactileModel:
    """Load a model file written by ``TactileModel.save`` (no code runs: ``allow_pickle=False``).

    Raises
    ------
    ModelFileError
        The file does not exist, is not a model file, is corrupt, or was made
        for another feature layout or file format.
    """
    path = Path(path)
    if not path.exists():
        raise ModelFileError(path, "does not exist")
    if path.is_dir():
        raise ModelFileError(path, "is a directory, not a model file")
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
    except (zipfile.BadZipFile, EOFError, OSError, KeyError) as exc:
        raise ModelFileError(path, f"not a readable .npz model file ({exc.__class__.__name__}: {exc})") from None
    except ValueError as exc:  # e.g. an object array that would need pickle
        raise ModelFileError(path, f"refused to load: {exc}") from None
    if "metadata_json" not in arrays:
        raise ModelFileError(path, "has no metadata_json: not a Singulate model file")
    try:
        meta = json.loads(str(arrays["metadata_json"]))
    except json.JSONDecodeError as exc:
        raise ModelFileError(path, f"metadata is not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FILE_FORMAT:
        raise ModelFileError(path, "metadata does not describe a Singulate tactile model")
    if meta.get("format_version") != FILE_FORMAT_VERSION:
        raise ModelFileError(path, f"file format version {meta.get('format_version')!r}, "
                                   f"this software reads version {FILE_FORMAT_VERSION}")
    if meta.get("feature_layout_version") != FEATURE_LAYOUT_VERSION or \
            meta.get("feature_names") != list(FEATURE_NAMES):
        raise ModelFileError(path, f"made for feature layout {meta.get('feature_layout_version')!r} "
                                   f"({meta.get('feature_names')}), this software uses layout "
                                   f"{FEATURE_LAYOUT_VERSION}: retrain the model")
    kind = meta.get("kind")
    if kind not in _PREDICTORS:
        raise ModelFileError(path, f"unknown model kind {kind!r}")
    missing = [k for k in ("classes", "scaler_mean", "scaler_scale") + _REQUIRED[kind] if k not in arrays]
    if missing:
        raise ModelFileError(path, f"missing arrays: {', '.join(missing)}")
    classes = arrays["classes"]
    mean, scale = arrays["scaler_mean"], arrays["scaler_scale"]
    n_feat = len(FEATURE_NAMES)
    if classes.ndim != 1 or classes.size < 2 or mean.shape != (n_feat,) or scale.shape != (n_feat,):
        raise ModelFileError(path, f"bad shapes: classes {classes.shape}, scaler {mean.shape}/{scale.shape}")
    try:
        params = make_params(kind, **meta.get("params", {}))
        predictor = _PREDICTORS[kind].from_arrays(arrays, params, int(classes.size))
        _check_predictor(predictor, kind, n_feat, int(classes.size))
    except (ValueError, KeyError, TypeError, IndexError) as exc:
        raise ModelFileError(path, f"inconsistent {kind} arrays: {exc}") from None
    return TactileModel(kind, classes, Standardizer(mean.astype(np.float64), scale.astype(np.float64)),
                        predictor, meta)


def _check_predictor(p, kind: str, n_feat: int, n_classes: int) -> None:
    """Shape/range checks so a damaged file fails at load, not mid-trial."""
    if kind == "knn":
        if p.train.ndim != 2 or p.train.shape[1] != n_feat or p.label_idx.shape != (p.train.shape[0],):
            raise ValueError(f"training points {p.train.shape}, labels {p.label_idx.shape}")
        if p.train.shape[0] < p.k or p.label_idx.min() < 0 or p.label_idx.max() >= n_classes:
            raise ValueError("too few training points or labels out of range")
    elif kind == "svm":
        if p.support.ndim != 2 or p.support.shape[1] != n_feat or p.n_support.sum() != p.support.shape[0] \
                or p.dual_coef.shape != (n_classes - 1, p.support.shape[0]) or len(p.n_support) != n_classes:
            raise ValueError("support vectors / dual coefficients do not match")
    elif kind == "lr":
        rows = 1 if n_classes == 2 else n_classes
        if p.coef.shape != (rows, n_feat) or p.intercept.shape != (rows,):
            raise ValueError(f"coef {p.coef.shape}, intercept {p.intercept.shape}")
    elif kind == "rf":
        n = p.feature.size
        if not (p.threshold.size == p.left.size == p.right.size == p.proba.shape[0] == n) \
                or p.proba.shape[1] != n_classes or p.roots.size == 0:
            raise ValueError("tree arrays differ in length")
        inner = p.left != -1
        if (p.feature[inner] < 0).any() or (p.feature[inner] >= n_feat).any() or \
                (p.left[inner] >= n).any() or (p.right[inner] >= n).any() or \
                (p.left[inner] <= np.flatnonzero(inner)).any() or (p.roots >= n).any():
            raise ValueError("tree node indices out of range")
