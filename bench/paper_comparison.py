"""The paper's comparison (Tables I-III) in the simulated lab, cell by cell beside the paper's.

For each seed: the station's bootstrap classifier (``station.bootstrap.ensure_model``
on ``SimRig(seed + 10_000)``, the same rig seed ``singulate station --study``
uses: the paper's protocol on the gray towel, labelled from the world's ground
truth, tared kNN), then ``station.study.run_study`` with it: every method on the
gray towel for k = 1 and 2 (Table II / III, top) and Feedback-Tactile on the
unseen cloths for k = 1 and 2 (bottom), ``--trials`` trials per cell, judged from
the world's ground truth. The seeds' trials are pooled per cell and printed beside
the paper's n/10 and its 95 % Wilson interval (n = 10), with whether the pooled
rate lands inside; then the attempts (mean ± sd) and the failures, and Table I:
the 100-fold episode-grouped cross-validation of each seed's bootstrap training
set (``analysis.cv.cross_validate``) against the paper's confusion matrix and
the bands of docs/simulator.md.

The image cells (Random-Image, Feedback-Image on the gray towel, Feedback-Image
on the unseen cloths) use each seed's bootstrapped image classifier
(``station.bootstrap.ensure_image_model`` on ``SimRig(seed + 20_000, camera=True)``,
as ``singulate station --study``: simulated gray-towel episodes with the camera's
frames, ResNet-18 at 64 px, 5 epochs); ``--no-image`` runs the 10 tactile cells only
(they then show "not run").

Usage (from the repo root)::

    .venv/bin/python bench/paper_comparison.py                    # 3 seeds x 100 trials
    .venv/bin/python bench/paper_comparison.py --seeds 3 4 5 --trials 50 --workers 2
    .venv/bin/python bench/paper_comparison.py --no-image          # the tactile cells only
    .venv/bin/python bench/paper_comparison.py --image-only        # the image cells only

With ``--root DIR`` each seed's bootstrap sessions and, once its trials are done,
its records (``DIR/seed<N>.json``) stay in DIR, so seeds can run as separate
processes (or one can be cut short) and be pooled afterwards; ``--pool DIR``
prints the tables from every finished seed there without running anything::

    .venv/bin/python bench/paper_comparison.py --seeds 0 --root runs/pc &   # one process a seed
    .venv/bin/python bench/paper_comparison.py --seeds 1 --root runs/pc &
    .venv/bin/python bench/paper_comparison.py --pool runs/pc
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import binomtest

from analysis.cv import cross_validate
from analysis.dataset import load_dataset
from analysis.results import results_from_records
from analysis.vocabulary import FEEDBACK_IMAGE, METHODS, RANDOM_IMAGE
from analysis.session_state import fold_session
from station.bootstrap import ensure_image_model, ensure_model
from station.policies import FEEDBACK_TACTILE, FIXED_OPEN_LOOP, RANDOM_TACTILE, TACTILE_METHODS
from station.rig_sim import SimRig
from station.study import run_study

GRAY, UNSEEN = "gray_towel", ("white_towel", "patterned_cloth")
#: The bootstrap's rig seed is the trial seed plus this (as ``singulate station --study``).
BOOTSTRAP_SEED_OFFSET = 10_000
#: The image bootstrap's rig seed is the trial seed plus this (as ``singulate station --study``).
IMAGE_BOOTSTRAP_SEED_OFFSET = 20_000


@dataclass(frozen=True)
class PaperCell:
    """One cell of the paper's Tables II / III (10 trials)."""

    cloth: str
    k: int
    method: str
    successes: int
    prediction_failures: int | None     # None: "-" (Fixed-Open-Loop)
    grasp_failures: int
    attempts: tuple[float, float] | None   # mean, sd; None: "1 (fixed)"
    n: int = 10

    def interval(self) -> tuple[float, float]:
        ci = binomtest(self.successes, self.n).proportion_ci(0.95, method="wilson")
        return float(ci.low), float(ci.high)


