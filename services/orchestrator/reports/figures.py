"""The reports' figures: matplotlib (Agg), one function per figure, each returning PNG bytes.

Figure functions take plain data (numbers, labels, images) and draw nothing else; the data
preparation they rely on (best-so-far sequences, Default normalisation, mean ± std over seeds,
broken-scale limits) lives in small pure helpers here so it can be tested on its own. Every figure
has a fixed size in pixels (`size_px(kind)`), labelled axes with units, and a legend where more
than one series is drawn; the same method always gets the same colour.
"""

from __future__ import annotations

import functools
import io
import math
import textwrap
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

import matplotlib

matplotlib.use("Agg")  # reports are written headless; never pick an interactive backend

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

DPI = 100
SIZES_IN: dict[str, tuple[float, float]] = {
    "wide": (9.0, 4.5), "square": (6.0, 5.0), "panel_row": (12.0, 4.0), "gallery_cell": (3.0, 2.8),
}
# Colour per method, fixed so a method looks the same in every figure of every report.
METHOD_COLOURS = {
    "d2c": "#1f5fa8", "zero_shot": "#c44e9e", "single_agent": "#e08a1e", "thesis_only": "#8c5fb4",
    "no_judges": "#56a0d3", "eureka": "#2ca02c", "bo": "#d62728", "robomore": "#9c6b3c", "default": "#444444",
}
METHOD_LABELS = {
    "d2c": "D2C", "zero_shot": "zero-shot", "single_agent": "single-agent", "thesis_only": "thesis-only",
    "no_judges": "no judges", "eureka": "Eureka", "bo": "BO", "robomore": "RoboMoRe", "default": "Default",
}
# Reference lines are dashed, as in the paper; zero-shot's longer dashes tell it from Default's.
ZERO_SHOT_DASHES = (0, (7, 3))
_EXTRA_COLOURS = ["#17becf", "#bcbd22", "#e377c2", "#8c564b", "#9467bd"]

STYLE = {
    "font.size": 10, "axes.titlesize": 11, "axes.labelsize": 10, "legend.fontsize": 9, "xtick.labelsize": 9,
    "ytick.labelsize": 9, "axes.spines.top": False, "axes.spines.right": False, "axes.grid": True,
    "grid.alpha": 0.3, "grid.linestyle": "-", "figure.facecolor": "white", "savefig.facecolor": "white",
}


def method_label(method: str) -> str:
    return METHOD_LABELS.get(method, method)


def task_label(task: str) -> str:
    """The Task's title (the paper's label), or the name itself for a task this version does not know."""
    from shared.tasks import TASK_NAMES, get_task

    return get_task(task).title if task in TASK_NAMES else task


def method_colour(method: str, order: Sequence[str] = ()) -> str:
    if method in METHOD_COLOURS:
        return METHOD_COLOURS[method]
    unknown = [m for m in order if m not in METHOD_COLOURS]
    # str hash() is salted per process; crc32 keeps a colour stable between reports.
    index = unknown.index(method) if method in unknown else zlib.crc32(method.encode())
    return _EXTRA_COLOURS[index % len(_EXTRA_COLOURS)]


def size_px(kind: str, rows: int = 1, columns: int = 1) -> tuple[int, int]:
    """(width, height) in pixels of a figure of that kind (gallery: `columns` × `rows` cells)."""
    w, h = SIZES_IN[kind]
    return round(w * columns * DPI), round(h * rows * DPI)


def _styled(draw: Callable[..., bytes]) -> Callable[..., bytes]:
    """Draw under the reports' style (rcParams are read as artists are made, so the whole body needs it)."""

    @functools.wraps(draw)
    def wrapper(*args, **kwargs) -> bytes:
        with plt.rc_context(STYLE):
            return draw(*args, **kwargs)

    return wrapper


def _figure(kind: str, rows: int = 1, columns: int = 1, **subplots):
    w, h = SIZES_IN[kind]
    return plt.subplots(figsize=(w * columns, h * rows), dpi=DPI, **subplots)


