"""``singulate analysis import-cloth-reskin DIR --out LOGDIR``: the original lab's dataset -> a session log."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from analysis.importer import ProgressPrinter, import_cloth_reskin

HELP = "convert the original lab's published dataset (class/episode folders of reskin_data.csv) into a session log"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", type=Path, metavar="DIR", help="dataset root holding the class folders")
    parser.add_argument("--out", type=Path, metavar="LOGDIR",
                        help="logs folder to write the new session into (default: --logs)")
    parser.add_argument("--cloth", default="gray_towel", help="cloth of every episode (default: gray_towel)")
    parser.add_argument("--operator", default="import", help="operator recorded in the session (default: import)")
    parser.add_argument("--quiet", action="store_true", help="no progress line")


def run(args) -> int:
    out = args.out if args.out is not None else args.logs
    progress = None if (args.quiet or args.json) else ProgressPrinter(sys.stderr)
    try:
        report = import_cloth_reskin(args.dir, out, cloth=args.cloth, operator=args.operator, progress=progress)
    except FileNotFoundError as exc:
        print(f"import-cloth-reskin: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(report.to_dict(), indent=2))
    else:
        if report.session_id:
            labels = ", ".join(f"{k} layers: {v}" for k, v in sorted(report.by_label.items()))
            print(f"session {report.session_id} in {out}")
            print(f"imported {report.episodes} of {report.found} episodes ({labels}); "
                  f"{report.readings} grasp readings, {report.baseline_readings} baseline readings")
        if report.skipped_episodes or report.skipped_rows:
            print(f"skipped {report.skipped_episodes} episodes and {report.skipped_rows} rows:")
        for p in report.problems:
            print(f"  {p}")
        if report.interrupted:
            print("interrupted: the episodes written so far are a valid session")
    if report.interrupted:
        return 130
    if report.session_id is None:
        print(f"import-cloth-reskin: nothing to import under {args.dir}", file=sys.stderr)
        return 1
    return 0
