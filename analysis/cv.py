"""Episode-grouped cross-validation of the tactile classifiers.

As the paper: N folds (default 100), each a random 80/20 split *of episodes*
(never readings of one episode on both sides); per fold the row-normalized
confusion matrix; the matrices averaged over folds; balanced accuracy mean ± std.

Choices (see docs/classifiers.md):
- Splits are stratified by episode label: each class keeps ~20 % of its
  episodes (at least one when it has two or more) on the test side, so every
  fold measures every class.
- ``train_cloth``/``test_cloth`` (generalization to an unseen cloth): each fold
  trains on a random 80 % of the train cloth's episodes and tests on a random
  20 % of the test cloth's.
- A class absent from a fold's test side leaves that row out of that fold's
  average (NaN-aware mean); balanced accuracy per fold is the mean recall over
  the classes present (sklearn's ``balanced_accuracy_score``).
- std is the sample standard deviation over folds (ddof = 1).
- Each fold fits the model's own pipeline (``analysis.classifier.model_pipeline``:
  tare, scale, classify) on its training episodes, so tare is applied the way
  the station applies it. kNN folds run on a fast exact path
  (``knn_cv_predictions``) whose predictions equal that per-fold pipeline
  (asserted in bench/bench_cv.py, tested in tests/test_cv_folds.py and
  tests/test_model_preprocessing.py).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from analysis.classifier import MODEL_KINDS, Tare, knn_vote, make_params, model_pipeline
from analysis.dataset import Dataset, DatasetError


@dataclass(frozen=True)
class Fold:
    """One split: episode indices on each side."""

    train: np.ndarray
    test: np.ndarray


def episode_folds(episode_labels: np.ndarray, n_folds: int = 100, test_fraction: float = 0.2,
                  seed: int = 0, train_pool: np.ndarray | None = None,
                  test_pool: np.ndarray | None = None) -> list[Fold]:
    """Random stratified splits of episodes.

    Parameters
    ----------
    episode_labels : (n_episodes,) label of each episode.
    train_pool, test_pool : episode indices each side may draw from. Default:
        both all episodes, and a fold is a partition. If they differ (another
        cloth), train takes ``1 - test_fraction`` of its pool and test
        ``test_fraction`` of its pool.
    """
    if n_folds < 1:
        raise ValueError(f"folds must be >= 1, got {n_folds}")
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(f"test fraction must be in (0, 1), got {test_fraction}")
    labels = np.asarray(episode_labels)
    all_eps = np.arange(labels.size)
    same = train_pool is None and test_pool is None
    train_pool = all_eps if train_pool is None else np.asarray(train_pool, dtype=np.int64)
    test_pool = all_eps if test_pool is None else np.asarray(test_pool, dtype=np.int64)
    rng = np.random.default_rng(seed)
    folds = []
    for _ in range(n_folds):
        if same:
            test = stratified_episode_sample(labels, all_eps, test_fraction, rng)
            train = np.setdiff1d(all_eps, test)
        else:
            test = stratified_episode_sample(labels, test_pool, test_fraction, rng)
            held = stratified_episode_sample(labels, train_pool, test_fraction, rng)
            train = np.setdiff1d(np.setdiff1d(train_pool, held), test)
        if train.size == 0 or test.size == 0:
            raise DatasetError(f"too few episodes to split: {train.size} train / {test.size} test")
        folds.append(Fold(np.sort(train), np.sort(test)))
    return folds


def stratified_episode_sample(labels, pool, fraction, rng) -> np.ndarray:
    picked = []
    for c in np.unique(labels[pool]):
        eps = pool[labels[pool] == c]
        n = int(round(fraction * eps.size))
        if eps.size >= 2:
            n = min(max(n, 1), eps.size - 1)  # each side keeps at least one episode of the class
        else:
            n = 0
        picked.append(rng.permutation(eps)[:n])
    return np.sort(np.concatenate(picked)) if picked else np.empty(0, dtype=np.int64)


def rows_of(groups: np.ndarray, episodes: np.ndarray) -> np.ndarray:
    """Row indices (in dataset order) of the readings of these episodes."""
    return np.flatnonzero(np.isin(groups, episodes))


# --------------------------------------------------------------------------- metrics

def confusion_counts(y_true, y_pred, classes) -> np.ndarray:
    classes = np.asarray(classes)
    ti = np.searchsorted(classes, y_true)
    pi = np.searchsorted(classes, y_pred)
    n = classes.size
    return np.bincount(ti * n + pi, minlength=n * n).reshape(n, n)


def row_normalized(counts: np.ndarray) -> np.ndarray:
    """Each row divided by its sum; rows with no readings are NaN."""
    tot = counts.sum(axis=1, keepdims=True).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(tot > 0, counts / np.where(tot > 0, tot, 1), np.nan)


@dataclass
class CvResult:
    """Cross-validation summary (``to_dict`` is the ``--json`` output)."""

    model: str
    params: dict
    classes: list[int]
    folds: int
    confusion: np.ndarray                # (C, C) mean of row-normalized fold matrices
    confusion_std: np.ndarray
    recall: dict[int, float]
    balanced_accuracy_folds: np.ndarray
    settings: dict = field(default_factory=dict)

    @property
    def balanced_accuracy_mean(self) -> float:
        return float(np.mean(self.balanced_accuracy_folds))

    @property
    def balanced_accuracy_std(self) -> float:
        b = self.balanced_accuracy_folds
        return float(np.std(b, ddof=1)) if b.size > 1 else 0.0

    def to_dict(self) -> dict:
        def clean(a):
            return [[None if np.isnan(v) else round(float(v), 6) for v in row] for row in a]
        return {"model": self.model, "params": self.params, "classes": self.classes, "folds": self.folds,
                "confusion": clean(self.confusion), "confusion_std": clean(self.confusion_std),
                "balanced_accuracy": {"mean": round(self.balanced_accuracy_mean, 6),
                                      "std": round(self.balanced_accuracy_std, 6)},
                "recall": {str(c): (None if np.isnan(r) else round(float(r), 6)) for c, r in self.recall.items()},
                **self.settings}


def summarize(fold_confusions: Sequence[np.ndarray], classes, model: str, params: dict,
              settings: dict | None = None) -> CvResult:
    norm = np.stack([row_normalized(c) for c in fold_confusions])
    with np.errstate(invalid="ignore"), _quiet():
        mean = np.nanmean(norm, axis=0)
        std = np.nanstd(norm, axis=0)
    diag = np.diagonal(norm, axis1=1, axis2=2)             # (folds, C) recall per fold, NaN if absent
    with _quiet():
        bal = np.nanmean(diag, axis=1)
    recall = {int(c): float(mean[i, i]) for i, c in enumerate(classes)}
    return CvResult(model, params, [int(c) for c in classes], len(fold_confusions), mean, std, recall,
                    bal, dict(settings or {}))


class _quiet:
    """Silence numpy's 'mean of empty slice' for classes absent from every fold."""

    def __enter__(self):
        import warnings
        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        return self._w.__exit__(*exc)