def _png(fig) -> bytes:
    # No bbox_inches="tight": the PNG keeps the size the figure was made with.
    buffer = io.BytesIO()
    try:
        fig.savefig(buffer, format="png", dpi=DPI)
    finally:
        plt.close(fig)
    return buffer.getvalue()


# ---- data preparation ----------------------------------------------------------------------------
def best_so_far(scores: Iterable[tuple[int, float | None]]) -> list[tuple[int, float]]:
    """Best S after each round from (round, S) pairs (None = failed): the running maximum over rounds.

    Rounds before the first scored candidate are left out, as the archive's `best_per_round` does.
    """
    by_round: dict[int, list[float]] = {}
    for r, s in scores:
        by_round.setdefault(int(r), [])
        if s is not None:
            by_round[int(r)].append(float(s))
    out, best = [], -math.inf
    for r in sorted(by_round):
        if by_round[r]:
            best = max(best, max(by_round[r]))
        if best > -math.inf:
            out.append((r, best))
    return out


def normalise(value: float | None, default: float | None) -> float | None:
    """value / Default (same seed); None when either is missing or the Default score is not positive."""
    if value is None or default is None or not default > 0:
        return None
    return value / default


def mean_std(values: Sequence[float | None]) -> tuple[float | None, float | None, int]:
    """(mean, sample std (ddof 1; 0 for one value), n) of the values that are not None."""
    xs = np.array([v for v in values if v is not None], dtype=float)
    if xs.size == 0:
        return None, None, 0
    std = float(xs.std(ddof=1)) if xs.size > 1 else 0.0
    return float(xs.mean()), std, int(xs.size)


@dataclass(frozen=True)
class Band:
    """Per-round mean ± std over seeds of a best-so-far curve."""

    rounds: list[int]
    mean: list[float]
    std: list[float]
    n: list[int]


def band_over_seeds(curves: Sequence[Mapping[int, float]]) -> Band:
    """Mean ± std per round over seeds' best-so-far curves ({round: value}).

    A seed's curve is carried forward past its last round (best-so-far does not fall), so a seed that
    stopped early still counts; a round before a seed's first value does not count that seed.
    """
    rounds = sorted({r for c in curves for r in c})
    mean, std, n = [], [], []
    for r in rounds:
        values = []
        for c in curves:
            earlier = [k for k in c if k <= r]
            if earlier:
                values.append(c[max(earlier)])
        m, s, count = mean_std(values)
        mean.append(m)
        std.append(s)
        n.append(count)
    return Band(rounds=rounds, mean=mean, std=std, n=n)


def broken_scale(tops: Sequence[float], ratio: float = 2.5) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """((low axis limits), (high axis limits)) when a few bars dwarf the rest, else None.

    `tops` are the bars' upper ends (mean + std). The scale breaks at the widest gap between
    consecutive sorted tops whose upper side holds at most a third of the bars and whose ratio
    exceeds `ratio`; the low axis then ends a little above the tallest bar below the gap.
    """
    values = sorted((float(t) for t in tops if t is not None and math.isfinite(t)), reverse=True)
    if len(values) < 3 or values[-1] < 0:
        return None
    best, cut = ratio, None
    for i in range(len(values) - 1):
        if i + 1 > len(values) / 3:
            break
        lower = values[i + 1]
        if lower > 0 and values[i] / lower > best:
            best, cut = values[i] / lower, i
    if cut is None:
        return None
    low_top = values[cut + 1] * 1.15
    high_bottom = max(values[cut] * 0.8, low_top * 1.05)
    return (0.0, low_top), (high_bottom, values[0] * 1.08)


