"""``singulate analysis tables``: results per cloth x k x method, with Wilson intervals and Fisher tests."""

from __future__ import annotations

import argparse
import json
import sys

from analysis.logs import read_logs
from analysis.results import REFERENCE_METHOD, results_table
from analysis.tables import FORMATS, render

HELP = "the paper's Tables II/III from trial records, with Wilson intervals and Fisher tests"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from analysis.cli import non_negative_int
    from analysis.vocabulary import METHODS

    parser.add_argument("--format", choices=FORMATS, default="terminal",
                        help="output format (default: terminal); --json overrides")
    parser.add_argument("--reference", default=REFERENCE_METHOD, choices=METHODS, metavar="METHOD",
                        help=f"method the others are tested against: {', '.join(METHODS)} "
                             f"(default: {REFERENCE_METHOD})")
    add_trial_filters(parser, non_negative_int)


def add_trial_filters(parser: argparse.ArgumentParser, k_type) -> None:
    """--cloth and --k, shared with ``plot success``."""
    parser.add_argument("--cloth", help="only this cloth")
    parser.add_argument("--k", type=k_type, help="only this target number of layers")


def filter_trials(trials: list, cloth: str | None, k: int | None) -> tuple[list, str | None]:
    """The trials that pass --cloth/--k, and, when none does, one line saying what the logs hold."""
    if not trials:
        return [], "No trials in these logs."
    kept = [t for t in trials if (cloth is None or t.cloth == cloth) and (k is None or t.target_k == k)]
    if kept:
        return kept, None
    asked = " ".join(f"--{name} {v}" for name, v in (("cloth", cloth), ("k", k)) if v is not None)
    cloths = sorted({t.cloth or "?" for t in trials})
    ks = sorted({t.target_k for t in trials if t.target_k is not None})
    return [], (f"No trials match {asked}: the logs hold {len(trials)} trial(s) of "
                f"{', '.join(cloths)}, k = {', '.join(str(v) for v in ks) or '?'}.")


def run(args) -> int:
    try:
        logs = read_logs(args.logs)
    except FileNotFoundError as exc:
        print(f"tables: {exc}", file=sys.stderr)
        return 1
    trials, nothing = filter_trials(logs.trials(), args.cloth, args.k)
    if nothing:
        print(f"tables: {nothing}", file=sys.stderr)
        return 1
    table = results_table(trials, reference=args.reference)
    from analysis.results import SEALED

    sealed = any(r.method == SEALED for r in table.rows)
    if sealed:
        print("tables: an experiment is still running: its trials' methods stay sealed until it "
              "ends", file=sys.stderr)
    elif table.rows and not any(r.method == args.reference and r.n for r in table.rows):
        print(f"tables: no completed trials of the reference method {args.reference!r}; no p-values",
              file=sys.stderr)
    if args.json:
        out = table.to_dict()
        out["problems"] = [p.to_dict() for p in logs.problems]
        print(json.dumps(out, indent=2))
        return 0
    print(render(table, args.format), end="")
    if logs.problems and args.format == "terminal":
        print(f"\n{len(logs.problems)} problem(s) in the logs; see `singulate analysis summary`.", file=sys.stderr)
    return 0
