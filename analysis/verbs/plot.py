"""``singulate analysis plot``: episodes, confusion matrices and success rates, in the terminal or to a file.

    singulate analysis plot episode SESSION/ID [--save ep.png]
    singulate analysis plot confusion --cv cv.json | --model models/knn.skops [--save conf.svg]
    singulate analysis plot success [--cloth C] [--k K] [--save success.pdf]

``--save`` writes the same figure to a file: ``.png``, ``.svg`` and ``.pdf`` are
matplotlib figures in the paper's style, ``.txt`` and ``.html`` the terminal figure.
In a pipe (or with ``NO_COLOR`` set) the terminal figure has no colour codes.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np

from analysis import plots
from analysis.logs import read_logs

HELP = "terminal plots of episodes, confusion matrices and success rates (--save FILE.png|.svg|.pdf|.txt|.html)"


MIN_WIDTH, MIN_HEIGHT = 30, 8       # smaller terminal figures are unreadable


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from analysis.cli import _number, non_negative_int, out_file
    from analysis.verbs.tables import add_trial_filters

    sub = parser.add_subparsers(dest="what", metavar="WHAT", required=True)
    ep = sub.add_parser("episode", help="an episode's 15 B channels over time")
    ep.add_argument("episode", metavar="EPISODE_ID", help="the station's episode number #N (or SESSION_ID/#N), or SESSION_ID/ID, or the "
                         "bare id if only one session has it")
    ep.add_argument("--baseline", action="store_true", help="plot the baseline readings instead")
    conf = sub.add_parser("confusion", help="a confusion matrix from a cv --json file or a model")
    src = conf.add_mutually_exclusive_group(required=True)
    src.add_argument("--cv", type=Path, metavar="FILE", help="JSON written by `singulate analysis cv --json`")
    src.add_argument("--model", type=Path, metavar="FILE",
                     help="model file: its stored CV confusion, else its predictions on the episodes in --logs; "
                          "an image model (.safetensors): its validation confusion")
    succ = sub.add_parser("success", help="success rate by method, per cloth and k (Wilson 95%% CI)")
    add_trial_filters(succ, non_negative_int)
    for p in (ep, conf, succ):
        p.add_argument("--save", type=out_file, metavar="FILE",
                       help="also write the figure (.png, .svg, .pdf, .txt, .html)")
        p.add_argument("--width", type=_number(int, MIN_WIDTH), default=None,
                       help=f"terminal columns, >= {MIN_WIDTH} (default: the terminal's)")
        p.add_argument("--height", type=_number(int, MIN_HEIGHT), default=None,
                       help=f"terminal rows, >= {MIN_HEIGHT} (default: the terminal's)")
        # --logs/--json belong to the verb; accept them after WHAT too.
        p.add_argument("--logs", type=Path, default=argparse.SUPPRESS, help=argparse.SUPPRESS)
        p.add_argument("--json", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS)


class PlotError(Exception):
    """A figure cannot be made (the message says why)."""


def _episode(args):
    logs = read_logs(args.logs)
    try:
        ep = logs.episode(args.episode)
    except KeyError as exc:
        raise PlotError(exc.args[0]) from None
    if args.baseline:
        from analysis.logs import Episode

        ep = Episode(ep.session_id, ep.id, {**ep.record, "readings": ep.baseline}, ep.label, ep.original_label)
    if ep.n_readings == 0:
        raise PlotError(f"episode {ep.key} has no {'baseline ' if args.baseline else ''}readings")
    fig = plots.episode_figure(ep)
    if args.baseline:
        fig.title = fig.title.replace("readings", "baseline readings")
    data = {"episode": ep.key, "label": ep.label, "cloth": ep.cloth, "n_readings": ep.n_readings,
            "channel_means": np.asarray(ep.readings["b"], float).mean(axis=0).round(3).tolist()}
    return fig, data


def _confusion_from_json(d: dict, where: str):
    for cand in (d, d.get("cv") if isinstance(d.get("cv"), dict) else None,
                 (d.get("training") or {}).get("cv") if isinstance(d.get("training"), dict) else None):
        if isinstance(cand, dict) and "confusion" in cand and "classes" in cand:
            conf = np.array([[np.nan if v is None else float(v) for v in row] for row in cand["confusion"]])
            classes = [int(c) for c in cand["classes"]]
            if conf.shape != (len(classes), len(classes)):
                raise PlotError(f"{where}: confusion is {conf.shape}, expected {len(classes)} x {len(classes)}")
            return conf, classes, cand
    raise PlotError(f"{where}: no 'confusion' and 'classes' in it")


def _confusion(args):
    if args.cv is not None:
        try:
            d = json.loads(args.cv.read_text())
        except (OSError, ValueError) as exc:
            raise PlotError(f"{args.cv}: cannot read JSON ({exc})") from None
        conf, classes, src = _confusion_from_json(d, str(args.cv))
        bal = src.get("balanced_accuracy")
        title = f"cross-validated confusion ({src.get('model', 'model')})"
        if isinstance(bal, dict) and bal.get("mean") is not None:
            title += f", balanced accuracy {bal['mean']:.2f} +- {bal.get('std') or 0:.2f}"
        fig = plots.confusion_figure(conf, classes, title)
        return fig, {"source": str(args.cv), "classes": classes, "confusion": src["confusion"]}
    if args.model.suffix == ".safetensors":  # an image model: its stored validation confusion
        from analysis.image_model import ImageModelError, read_metadata

        try:
            val = read_metadata(args.model).get("val") or {}
            conf, classes, _ = _confusion_from_json(val, str(args.model))
        except ImageModelError as exc:
            raise PlotError(str(exc)) from None
        ba = val.get("balanced_accuracy")
        title = f"validation confusion of {args.model.name} (held-out episodes)"
        if ba is not None:
            title += f", balanced accuracy {ba:.2f}"
        return plots.confusion_figure(conf, classes, title), {"source": str(args.model), "classes": classes,
                                                               "confusion": val["confusion"]}
    from analysis.classifier import ModelFileError, load_model  # only this path needs the classifier

    try:
        model = load_model(args.model)
    except (ModelFileError, OSError) as exc:
        raise PlotError(str(exc)) from None
    meta = getattr(model, "metadata", {}) or {}
    try:
        conf, classes, _ = _confusion_from_json(meta, str(args.model))
        fig = plots.confusion_figure(conf, classes, f"stored CV confusion of {args.model.name}")
        return fig, {"source": str(args.model), "classes": classes, "confusion": conf.tolist()}
    except PlotError:
        pass
    classes = [int(c) for c in model.classes]
    counts = np.zeros((len(classes), len(classes)), np.int64)
    n_eps = 0
    no_baseline = 0
    for ep in read_logs(args.logs).episodes():
        if ep.label not in classes or ep.n_readings == 0:
            continue
        base = ep.baseline.get("b")
        if model.tares and (base is None or len(base) == 0):
            no_baseline += 1          # a tared model needs the episode's baseline, as the station's attempts
            continue
        pred = np.asarray(model.predict(ep.readings["b"], baseline=base))
        idx = np.searchsorted(classes, pred)
        np.add.at(counts[classes.index(ep.label)], idx, 1)
        n_eps += 1
    if n_eps == 0:
        why = f" ({no_baseline} without the baseline readings this tared model needs)" if no_baseline else ""
        raise PlotError(f"{args.model}: no stored confusion, and no labelled episodes in {args.logs} to evaluate "
                        f"it on{why}")
    tot = counts.sum(axis=1, keepdims=True)
    conf = np.where(tot > 0, counts / np.maximum(tot, 1), np.nan)
    fig = plots.confusion_figure(conf, classes, f"{args.model.name} on {n_eps} episodes in {args.logs} "
                                 "(per reading; not cross-validated)", counts=counts)
    return fig, {"source": str(args.model), "logs": str(args.logs), "episodes": n_eps, "classes": classes,
                 "counts": counts.tolist(), "tares": model.tares, "skipped_no_baseline": no_baseline}


def _success(args):
    from analysis.results import results_table
    from analysis.verbs.tables import filter_trials

    trials, nothing = filter_trials(read_logs(args.logs).trials(), args.cloth, args.k)
    if nothing:
        raise PlotError(nothing)
    table = results_table(trials)
    rows = [r for r in table.rows if r.n]
    if not rows:
        raise PlotError(f"no completed trials in {args.logs}")
    return plots.success_figure(rows), {"rows": [r.to_dict() for r in rows]}


def run(args) -> int:
    makers = {"episode": _episode, "confusion": _confusion, "success": _success}
    try:
        fig, data = makers[args.what](args)
        if args.save is not None:
            plots.save(fig, args.save)
            data["saved"] = str(args.save)
    except FileNotFoundError as exc:
        print(f"plot {args.what}: {exc}", file=sys.stderr)
        return 1
    except (PlotError, ValueError) as exc:
        print(f"plot {args.what}: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(data, indent=2))
        return 0
    cols, rows = shutil.get_terminal_size((100, 30))
    color = sys.stdout.isatty() and not os.environ.get("NO_COLOR")   # plain text into pipes and files
    print(plots.to_terminal(fig, args.width or min(cols, 160), args.height or max(20, rows - 4), color=color),
          end="")
    if args.save is not None:
        print(f"saved {args.save}", file=sys.stderr)
    return 0
