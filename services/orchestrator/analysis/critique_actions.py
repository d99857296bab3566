"""Critique → design-change co-occurrence with χ² tests, and design-change magnitudes.

Follows the paper's appendix "Critique-Action Correlation Analysis": judge critiques are typed by
criterion (speed, stability, efficiency, novelty), design parameters are grouped into leg geometry,
torso and capsule sizes, and each (critique, design change) instance is counted. The unit of counting,
what a change is measured against and the test statistic are stated in docs/analysis.md (the paper's
printed χ² values turn out to be per-cell goodness-of-fit terms against a uniform expectation, which
`CellTest.uniform_chi2` reproduces beside the 2×2 independence test).

Pure: no I/O, no JAX (the task registry is read for parameter meanings and bounds).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping, Sequence
from functools import cache
from typing import Literal

import numpy as np
from pydantic import BaseModel, Field
from scipy import stats

from services.orchestrator.analysis.statistics import benjamini_hochberg
from services.orchestrator.engine.records import RoundRecord

CRITERIA: tuple[str, ...] = ("speed", "stability", "efficiency", "novelty")
CATEGORIES: tuple[str, ...] = ("legs", "torso", "size", "other")

# Keyword rules for free text, per criterion (lower-cased text, searched anywhere). A critique can raise
# several criteria. "falls behind" is about speed, not about falling; "collapse into repeats" is novelty.
_CRITERION_RULES: dict[str, re.Pattern[str]] = {
    "speed": re.compile(
        r"\bspeed|\bfast|\bslow|velocit|\bforward|distance|\bprogress|\bstride|\bgait|\bpace\b|\bquick"
        r"|ground\b|task[- ]capab|\bsprint|propul|\bthrust|falls? behind|\bcover"),
    "stability": re.compile(
        r"\bstab|\bfall(s|ing|en)?\b(?!\s+behind)|\bfell\b|\btoppl|\btip(s|ping|ped)?\b|\btip-over|\btilt"
        r"|\bupright|\bbalanc|\broll\b|\brolls\b|\bpitch|\bwobbl|\bposture|\brobust|\bcollaps(e|es|ing)\b(?!\s+into)"
        r"|\bterminat|unhealthy|\bbounc|oscillat|\bjitter|\bsway|\bflip"),
    "efficiency": re.compile(
        r"\benerg|\beffort|\btorque|efficien|\bpower\b|control cost|\bactuat|\bburn|\beconom|\bspend|\bexpend"
        r"|\bwasteful"),
    "novelty": re.compile(
        r"\bnovel|\bdistinct|\bdivers|\bunique|\bcopy\b|\bcopies\b|\brepeat|collaps(e|es|ing)? into|\binnovat"
        r"|\bexplor|\barchive\b|\bidentical|\bstructurally|\bredundant"),
}

# Parameter categories from the parameter's meaning text: a capsule radius is a size; otherwise the
# body part named first decides (torso/head → torso, any leg part or body segment → legs).
_SIZE = re.compile(r"\bcapsule\b.*\bradius\b|\bradius\b.*\bcapsule\b|\bthickness\b")
_PART_RULES: tuple[tuple[str, re.Pattern[str]], ...] = (
    ("torso", re.compile(r"\b(torso|head|body|trunk)\b")),
    ("legs", re.compile(r"\b(legs?|thigh|shin|foot|feet|hip|knee|ankle|toe|heel|limb|segment|paw)\b")),
)

JudgeSource = Literal["persona", "text", "both"]


def classify_critique(text: str | None) -> frozenset[str]:
    """The criteria a critique's text raises, by the keyword rules (empty for None or no match)."""
    if not text:
        return frozenset()
    lowered = text.lower().replace("[offline]", " ")
    return frozenset(c for c in CRITERIA if _CRITERION_RULES[c].search(lowered))


def critique_criteria(persona: str | None, observation: str | None, by: JudgeSource = "both") -> frozenset[str]:
    """Criteria of one judge critique: its persona's (`persona`), its text's (`text`) or both (`both`).

    A judge with nothing to say (observation None or blank) raises none, whatever its persona.
    """
    if by not in ("persona", "text", "both"):
        raise ValueError(f"by must be 'persona', 'text' or 'both', got {by!r}")
    if observation is None or not observation.strip():
        return frozenset()
    own = frozenset({persona.lower()}) & frozenset(CRITERIA) if persona else frozenset()
    if by == "persona":
        return own
    if by == "text":
        return classify_critique(observation)
    return own | classify_critique(observation)


