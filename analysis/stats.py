"""Statistics of trial outcomes, from ``scipy.stats``, with the lab's conventions on top.

- :func:`wilson_interval`: Wilson score interval of a success rate
  (``binomtest(...).proportion_ci(method="wilson")``); no trials means nothing
  is known: (0, 1).
- :func:`fisher_exact`: two-sided Fisher's exact test on the 2x2 table of two
  methods' successes and failures; an empty table has p = 1.
- :func:`mean_std`: mean and sample standard deviation of attempts.
"""

from __future__ import annotations

import statistics

from scipy import stats as _scipy

__all__ = ["wilson_interval", "fisher_exact", "mean_std"]


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for ``successes`` out of ``n`` (``(0.0, 1.0)`` when ``n == 0``).

    Raises ValueError unless 0 <= successes <= n and 0 < confidence < 1.
    """
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if n == 0:
        return 0.0, 1.0
    ci = _scipy.binomtest(int(successes), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    # 0/n and n/n have exact bounds 0 and 1 (scipy's may carry rounding noise there)
    low = 0.0 if successes == 0 else float(ci.low)
    high = 1.0 if successes == n else float(ci.high)
    return low, high


def fisher_exact(a: int, b: int, c: int, d: int) -> float:
    """Two-sided Fisher's exact test p-value for the table ``[[a, b], [c, d]]``.

    Rows are the two methods, columns success / not.

    >>> round(fisher_exact(10, 0, 6, 4), 4)   # 10/10 vs 6/10
    0.0867
    """
    for name, v in zip("abcd", (a, b, c, d)):
        if int(v) != v or v < 0:
            raise ValueError(f"fisher_exact: cell {name} must be a non-negative integer, got {v!r}")
    table = [[int(a), int(b)], [int(c), int(d)]]
    if a + b + c + d == 0:
        return 1.0
    return float(min(1.0, _scipy.fisher_exact(table, alternative="two-sided").pvalue))


def mean_std(values: list[float]) -> tuple[float | None, float | None]:
    """Mean and sample standard deviation (ddof=1; 0.0 for one value; None for none)."""
    if not values:
        return None, None
    mean = statistics.fmean(values)
    return mean, (statistics.stdev(values) if len(values) > 1 else 0.0)
