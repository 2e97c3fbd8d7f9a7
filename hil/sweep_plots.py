"""The sweep's plots (PNG; matplotlib Figures without pyplot, so nothing global):

- performance.png, accuracy.png: heatmaps over the first two axes (the mean over the seeds, the
  worst in brackets), or lines over a single axis;
- onset_p99.png: the blow-onset error's p99 against its analytic floor, along the first axis, one
  line per value of the second;
- envelope.png: every point passing or failing the thresholds, and the envelope through them.

With more than two axes there is one set per combination of the others (`__key=value` in the
name). Each figure's title is also the PNG's Title.
"""
from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from hil.sweep_spec import Axis, Sweep
from hil.sweep_summary import ACCURACY, COAL, PERFORMANCE, CellStats, Point, envelope_rows, ordered, passes

LABELS = {PERFORMANCE: "sorting performance", ACCURACY: "sorting accuracy"}
P99, FLOOR = "blow_onset_error_mm_p99", "blow_onset_floor_mm"


def _positions(axis: Axis) -> tuple[list[str], list[float]]:
    """An axis's values in plotting order and their coordinates (the numbers, or 0, 1, 2...)."""
    vals = ordered(axis)
    nums = axis.numeric()
    if nums is None:
        return vals, [float(i) for i in range(len(vals))]
    return vals, [float(v) for v in vals]


def _point(axes: list[Axis], a: str, b: str | None, extra: tuple[str, ...]) -> Point:
    return ((a,) if b is None else (a, b)) + extra


def _seeds(stats: dict[Point, CellStats]) -> int:
    return max((s.seeds for s in stats.values()), default=0)


def _threshold(sweep: Sweep, metric: str) -> float:
    return sweep.performance_min if metric == PERFORMANCE else sweep.accuracy_min


def metric_figure(sweep: Sweep, stats: dict[Point, CellStats], metric: str, extra: tuple[str, ...] = ()) -> Figure:
    """A heatmap of `metric` (mean over the seeds) over the first two axes, or lines over one."""
    import numpy as np

    axes = sweep.axes
    label = LABELS.get(metric, metric)
    fig = Figure(figsize=(8, 5.5))
    ax = fig.add_subplot()
    xs, _ = _positions(axes[0])
    if len(axes) == 1:
        _, xnum = _positions(axes[0])
        for style, name in (("-o", "mean"), ("--s", "worst")):
            y = [_get(stats.get(_point(axes, v, None, extra)), metric, name) for v in xs]
            ax.plot(xnum, [np.nan if v is None else v for v in y], style, label=f"{name} over the seeds")
        ax.axhline(_threshold(sweep, metric), color="grey", ls=":", label="threshold")
        ax.set_xlabel(axes[0].key)
        ax.set_ylabel(label)
        ax.legend()
        title = f"{label} against {axes[0].key}: mean and worst over {_seeds(stats)} seeds"
    else:
        ys, _ = _positions(axes[1])
        grid = np.full((len(ys), len(xs)), np.nan)
        for (i, a), (j, b) in itertools.product(enumerate(xs), enumerate(ys)):
            s = stats.get(_point(axes, a, b, extra))
            m = _get(s, metric, "mean")
            if m is None:
                continue
            grid[j, i] = m
            w = _get(s, metric, "worst")
            ax.text(i, j, f"{m:.3f}" + (f"\n({w:.3f})" if w is not None else ""), ha="center", va="center",
                    fontsize=7)
        lo = np.nanmin(grid) if np.isfinite(grid).any() else 0.0
        im = ax.imshow(grid, origin="lower", cmap="RdYlGn", vmin=min(lo, _threshold(sweep, metric) - 0.05),
                       vmax=1.0, aspect="auto")
        fig.colorbar(im, ax=ax, label=f"{label} (mean)")
        ax.set_xticks(range(len(xs)), xs, rotation=45)
        ax.set_yticks(range(len(ys)), ys)
        ax.set_xlabel(axes[0].key)
        ax.set_ylabel(axes[1].key)
        title = f"{label} over {axes[0].key} × {axes[1].key}: mean over {_seeds(stats)} seeds (worst in brackets)"
    ax.set_title(_title(sweep, title, extra), fontsize=9)
    return fig


def onset_figure(sweep: Sweep, stats: dict[Point, CellStats], extra: tuple[str, ...] = ()) -> Figure:
    """The blow-onset error's p99 (mean over the seeds) against its floor, along the first axis."""
    import numpy as np

    axes = sweep.axes
    fig = Figure(figsize=(8, 5))
    ax = fig.add_subplot()
    xs, xnum = _positions(axes[0])
    lines = ordered(axes[1]) if len(axes) > 1 else [None]
    for k, b in enumerate(lines):
        colour = f"C{k % 10}"
        name = "" if b is None else f"{axes[1].key}={b}: "
        for metric, style, what in ((P99, "-o", "p99"), (FLOOR, "--", "floor")):
            y = [_get(stats.get(_point(axes, a, b, extra)), metric, "mean") for a in xs]
            ax.plot(xnum, [np.nan if v is None else v for v in y], style, color=colour, label=f"{name}{what}")
    if axes[0].numeric() is None:
        ax.set_xticks(xnum, xs)
    ax.set_xlabel(axes[0].key)
    ax.set_ylabel("blow-onset error (mm)")
    ax.legend(fontsize=7)
    ax.set_title(_title(sweep, f"blow-onset error p99 against its floor along {axes[0].key} "
                               f"(mean over {_seeds(stats)} seeds)", extra), fontsize=9)
    return fig