def _cells() -> list[PaperCell]:
    rows = [  # cloth, k, method, success, prediction failures, grasp failures, attempts
        (GRAY, 1, FIXED_OPEN_LOOP, 6, None, 4, None),
        (GRAY, 1, RANDOM_IMAGE, 5, 5, 0, (1.8, 0.7)),
        (GRAY, 1, RANDOM_TACTILE, 6, 3, 1, (4.8, 2.8)),
        (GRAY, 1, FEEDBACK_IMAGE, 8, 2, 0, (2.3, 0.8)),
        (GRAY, 1, FEEDBACK_TACTILE, 10, 0, 0, (3.1, 1.0)),
        ("white_towel", 1, FEEDBACK_IMAGE, 3, 5, 2, (1.6, 0.5)),
        ("white_towel", 1, FEEDBACK_TACTILE, 8, 0, 2, (2.3, 0.8)),
        ("patterned_cloth", 1, FEEDBACK_IMAGE, 2, 8, 0, (5.1, 4.3)),
        ("patterned_cloth", 1, FEEDBACK_TACTILE, 7, 2, 1, (4.6, 3.2)),
        (GRAY, 2, FIXED_OPEN_LOOP, 7, None, 3, None),
        (GRAY, 2, RANDOM_IMAGE, 6, 1, 3, (5.3, 3.0)),
        (GRAY, 2, RANDOM_TACTILE, 4, 4, 2, (6.0, 3.0)),
        (GRAY, 2, FEEDBACK_IMAGE, 9, 0, 1, (4.7, 0.9)),
        (GRAY, 2, FEEDBACK_TACTILE, 7, 1, 2, (6.4, 2.6)),
        ("white_towel", 2, FEEDBACK_IMAGE, 0, 8, 2, (9.2, 1.8)),
        ("white_towel", 2, FEEDBACK_TACTILE, 4, 2, 4, (5.0, 3.4)),
        ("patterned_cloth", 2, FEEDBACK_IMAGE, 0, 10, 0, (10.0, 0.0)),
        ("patterned_cloth", 2, FEEDBACK_TACTILE, 1, 3, 6, (6.4, 3.6)),
    ]
    return [PaperCell(*r) for r in rows]


#: The paper's Tables II and III, in their row order (18 cells).
PAPER_CELLS = _cells()
#: The paper's Table I (rows: true class, columns: predicted), balanced accuracy 0.84 ± 0.06.
PAPER_TABLE_I = np.array([[1.000, 0.000, 0.000, 0.000],
                          [0.000, 0.999, 0.000, 0.001],
                          [0.030, 0.003, 0.866, 0.100],
                          [0.128, 0.256, 0.138, 0.478]])
#: What the simulated classifier must show (docs/simulator.md): recall bands and balanced accuracy.
TABLE_I_BANDS = {"recall 0": (0.95, 1.0), "recall 1": (0.95, 1.0), "recall 2": (0.75, 0.92),
                 "recall 3": (0.35, 0.65), "balanced accuracy": (0.75, 0.90)}


def bootstrap(seed: int, root: Path):
    """The station's bootstrap classifier for ``seed`` and its report."""
    logs, models = root / f"seed{seed}" / "logs", root / f"seed{seed}" / "models"
    return ensure_model(SimRig(seed=seed + BOOTSTRAP_SEED_OFFSET), logs, models)


def image_bootstrap(seed: int, root: Path):
    """The station's bootstrapped image classifier for ``seed`` (its own simulated episodes)."""
    logs, models = root / f"seed{seed}" / "logs", root / f"seed{seed}" / "models"
    return ensure_image_model(SimRig(seed=seed + IMAGE_BOOTSTRAP_SEED_OFFSET, camera=True), logs, models)