# ---- run figures ---------------------------------------------------------------------------------
def round_spread(rounds: Sequence[int], width: float = 0.36) -> np.ndarray:
    """Horizontal offsets that spread each round's dots symmetrically around the round (so they neither hide
    each other nor drift off it): the k-th of n dots of a round sits at (k - (n-1)/2) * step, within ±width/2."""
    offsets = np.zeros(len(rounds))
    seen: dict[int, list[int]] = {}
    for i, r in enumerate(rounds):
        seen.setdefault(r, []).append(i)
    for members in seen.values():
        n = len(members)
        step = min(0.06, width / max(n - 1, 1))
        for k, i in enumerate(members):
            offsets[i] = (k - (n - 1) / 2) * step
    return offsets


@_styled
def best_so_far_figure(candidates: Sequence[tuple[int, float]], best: Sequence[tuple[int, float]],
                       default: float | None = None, zero_shot: float | None = None, title: str = "",
                       failed: Sequence[int] = ()) -> bytes:
    """Every candidate's S as a dot per round, the best-so-far line, Default and zero-shot references."""
    fig, ax = _figure("wide")
    if candidates:
        rounds = np.array([c[0] for c in candidates], dtype=float)
        jitter = round_spread([c[0] for c in candidates])  # deterministic, centred on each round
        ax.scatter(rounds + jitter, [c[1] for c in candidates], s=22, alpha=0.55, color=METHOD_COLOURS["d2c"],
                   edgecolors="none", label="candidate")
    if best:
        ax.plot([b[0] for b in best], [b[1] for b in best], "-o", color="#111111", linewidth=2, markersize=5,
                label="best so far")
    if failed:
        ax.scatter(list(failed), [0.0] * len(failed), marker="x", color="#d62728", s=30, label="failed (no S)")
    if default is not None:
        ax.axhline(default, color=METHOD_COLOURS["default"], linestyle="--", linewidth=1.3,
                   label=f"Default ({default:,.0f})")
    if zero_shot is not None:
        ax.axhline(zero_shot, color=METHOD_COLOURS["zero_shot"], linestyle=ZERO_SHOT_DASHES, linewidth=1.5,
                   label=f"zero-shot ({zero_shot:,.0f})")
    all_rounds = sorted({c[0] for c in candidates} | {b[0] for b in best} | set(failed))
    if all_rounds:
        ax.set_xticks(all_rounds)
        # Half a round either side: with one round, autoscaling would stretch the jitter over the whole axis.
        ax.set_xlim(all_rounds[0] - 0.5, all_rounds[-1] + 0.5)
    ax.set_xlabel("round")
    ax.set_ylabel("S (Σ over steps of the torso's distance from the origin)")
    ax.set_title(title or "Best-so-far S over rounds")
    ax.legend(loc="best")
    fig.tight_layout()
    return _png(fig)


@_styled
def gallery_figure(images: Sequence[tuple[np.ndarray | None, str]], columns: int = 4, title: str = "") -> bytes:
    """Rendered designs in a grid, each with its caption (e.g. 'round 2 · S = 1234'); None leaves a cell blank."""
    if not images:
        raise ValueError("gallery_figure needs at least one image")
    columns = max(1, min(columns, len(images)))
    rows = math.ceil(len(images) / columns)
    fig, axes = _figure("gallery_cell", rows=rows, columns=columns, nrows=rows, ncols=columns, squeeze=False)
    for i, ax in enumerate(axes.flat):
        ax.set_axis_off()
        if i < len(images):
            image, caption = images[i]
            if image is not None:
                ax.imshow(image)
            # Wrapped to the cell's width (about 34 characters of 9 pt in 3 in): a long id never runs off the cell.
            ax.set_title("\n".join(textwrap.wrap(caption, width=34)) or caption, fontsize=9)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _png(fig)


@_styled
def training_curve_figure(curves: Mapping[str, Sequence[tuple[int, float]]], title: str = "") -> bytes:
    """S of the evaluations during training against environment steps, one line per candidate."""
    fig, ax = _figure("wide")
    for label, points in curves.items():
        ax.plot([p[0] for p in points], [p[1] for p in points], marker="o", markersize=3, label=label)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("S at evaluation")
    ax.set_title(title or "Training curve")
    if len(curves) > 1:
        ax.legend(loc="best")
    fig.tight_layout()
    return _png(fig)


