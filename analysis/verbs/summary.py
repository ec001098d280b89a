"""``singulate analysis summary``: what a log folder holds (after corrections) and what is wrong in it."""

from __future__ import annotations

import argparse
import json
import sys

from analysis.logs import LogSet, read_logs

HELP = "what a log folder holds: sessions, episodes by label and cloth, trials by method and outcome, problems"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from analysis.cli import non_negative_int

    parser.add_argument("--max-problems", type=non_negative_int, default=50,
                        help="list at most this many problems in text output (default: 50; all with --json)")


def summarize(logs: LogSet) -> dict:
    """Counts of a log set as plain data (what ``--json`` prints)."""
    sessions = []
    for s in logs.sessions:
        counts: dict[str, int] = {}
        for rec in s.records:
            counts[rec["type"]] = counts.get(rec["type"], 0) + 1
        meta = s.meta
        sessions.append({"session_id": s.session_id, "cloth": meta.get("cloth"), "operator": meta.get("operator"),
                         "created": meta.get("created"), "software_version": meta.get("software_version"),
                         "records": len(s.records), "by_type": counts, "problems": len(s.problems)})
    by_label: dict[str, dict[str, int]] = {}
    discarded: dict[str, dict[str, int]] = {}
    readings = 0
    relabeled = 0
    for e in logs.episodes(include_discarded=True):
        target = discarded if e.discarded else by_label
        label = "unlabelled" if e.label is None else str(e.label)
        cloth = e.cloth or "?"
        target.setdefault(cloth, {}).setdefault(label, 0)
        target[cloth][label] += 1
        relabeled += e.relabeled
        if not e.discarded:
            readings += e.n_readings
    trials: dict[str, dict[str, int]] = {}
    corrected = 0
    for t in logs.trials():
        key = t.outcome if t.status == "done" else t.status
        row = trials.setdefault(t.method or ("(sealed)" if t.sealed else "?"), {})
        row[key] = row.get(key, 0) + 1
        corrected += t.corrected
    return {
        "root": str(logs.root),
        "sessions": sessions,
        "episodes": {"by_cloth_and_label": by_label, "discarded_by_cloth_and_label": discarded,
                     "total": sum(sum(v.values()) for v in by_label.values()),
                     "discarded": sum(sum(v.values()) for v in discarded.values()),
                     "relabeled": relabeled, "readings": readings},
        "trials": {"by_method_and_outcome": trials, "total": sum(sum(v.values()) for v in trials.values()),
                   "corrected": corrected},
        "problems": [p.to_dict() for p in logs.problems],
    }


def _grid(title: str, rows: dict[str, dict[str, int]], cols: list[str], w0: int = 0) -> list[str]:
    if not rows:
        return [f"{title}: none"]
    names = sorted(rows)
    w0 = max(w0, len(title), *(len(n) for n in names))
    widths = [max(len(c), 3) for c in cols]
    out = [title.ljust(w0) + "  " + "  ".join(c.rjust(w) for c, w in zip(cols, widths)) + "  total"]
    for n in names:
        vals = [rows[n].get(c, 0) for c in cols]
        out.append(n.ljust(w0) + "  " + "  ".join(str(v).rjust(w) for v, w in zip(vals, widths))
                   + f"  {sum(vals):5d}")
    return out


def render(summary: dict, max_problems: int = 50) -> str:
    lines = [f"{summary['root']}: {len(summary['sessions'])} session(s)"]
    for s in summary["sessions"]:
        lines.append(f"  {s['session_id']}  cloth={s['cloth']} operator={s['operator']} "
                     f"records={s['records']}" + (f" problems={s['problems']}" if s["problems"] else ""))
    ep = summary["episodes"]
    lines.append("")
    lines.append(f"Episodes: {ep['total']} kept ({ep['readings']} readings), {ep['discarded']} discarded, "
                 f"{ep['relabeled']} relabeled")
    labels = sorted({lab for d in (ep["by_cloth_and_label"], ep["discarded_by_cloth_and_label"])
                     for row in d.values() for lab in row}, key=lambda x: (not x.isdigit(), x))
    w0 = max([len(c) for d in (ep["by_cloth_and_label"], ep["discarded_by_cloth_and_label"]) for c in d] + [14])
    lines += ["  " + line for line in _grid("cloth \\ layers", ep["by_cloth_and_label"], labels, w0)]
    if ep["discarded"]:
        lines += ["  " + line for line in _grid("discarded", ep["discarded_by_cloth_and_label"], labels, w0)]
    tr = summary["trials"]
    lines.append("")
    lines.append(f"Trials: {tr['total']} ({tr['corrected']} with a corrected outcome)")
    cols = ["success", "prediction_failure", "grasp_failure", "interrupted", "aborted", "awaiting", "open"]
    present = [c for c in cols if any(c in row for row in tr["by_method_and_outcome"].values())]
    if tr["total"]:
        lines += ["  " + line for line in _grid("method", tr["by_method_and_outcome"], present)]
    probs = summary["problems"]
    lines.append("")
    lines.append(f"Problems: {len(probs)}" + ("" if probs else " (none)"))
    for p in probs[:max_problems]:
        where = "" if p["offset_or_line"] is None else (
            f":{p['offset_or_line']}" if p["kind"] == "line" else f" (byte {p['offset_or_line']})")
        lines.append(f"  {p['file']}{where}: {p['message']}")
    if len(probs) > max_problems:
        lines.append(f"  ... and {len(probs) - max_problems} more (use --json for all)")
    return "\n".join(lines) + "\n"


def run(args) -> int:
    try:
        logs = read_logs(args.logs)
    except FileNotFoundError as exc:
        print(f"summary: {exc}", file=sys.stderr)
        return 1
    summary = summarize(logs)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(render(summary, getattr(args, "max_problems", 50)), end="")
    return 0
