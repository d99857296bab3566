"""Which design parameters explain S: scikit-learn's random forest, as optuna's MeanDecreaseImpurity evaluator.

A forest of regression trees is fitted to (design parameters → S) over a run's scored candidates, and each
parameter's importance is its share of the forest's total impurity decrease (`feature_importances_`,
normalised to sum to 1). With few candidates the estimate is rough; below `MIN_CANDIDATES`, or when every
S is equal, there is none and the reason says why.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

MIN_CANDIDATES = 3
METHOD = "random-forest impurity decrease (scikit-learn RandomForestRegressor, 64 trees, seed 0)"


def parameter_importance(names: Sequence[str], params: Sequence[Sequence[float]],
                         scores: Sequence[float]) -> tuple[list[tuple[str, float]], str | None]:
    """[(name, importance)] largest first, and None; or [] and the reason there is no estimate."""
    x = np.asarray(params, dtype=np.float64).reshape(len(params), len(names))
    y = np.asarray(scores, dtype=np.float64)
    keep = np.isfinite(y) & np.isfinite(x).all(axis=1)
    x, y = x[keep], y[keep]
    if len(y) < MIN_CANDIDATES:
        return [], f"{len(y)} scored candidate(s); parameter importance needs at least {MIN_CANDIDATES}"
    if float(np.ptp(y)) == 0.0:
        return [], "every scored candidate has the same S: nothing to explain"
    varied = np.ptp(x, axis=0) > 0
    if not varied.any():
        return [], "every scored candidate has the same design: no parameter varies"
    from sklearn.ensemble import RandomForestRegressor

    forest = RandomForestRegressor(n_estimators=64, random_state=0, min_samples_leaf=1)
    forest.fit(x, y)
    importances = forest.feature_importances_
    total = float(importances.sum())
    if total <= 0:
        return [], "the forest found no split that explains S"
    ranked = sorted(((n, float(v) / total) for n, v in zip(names, importances, strict=True)),
                    key=lambda item: (-item[1], item[0]))
    return ranked, None