@_styled
def cooccurrence_figure(observed: np.ndarray, expected: np.ndarray, rows: Sequence[str], columns: Sequence[str],
                        title: str = "") -> bytes:
    """Observed co-occurrence counts (bars) of judge critique × parameter-category change, expected as marks."""
    observed = np.asarray(observed, dtype=float)
    expected = np.asarray(expected, dtype=float)
    if observed.shape != (len(rows), len(columns)) or expected.shape != observed.shape:
        raise ValueError(f"co-occurrence tables must be {len(rows)} x {len(columns)}, got {observed.shape} "
                         f"and {expected.shape}")
    fig, ax = _figure("wide")
    width = 0.8 / max(1, len(columns))
    x = np.arange(len(rows))
    for j, column in enumerate(columns):
        offset = (j - (len(columns) - 1) / 2) * width
        ax.bar(x + offset, observed[:, j], width, label=column, color=_EXTRA_COLOURS[j % len(_EXTRA_COLOURS)])
        ax.hlines(expected[:, j], x + offset - width / 2, x + offset + width / 2, colors="#111111",
                  linestyles="--", linewidth=1.2, label="expected (independence)" if j == 0 else None)
    ax.set_xticks(x, list(rows))
    ax.set_xlabel("judge critique")
    ax.set_ylabel("co-occurrences (count)")
    ax.set_title(title or "Critique–action co-occurrence")
    ax.legend(loc="best", title="parameters changed")
    fig.tight_layout()
    return _png(fig)


# ---- experiment figures --------------------------------------------------------------------------
@_styled
def grouped_bars_figure(groups: Sequence[str], series: Sequence[str], mean: Mapping[tuple[str, str], float | None],
                        std: Mapping[tuple[str, str], float | None], ylabel: str, title: str,
                        reference: float | None = None, reference_label: str = "", allow_break: bool = True,
                        group_labels: Mapping[str, str] | None = None) -> bytes:
    """Bars per (group, series) with ± std error bars; a broken y scale when a few bars dwarf the rest.

    `groups` are the x positions (tasks), `series` the bars in each group (methods); a missing
    (group, series) pair leaves a gap. `reference` draws a dashed horizontal line (Default = 1).
    """
    tops = [(mean[(g, s)] or 0.0) + (std.get((g, s)) or 0.0) for g in groups for s in series
            if mean.get((g, s)) is not None]
    limits = broken_scale(tops) if allow_break else None
    if limits is None:
        fig, ax = _figure("wide")
        axes = [ax]
    else:
        fig, axes = _figure("wide", nrows=2, sharex=True, gridspec_kw={"height_ratios": [1, 3], "hspace": 0.06})
    width = 0.8 / max(1, len(series))
    x = np.arange(len(groups))
    for ax in axes:
        for j, s in enumerate(series):
            offset = (j - (len(series) - 1) / 2) * width
            heights = [mean.get((g, s)) for g in groups]
            errors = [std.get((g, s)) or 0.0 for g in groups]
            present = [i for i, h in enumerate(heights) if h is not None]
            ax.bar(x[present] + offset, [heights[i] for i in present], width, yerr=[errors[i] for i in present],
                   capsize=3, color=method_colour(s, series), label=method_label(s), error_kw={"linewidth": 1})
        if reference is not None:
            ax.axhline(reference, color="#111111", linestyle="--", linewidth=1,
                       label=reference_label or None)
    if limits is not None:
        (low, high), top_ax, bottom_ax = limits, axes[0], axes[1]
        bottom_ax.set_ylim(*low)
        top_ax.set_ylim(*high)
        top_ax.spines["bottom"].set_visible(False)
        bottom_ax.spines["top"].set_visible(False)
        top_ax.tick_params(axis="x", bottom=False)
        marks = {"marker": [(-1, -0.5), (1, 0.5)], "markersize": 10, "linestyle": "none", "color": "#111111",
                 "mec": "#111111", "mew": 1, "clip_on": False}
        top_ax.plot([0], [0], transform=top_ax.transAxes, **marks)
        bottom_ax.plot([0], [1], transform=bottom_ax.transAxes, **marks)
    labels = [(group_labels or {}).get(g, task_label(g)) for g in groups]
    axes[-1].set_xticks(x, labels)
    axes[-1].set_ylabel(ylabel)
    axes[0].set_title(title)
    axes[0].legend(loc="upper left", ncols=min(len(series) + (reference is not None), 5), fontsize=8)
    if limits is None:
        fig.tight_layout()
    else:
        fig.subplots_adjust(left=0.09, right=0.98, top=0.9, bottom=0.1, hspace=0.06)
    return _png(fig)