# --------------------------------------------------------------------------- running folds

def fold_predictions(ds: Dataset, folds: Sequence[Fold], kind: str = "knn", params: dict | None = None,
                     on_fold: Callable[[], None] | None = None, fast: bool = True,
                     tare: bool = False) -> list[np.ndarray]:
    """Predicted class of every test reading of every fold (test rows in dataset order)."""
    params = make_params(kind, **(params or {}))
    inputs = ds.inputs()
    if kind == "knn" and fast:
        return knn_cv_predictions(inputs, ds.y, ds.groups, folds, params["n_neighbors"], params["weights"],
                                  tare=tare, on_fold=on_fold)
    out = []
    for fold in folds:
        tr, te = rows_of(ds.groups, fold.train), rows_of(ds.groups, fold.test)
        out.append(model_pipeline(kind, params, tare).fit(inputs[tr], ds.y[tr]).predict(inputs[te]))
        if on_fold:
            on_fold()
    return out


def cross_validate(ds: Dataset, kind: str = "knn", params: dict | None = None, n_folds: int = 100,
                   test_fraction: float = 0.2, seed: int = 0, train_cloth: str | None = None,
                   test_cloth: str | None = None, on_fold: Callable[[], None] | None = None,
                   folds: Sequence[Fold] | None = None, tare: bool = False) -> CvResult:
    """Run episode-grouped CV of one model kind; see the module docstring for the choices.

    With ``tare`` every episode needs a baseline (``Dataset.with_baselines()`` first).
    """
    if kind not in MODEL_KINDS:
        raise ValueError(f"unknown model kind {kind!r}; choose one of {', '.join(MODEL_KINDS)}")
    params = make_params(kind, **(params or {}))
    if folds is None:
        folds = make_folds(ds, n_folds, test_fraction, seed, train_cloth, test_cloth)
    classes = np.unique(ds.y)
    preds = fold_predictions(ds, folds, kind, params, on_fold=on_fold, tare=tare)
    conf = [confusion_counts(ds.y[rows_of(ds.groups, f.test)], p, classes) for f, p in zip(folds, preds)]
    settings = {"seed": seed, "test_fraction": test_fraction, "tared": bool(tare),
                "episodes": ds.n_episodes, "readings": ds.n_readings,
                "train_cloth": train_cloth, "test_cloth": test_cloth}
    return summarize(conf, classes, kind, params, settings)