def envelope_figure(sweep: Sweep, stats: dict[Point, CellStats], extra: tuple[str, ...] = ()) -> Figure:
    """Every point passing (o) or failing (x) the thresholds, and the envelope (the line)."""
    import numpy as np

    axes = sweep.axes
    fig = Figure(figsize=(8, 5.5))
    ax = fig.add_subplot()
    rule = (f"performance ≥ {sweep.performance_min:g}, accuracy ≥ {sweep.accuracy_min:g}, "
            f"coal ejected ≤ {sweep.coal_ejected_max:g}")
    xs, xnum = _positions(axes[0])
    _, rows = envelope_rows(sweep, stats)
    rows = [r for r in rows if tuple(r.get(a.key) for a in axes[2:]) == extra]
    if len(axes) == 1:
        for k, (metric, style) in enumerate(((PERFORMANCE, "-o"), (ACCURACY, "-s"))):
            y = [_get(stats.get(_point(axes, a, None, extra)), metric, "worst") for a in xs]
            ax.plot(xnum, [np.nan if v is None else v for v in y], style, color=f"C{k}",
                    label=f"{LABELS[metric]} (worst)")
            ax.axhline(_threshold(sweep, metric), ls=":", color=f"C{k}")
        best = rows[0].get(f"{axes[0].key}_max") if rows else None
        if best is not None:
            ax.axvspan(xnum[0], xnum[xs.index(best)], color="green", alpha=0.12, label="within the envelope")
        ax.set_ylabel("worst over the seeds")
        ax.legend(fontsize=8)
        title = f"envelope: largest {axes[0].key} with {rule} (worst of {_seeds(stats)} seeds)"
    else:
        ys, ynum = _positions(axes[1])
        for (i, a), (j, b) in itertools.product(enumerate(xs), enumerate(ys)):
            ok, short = passes(stats.get(_point(axes, a, b, extra)), sweep)
            ax.plot(xnum[i], ynum[j], "o" if ok else "x", color="green" if ok else "red", ms=7)
            if not ok:
                tag = "P" if PERFORMANCE in short else ""
                tag += "A" if ACCURACY in short else ""
                tag += "C" if COAL in short else ""
                ax.annotate(tag or "?", (xnum[i], ynum[j]), textcoords="offset points", xytext=(5, 3), fontsize=7,
                            color="red")
        for end, style, what in (("max", "-", "envelope: largest"), ("min", "--", "lower edge: smallest passing")):
            by_first = {r[axes[0].key]: r.get(f"{axes[1].key}_{end}") for r in rows}
            edge = [ynum[ys.index(str(by_first[a]))] if by_first.get(a) is not None else np.nan for a in xs]
            if end == "min" and all(v is None or v == ys[0] for v in by_first.values()):
                continue  # every run passes from the smallest value up: no lower edge to draw
            ax.plot(xnum, edge, style, color="black", lw=2 if end == "max" else 1, label=f"{what} {axes[1].key}")
        if axes[1].numeric() is None:
            ax.set_yticks(ynum, ys)
        ax.set_ylabel(axes[1].key)
        ax.legend(fontsize=8, title="o pass, x fail (P performance, A accuracy, C coal ejected)", title_fontsize=7)
        title = f"envelope: largest {axes[1].key} for each {axes[0].key} with {rule} (worst of {_seeds(stats)} seeds)"
    if axes[0].numeric() is None:
        ax.set_xticks(xnum, xs)
    ax.set_xlabel(axes[0].key)
    ax.set_title(_title(sweep, title, extra), fontsize=9)
    return fig


def _get(s: CellStats | None, metric: str, which: str) -> float | None:
    if s is None:
        return None
    return (s.mean if which == "mean" else s.worst).get(metric)


def _title(sweep: Sweep, text: str, extra: tuple[str, ...]) -> str:
    import textwrap

    fixed = ", ".join(f"{a.key}={v}" for a, v in zip(sweep.axes[2:], extra))
    return textwrap.fill(f"{sweep.name}: {text}" + (f" ({fixed})" if fixed else ""), 90)


def write_plots(sweep: Sweep, stats: dict[Point, CellStats], out: Path) -> list[Path]:
    """Every plot of the sweep into `out`; the paths written."""
    files = []
    for extra in itertools.product(*(a.values for a in sweep.axes[2:])):
        suffix = "".join(f"__{a.key}={v}" for a, v in zip(sweep.axes[2:], extra))
        figs: list[tuple[str, Any]] = [
            ("performance", metric_figure(sweep, stats, PERFORMANCE, extra)),
            ("accuracy", metric_figure(sweep, stats, ACCURACY, extra)),
            ("onset_p99", onset_figure(sweep, stats, extra)),
            ("envelope", envelope_figure(sweep, stats, extra)),
        ]
        for name, fig in figs:
            path = out / f"{name}{suffix}.png"
            fig.tight_layout()
            fig.savefig(path, dpi=110, metadata={"Title": fig.axes[0].get_title()})
            files.append(path)
    return files
