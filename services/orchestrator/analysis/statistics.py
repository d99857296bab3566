"""The paper's statistics: two-sided Welch t-test, Hedges' g, Benjamini–Hochberg.

Reports compute these from per-seed data, never copy them from a printed table (the paper's
test table does not follow from its own per-seed table; docs/deviations.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from pydantic import BaseModel
from scipy import stats


class Comparison(BaseModel):
    p: float | None  # None where the t statistic is undefined (both samples without variance)
    t: float | None
    df: float | None
    hedges_g: float | None
    mean_a: float
    mean_b: float
    n_a: int
    n_b: int


def _sample(values: Sequence[float], name: str) -> np.ndarray:
    a = np.asarray(values, dtype=np.float64)
    if a.ndim != 1 or a.size < 2:
        raise ValueError(f"{name} needs at least 2 values, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} has non-finite values: {a.tolist()}")
    return a


def hedges_g(a: Sequence[float], b: Sequence[float]) -> float | None:
    """Cohen's d with the pooled standard deviation, times the small-sample correction
    J = 1 − 3 / (4 (n_a + n_b) − 9). None when both samples have zero variance."""
    x, y = _sample(a, "a"), _sample(b, "b")
    na, nb = x.size, y.size
    pooled = math.sqrt(((na - 1) * x.var(ddof=1) + (nb - 1) * y.var(ddof=1)) / (na + nb - 2))
    if pooled == 0.0:
        return None
    d = (x.mean() - y.mean()) / pooled
    return float(d * (1.0 - 3.0 / (4.0 * (na + nb) - 9.0)))


def welch(a: Sequence[float], b: Sequence[float]) -> tuple[float | None, float | None, float | None]:
    """(t, df, two-sided p) of Welch's unequal-variance t-test; Nones when undefined."""
    x, y = _sample(a, "a"), _sample(b, "b")
    va, vb = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size
    if va + vb == 0.0:
        return None, None, None
    t = (x.mean() - y.mean()) / math.sqrt(va + vb)
    df = (va + vb) ** 2 / (va**2 / (x.size - 1) + vb**2 / (y.size - 1))
    p = 2.0 * stats.t.sf(abs(t), df)
    return float(t), float(df), float(p)


def compare(a: Sequence[float], b: Sequence[float]) -> Comparison:
    t, df, p = welch(a, b)
    x, y = _sample(a, "a"), _sample(b, "b")
    return Comparison(p=p, t=t, df=df, hedges_g=hedges_g(a, b), mean_a=float(x.mean()), mean_b=float(y.mean()),
                      n_a=int(x.size), n_b=int(y.size))


def benjamini_hochberg(p_values: Sequence[float | None], alpha: float = 0.05) -> list[tuple[float | None, bool]]:
    """Adjusted p-values (step-up, monotone) and whether each is significant at `alpha`.

    Undefined tests (None) are kept in place, count towards m, and are never significant.
    """
    m = len(p_values)
    defined = [(i, float(p)) for i, p in enumerate(p_values) if p is not None]
    adjusted: list[float | None] = [None] * m
    running = 1.0
    for rank, (i, p) in reversed(list(enumerate(sorted(defined, key=lambda item: item[1]), start=1))):
        running = min(running, p * m / rank)
        adjusted[i] = running
    return [(q, q is not None and q <= alpha) for q in adjusted]