@_styled
def normalised_rounds_figure(panels: Sequence[tuple[str, Mapping[str, Band]]],
                             zero_shot: Mapping[str, float] | None = None, ylabel: str = "") -> bytes:
    """One panel per task: each method's best-so-far Default-normalised score, mean line and ± std band.

    Dashed lines: Default (1.0) and, where given, zero-shot's final normalised mean.
    """
    if not panels:
        raise ValueError("normalised_rounds_figure needs at least one task")
    fig, axes = _figure("square", columns=len(panels), ncols=len(panels), squeeze=False)
    zero_shot = zero_shot or {}
    order = sorted({m for _, bands in panels for m in bands})
    for ax, (task, bands) in zip(axes[0], panels, strict=True):
        for method, band in bands.items():
            if not band.rounds:
                continue
            colour = method_colour(method, order)
            mean = np.array(band.mean, dtype=float)
            std = np.array(band.std, dtype=float)
            ax.plot(band.rounds, mean, marker="o", markersize=3, color=colour, label=method_label(method))
            ax.fill_between(band.rounds, mean - std, mean + std, color=colour, alpha=0.18, linewidth=0)
        ax.axhline(1.0, color=METHOD_COLOURS["default"], linestyle="--", linewidth=1, label="Default (1.0)")
        if task in zero_shot:
            ax.axhline(zero_shot[task], color=METHOD_COLOURS["zero_shot"], linestyle=ZERO_SHOT_DASHES, linewidth=1.6,
                       label="zero-shot (final)")
        rounds = sorted({r for b in bands.values() for r in b.rounds})
        if rounds:
            ax.set_xticks(rounds)
        ax.set_title(task_label(task))
        ax.set_xlabel("round")
    axes[0][0].set_ylabel(ylabel or "best-so-far S / Default S (same seed)")
    axes[0][0].legend(loc="best", fontsize=8)
    fig.tight_layout()
    return _png(fig)


@_styled
def similarity_figure(panels: Sequence[tuple[str, Sequence[str], np.ndarray]], columns: int = 3) -> bytes:
    """Heatmaps of reward-code cosine similarity (methods × methods), one panel per task or the mean.

    Cells without a value (NaN: no task had both methods) are left blank.
    """
    if not panels:
        raise ValueError("similarity_figure needs at least one panel")
    for title, labels, matrix in panels:
        if np.asarray(matrix).shape != (len(labels), len(labels)):
            raise ValueError(f"panel {title!r}: matrix shape {np.asarray(matrix).shape} does not match "
                             f"{len(labels)} labels")
    columns = max(1, min(columns, len(panels)))
    rows = math.ceil(len(panels) / columns)
    fig, axes = _figure("square", rows=rows, columns=columns, nrows=rows, ncols=columns, squeeze=False,
                        layout="constrained")
    image = None
    for i, ax in enumerate(axes.flat):
        if i >= len(panels):
            ax.set_axis_off()
            continue
        title, labels, matrix = panels[i]
        m = np.asarray(matrix, dtype=float)
        image = ax.imshow(np.ma.masked_invalid(m), vmin=0.0, vmax=1.0, cmap="viridis")
        names = [method_label(label) for label in labels]
        ax.set_xticks(range(len(labels)), names, rotation=45, ha="right")
        ax.set_yticks(range(len(labels)), names)
        ax.grid(False)
        for r in range(len(labels)):
            for c in range(len(labels)):
                if math.isfinite(m[r, c]):
                    ax.text(c, r, f"{m[r, c]:.2f}", ha="center", va="center", fontsize=8,
                            color="white" if m[r, c] < 0.6 else "black")
        ax.set_title(title)
    fig.colorbar(image, ax=list(axes.flat), shrink=0.8, label="cosine similarity")
    return _png(fig)


