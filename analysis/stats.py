"""Small exact statistics for trial outcomes (no scipy).

- :func:`wilson_interval`: Wilson score interval for a success rate.
- :func:`fisher_exact`: two-sided Fisher's exact test on a 2x2 table.
"""

from __future__ import annotations

import math
from statistics import NormalDist

__all__ = ["wilson_interval", "fisher_exact", "mean_std"]


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for ``successes`` out of ``n``.

    Parameters
    ----------
    successes, n : int
        0 <= successes <= n.
    confidence : float
        Two-sided confidence level (0.95 -> z = 1.95996).

    Returns
    -------
    (low, high) : tuple of float
        ``(0.0, 1.0)`` when ``n == 0`` (nothing is known).
    """
    if n < 0 or successes < 0 or successes > n:
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if n == 0:
        return 0.0, 1.0
    z = NormalDist().inv_cdf(0.5 + confidence / 2.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # Clamp rounding noise at the ends (0/n and n/n have exact bounds 0 and 1).
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return low, high


def fisher_exact(a: int, b: int, c: int, d: int) -> float:
    """Two-sided Fisher's exact test p-value for the table ``[[a, b], [c, d]]``.

    Rows are the two groups (e.g. methods), columns success / not. The p-value
    sums the hypergeometric probabilities of every table with the same margins
    that is no more likely than the observed one. Computed with exact integers,
    so ties are compared exactly.

    Examples
    --------
    >>> round(fisher_exact(10, 0, 6, 4), 4)   # 10/10 vs 6/10
    0.0867
    """
    for name, v in zip("abcd", (a, b, c, d)):
        if int(v) != v or v < 0:
            raise ValueError(f"fisher_exact: cell {name} must be a non-negative integer, got {v!r}")
    a, b, c, d = int(a), int(b), int(c), int(d)
    row1, row2, col1 = a + b, c + d, a + c
    total = row1 + row2
    if total == 0:
        return 1.0
    lo, hi = max(0, col1 - row2), min(row1, col1)
    # Numerators of P(x) = C(row1, x) C(row2, col1 - x) / C(total, col1).
    weights = [math.comb(row1, x) * math.comb(row2, col1 - x) for x in range(lo, hi + 1)]
    observed = weights[a - lo]
    tail = sum(w for w in weights if w <= observed)
    return min(1.0, tail / math.comb(total, col1))


def mean_std(values: list[float]) -> tuple[float | None, float | None]:
    """Mean and sample standard deviation (ddof=1; 0.0 for one value; None for none)."""
    n = len(values)
    if n == 0:
        return None, None
    mean = sum(values) / n
    if n == 1:
        return mean, 0.0
    var = sum((v - mean) ** 2 for v in values) / (n - 1)
    return mean, math.sqrt(var)
