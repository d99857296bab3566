"""Pareto hypervolume of a run's candidates over (distance, stability, efficiency), all maximised.

The paper (Sec. 5.3, Fig. "Pareto hypervolume") reports 3-D hypervolume for Ant, Hopper and Walker2D
and 2-D (distance, efficiency) for HalfCheetah and Swimmer, whose stability is uninformative.
Definitions, normalisation and the choices the paper leaves open are in docs/analysis.md.

Everything here is exact (a sweep in 2-D, slicing above that) and pure: no I/O, no JAX.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np


def dimensions(task: str) -> tuple[str, ...]:
    """The objectives of `task`'s hypervolume, in order: the Task's `hypervolume_objectives` (the paper's
    3-D vs 2-D split)."""
    from shared.tasks import UnknownTask, get_task

    try:
        return tuple(get_task(task).hypervolume_objectives)
    except UnknownTask as exc:
        raise ValueError(f"task {task!r} has no hypervolume objectives: {exc}") from None


def _finite(metrics: Mapping[str, Any], key: str) -> float:
    if key not in metrics or metrics[key] is None:
        raise ValueError(f"metrics lack {key!r}, which the objectives need (present: {sorted(metrics)})")
    value = float(metrics[key])
    if not math.isfinite(value):
        raise ValueError(f"metrics[{key!r}] = {value} is not finite")
    return value


def distance(metrics: Mapping[str, Any]) -> float:
    """S, the simulator score (cumulative 2-D distance from the origin), `metrics['score']`."""
    value = _finite(metrics, "score")
    if value < 0:
        raise ValueError(f"metrics['score'] = {value} is negative; S is a sum of distances and cannot be")
    return value


def stability(metrics: Mapping[str, Any]) -> float:
    """Mean uprightness (clipped at 0: upside down is no more stable than on its side) × (1 − fall rate)."""
    upright = _finite(metrics, "uprightness")
    fall = _finite(metrics, "fall_rate")
    if not 0.0 <= fall <= 1.0:
        raise ValueError(f"metrics['fall_rate'] = {fall} is outside [0, 1]")
    return max(upright, 0.0) * (1.0 - fall)


def efficiency(metrics: Mapping[str, Any]) -> float:
    """Net displacement per unit of control energy, 1 / `energy_per_metre` (m per actuator-unit²·s).

    0 when `energy_per_metre` is missing or None: the evaluator leaves it out when the body moved less
    than 1 cm, and a body that does not move is not efficient whatever it spent.
    """
    value = metrics.get("energy_per_metre")
    if value is None:
        return 0.0
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"metrics['energy_per_metre'] = {value} must be a positive finite number (or absent)")
    return 1.0 / value


_OBJECTIVES = {"distance": distance, "stability": stability, "efficiency": efficiency}


def objectives(metrics: Mapping[str, float], task: str) -> tuple[float, ...]:
    """The raw (unnormalised) objective vector of one trained candidate, in `dimensions(task)` order."""
    return tuple(_OBJECTIVES[name](metrics) for name in dimensions(task))


def _points(points: Iterable[Sequence[float]] | np.ndarray, name: str = "points") -> np.ndarray:
    a = np.asarray(points, dtype=np.float64)
    if a.size == 0:
        return a.reshape(0, a.shape[-1] if a.ndim == 2 else 0)
    if a.ndim != 2:
        raise ValueError(f"{name} must be a 2-D array (one row per point), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} has non-finite values: {a.tolist()}")
    return a


def pareto_front(points: Iterable[Sequence[float]] | np.ndarray) -> np.ndarray:
    """The non-dominated points (maximisation), duplicates kept once, rows in lexicographic order.

    p dominates q when p ≥ q in every objective and p > q in at least one.
    """
    a = _points(points)
    if a.shape[0] == 0:
        return a
    a = np.unique(a, axis=0)  # also sorts the rows lexicographically
    geq = np.all(a[:, None, :] >= a[None, :, :], axis=2)  # geq[j, i]: row j ≥ row i everywhere
    # Rows are unique, so "≥ everywhere and not equal" is "dominates"; the diagonal is the row itself.
    np.fill_diagonal(geq, False)
    return a[~geq.any(axis=0)]


def _hv_shifted(front: np.ndarray) -> float:
    """Hypervolume of points dominating the origin, with the origin as reference."""
    n, d = front.shape
    if n == 0:
        return 0.0
    if d == 1:
        return float(front[:, 0].max())
    if d == 2:
        # Sweep in x from the largest: each point adds the strip of y it raises above those before it.
        order = np.argsort(-front[:, 0], kind="stable")
        area, top = 0.0, 0.0
        for x, y in front[order]:
            if y > top:
                area += x * (y - top)
                top = y
        return float(area)
    # Slice along the last objective: between consecutive levels the cross-section is the (d-1)-D
    # hypervolume of the points at or above the upper level.
    levels = np.unique(front[:, -1])[::-1]
    volume = 0.0
    for k, level in enumerate(levels):
        below = levels[k + 1] if k + 1 < len(levels) else 0.0
        above = front[front[:, -1] >= level][:, :-1]
        volume += (level - below) * _hv_shifted(pareto_front(above))
    return float(volume)


def hypervolume(points: Iterable[Sequence[float]] | np.ndarray, reference: Sequence[float]) -> float:
    """Exact volume dominated by `points` and bounded below by `reference` (all objectives maximised).

    Points that do not strictly dominate the reference in every objective add nothing.
    """
    ref = np.asarray(reference, dtype=np.float64)
    if ref.ndim != 1 or ref.size == 0 or not np.all(np.isfinite(ref)):
        raise ValueError(f"reference must be a finite 1-D vector, got {reference!r}")
    a = _points(points)
    if a.shape[0] == 0:
        return 0.0
    if a.shape[1] != ref.size:
        raise ValueError(f"points have {a.shape[1]} objectives but the reference has {ref.size}")
    shifted = a - ref
    shifted = shifted[np.all(shifted > 0.0, axis=1)]
    return _hv_shifted(pareto_front(shifted))


@dataclass(frozen=True)
class Bounds:
    """Per-objective [lower, upper] used to map raw objectives onto [0, 1] (shared by compared runs)."""

    task: str
    lower: tuple[float, ...]
    upper: tuple[float, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return dimensions(self.task)

    def normalise(self, point: Sequence[float], atol: float = 1e-9) -> tuple[float, ...]:
        """(x − lower) / (upper − lower) per objective; 1.0 on an axis where upper == lower.

        A value outside the bounds is an error: the bounds must come from every run being compared.
        """
        if len(point) != len(self.lower):
            raise ValueError(f"point has {len(point)} objectives, bounds have {len(self.lower)}")
        out = []
        for name, x, lo, hi in zip(self.names, point, self.lower, self.upper, strict=True):
            scale = max(abs(lo), abs(hi), 1.0) * atol
            if x < lo - scale or x > hi + scale:
                raise ValueError(f"{name} = {x} lies outside the bounds [{lo}, {hi}]; compute the bounds with "
                                 f"normalisation_bounds over every run being compared")
            # An axis on which every compared candidate is equal cannot separate runs: give it full width.
            out.append(1.0 if hi <= lo else min(max((x - lo) / (hi - lo), 0.0), 1.0))
        return tuple(out)


def _candidate_metrics(item: Any) -> Mapping[str, Any] | None:
    """The metrics of a trained candidate, or None for a failed one (no metrics or no S)."""
    if item is None:
        return None
    if not isinstance(item, Mapping):  # a CandidateRecord or anything with .metrics (and .state, .s)
        state = getattr(item, "state", None)
        if state is not None and str(getattr(state, "value", state)) != "succeeded":
            return None
        if hasattr(item, "s") and item.s is None:
            return None
        item = getattr(item, "metrics", None)
        if item is None:
            return None
    if not item or item.get("score") is None:
        return None
    return item


def run_objectives(candidates: Iterable[Any], task: str) -> list[tuple[float, ...]]:
    """Raw objective vectors of a run's trained candidates; failed ones (None, empty, no S) are skipped.

    Each item is a metrics mapping, None, or an object with `.metrics` (e.g. a CandidateRecord, whose
    `state` must be succeeded).
    """
    out = []
    for item in candidates:
        metrics = _candidate_metrics(item)
        if metrics is not None:
            out.append(objectives(metrics, task))
    return out


def normalisation_bounds(runs: Iterable[Iterable[Any]], task: str,
                         lower: Literal["zero", "observed"] = "zero") -> Bounds:
    """Bounds over every trained candidate of every run being compared.

    upper: the largest value of each objective. lower: 0 (`"zero"`, the default: every objective is
    non-negative and 0 means none of it, so the reference point is "no distance, no stability, no
    efficiency" and a run's volume does not hinge on another method's worst candidate) or the
    smallest value seen (`"observed"`, min-max scaling).
    """
    if lower not in ("zero", "observed"):
        raise ValueError(f"lower must be 'zero' or 'observed', got {lower!r}")
    names = dimensions(task)
    points = [p for run in runs for p in run_objectives(run, task)]
    if not points:
        return Bounds(task=task, lower=(0.0,) * len(names), upper=(0.0,) * len(names))
    a = np.asarray(points, dtype=np.float64)
    upper = tuple(float(v) for v in a.max(axis=0))
    low = tuple(0.0 for _ in names) if lower == "zero" else tuple(float(v) for v in a.min(axis=0))
    return Bounds(task=task, lower=low, upper=upper)


def run_hypervolume(metric_dicts: Iterable[Any], task: str, bounds: Bounds) -> float:
    """Hypervolume of one run's candidates, normalised by `bounds`, reference point at the origin.

    Failed candidates contribute nothing; a run with none trained has hypervolume 0.
    """
    if bounds.task != task:
        raise ValueError(f"bounds were computed for task {bounds.task!r}, not {task!r}")
    points = [bounds.normalise(p) for p in run_objectives(metric_dicts, task)]
    if not points:
        return 0.0
    return hypervolume(points, (0.0,) * len(dimensions(task)))
