"""The performance diagram (the paper's Fig. 3) of a run, and overlays of several runs.

Three panels over time from the first command: axial positions of sleeve and
ring (mm), the shift force (N, with the chamfer contact force), and the
speeds of sleeve, ring and gear (rpm); the sub-phases are shaded bands
labelled along the top, in rows that keep the labels apart. Figures are drawn with matplotlib's Agg canvas (no
display needed).
"""
from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from synchro_sim.outputs import OutputFiles
from synchro_sim.phases import TERMINAL
from synchro_sim.plotting import place_phase_labels

from .metrics import segments
from .run import Run
from matplotlib.lines import Line2D

RPM = 60.0 / (2.0 * math.pi)
_BAND = ("#f2f2f2", "#e0e8f0")


def _new_figure(rows: int = 3, height: float = 7.5) -> tuple[Figure, list]:
    fig = Figure(figsize=(8.5, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True)
    return fig, list(np.atleast_1d(axes))


def _bands(axes, run: Run) -> list[tuple]:
    """Shade the run's sub-phases on every panel; returns the labels for :func:`_label_bands`."""
    t0 = run.t0
    segs = [s for s in segments(run) if s.label]
    labels = []
    for i, s in enumerate(segs):
        a, b = s.t_start - t0, s.t_end - t0
        if b <= a:
            continue
        for ax in axes:
            ax.axvspan(a, b, color=_BAND[i % 2], zorder=0, lw=0)
        # a terminal state lasts to the end of the recording: label where it begins
        labels.append((a, s.label, "left") if s.label in TERMINAL else (0.5 * (a + b), s.label))
    return labels


def _label_bands(axes, labels: list[tuple]) -> None:
    # last: the placement measures the text on the finished layout
    place_phase_labels(axes[0], labels, fontsize=7)


_QUANTITIES = (("sleeve", "-"), ("ring", "--"), ("gear", "-."), ("chamfer force", ":"))


def _draw(axes, run: Run, color=None, label: str | None = None, full: bool = True) -> None:
    """One run's lines. Alone (``label`` None) every line is named; in an overlay the
    legend names runs by colour and quantities by line style (:func:`_overlay_legend`)."""
    t = run.t - run.t0
    ax_x, ax_f, ax_w = axes
    kw = {"lw": 1.0}
    ax_x.plot(t, run.q[:, run.coord("x_s")] * 1e3, color=color or "C0", label=None if label else "sleeve x_s", **kw)
    ax_x.plot(t, run.q[:, run.coord("x_r")] * 1e3, color=color or "C1", ls="--",
              label=None if label else "ring x_r", **kw)
    ax_f.step(run.t_cmd - run.t0, run.force_cmd, where="post", color=color or "C0",
              label=None if label else "shift force", **kw)
    ch = run.internal.get("chamfer_force")
    if ch is not None and full:
        ax_f.plot(t, np.abs(ch), color=color or "C3", ls=":", label=None if label else "chamfer force |F_ch|", **kw)
    names = (("theta_s", "sleeve", "-"), ("theta_r", "ring", "--"), ("theta_g", "gear", "-."))
    for i, (c, nm, ls) in enumerate(names):
        ax_w.plot(t, run.qd[:, run.coord(c)] * RPM, color=color or f"C{i}", ls=ls,
                  label=None if label else f"{nm} omega", **kw)


def _overlay_legend(axes, runs: Sequence[Run], full: bool) -> None:

    ax_x, ax_f, ax_w = axes
    run_handles = [Line2D([], [], color=f"C{i % 10}", lw=1.5, label=r.name) for i, r in enumerate(runs)]
    style = {nm: Line2D([], [], color="0.3", ls=ls, lw=1.0, label=nm) for nm, ls in _QUANTITIES}
    ax_x.legend(handles=[style["sleeve"], style["ring"]], loc="best", fontsize=7, framealpha=0.8)
    ax_f.legend(handles=[Line2D([], [], color="0.3", lw=1.0, label="shift force")]
                + ([style["chamfer force"]] if full else []), loc="best", fontsize=7, framealpha=0.8)
    ax_w.legend(handles=[style["sleeve"], style["ring"], style["gear"]], loc="best", fontsize=7, framealpha=0.8)
    # the runs, by colour, beside the panels
    axes[0].figure.legend(handles=run_handles, loc="outside right upper", fontsize=7, title="run",
                          title_fontsize=7, frameon=False)


def _finish(fig: Figure, axes, title: str, legends: bool = True) -> None:
    ax_x, ax_f, ax_w = axes
    ax_x.set_ylabel("axial position / mm")
    ax_f.set_ylabel("force / N")
    ax_w.set_ylabel("speed / rpm")
    ax_w.set_xlabel("time from first command / s")
    for ax in axes:
        ax.grid(True, lw=0.3, alpha=0.6)
        if legends:
            ax.legend(loc="best", fontsize=7, framealpha=0.8)
    fig.suptitle(title, fontsize=10)


def diagram(run: Run, title: str | None = None) -> Figure:
    """Fig. 3 of one run."""
    fig, axes = _new_figure()
    labels = _bands(axes, run)
    _draw(axes, run)
    _finish(fig, axes, title or f"{run.name}  ({Path(run.bag).name})")
    _label_bands(axes, labels)
    return fig


def overlay(runs: Sequence[Run], title: str = "comparison") -> Figure:
    """Several runs on one diagram, one colour each.

    One run is drawn as :func:`diagram` draws it, with its phase bands. With
    several, no phases are shaded: each run has its own, and one run's bands
    under all of them would mislabel the others.
    """
    if len(runs) == 1:
        return diagram(runs[0], title=title)
    fig, axes = _new_figure(height=7.5)
    for i, r in enumerate(runs):
        _draw(axes, r, color=f"C{i % 10}", label=r.name, full=False)
    _finish(fig, axes, title, legends=False)
    _overlay_legend(axes, runs, full=False)
    return fig


def save(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` atomically (missing parent directories are created); the format follows the suffix."""
    with OutputFiles() as out:
        out.write_with(path, fig.savefig)
    return Path(path)


def png_bytes(fig: Figure, dpi: int = 80) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def metric_figure(xs: Sequence[float], series: dict[str, Sequence[float]], xlabel: str,
                  groups: Sequence[float] | None = None, group_label: str = "", group_unit: str = "",
                  ylabels: dict[str, str] | None = None) -> Figure:
    """Metrics against a swept setting, one small panel per metric.

    ``groups`` (one value per run) splits the points into one line per value
    of a second swept setting, so a grid sweep reads as a family of curves,
    each named in the legend. ``ylabels`` gives each metric's axis label
    (with its unit); ``xlabel`` should carry the setting's unit.
    """
    n = max(1, len(series))
    fig = Figure(figsize=(8.5, 1.9 * n + 0.6), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(n, 1, sharex=True))
    x = np.asarray(xs, float)
    g = np.zeros(len(x)) if groups is None else np.asarray(groups, float)
    ylabels = ylabels or {}
    for ax, (name, ys) in zip(axes, series.items()):
        y = np.array([np.nan if v is None else v for v in ys], float)
        for j, gv in enumerate(np.unique(g)):
            sel = np.nonzero(g == gv)[0]
            order = sel[np.argsort(x[sel])]
            unit = "" if group_unit in ("", "1") else f" {group_unit}"
            label = f"{group_label} = {gv:g}{unit}" if groups is not None else name
            ax.plot(x[order], y[order], "o-", ms=4, lw=1, color=f"C{j % 10}", label=label)
        ax.set_ylabel(ylabels.get(name, name), fontsize=8)
        ax.grid(True, lw=0.3)
        # plain tick labels: no "1e-5+2.8e2" offset text
        ax.ticklabel_format(axis="both", style="plain", useOffset=False)
    if groups is not None:
        fig.legend(*axes[0].get_legend_handles_labels(), loc="outside right upper", fontsize=7, frameon=False)
    axes[-1].set_xlabel(xlabel)
    return fig
