"""``singulate analysis train``: fit a tactile classifier on the logs' episodes and write a model file."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HELP = "train a tactile classifier from the logs into models/"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from analysis.classifier import MODEL_KINDS
    from analysis.cli import fraction_up_to_one, out_file, positive_int

    parser.add_argument("--model", choices=MODEL_KINDS, default="knn",
                        help="classifier: knn (the paper's, default), svm, lr or rf")
    parser.add_argument("--train-fraction", type=fraction_up_to_one, default=0.95, metavar="F",
                        help="fraction of episodes to train on (default 0.95, as the paper); "
                             "the rest (random episodes, never a class's last) is held out and scored; 1 = all")
    parser.add_argument("--tare", action=argparse.BooleanOptionalAction, default=True,
                        help="the model subtracts each attempt's pre-contact baseline mean, as the station's "
                             "bootstrap model (default); --no-tare: raw readings. Episodes without baseline "
                             "readings are skipped and counted")
    parser.add_argument("--cloth", help="only episodes of this cloth")
    parser.add_argument("--out", type=out_file, metavar="PATH",
                        help="model file to write (default: models/<model>_<cloth>[_tare]_<UTC time>.skops)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the held-out split (default 0)")
    parser.add_argument("--k", type=positive_int, help="kNN: neighbours (default 10)")
    parser.add_argument("--weights", choices=("distance", "uniform"),
                        help="kNN: vote weights (default distance, as the original code)")


def default_out(kind: str, cloth: str | None, tare: bool, when: float | None = None) -> Path:
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(when))
    from analysis.classifier import MODEL_SUFFIX

    return Path("models") / f"{kind}_{cloth or 'all'}{'_tare' if tare else ''}_{stamp}{MODEL_SUFFIX}"


def held_out_episodes(episode_labels: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """round(fraction x episodes) random episodes to hold out, never a class's last training episode."""
    labels = np.asarray(episode_labels)
    n_hold = int(round(fraction * labels.size))
    left = {int(c): int(n) for c, n in zip(*np.unique(labels, return_counts=True))}
    held = []
    for e in np.random.default_rng(seed).permutation(labels.size):
        if len(held) == n_hold:
            break
        if left[int(labels[e])] > 1:
            left[int(labels[e])] -= 1
            held.append(int(e))
    return np.sort(np.asarray(held, dtype=np.int64))


def run(args) -> int:
    from analysis.classifier import fit_model
    from analysis.cv import confusion_counts, row_normalized, rows_of
    from analysis.dataset import DatasetError, load_dataset
    from analysis.progress import stop_on_interrupt

    with stop_on_interrupt("train") as stop:
        try:
            ds = load_dataset(args.logs, cloth=args.cloth)
            if args.tare:
                ds = ds.with_baselines()
        except (FileNotFoundError, DatasetError) as exc:
            print(f"train: {exc}", file=sys.stderr)
            return 1
        held = held_out_episodes(ds.episode_labels, 1.0 - args.train_fraction, args.seed)
        train_eps = np.setdiff1d(np.arange(ds.n_episodes), held)
        train = ds.select_episodes(train_eps)
        params = {}
        if args.model == "knn":
            params = {"n_neighbors": args.k, "weights": args.weights}
        elif args.k is not None or args.weights is not None:
            print("train: --k and --weights apply to --model knn only", file=sys.stderr)
            return 2
        summary = train.summary()
        summary.update({"logs": str(args.logs), "cloth_filter": args.cloth, "tare": args.tare,
                        "train_fraction": args.train_fraction,
                        "seed": args.seed, "held_out_episodes": [ds.episode_ids[i] for i in held]})
        if not stop.interrupted:
            if not args.json:
                print(f"train: fitting {args.model} on {train.n_readings} readings of {train.n_episodes} episodes...",
                      file=sys.stderr)
            try:
                model = fit_model(train.X, train.y, args.model, params, training=summary, tare=args.tare,
                                  baseline=train.baseline_rows())
            except ValueError as exc:
                print(f"train: {exc}", file=sys.stderr)
                return 1
            held_score = None
            if held.size:
                te = rows_of(ds.groups, held)
                pred = np.concatenate([model.predict(ds.X[ds.groups == e], baseline=ds.episode_baseline[e:e + 1])
                                       for e in held])            # rows_of keeps episodes in this order
                norm = row_normalized(confusion_counts(ds.y[te], pred, np.unique(ds.y)))
                held_score = float(np.nanmean(np.diagonal(norm)))
            # kept in the file: the station shows it when the operator chooses a model
            model.metadata["training"]["held_out"] = {"episodes": int(held.size),
                                                      "balanced_accuracy": held_score}
            out = args.out or default_out(args.model, args.cloth, args.tare)
            try:
                model.save(out)
            except OSError as exc:
                print(f"train: cannot write {out}: {exc}", file=sys.stderr)
                return 1
    if stop.interrupted:
        return stop.exit_code
    report = {"model_file": str(out), "kind": model.kind, "params": model.params,
              "classes": [int(c) for c in model.classes], "training": summary,
              "held_out": {"episodes": int(held.size), "balanced_accuracy": held_score},
              "skipped": ds.skipped, "problems": list(ds.problems)}
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(f"wrote {out}")
    print(f"  {model.kind} {model.params}")
    print(f"  trained on {train.n_episodes} episodes, {train.n_readings} readings"
          f"{' (tared)' if args.tare else ''}; per class (episodes/readings): " +
          ", ".join(f"{c}: {summary['episodes_per_class'].get(c, 0)}/{summary['readings_per_class'].get(c, 0)}"
                    for c in summary["readings_per_class"]))
    if held.size:
        print(f"  held out {held.size} episodes: balanced accuracy {held_score:.3f}")
    if ds.skipped:
        print("  skipped: " + ", ".join(f"{k} {v}" for k, v in sorted(ds.skipped.items())))
    if ds.problems:
        print(f"  {len(ds.problems)} problem(s) in the data; first: {ds.problems[0]}", file=sys.stderr)
    return 0