# ---- robustness and the Pareto front (issue #20) ---------------------------------------------------
PARETO_AXES = ("S", "robustness (S_p10 / S)", "efficiency (m per unit control energy)")


@_styled
def pareto_figure(points: Sequence[tuple[str, tuple[float, float, float]]], front: Sequence[str],
                  selected: Sequence[str] = (), hypervolume: float | None = None, title: str = "") -> bytes:
    """The run's candidates over (S, robustness, efficiency) in the three 2-D projections; the Pareto front
    (over all three objectives) in colour, the rounds' selected winners ringed."""
    if not points:
        raise ValueError("pareto_figure needs at least one scored candidate")
    fig, axes = _figure("panel_row", nrows=1, ncols=3)
    on_front, chosen = set(front), set(selected)
    for ax, (i, j) in zip(axes, ((0, 1), (0, 2), (1, 2)), strict=True):
        for group, colour, label in ((False, "#bbbbbb", "dominated"), (True, METHOD_COLOURS["d2c"], "Pareto front")):
            xs = [p[i] for cid, p in points if (cid in on_front) is group]
            ys = [p[j] for cid, p in points if (cid in on_front) is group]
            if xs:
                ax.scatter(xs, ys, s=28, color=colour, label=label, zorder=3 if group else 2)
        ringed = [p for cid, p in points if cid in chosen]
        if ringed:
            ax.scatter([p[i] for p in ringed], [p[j] for p in ringed], s=110, facecolors="none",
                       edgecolors="#d62728", linewidths=1.5, label="selected", zorder=4)
        ax.set_xlabel(PARETO_AXES[i])
        ax.set_ylabel(PARETO_AXES[j])
    axes[0].legend(loc="best")
    heading = title or "Pareto front over (S, robustness, efficiency)"
    if hypervolume is not None:
        heading += f" — normalised 3-D hypervolume {hypervolume:.3f}"
    fig.suptitle(heading)
    fig.tight_layout()
    return _png(fig)


@_styled
def perturbation_bars_figure(candidates: Sequence[tuple[str, float, Sequence[float]]], title: str = "") -> bytes:
    """Per candidate: S on the nominal model and S under each perturbed model, grouped bars."""
    if not candidates:
        raise ValueError("perturbation_bars_figure needs at least one candidate")
    models = max(len(s) for _, _, s in candidates)
    fig, ax = _figure("wide")
    width = 0.8 / (models + 1)
    x = np.arange(len(candidates))
    ax.bar(x - 0.4 + width / 2, [c[1] for c in candidates], width, color="#444444", label="nominal")
    cmap = plt.get_cmap("viridis")
    for m in range(models):
        values = [c[2][m] if m < len(c[2]) else 0.0 for c in candidates]
        ax.bar(x - 0.4 + width * (m + 1.5), values, width, color=cmap(m / max(models - 1, 1)),
               label=f"perturbed {m}" if models <= 8 else None)
    ax.set_xticks(x, [c[0] for c in candidates], rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("S (m)")
    ax.set_title(title or "S under each perturbed model")
    ax.legend(loc="best", ncol=3, fontsize=7)
    fig.tight_layout()
    return _png(fig)