def categorise_parameter(meaning: str) -> str:
    """legs / torso / size / other for a parameter's meaning text (the rule of docs/analysis.md)."""
    text = meaning.lower()
    if _SIZE.search(text):
        return "size"
    first: tuple[int, str] | None = None
    for category, pattern in _PART_RULES:
        m = pattern.search(text)
        if m is not None and (first is None or m.start() < first[0]):
            first = (m.start(), category)
    return first[1] if first else "other"


@cache
def _space(task: str) -> tuple[tuple[str, str, float, float], ...]:
    from shared.tasks import get_task  # on demand: the task registry pulls in JAX

    return tuple((p.name, p.meaning, float(p.low), float(p.high)) for p in get_task(task).design_space.parameters)


def parameter_categories(task: str) -> dict[str, str]:
    """Each design parameter of the task's DesignSpace → legs / torso / size (/ other), in schema order."""
    return {name: categorise_parameter(meaning) for name, meaning, _, _ in _space(task)}


def _vector(values: Sequence[float], task: str, what: str) -> np.ndarray:
    a = np.asarray(values, dtype=np.float64)
    size = len(_space(task))
    if a.shape != (size,):
        raise ValueError(f"{what} has {a.size} values but the {task} design space has {size} parameters")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} has non-finite values: {a.tolist()}")
    return a


def normalised_change(before: Sequence[float], after: Sequence[float], task: str) -> np.ndarray:
    """|after − before| / (high − low), per parameter of the task's design space."""
    space = _space(task)
    span = np.asarray([hi - lo for _, _, lo, hi in space])
    return np.abs(_vector(after, task, "after") - _vector(before, task, "before")) / span


def changed_categories(before: Sequence[float], after: Sequence[float], task: str, rel_tol: float = 0.02
                       ) -> set[str]:
    """Categories with at least one parameter that moved by more than `rel_tol` of its range."""
    if not 0.0 <= rel_tol < 1.0:
        raise ValueError(f"rel_tol must be in [0, 1), got {rel_tol}")
    categories = list(parameter_categories(task).values())
    delta = normalised_change(before, after, task)
    return {categories[i] for i in np.flatnonzero(delta > rel_tol)}


class CooccurrenceTable(BaseModel):
    """Counts over (critique, design change) pairs; a pair is one judge critique of round k−1 and one
    design proposed in round k. Tables of several runs add up with `merge_tables`."""

    criteria: tuple[str, ...] = CRITERIA
    categories: tuple[str, ...]
    pairs: int = 0  # n: every (critique, design) pair
    # observed[c][g]: pairs whose critique raises c and whose design changed category g
    observed: dict[str, dict[str, int]] = Field(default_factory=dict)
    critique_totals: dict[str, int] = Field(default_factory=dict)  # pairs whose critique raises c
    change_totals: dict[str, int] = Field(default_factory=dict)  # pairs whose design changed g
    transitions: int = 0  # round pairs (k−1, k) that contributed
    critiques: int = 0  # judge critiques that contributed (non-empty observations)
    design_changes: int = 0  # designs compared with the previous winner

    def contingency(self, criterion: str, category: str) -> np.ndarray:
        """The 2×2 table [[c & g, c & not g], [not c & g, not c & not g]] over all pairs."""
        a = self.observed[criterion][category]
        b = self.critique_totals[criterion] - a
        c = self.change_totals[category] - a
        return np.array([[a, b], [c, self.pairs - a - b - c]], dtype=np.int64)


def _empty_table(categories: Sequence[str]) -> CooccurrenceTable:
    return CooccurrenceTable(categories=tuple(categories),
                             observed={c: dict.fromkeys(categories, 0) for c in CRITERIA},
                             critique_totals=dict.fromkeys(CRITERIA, 0), change_totals=dict.fromkeys(categories, 0))


def _task_categories(task: str) -> list[str]:
    present = set(parameter_categories(task).values())
    return [c for c in CATEGORIES if c in present]