def make_folds(ds: Dataset, n_folds: int = 100, test_fraction: float = 0.2, seed: int = 0,
               train_cloth: str | None = None, test_cloth: str | None = None) -> list[Fold]:
    """Folds for ``ds``; with a train/test cloth, each side draws from that cloth's episodes."""
    if train_cloth is None and test_cloth is None:
        return episode_folds(ds.episode_labels, n_folds, test_fraction, seed)
    cloth = np.asarray(ds.episode_cloth)
    present = ", ".join(sorted(set(ds.episode_cloth)))
    pools = []
    for side, name in (("train", train_cloth), ("test", test_cloth)):
        if name is None:
            pools.append(np.arange(ds.n_episodes))
            continue
        pool = np.flatnonzero(cloth == name)
        if pool.size == 0:
            raise DatasetError(f"--{side}-cloth {name}: no episodes of that cloth (cloths present: {present})")
        pools.append(pool)
    if train_cloth is not None and train_cloth == test_cloth:
        return _same_pool_folds(ds, pools[0], n_folds, test_fraction, seed)
    return episode_folds(ds.episode_labels, n_folds, test_fraction, seed, train_pool=pools[0], test_pool=pools[1])


def _same_pool_folds(ds, pool, n_folds, test_fraction, seed):
    sub = episode_folds(ds.episode_labels[pool], n_folds, test_fraction, seed)
    return [Fold(pool[f.train], pool[f.test]) for f in sub]


# --------------------------------------------------------------------------- fast exact kNN folds

def fold_scaled(X: np.ndarray, train_rows: np.ndarray) -> np.ndarray:
    """All rows scaled by sklearn's ``StandardScaler`` fitted on the fold's training rows.

    The transform is elementwise, so each row equals what the pipeline's scaler gives it.
    """
    from sklearn.preprocessing import StandardScaler

    return StandardScaler().fit(X[train_rows]).transform(X)


