"""``singulate analysis cv``: episode-grouped cross-validation of the tactile classifiers."""

from __future__ import annotations

import argparse
import json
import sys

HELP = "episode-grouped cross-validation: confusion matrix, balanced accuracy"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from analysis.classifier import MODEL_KINDS
    from analysis.cli import fraction_open, positive_int

    parser.add_argument("--folds", type=positive_int, default=100,
                        help="number of random 80/20 episode splits (default 100)")
    parser.add_argument("--test-fraction", type=fraction_open, default=0.2, metavar="F",
                        help="fraction of episodes tested per fold, by class (default 0.2)")
    parser.add_argument("--model", choices=MODEL_KINDS, default="knn", help="classifier (default knn)")
    parser.add_argument("--compare", action="store_true",
                        help="run knn, svm, lr and rf on the same folds, side by side")
    parser.add_argument("--cloth", help="only episodes of this cloth")
    parser.add_argument("--train-cloth", help="train on this cloth's episodes ...")
    parser.add_argument("--test-cloth", help="... and test on this cloth's (generalization to an unseen cloth)")
    parser.add_argument("--tare", action=argparse.BooleanOptionalAction, default=True,
                        help="the model subtracts each episode's pre-contact baseline mean, as `train` (default); "
                             "--no-tare: raw readings. Episodes without baseline readings are skipped and counted")
    parser.add_argument("--seed", type=int, default=0, help="seed of the splits (default 0)")
    parser.add_argument("--k", type=positive_int, help="kNN: neighbours (default 10)")
    parser.add_argument("--weights", choices=("distance", "uniform"), help="kNN: vote weights (default distance)")


def run(args) -> int:
    from analysis.classifier import MODEL_KINDS
    from analysis.cv import cross_validate, make_folds
    from analysis.dataset import DatasetError, load_dataset
    from analysis.progress import Progress, stop_on_interrupt

    kinds = list(MODEL_KINDS) if args.compare else [args.model]
    with stop_on_interrupt("cv") as stop:
        try:
            ds = load_dataset(args.logs, cloth=args.cloth)
            if args.tare:
                ds = ds.with_baselines()
            folds = make_folds(ds, args.folds, args.test_fraction, args.seed, args.train_cloth, args.test_cloth)
        except (FileNotFoundError, DatasetError, ValueError) as exc:
            print(f"cv: {exc}", file=sys.stderr)
            return 1
        results = {}
        for kind in kinds:
            # one count per model: their folds take very different times (kNN's compiled folds
            # ~20 ms, an SVM's seconds), so one rate for all would promise the end too early
            with Progress(len(folds), what="folds", label=f"cv {kind}") as progress:
                params = {"n_neighbors": args.k, "weights": args.weights} if kind == "knn" else {}
                results[kind] = cross_validate(ds, kind, params, test_fraction=args.test_fraction, seed=args.seed,
                                               train_cloth=args.train_cloth, test_cloth=args.test_cloth,
                                               on_fold=progress.advance, folds=folds, tare=args.tare)
    if stop.interrupted:
        return stop.exit_code
    first = next(iter(results.values()))
    if args.json:
        if args.compare:
            out = {"classes": first.classes, "folds": first.folds,
                   "models": {k: r.to_dict() for k, r in results.items()}}
        else:
            out = first.to_dict()
        out["skipped"] = ds.skipped
        out["problems"] = list(ds.problems)
        print(json.dumps(out, indent=2))
        return 0
    print(render(results, ds))
    return 0


def render(results: dict, ds) -> str:
    first = next(iter(results.values()))
    s = first.settings
    lines = [f"{first.folds} folds, {s['episodes']} episodes, {s['readings']} readings"
             f"{', tared' if s['tared'] else ''}, test fraction {s['test_fraction']}, seed {s['seed']}"]
    if s.get("train_cloth") or s.get("test_cloth"):
        lines.append(f"train cloth {s.get('train_cloth') or 'any'} -> test cloth {s.get('test_cloth') or 'any'}")
    for kind, r in results.items():
        lines.append("")
        lines.append(f"{kind} {r.params}: balanced accuracy {r.balanced_accuracy_mean:.3f} ± {r.balanced_accuracy_std:.3f}")
        lines.append("  true \\ pred " + " ".join(f"{c:>6}" for c in r.classes) + "   recall")
        for i, c in enumerate(r.classes):
            row = " ".join("     -" if v != v else f"{v:6.3f}" for v in r.confusion[i])
            rec = r.recall[c]
            lines.append(f"  {c:>11} {row}   {'-' if rec != rec else f'{rec:.3f}'}")
    if len(results) > 1:
        lines.append("")
        lines.append("  model  balanced accuracy   " + " ".join(f"recall {c}" for c in first.classes))
        for kind, r in results.items():
            lines.append(f"  {kind:<5}  {r.balanced_accuracy_mean:.3f} ± {r.balanced_accuracy_std:.3f}       " +
                         " ".join(f"{r.recall[c]:8.3f}" for c in first.classes))
    if ds.skipped:
        lines.append("skipped: " + ", ".join(f"{k} {v}" for k, v in sorted(ds.skipped.items())))
    return "\n".join(lines)
