"""Trial outcomes -> results tables (the paper's Tables II and III, with statistics).

One row per cloth x target k x method: success n/N, prediction and grasp
failures, attempts mean ± std, a Wilson 95 % interval on the success rate and
a two-sided Fisher exact test against the reference method (Feedback-Tactile)
on the same cloth and k. Only trials with an outcome (status ``done``) count;
the others are listed apart.

The station calls :func:`results_table` on the trials of its live log
(:func:`trials_from_records`) to show the same numbers as the
``singulate analysis tables`` verb.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Iterable

from analysis.session_state import Trial, fold_session
from analysis.stats import fisher_exact, mean_std, wilson_interval
from analysis.vocabulary import FEEDBACK_TACTILE, FIXED_OPEN_LOOP, METHODS

__all__ = [
    "METHODS",
    "REFERENCE_METHOD",
    "FIXED_METHOD",
    "ResultRow",
    "ResultsTable",
    "results_table",
    "trials_from_records",
    "results_from_records",
]

REFERENCE_METHOD = FEEDBACK_TACTILE
FIXED_METHOD = FIXED_OPEN_LOOP
#: The method column of trials whose experiment has not ended: their methods are sealed.
SEALED = "(sealed)"


@dataclass
class ResultRow:
    """Results of one method on one cloth for one target k.

    ``attempts_mean``/``attempts_std`` are over completed trials (sample std,
    ddof=1); ``fixed`` is true for Fixed-Open-Loop (shown as "1 (fixed)").
    ``p_vs_reference`` is Fisher's exact two-sided p of successes vs. the
    reference method on the same cloth and k (None for the reference itself or
    when the reference has no completed trials).
    """

    cloth: str
    target_k: int | None
    method: str
    n: int
    successes: int
    prediction_failures: int
    grasp_failures: int
    attempts_mean: float | None
    attempts_std: float | None
    fixed: bool
    success_rate: float | None
    wilson_low: float
    wilson_high: float
    reference: str
    p_vs_reference: float | None
    failure_types: dict = field(default_factory=dict)
    not_completed: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class ResultsTable:
    """All rows plus the trials that did not count."""

    rows: list[ResultRow]
    not_completed: list[dict]
    reference: str = REFERENCE_METHOD
    confidence: float = 0.95

    def to_dict(self) -> dict:
        return {
            "reference": self.reference,
            "confidence": self.confidence,
            "rows": [r.to_dict() for r in self.rows],
            "not_completed": self.not_completed,
        }


def _method_order(method: str) -> tuple[int, str]:
    return (METHODS.index(method), "") if method in METHODS else (len(METHODS), method)


def results_table(
    trials: Iterable[Trial],
    reference: str = REFERENCE_METHOD,
    confidence: float = 0.95,
) -> ResultsTable:
    """Compute the results table from trials (effective outcomes).

    Parameters
    ----------
    trials : iterable of analysis.logs.Trial
        E.g. ``read_logs(dir).trials()``.
    reference : str
        The method every other one is tested against.
    confidence : float
        For the Wilson intervals.

    Returns
    -------
    ResultsTable
        Rows sorted by cloth, target k, then the paper's method order.
    """
    groups: dict[tuple[str, int | None, str], list[Trial]] = {}
    pending: dict[tuple[str, int | None, str], dict[str, int]] = {}
    not_completed: list[dict] = []
    for t in trials:
        key = (t.cloth or "?", t.target_k, t.method or (SEALED if t.sealed else "?"))
        if t.status == "done":
            groups.setdefault(key, []).append(t)
            continue
        pending.setdefault(key, {}).setdefault(t.status, 0)
        pending[key][t.status] += 1
        end = t.aborted or t.interrupted or {}
        not_completed.append(
            {
                "trial": t.key,
                "cloth": key[0],
                "target_k": key[1],
                "method": key[2],
                "status": t.status,
                "reason": end.get("reason"),
                "attempts": len(t.attempts),
            }
        )
    for key in pending:
        groups.setdefault(key, [])

    def successes(ts: list[Trial]) -> int:
        return sum(1 for t in ts if t.outcome == "success")

    rows = []
    for key in sorted(groups, key=lambda k: (k[0], -1 if k[1] is None else k[1], _method_order(k[2]))):
        cloth, k, method = key
        ts = groups[key]
        n, s = len(ts), successes(ts)
        ref = groups.get((cloth, k, reference), [])
        p = None
        if method != reference and ref and n:
            rs = successes(ref)
            p = fisher_exact(s, n - s, rs, len(ref) - rs)
        mean, std = mean_std([t.n_attempts for t in ts])
        ftypes: dict[str, int] = {}
        for t in ts:
            if t.outcome != "success":
                name = f"{t.outcome}:{t.failure_type}"
                ftypes[name] = ftypes.get(name, 0) + 1
        low, high = wilson_interval(s, n, confidence)
        rows.append(
            ResultRow(
                cloth=cloth,
                target_k=k,
                method=method,
                n=n,
                successes=s,
                prediction_failures=sum(1 for t in ts if t.outcome == "prediction_failure"),
                grasp_failures=sum(1 for t in ts if t.outcome == "grasp_failure"),
                attempts_mean=mean,
                attempts_std=std,
                fixed=method == FIXED_METHOD,
                success_rate=s / n if n else None,
                wilson_low=low,
                wilson_high=high,
                reference=reference,
                p_vs_reference=p,
                failure_types=dict(sorted(ftypes.items())),
                not_completed=pending.get(key, {}),
            )
        )
    return ResultsTable(rows=rows, not_completed=not_completed, reference=reference, confidence=confidence)


def trials_from_records(records: list[dict], session_id: str = "live") -> list[Trial]:
    """Fold trials from in-memory records (e.g. ``SessionLog.records``).

    Lets the station show the live results table without re-reading its log.
    """
    return fold_session(records, session_id).trials


def results_from_records(
    records: list[dict], reference: str = REFERENCE_METHOD, confidence: float = 0.95
) -> ResultsTable:
    """The results table of one session's in-memory records (the station's live table)."""
    return results_table(trials_from_records(records), reference=reference, confidence=confidence)