def _winner_params(record: RoundRecord) -> list[float] | None:
    if record.winner_id is None:
        return None
    for c in record.candidates:
        if c.candidate_id == record.winner_id:
            return c.params
    return None


def _round_designs(record: RoundRecord) -> list[list[float]]:
    """The designs a round trained: its valid syntheses, or its valid theses where it had no synthesis."""
    designs = record.syntheses or record.theses
    return [d.params for d in designs if d.params is not None]


def _consecutive(rounds: Sequence[RoundRecord]) -> list[tuple[RoundRecord, RoundRecord]]:
    ordered = sorted(rounds, key=lambda r: r.round)
    return [(a, b) for a, b in zip(ordered, ordered[1:], strict=False) if b.round == a.round + 1]


def cooccurrence(rounds: Sequence[RoundRecord], task: str, by: JudgeSource = "both", rel_tol: float = 0.02
                 ) -> CooccurrenceTable:
    """Co-occurrence of round k−1's judge critiques with the categories changed in round k's designs.

    For each pair of consecutive rounds (k−1, k): every judge critique of round k−1 with an observation
    is paired with every design round k trained (valid syntheses; theses when there was no synthesis),
    and the design's changed categories are those that moved by more than `rel_tol` of their range
    from round k−1's winner (the design the judges critiqued). Criteria come from `critique_criteria`.
    """
    table = _empty_table(_task_categories(task))
    for prev, cur in _consecutive(rounds):
        base = _winner_params(prev)
        critiques = [critique_criteria(j.persona, j.observation, by) for j in prev.judges
                     if j.observation is not None and j.observation.strip()]
        designs = _round_designs(cur)
        if base is None or not critiques or not designs:
            continue
        changes = [changed_categories(base, d, task, rel_tol) for d in designs]
        table.transitions += 1
        table.critiques += len(critiques)
        table.design_changes += len(changes)
        for raised in critiques:
            for changed in changes:
                table.pairs += 1
                for c in raised:
                    table.critique_totals[c] += 1
                    for g in changed:
                        table.observed[c][g] += 1
                for g in changed:
                    table.change_totals[g] += 1
    return table


def merge_tables(tables: Iterable[CooccurrenceTable]) -> CooccurrenceTable:
    """Sum the counts of several tables (runs, tasks): the paper pools all D2C runs."""
    tables = list(tables)
    categories = [c for c in CATEGORIES if any(c in t.categories for t in tables)]
    out = _empty_table(categories)
    for t in tables:
        out.pairs += t.pairs
        out.transitions += t.transitions
        out.critiques += t.critiques
        out.design_changes += t.design_changes
        for c in t.criteria:
            out.critique_totals[c] += t.critique_totals.get(c, 0)
            for g in t.categories:
                out.observed[c][g] += t.observed[c][g]
        for g in t.categories:
            out.change_totals[g] += t.change_totals[g]
    return out


class CellTest(BaseModel):
    """One (critique type, parameter category) cell: counts and its 2×2 independence test."""

    criterion: str
    category: str
    observed: int
    expected: float | None  # under independence: critique total × change total / pairs
    chi2: float | None  # Pearson χ², 1 dof, no Yates correction; None when a margin is empty
    p: float | None
    q: float | None = None  # Benjamini–Hochberg adjusted over all cells of the table
    significant: bool = False
    # The paper's per-cell statistic: (observed − E_u)² / E_u with E_u = all co-occurrences / number of cells.
    uniform_expected: float | None = None
    uniform_chi2: float | None = None


def chi_square(table: CooccurrenceTable, alpha: float = 0.05) -> list[CellTest]:
    """χ² (1 dof, no Yates correction) for every (criterion, category) cell, BH-adjusted over the cells."""
    cells: list[CellTest] = []
    total = sum(table.observed[c][g] for c in table.criteria for g in table.categories)
    n_cells = len(table.criteria) * len(table.categories)
    uniform = total / n_cells if n_cells and total else None
    for c in table.criteria:
        for g in table.categories:
            observed = table.observed[c][g]
            contingency = table.contingency(c, g)
            chi2 = p = expected = None
            if table.pairs:
                expected = table.critique_totals[c] * table.change_totals[g] / table.pairs
            if contingency.sum(axis=0).all() and contingency.sum(axis=1).all():
                result = stats.chi2_contingency(contingency, correction=False)
                chi2, p = float(result.statistic), float(result.pvalue)
            cells.append(CellTest(criterion=c, category=g, observed=observed, expected=expected, chi2=chi2, p=p,
                                  uniform_expected=uniform,
                                  uniform_chi2=(observed - uniform) ** 2 / uniform if uniform else None))
    for cell, (q, significant) in zip(cells, benjamini_hochberg([cell.p for cell in cells], alpha), strict=True):
        cell.q, cell.significant = q, significant
    return cells