def run_seed(model, seed: int, trials: int, workers: int,
             image_model=None, image_only: bool = False) -> tuple[list[dict], list[dict]]:
    """Trial records of the paper's plan for one seed (gray: every method; unseen: the feedback
    methods; without ``image_model`` the tactile methods only), and the attempts of those trials
    with their sealed fields opened (see ``opened_attempts``)."""
    if image_model is None:
        plan = [([GRAY], list(TACTILE_METHODS)), (list(UNSEEN), [FEEDBACK_TACTILE])]
    elif image_only:
        plan = [([GRAY], [RANDOM_IMAGE, FEEDBACK_IMAGE]), (list(UNSEEN), [FEEDBACK_IMAGE])]
    else:
        plan = [([GRAY], list(METHODS)), (list(UNSEEN), [FEEDBACK_IMAGE, FEEDBACK_TACTILE])]
    records: list[dict] = []
    attempts: list[dict] = []
    for cloths, methods in plan:
        study = run_study(model, target_ks=(1, 2), cloths=cloths, methods=methods,
                          trials_per_method=trials, seed=seed, workers=workers,
                          image_model=image_model)
        records += study.records if not records else study.records[1:]
        attempts += opened_attempts(study.records)
    return [{**r, "id": i} for i, r in enumerate(records)], attempts


def opened_attempts(records: list[dict]) -> list[dict]:
    """One study's attempt records as the analysis reads them once the experiment has ended:
    the reducer opens the blinded (sealed) fields, the window decision among them."""
    state = fold_session(records, records[0].get("session_id", ""))
    return [a for t in state.trials for a in t.attempts]


def rows_by_cell(records: list[dict]) -> dict:
    return {(r.cloth, r.target_k, r.method): r for r in results_from_records(records).rows}


def _fmt_att(att) -> str:
    return "1 (fixed)" if att is None else f"{att[0]:.1f} ± {att[1]:.1f}"


def comparison_table(pooled: dict, per_seed: list[dict]) -> tuple[str, int, int]:
    """Markdown: every cell beside the paper's; and how many run cells land inside."""
    lines = ["| cloth | k | method | paper | paper 95 % interval | simulated (pooled) | per seed | in? "
             "| attempts (paper) | attempts (sim) | pred. / grasp fail (paper, per 10) "
             "| pred. / grasp fail (sim, per 10) |",
             "|---|---|---|---:|---|---:|---|---|---:|---:|---:|---:|"]
    inside = ran = 0
    for c in PAPER_CELLS:
        lo, hi = c.interval()
        head = f"| {c.cloth} | {c.k} | {c.method} | {c.successes}/{c.n} | [{lo:.3f}, {hi:.3f}] "
        pf_paper = "-" if c.prediction_failures is None else str(c.prediction_failures)
        row = pooled.get((c.cloth, c.k, c.method))
        if row is None:
            lines.append(head + f"| not run | | | {_fmt_att(c.attempts)} | | "
                         f"{pf_paper} / {c.grasp_failures} | |")
            continue
        ran += 1
        rate = row.successes / row.n
        ok = lo <= rate <= hi
        inside += ok
        seeds = " ".join(f"{s[(c.cloth, c.k, c.method)].success_rate:.2f}" for s in per_seed)
        att = "1 (fixed)" if row.fixed else f"{row.attempts_mean:.1f} ± {row.attempts_std:.1f}"
        pf = "-" if row.fixed else f"{10 * row.prediction_failures / row.n:.1f}"
        lines.append(head + f"| {rate:.3f} ({row.successes}/{row.n}) | {seeds} | "
                     f"{'in' if ok else '**out**'} | {_fmt_att(c.attempts)} | {att} | "
                     f"{pf_paper} / {c.grasp_failures} | {pf} / {10 * row.grasp_failures / row.n:.1f} |")
    return "\n".join(lines), inside, ran


def window_confusion(attempts: list[dict]) -> str:
    """Per cloth and classifier (tactile / image): the trials' window decisions against the
    layers really pinched (rows)."""
    per: dict[str, np.ndarray] = {}
    for r in attempts:
        truth = r.get("sim_truth")
        if truth and truth.get("layers_pinched") is not None and r.get("decision") is not None:
            m = per.setdefault(f"{truth['cloth']} ({r.get('classifier') or 'tactile'})", np.zeros((4, 4)))
            m[min(int(truth["layers_pinched"]), 3), int(r["decision"])] += 1
    lines = ["| cloth | pinched | attempts | decided 0 | 1 | 2 | 3 |", "|---|---|---:|---:|---:|---:|---:|"]
    for cloth, m in per.items():
        for i, row in enumerate(m):
            n = row.sum()
            cells = " | ".join(f"{v / n:.3f}" if n else "—" for v in row)
            lines.append(f"| {cloth} | {i} | {int(n)} | {cells} |")
    return "\n".join(lines)


