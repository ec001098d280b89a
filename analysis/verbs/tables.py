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
    parser.add_argument("--format", choices=FORMATS, default="terminal",
                        help="output format (default: terminal); --json overrides")
    parser.add_argument("--reference", default=REFERENCE_METHOD,
                        help=f"method the others are tested against (default: {REFERENCE_METHOD})")
    parser.add_argument("--cloth", help="only this cloth")
    parser.add_argument("--k", type=int, help="only this target number of layers")


def run(args) -> int:
    try:
        logs = read_logs(args.logs)
    except FileNotFoundError as exc:
        print(f"tables: {exc}", file=sys.stderr)
        return 1
    trials = [t for t in logs.trials()
              if (args.cloth is None or t.cloth == args.cloth) and (args.k is None or t.target_k == args.k)]
    table = results_table(trials, reference=args.reference)
    if table.rows and not any(r.method == args.reference and r.n for r in table.rows):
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
