"""``singulate analysis verify``: check every experiment's sealed allocation.

For each experiment that ended, its revealed key must be the committed one, each
trial's revealed method the one committed in its ``trial_start``, each attempt must
open with its trial's secret, and the sequence of methods (make-ups included) must be
the schedule the key gives. An experiment still running is reported as sealed.
Exit 0 when nothing failed, 1 when something did (one line per problem).
"""

from __future__ import annotations

import argparse
import json
import sys

from analysis.allocation import verify_experiment
from analysis.logs import read_logs

HELP = "check the sealed allocations: commitments, attempts and the seeded schedule"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--session", metavar="NAME", help="only this session")


def run(args) -> int:
    try:
        logs = read_logs(args.logs)
    except FileNotFoundError as exc:
        print(f"verify: {exc}", file=sys.stderr)
        return 1
    experiments = [e for e in logs.folded().experiments
                   if args.session is None or e.session_id == args.session]
    if not experiments:
        where = f"session {args.session} of {args.logs}" if args.session else str(args.logs)
        print(f"verify: no experiments in {where}", file=sys.stderr)
        return 1
    rows, failed = [], 0
    for e in experiments:
        verdict, problems = verify_experiment(e)
        failed += verdict == "FAILED"
        rows.append({"session": e.session_id, "experiment": e.experiment, "verdict": verdict,
                     "trials": len(e.trials), "problems": problems})
    if args.json:
        print(json.dumps(rows, indent=2, default=str))
    else:
        words = {"verified": "verified: every method was fixed before its trial, the order is the key's",
                 "sealed": "sealed: still running, revealed when it ends",
                 "unsealed": "not sealed (written before sealing): nothing to check",
                 "FAILED": "FAILED"}
        for r in rows:
            print(f"{r['session']}/{r['experiment']}: {r['trials']} trials, {words[r['verdict']]}")
            for p in r["problems"]:
                print(f"  {p}")
    return 1 if failed else 0