def table_i(seeds, datasets) -> tuple[str, list[str]]:
    """Table I from each seed's bootstrap training set: CV beside the paper's, and the bands."""
    results = [cross_validate(ds, "knn", n_folds=100, seed=0, tare=True) for ds in datasets]
    lines = ["| true \\ pred | 0 | 1 | 2 | 3 | paper row |", "|---|---|---|---|---|---|"]
    mean = np.nanmean([r.confusion for r in results], axis=0)
    for i in range(4):
        lines.append(f"| {i} | " + " | ".join(f"{v:.3f}" for v in mean[i]) + " | "
                     + " ".join(f"{v:.3f}" for v in PAPER_TABLE_I[i]) + " |")
    lines += ["", "| bootstrap of seed | episodes 0/1/2/3 | recall 0 | recall 1 | recall 2 | recall 3 "
              "| 2 → 1 | 2 → 3 | 3 → 1 | 3 → 2 | balanced accuracy |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for seed, ds, r in zip(seeds, datasets, results):
        c = r.confusion
        counts = np.bincount(ds.episode_labels, minlength=4)
        lines.append(f"| {seed} | {'/'.join(map(str, counts))} | " + " | ".join(
            f"{c[i, i]:.3f}" for i in range(4)) + f" | {c[2, 1]:.3f} | {c[2, 3]:.3f} | {c[3, 1]:.3f}"
            f" | {c[3, 2]:.3f} | {r.balanced_accuracy_mean:.3f} ± {r.balanced_accuracy_std:.3f} |")
    # the bands hold for the mean over the seeds: one bootstrap set (15 episodes a
    # label, like the paper's ~54 episodes in all) scatters by several points
    values = {f"recall {i}": mean[i, i] for i in range(4)}
    values["balanced accuracy"] = float(np.mean([r.balanced_accuracy_mean for r in results]))
    problems = [f"{name} {values[name]:.3f} outside [{lo}, {hi}]"
                for name, (lo, hi) in TABLE_I_BANDS.items() if not lo <= values[name] <= hi]
    if not mean[2, 3] > mean[2, 1]:
        problems.append(f"2 layers read as 1 ({mean[2, 1]:.3f}) as often as as 3 ({mean[2, 3]:.3f}); "
                        "the paper's are 0.003 and 0.100")
    lines.append("| paper | (18,838 readings) | " + " | ".join(
        f"{PAPER_TABLE_I[i, i]:.3f}" for i in range(4)) + " | 0.003 | 0.100 | 0.256 | 0.138 | 0.84 ± 0.06 |")
    return "\n".join(lines), problems


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                   help="trial seeds; each bootstraps its own classifier (default 0 1 2)")
    p.add_argument("--trials", type=int, default=100, help="trials per cell and seed (default 100)")
    p.add_argument("--workers", type=int, default=1, help="processes per study (default 1)")
    p.add_argument("--no-table-i", action="store_true", help="skip the cross-validation of Table I")
    p.add_argument("--no-image", action="store_true",
                   help="the tactile cells only (no image bootstrap, no image methods)")
    p.add_argument("--image-only", action="store_true",
                   help="the 8 image cells only (the tactile ones then show \"not run\")")
    p.add_argument("--root", type=Path, default=None,
                   help="keep each seed's bootstrap sessions and its records (seed<N>.json) here "
                        "(default: a temporary folder)")
    p.add_argument("--pool", type=Path, default=None, metavar="DIR",
                   help="run nothing: pool the finished seeds saved in DIR by --root and print the tables")
    args = p.parse_args(argv)
    if args.trials < 1 or args.workers < 1:
        p.error("--trials and --workers must be >= 1")
    if args.image_only and args.no_image:
        p.error("--image-only and --no-image exclude each other")

    t0 = time.perf_counter()
    if args.pool is not None:
        saved = sorted(args.pool.glob("seed*.json"), key=lambda f: int(f.stem[4:]))
        if not saved:
            p.error(f"--pool {args.pool}: no finished seed (seed<N>.json) there")
        runs = [json.loads(f.read_text()) for f in saved]
        root = args.pool
        print(f"pooling {len(runs)} finished seed(s) from {root}: "
              + ", ".join(f"seed {r['seed']} ({r['trials']} trials, {r['date']})" for r in runs))
    else:
        root = args.root or Path(tempfile.mkdtemp(prefix="paper_comparison_"))
        root.mkdir(parents=True, exist_ok=True)
        runs = [run_one_seed(seed, root, args) for seed in args.seeds]
    report(runs, root, args, t0)
    return 0


