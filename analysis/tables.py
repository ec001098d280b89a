"""The results table as text: ``terminal``, ``markdown``, ``csv`` or ``latex`` (``render``).

The ``tables`` verb prints it, and so do the station's headless runs and
studies (which must not import the command-line layer).
"""

from __future__ import annotations

import csv
import io

from analysis.results import ResultRow, ResultsTable

FORMATS = ("terminal", "markdown", "csv", "latex")


# ----------------------------------------------------------------- cells


def success_cell(r: ResultRow) -> str:
    return f"{r.successes}/{r.n}"


def ci_cell(r: ResultRow) -> str:
    return f"[{r.wilson_low:.2f}, {r.wilson_high:.2f}]" if r.n else "-"


def p_cell(r: ResultRow) -> str:
    if r.p_vs_reference is None:
        return "(ref)" if r.method == r.reference else "-"
    return "<0.001" if r.p_vs_reference < 0.001 else f"{r.p_vs_reference:.3f}"


def attempts_cell(r: ResultRow, pm: str = "±") -> str:
    if r.fixed:
        return "1 (fixed)"
    if r.attempts_mean is None:
        return "-"
    if r.n == 1:                        # one trial has no spread to show
        return f"{r.attempts_mean:.1f} (n = 1)"
    sep = " " if pm == "±" else ""
    return f"{r.attempts_mean:.1f}{sep}{pm}{sep}{r.attempts_std:.1f}"


def _pred_cell(r: ResultRow) -> str:
    """Fixed-Open-Loop has no classifier: '-' (as in the paper) unless something was recorded."""
    if r.fixed and r.prediction_failures == 0:
        return "-"
    return f"{r.prediction_failures}/{r.n}"


HEADER = ["Cloth", "k", "Method", "Success", "95% CI", "p vs ref", "Pred. fail", "Grasp fail", "Attempts"]


def _cells(r: ResultRow, pm: str = "±") -> list[str]:
    return [r.cloth, "?" if r.target_k is None else str(r.target_k), r.method, success_cell(r), ci_cell(r),
            p_cell(r), _pred_cell(r), f"{r.grasp_failures}/{r.n}", attempts_cell(r, pm)]


# ----------------------------------------------------------------- formats


def render(table: ResultsTable, fmt: str = "terminal") -> str:
    """Render a results table as ``terminal``, ``markdown``, ``csv`` or ``latex`` text."""
    if fmt == "terminal":
        return _terminal(table)
    if fmt == "markdown":
        return _markdown(table)
    if fmt == "csv":
        return _csv(table)
    if fmt == "latex":
        return _latex(table)
    raise ValueError(f"unknown format {fmt!r}; choose one of {', '.join(FORMATS)}")


def _not_completed_lines(table: ResultsTable) -> list[str]:
    if not table.not_completed:
        return []
    lines = ["", "Not counted (no outcome):"]
    for t in table.not_completed:
        reason = f": {t['reason']}" if t.get("reason") else ""
        lines.append(f"  {t['trial']}  {t['cloth']} k={t['target_k']} {t['method']}  {t['status']}{reason}")
    return lines


def _terminal(table: ResultsTable) -> str:
    if not table.rows:
        return "No trials in these logs.\n"
    rows = [HEADER] + [_cells(r) for r in table.rows]
    widths = [max(len(row[i]) for row in rows) for i in range(len(HEADER))]
    lines = []
    for j, row in enumerate(rows):
        lines.append("  ".join(c.ljust(w) if i < 3 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths))).rstrip())
        if j == 0:
            lines.append("  ".join("-" * w for w in widths))
    lines.append("")
    lines.append(f"95% CI: Wilson interval of the success rate. p: Fisher's exact test (two-sided) "
                 f"of successes vs {table.reference} on the same cloth and k.")
    lines += _not_completed_lines(table)
    return "\n".join(lines) + "\n"


def _markdown(table: ResultsTable) -> str:
    lines = ["| " + " | ".join(HEADER) + " |", "|" + "|".join(["---"] * 3 + ["---:"] * (len(HEADER) - 3)) + "|"]
    lines += ["| " + " | ".join(_cells(r)) + " |" for r in table.rows]
    lines.append("")
    lines.append(f"95% CI: Wilson. p: Fisher's exact test (two-sided) vs {table.reference}, same cloth and k.")
    lines += _not_completed_lines(table)
    return "\n".join(lines) + "\n"


CSV_FIELDS = ["cloth", "target_k", "method", "n", "successes", "success_rate", "wilson_low", "wilson_high",
              "p_vs_reference", "reference", "prediction_failures", "grasp_failures", "attempts_mean",
              "attempts_std", "fixed"]


def _csv(table: ResultsTable) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, lineterminator="\n")
    w.writeheader()
    for r in table.rows:
        d = r.to_dict()
        w.writerow({k: "" if d[k] is None else d[k] for k in CSV_FIELDS})
    return buf.getvalue()


def _tex(s: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#")):
        s = s.replace(a, b)
    return s


def _latex(table: ResultsTable) -> str:
    """Booktabs, one table per k, laid out like the paper's Tables II/III (plus CI and p columns)."""
    out = []
    for k in sorted({r.target_k for r in table.rows}, key=lambda v: -1 if v is None else v):
        rows = [r for r in table.rows if r.target_k == k]
        layers = "layer" if k == 1 else "layers"
        out += [
            f"% k = {k} {layers}. Needs \\usepackage{{booktabs,multirow}}.",
            r"\begin{tabular}{llrccrrc}",
            r"\toprule",
            r"\multirow{2}{*}{Cloth Type} & \multirow{2}{*}{Method} & Success & \multirow{2}{*}{95\% CI} & "
            rf"$p$ vs & Prediction & Grasp & \multirow{{2}}{{*}}{{Attempts $\downarrow$}} \\",
            rf"{{}} & {{}} & Rate $\uparrow$ & {{}} & {_tex(table.reference)} & Failure & Failure & \\",
        ]
        cloths = list(dict.fromkeys(r.cloth for r in rows))
        for cloth in cloths:
            block = [r for r in rows if r.cloth == cloth]
            best = max((r.successes / r.n for r in block if r.n), default=None)
            out.append(r"\midrule")
            out.append(rf"\multirow{{{len(block)}}}{{*}}{{{_tex(cloth)}}}")
            for r in block:
                success = f"{r.successes}/{r.n}"
                if best is not None and r.n and r.successes / r.n == best and best > 0:
                    success = rf"\textbf{{{success}}}"
                attempts = attempts_cell(r, pm=r"$\pm$")
                p = p_cell(r).replace("<", "$<$")
                out.append(f"    & {_tex(r.method)} & {success} & {ci_cell(r)} & {p} & {_pred_cell(r)} & "
                           f"{r.grasp_failures}/{r.n} & {attempts} \\\\")
        out += [r"\bottomrule", r"\end{tabular}", ""]
    return "\n".join(out)