def knn_cv_predictions(inputs, y, groups, folds: Sequence[Fold], k: int = 10, weights: str = "distance",
                       on_fold: Callable[[], None] | None = None, chunk: int = 8,
                       workers: int = 2, compiled: bool | None = None, tare: bool = False) -> list[np.ndarray]:
    """kNN predictions of every fold, identical to fitting the model's pipeline (tare, scale, kNN) per fold.

    ``inputs`` is the pipeline's input, (n, 30) readings beside their baseline
    mean (``Dataset.inputs()``). The tare step is the pipeline's own
    (``Tare``: row by row, so it is applied once for all folds); each fold then
    fits sklearn's ``StandardScaler`` on its training rows.

    Why it is fast: readings of one episode taken one after another sit close
    together. Each episode is cut into chunks of ``chunk`` consecutive
    readings; per fold, in that fold's standardized space, each chunk gets a
    centre and a radius (the farthest reading from the centre).

    1. An upper bound on each test reading's k-th neighbour distance: its
       exact distances to the readings of the few training chunks whose
       centres are nearest its own chunk's centre (any k training readings bound it).
    2. By the triangle inequality a training chunk can hold a neighbour only
       if |c_q - c_t| - r_q - r_t <= that bound; only those chunk pairs are
       compared, all at once as a batch of small matrix products.
    3. Readings within the bound get exact float64 distances; the k nearest
       are taken with equal distances in training-index order (as sklearn's
       brute force), then voted as ``KNeighborsClassifier`` does.

    Every bound carries a margin for rounding, so no neighbour is missed: the
    result is exact whatever the data; only the speed depends on it. Rows of
    ``X`` should be grouped by episode in recording order (as ``Dataset``
    builds them) for chunks to be tight; any order is still correct.

    With numba (a dependency; the numpy path stands in where it can't be imported), large runs (readings x folds >=
    ``COMPILED_MIN_WORK``) use a compiled version of the same search
    (``compiled=None``: automatic; True/False to force): it keeps k + 2
    candidates per reading, then re-sorts them by exact distances and proves
    the k-th (a reading it cannot prove is recomputed by brute force). Either
    way folds run on ``workers`` threads (the compiled kernels release the GIL).
    """
    from threadpoolctl import threadpool_limits

    X = Tare(subtract=tare).fit_transform(inputs)
    classes = np.unique(y)
    y_idx = np.searchsorted(classes, y)
    groups = np.asarray(groups)
    n = X.shape[0]
    # chunks: runs of consecutive rows of one episode, at most `chunk` long
    new_group = np.r_[True, groups[1:] != groups[:-1]]
    run_start = np.maximum.accumulate(np.where(new_group, np.arange(n), 0))
    c_start = np.flatnonzero(new_group | ((np.arange(n) - run_start) % chunk == 0))
    c_size = np.diff(np.r_[c_start, n])
    slots = c_start[:, None] + np.arange(chunk)[None, :]
    slot_ok = np.arange(chunk)[None, :] < c_size[:, None]
    slots = np.where(slot_ok, slots, n)               # row n: a zero padding row, masked out
    row_chunk = np.repeat(np.arange(c_start.size), c_size)
    geo = (c_start, c_size, slots, slot_ok, row_chunk)
    episodes, row_ep = np.unique(groups, return_inverse=True)   # side of a row = side of its episode
    chunk_ep = row_ep[c_start]
    out = []
    def one(fold):
        tr_ep, te_ep = np.isin(episodes, fold.train), np.isin(episodes, fold.test)
        Z = fold_scaled(X, tr_ep[row_ep])
        fold_knn = _compiled_fold if use_compiled else _knn_fold
        return classes[fold_knn(Z, y_idx, tr_ep[chunk_ep], te_ep[chunk_ep], geo, k, weights)]

    # compiling takes ~15 s once (then cached): worth it only for paper-sized runs
    big = X.shape[0] * len(folds) >= COMPILED_MIN_WORK
    use_compiled = (_numba is not None and big) if compiled is None else bool(compiled)
    if use_compiled and _numba is None:
        raise RuntimeError("compiled kNN CV needs numba (pip install numba)")
    workers = max(1, min(int(workers), len(folds)))
    # many small products: one BLAS thread each is faster; folds run side by side instead
    with threadpool_limits(1):
        if workers == 1:
            for fold in folds:
                out.append(one(fold))
                if on_fold:
                    on_fold()
        else:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(workers) as pool:
                futures = [pool.submit(one, fold) for fold in folds]
                try:
                    for fut in futures:             # in fold order
                        out.append(fut.result())
                        if on_fold:
                            on_fold()
                except BaseException:               # Ctrl-C: only the folds already running finish
                    for fut in futures:
                        fut.cancel()
                    raise
    return out