def run_one_seed(seed: int, root: Path, args) -> dict:
    """Bootstrap and run one seed; its records are saved as ``root/seed<N>.json`` when done."""
    t = time.perf_counter()
    model, report_ = bootstrap(seed, root)
    print(f"seed {seed}: bootstrap {report_.message} "
          f"(labels {report_.episodes_per_label}) in {time.perf_counter() - t:.0f} s", flush=True)
    image_model = None
    if not args.no_image:
        t = time.perf_counter()
        image_model, image_report = image_bootstrap(seed, root)
        print(f"seed {seed}: image bootstrap {image_report.message} in "
              f"{time.perf_counter() - t:.0f} s", flush=True)
    t = time.perf_counter()
    records, attempts = run_seed(model, seed, args.trials, args.workers, image_model, args.image_only)
    print(f"seed {seed}: trials in {time.perf_counter() - t:.0f} s", flush=True)
    run = {"seed": seed, "trials": args.trials, "records": records, "attempts": attempts,
           "tactile_session": report_.session,
           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
           "load": [round(v, 1) for v in os.getloadavg()]}
    (root / f"seed{seed}.json").write_text(json.dumps(run, default=_jsonable))
    return json.loads((root / f"seed{seed}.json").read_text())   # pooled as --pool reads it


def _jsonable(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (set, frozenset)):
        return sorted(value)
    return repr(value)


def report(runs: list[dict], root: Path, args, t0: float) -> None:
    """The pooled tables of ``runs`` (one a seed)."""
    seeds = [r["seed"] for r in runs]
    all_records: list[dict] = []
    all_attempts: list[dict] = []
    per_seed = []
    for run in runs:
        records = run["records"]
        all_attempts += run["attempts"]
        per_seed.append(rows_by_cell(records))
        offset = len(all_records)
        all_records += [{**r, "id": offset + i} for i, r in enumerate(records if not offset else records[1:])]
    pooled = rows_by_cell(all_records)
    table, inside, ran = comparison_table(pooled, per_seed)
    trials = sorted({r["trials"] for r in runs})
    print()
    print(f"## Tables II and III: {len(seeds)} seeds x {'/'.join(map(str, trials))} trials per cell, pooled")
    print()
    print(table)
    print()
    print(f"{inside} of {ran} simulated cells inside the paper's 95 % Wilson interval "
          f"({len(PAPER_CELLS) - ran} not run)")
    print()
    print("## Window decisions in these trials (every method), by the layers really pinched")
    print()
    print(window_confusion(all_attempts))
    if not args.no_table_i:
        # Table I from each seed's tactile bootstrap session only (the image bootstrap's episodes
        # are in the same logs folder)
        datasets = [load_dataset(root / f"seed{r['seed']}" / "logs" / (r.get("tactile_session") or ""),
                                 cloth=GRAY).with_baselines() for r in runs]
        text, problems = table_i(seeds, datasets)
        print()
        print("## Table I: 100-fold episode-grouped CV of each seed's bootstrap training set (tared)")
        print()
        print(text)
        print()
        print("Table I bands (mean over the seeds): "
              + ("all met" if not problems else "; ".join(problems)))
    print()
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} cores, load "
          f"{' '.join(f'{v:.1f}' for v in os.getloadavg())} at the end, Python {platform.python_version()}")
    print(f"date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; seeds {seeds}, "
          f"{'/'.join(map(str, trials))} trials, {args.workers} worker(s); took {time.perf_counter() - t0:.0f} s")
    for run in runs:
        print(f"seed {run['seed']}: finished {run['date']}, load {' '.join(map(str, run['load']))}")


if __name__ == "__main__":
    sys.exit(main())
