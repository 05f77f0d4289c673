"""Chi-square quantiles for innovation gates, without scipy.

``scipy.stats`` costs most of a second to import, and a gate needs only a handful of quantiles for small
integer degrees of freedom, computed once. For integer ``k`` the chi-square survival function has a
closed form (a finite sum, plus ``erfc`` for odd ``k``), so bisection on it gives the quantile to
machine precision.
"""

from __future__ import annotations

import math
from functools import lru_cache


def chi2_survival(x: float, dof: int) -> float:
    """``P(X > x)`` for a chi-square variable ``X`` with integer ``dof`` degrees of freedom."""
    if dof < 1:
        raise ValueError(f"chi2_survival: dof must be a positive integer, got {dof}")
    if x <= 0.0:
        return 1.0
    half = 0.5 * x
    if dof % 2 == 0:
        term, total = 1.0, 1.0
        for i in range(1, dof // 2):
            term *= half / i
            total += term
        return math.exp(-half) * total
    # Odd: Q(1/2 + m, y) = erfc(sqrt(y)) + sum_{i<m} y^(i+1/2) e^-y / Gamma(i + 3/2).
    total = math.erfc(math.sqrt(half))
    term = math.sqrt(half) * math.exp(-half) / math.gamma(1.5)
    for i in range(dof // 2):
        total += term
        term *= half / (i + 1.5)
    return total


@lru_cache(maxsize=64)
def chi2_quantile(probability: float, dof: int) -> float:
    """The ``x`` with ``P(X <= x) = probability`` for chi-square ``dof``; ``inf`` when probability is 1."""
    if not 0.0 < probability <= 1.0:
        raise ValueError(f"chi2_quantile: probability must be in (0, 1], got {probability}")
    if dof < 1:
        raise ValueError(f"chi2_quantile: dof must be a positive integer, got {dof}")
    if probability == 1.0:
        return math.inf
    tail = 1.0 - probability
    low, high = 0.0, float(dof) + 10.0
    while chi2_survival(high, dof) > tail:
        high *= 2.0
    for _ in range(200):
        middle = 0.5 * (low + high)
        if chi2_survival(middle, dof) > tail:
            low = middle
        else:
            high = middle
        if high - low <= 1e-13 * high:
            break
    return 0.5 * (low + high)