def uniform_cell_chi2(observed: float, expected: float) -> float:
    """(O − E)² / E: one cell's Pearson term, the statistic the paper's co-occurrence table prints."""
    if expected <= 0:
        raise ValueError(f"expected must be > 0, got {expected}")
    return (observed - expected) ** 2 / expected


class ChangeMagnitude(BaseModel):
    """Normalised design change between consecutive round winners: one value per transition."""

    values: list[float]  # mean over all parameters of |Δ| / range
    by_category: dict[str, list[float]]  # the same mean over each category's parameters
    mean: float | None
    std: float | None  # population standard deviation (ddof = 0)

    def category_summary(self, category: str) -> tuple[float | None, float | None]:
        return _mean_std(self.by_category.get(category, []))


def _mean_std(values: Sequence[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    a = np.asarray(values, dtype=np.float64)
    return float(a.mean()), float(a.std())


def change_magnitude(rounds: Sequence[RoundRecord], task: str) -> ChangeMagnitude:
    """Mean ± std over transitions of the normalised change between round k−1's and round k's winners.

    Rounds without a winner break the chain: only strictly consecutive rounds that both have one count.
    """
    categories = parameter_categories(task)
    index: dict[str, list[int]] = {}
    for i, g in enumerate(categories.values()):
        index.setdefault(g, []).append(i)
    values: list[float] = []
    by_category: dict[str, list[float]] = {g: [] for g in index}
    for prev, cur in _consecutive(rounds):
        a, b = _winner_params(prev), _winner_params(cur)
        if a is None or b is None:
            continue
        delta = normalised_change(a, b, task)
        values.append(float(delta.mean()))
        for g, idx in index.items():
            by_category[g].append(float(delta[idx].mean()))
    mean, std = _mean_std(values)
    return ChangeMagnitude(values=values, by_category=by_category, mean=mean, std=std)


def pool_magnitudes(magnitudes: Iterable[ChangeMagnitude]) -> ChangeMagnitude:
    """All transitions of several runs as one sample (the paper pools the runs of a condition)."""
    values: list[float] = []
    by_category: dict[str, list[float]] = {}
    for m in magnitudes:
        values.extend(m.values)
        for g, v in m.by_category.items():
            by_category.setdefault(g, []).extend(v)
    mean, std = _mean_std(values)
    return ChangeMagnitude(values=values, by_category=by_category, mean=mean, std=std)


class MagnitudeComparison(BaseModel):
    u: float | None
    p: float | None  # two-sided Mann–Whitney U (the paper's test); None when a sample is empty
    n_a: int
    n_b: int


def compare_change_magnitudes(a: Sequence[float], b: Sequence[float]) -> MagnitudeComparison:
    """Two-sided Mann–Whitney U test of two samples of change magnitudes (e.g. judges vs no judges)."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    for name, s in (("a", x), ("b", y)):
        if not np.all(np.isfinite(s)):
            raise ValueError(f"{name} has non-finite values: {s.tolist()}")
    if x.size == 0 or y.size == 0:
        return MagnitudeComparison(u=None, p=None, n_a=int(x.size), n_b=int(y.size))
    result = stats.mannwhitneyu(x, y, alternative="two-sided")
    p = float(result.pvalue)
    return MagnitudeComparison(u=float(result.statistic), p=p if math.isfinite(p) else None, n_a=int(x.size),
                               n_b=int(y.size))


def table_rows(cells: Sequence[CellTest]) -> list[Mapping[str, object]]:
    """Cells as plain dicts (criterion, category, observed, expected, chi2, p, q, significant), for reports."""
    return [cell.model_dump() for cell in cells]