def _knn_fold(Z, y_idx, tr_chunks, te_chunks, geo, k, weights, probe_chunks=6, block=8):
    c_start, c_size, slots, slot_ok, row_chunk = geo
    m = slots.shape[1]
    Zp = np.vstack([Z, np.zeros((1, Z.shape[1]))])
    sqn = np.einsum("ij,ij->i", Zp, Zp)
    centre = np.add.reduceat(Z, c_start, axis=0) / c_size[:, None]
    off = Z - centre[row_chunk]
    radius = np.sqrt(np.maximum.reduceat(np.einsum("ij,ij->i", off, off), c_start))
    T = np.flatnonzero(tr_chunks)
    Q = np.flatnonzero(te_chunks)
    cq, ct = centre[Q], centre[T]
    nq, nt = np.einsum("ij,ij->i", cq, cq), np.einsum("ij,ij->i", ct, ct)
    dcc2 = nq[:, None] + nt[None, :] - 2.0 * (cq @ ct.T)
    err = 1e-9 * (nq[:, None] + nt[None, :]) + 1e-300
    # 1. upper bound per test reading from the nearest training chunks (exact distances)
    n_probe = min(probe_chunks, T.size)
    near = np.argpartition(dcc2, n_probe - 1, axis=1)[:, :n_probe] if T.size > n_probe else \
        np.broadcast_to(np.arange(T.size), (Q.size, T.size))
    prow = slots[T[near]].reshape(Q.size, -1)                                # (nQ, n_probe*m)
    pok = slot_ok[T[near]].reshape(Q.size, -1)
    qrow = slots[Q]                                                          # (nQ, m)
    diff = Zp[qrow][:, :, None, :] - Zp[prow][:, None, :, :]
    pd2 = np.einsum("abcd,abcd->abc", diff, diff)
    pd2 = np.where(pok[:, None, :], pd2, np.inf)
    if pd2.shape[2] > k:
        ub2 = np.partition(pd2, k - 1, axis=2)[:, :, k - 1]                 # (nQ, m)
    else:
        ub2 = np.full(pd2.shape[:2], np.inf)
    ub2 = np.where(slot_ok[Q], ub2, -np.inf)
    ubmax = np.sqrt(ub2.max(axis=1))
    # 2. chunk pairs that can hold a neighbour: |c_q - c_t| - r_q - r_t <= bound
    dlow = np.sqrt(np.maximum(dcc2 - err, 0.0))
    qi, ti = np.nonzero(dlow - radius[Q][:, None] - radius[T][None, :] <= ubmax[:, None] * (1 + 1e-9) + 1e-12)
    # 3. candidate readings within the bound, exact distances, k nearest by (distance, index);
    #    a few test chunks at a time, so numpy's per-call overhead is paid rarely
    order = np.argsort(qi, kind="stable")
    qi, ti = qi[order], ti[order]
    cuts = np.searchsorted(qi, np.arange(Q.size + 1))
    # |z - t|^2 <= lim  <=>  z.(-2t) + |t|^2 <= lim - |z|^2 : one product with augmented rows
    t_aug = np.hstack([-2.0 * Zp, sqn[:, None]]).astype(np.float32)
    c_aug = np.hstack([-2.0 * centre, np.einsum("ij,ij->i", centre, centre)[:, None]])
    rows_q, rows_t = [], []
    for s0 in range(0, Q.size, block):
        s1 = min(s0 + block, Q.size)
        tc = T[np.unique(ti[cuts[s0]:cuts[s1]])]
        ok = slot_ok[Q[s0:s1]]
        qr = slots[Q[s0:s1]][ok]
        ub_q2 = ub2[s0:s1][ok]
        q_aug = np.hstack([Zp[qr], np.ones((qr.size, 1))])
        q32 = q_aug.astype(np.float32)
        sq = sqn[qr]
        # per reading: |z_i - c_t| - r_t <= its own bound (tighter than the chunk-level test)
        dqc2 = q_aug @ c_aug[tc].T
        dqc2 += sq[:, None]
        dqc2 -= 1e-9 * (sq[:, None] + c_aug[tc, -1][None, :]) + 1e-300
        ub = np.sqrt(ub_q2) * (1 + 1e-9) + 1e-12
        tc = tc[(np.sqrt(np.maximum(dqc2, 0.0)) - radius[tc][None, :] <= ub[:, None]).any(axis=0)]
        cand = slots[tc][slot_ok[tc]]                  # training rows of the candidate chunks
        part = q32 @ t_aug[cand].T          # float32 only pre-selects; the margin covers its rounding
        lim = ub_q2 - sq + 1e-5 * (sq + sqn[cand].max()) + 1e-30
        hit = np.flatnonzero(part <= lim[:, None])
        rows_q.append(qr[hit // cand.size])
        rows_t.append(cand[hit % cand.size])
    rq, rt = np.concatenate(rows_q), np.concatenate(rows_t)
    d = Z[rq] - Z[rt]
    d2 = np.einsum("ij,ij->i", d, d)
    o = np.lexsort((rt, d2, rq))
    rq, rt, d2 = rq[o], rt[o], d2[o]
    test_rows = np.unique(rq)
    first = np.searchsorted(rq, test_rows)
    if (np.diff(np.r_[first, rq.size]) < k).any():
        raise AssertionError("kNN CV: a test reading has fewer than k candidates (bound bug)")
    take = first[:, None] + np.arange(k)[None, :]
    n_cls = int(y_idx[np.isin(row_chunk, T)].max()) + 1
    return knn_vote(np.sqrt(d2[take]), y_idx[rt[take]], n_cls, weights)


# ------------------------------------------------------------ compiled candidate search (optional numba)

try:  # without numba (an environment where it can't load) the numpy path above is used: same predictions, slower
    import importlib.util as _ilu
    _numba = True if _ilu.find_spec("numba") is not None else None
except (ImportError, ValueError):  # pragma: no cover - depends on the environment
    _numba = None

_HEAP_EXTRA = 2        # the compiled search keeps k + 2, so the exact re-sort can prove the k-th
COMPILED_MIN_WORK = 1_000_000   # readings x folds from which the compiled search is used by default


# The kernels are plain module-level functions, jitted on first use (numba caches
# module-level functions on disk; numba is imported only when the compiled path runs).

def _heap_push_py(hd, hi, d, idx):
    """Max-heap of (d, idx) pairs, lexicographic: keeps the K smallest."""
    K = hd.size
    if d > hd[0] or (d == hd[0] and idx >= hi[0]):
        return
    hd[0] = d
    hi[0] = idx
    p = 0
    while True:
        lft = 2 * p + 1
        if lft >= K:
            break
        big = lft
        r = lft + 1
        if r < K and (hd[r] > hd[lft] or (hd[r] == hd[lft] and hi[r] > hi[lft])):
            big = r
        if hd[big] > hd[p] or (hd[big] == hd[p] and hi[big] > hi[p]):
            hd[p], hd[big] = hd[big], hd[p]
            hi[p], hi[big] = hi[big], hi[p]
            p = big
        else:
            break


def _chunk_py(z, TT, a, acc, start, size, hd, hi):
    """Squared distances of reading z to training chunk a's readings, pushed on its heap.

    TT[a] holds the chunk in runs of 8 readings as (features, 8): eight sums in
    registers per run, which compiles to much faster code than a general loop.
    """
    for b in range(TT.shape[1]):
        n = min(8, size - 8 * b)
        if n <= 0:
            break
        t8 = TT[a, b]
        s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = 0.0
        for j in range(z.size):
            zj = z[j]
            t = t8[j]
            d = zj - t[0]
            s0 += d * d
            d = zj - t[1]
            s1 += d * d
            d = zj - t[2]
            s2 += d * d
            d = zj - t[3]
            s3 += d * d
            d = zj - t[4]
            s4 += d * d
            d = zj - t[5]
            s5 += d * d
            d = zj - t[6]
            s6 += d * d
            d = zj - t[7]
            s7 += d * d
        acc[0], acc[1], acc[2], acc[3], acc[4], acc[5], acc[6], acc[7] = s0, s1, s2, s3, s4, s5, s6, s7
        lim = hd[0]
        for l in range(n):
            if acc[l] <= lim:             # most are farther than the heap's top: skip the call
                _heap_push(hd, hi, acc[l], start + 8 * b + l)
                lim = hd[0]


def _chunk_search_py(Z, q_start, q_size, q_out, t_start, t_size, centre_q, centre_t, CT, TT, radius_t,
                     K, out_i, out_d):
    # fastmath only reorders sums: every bound below has a margin far wider than that, and the
    # final order is recomputed exactly (see _finish_py). Training chunk a: readings TT[a] (see
    # _chunk_py), centre centre_t[a] and, for the scan over all chunks, CT[:, a].
    nf = Z.shape[1]
    nt = t_start.size
    n_first = min(nt, 6)
    for q in range(q_start.size):
        cq = centre_q[q]
        dcc = np.zeros(nt)
        for j in range(nf):
            cj = cq[j]
            for a in range(nt):
                d = cj - CT[j, a]
                dcc[a] += d * d
        first = np.full(n_first, -1, dtype=np.int64)
        fd = np.full(n_first, np.inf)
        for a in range(nt):
            dcc[a] = np.sqrt(dcc[a])
            if dcc[a] < fd[n_first - 1]:     # keep the n_first nearest chunks, sorted
                p = n_first - 1
                while p > 0 and fd[p - 1] > dcc[a]:
                    fd[p] = fd[p - 1]
                    first[p] = first[p - 1]
                    p -= 1
                fd[p] = dcc[a]
                first[p] = a
        m = q_size[q]
        hd = np.full((m, K), np.inf)
        hi = np.full((m, K), np.int64(1) << 62)
        e = np.empty(m)
        acc = np.empty(8)
        # every reading: |z - c_q| (rounded up) and its heap from the nearest chunks
        for ii in range(m):
            z = Z[q_start[q] + ii]
            s = 0.0
            for j in range(nf):
                d = z[j] - cq[j]
                s += d * d
            e[ii] = np.sqrt(s) * (1 + 1e-7) + 1e-9
            for f in range(n_first):
                a = first[f]
                if a >= 0:
                    _chunk(z, TT, a, acc, t_start[a], t_size[a], hd[ii], hi[ii])
        # chunks that may hold a neighbour of any of the chunk's readings:
        # |z - y| >= |c_q - c_t| - |z - c_q| - r_t
        e_max = 0.0
        ub_max = 0.0
        for ii in range(m):
            e_max = max(e_max, e[ii])
            ub_max = max(ub_max, np.sqrt(hd[ii, 0]))
        ub_max = ub_max * (1 + 1e-7) + 1e-9
        cand = np.empty(nt, dtype=np.int64)
        nc = 0
        for a in range(nt):
            if dcc[a] * (1 - 1e-7) - e_max - radius_t[a] <= ub_max:
                skip = False
                for f in range(n_first):
                    if first[f] == a:
                        skip = True
                if not skip:
                    cand[nc] = a
                    nc += 1
        for ii in range(m):
            z = Z[q_start[q] + ii]
            for c in range(nc):
                a = cand[c]
                bound = np.sqrt(hd[ii, 0]) * (1 + 1e-7) + 1e-9
                if dcc[a] * (1 - 1e-7) - e[ii] - radius_t[a] > bound:
                    continue
                s = 0.0                          # the reading's own distance to the centre
                for j in range(nf):
                    d = z[j] - centre_t[a, j]
                    s += d * d
                if np.sqrt(s) * (1 - 1e-7) - radius_t[a] > bound:
                    continue
                _chunk(z, TT, a, acc, t_start[a], t_size[a], hd[ii], hi[ii])
            out_i[q_out[q] + ii] = hi[ii]
            out_d[q_out[q] + ii] = hd[ii]


_heap_push = _heap_push_py
_chunk = _chunk_py


def _make_kernel():
    global _heap_push, _chunk
    _heap_push = _numba.njit(cache=True, inline="always")(_heap_push_py)
    _chunk = _numba.njit(cache=True, inline="always", fastmath=True)(_chunk_py)
    return _numba.njit(cache=True, nogil=True, fastmath=True)(_chunk_search_py)


def _finish_py(Z, te_rows, out_i, out_d, k, dist, nbr, proven):
    """Exact distances of each reading's heap, sorted by (distance, training index), k-th proven.

    Not fastmath: the squared distance is summed feature by feature, in order.
    Proof: anything the search left out is at least as far as the heap's
    largest entry, so the k-th exact distance must be below it (with margin).
    """
    K = out_i.shape[1]
    for r in range(te_rows.size):
        z = Z[te_rows[r]]
        d2 = np.empty(K)
        ids = np.empty(K, dtype=np.int64)
        nv = 0
        hmax = -np.inf
        for h in range(K):
            if out_d[r, h] == np.inf:
                continue
            idx = out_i[r, h]
            s = 0.0
            for j in range(Z.shape[1]):
                d = z[j] - Z[idx, j]
                s += d * d
            p = nv                                     # insertion sort by (distance, index)
            while p > 0 and (d2[p - 1] > s or (d2[p - 1] == s and ids[p - 1] > idx)):
                d2[p] = d2[p - 1]
                ids[p] = ids[p - 1]
                p -= 1
            d2[p] = s
            ids[p] = idx
            nv += 1
            hmax = max(hmax, out_d[r, h])
        if nv < k:
            proven[r] = False
            continue
        proven[r] = nv < K or d2[k - 1] < hmax * (1 - 1e-9)
        for h in range(k):
            dist[r, h] = np.sqrt(d2[h])
            nbr[r, h] = ids[h]


def _centres_py(Z, c_start, c_size, centre, radius, t_chunk, TT):
    """Each chunk's mean and its farthest reading's distance from it; training chunk a's readings as
    TT[a] (runs of 8, features, 8), only those, so the search's working set stays in the core's cache."""
    nf = Z.shape[1]
    for a in range(t_chunk.size):
        c = t_chunk[a]
        for r in range(c_size[c]):
            for j in range(nf):
                TT[a, r // 8, j, r % 8] = Z[c_start[c] + r, j]
    for c in range(c_start.size):
        a, m = c_start[c], c_size[c]
        for j in range(nf):
            s = 0.0
            for r in range(a, a + m):
                s += Z[r, j]
            centre[c, j] = s / m
        far = 0.0
        for r in range(a, a + m):
            s = 0.0
            for j in range(nf):
                d = Z[r, j] - centre[c, j]
                s += d * d
            far = max(far, s)
        radius[c] = np.sqrt(far)


_KERNELS = None


def _kernels():
    global _KERNELS, _numba
    if _KERNELS is None:
        import numba

        _numba = numba
        # single-threaded and without the GIL: folds run side by side on threads
        _KERNELS = (_make_kernel(), numba.njit(cache=True, nogil=True)(_finish_py),
                    numba.njit(cache=True, nogil=True)(_centres_py))
    return _KERNELS


def _compiled_fold(Z, y_idx, tr_chunks, te_chunks, geo, k, weights):
    """The fold's kNN with the compiled chunk search; exact re-sort compiled too, proven or recomputed."""
    search, finish, centres = _kernels()
    c_start, c_size, slots, _ok, row_chunk = geo
    T = np.flatnonzero(tr_chunks)
    Qc = np.flatnonzero(te_chunks)
    centre = np.empty((c_start.size, Z.shape[1]))
    radius = np.empty(c_start.size)
    TT = np.zeros((T.size, -(-slots.shape[1] // 8), Z.shape[1], 8))
    centres(Z, c_start, c_size, centre, radius, T, TT)
    K = k + _HEAP_EXTRA
    te_rows = np.flatnonzero(te_chunks[row_chunk])          # test chunks' rows, in row order
    q_out = np.r_[0, np.cumsum(c_size[Qc])[:-1]]
    out_i = np.empty((te_rows.size, K), dtype=np.int64)
    out_d = np.empty((te_rows.size, K))
    centre_t = centre[T]
    search(Z, c_start[Qc], c_size[Qc], q_out, c_start[T], c_size[T], centre[Qc], centre_t,
           np.ascontiguousarray(centre_t.T), TT, radius[T], K, out_i, out_d)
    dist = np.empty((te_rows.size, k))
    nbr = np.zeros((te_rows.size, k), dtype=np.int64)
    proven = np.empty(te_rows.size, dtype=np.bool_)
    finish(Z, te_rows, out_i, out_d, k, dist, nbr, proven)
    tr_row = tr_chunks[row_chunk]
    if not proven.all():
        from analysis.classifier import knn_neighbors

        tr_rows = np.flatnonzero(tr_row)
        bad = np.flatnonzero(~proven)
        d_b, i_b = knn_neighbors(Z[tr_rows], Z[te_rows[bad]], k)
        dist[bad], nbr[bad] = d_b, tr_rows[i_b]
    n_cls = int(y_idx[tr_row].max()) + 1
    return knn_vote(dist, y_idx[nbr], n_cls, weights)


def knn_cv_predictions_plain(inputs, y, groups, folds: Sequence[Fold], k: int = 10,
                             weights: str = "distance", tare: bool = False) -> list[np.ndarray]:
    """The straightforward loop: the model's pipeline (tare, StandardScaler, brute-force kNN) fitted per fold."""
    out = []
    for fold in folds:
        tr, te = rows_of(groups, fold.train), rows_of(groups, fold.test)
        pipe = model_pipeline("knn", {"n_neighbors": k, "weights": weights}, tare).fit(inputs[tr], y[tr])
        out.append(pipe.predict(inputs[te]))
    return out
