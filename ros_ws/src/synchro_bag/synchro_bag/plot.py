"""The performance diagram (the paper's Fig. 3) of a run, and overlays of several runs.

Three panels over time from the first command: axial positions of sleeve and
ring (mm), the shift force (N, with the chamfer contact force), and the
speeds of sleeve, ring and gear (rpm); the sub-phases are shaded bands
labelled along the top. Figures are drawn with matplotlib's Agg canvas (no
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

from .metrics import segments
from .run import Run

RPM = 60.0 / (2.0 * math.pi)
_BAND = ("#f2f2f2", "#e0e8f0")


def _new_figure(rows: int = 3, height: float = 7.5) -> tuple[Figure, list]:
    fig = Figure(figsize=(8.5, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True)
    return fig, list(np.atleast_1d(axes))


def _bands(axes, run: Run) -> None:
    t0 = run.t0
    segs = [s for s in segments(run) if s.label]
    for i, s in enumerate(segs):
        a, b = s.t_start - t0, s.t_end - t0
        if b <= a:
            continue
        for ax in axes:
            ax.axvspan(a, b, color=_BAND[i % 2], zorder=0, lw=0)
        if s.label not in TERMINAL:
            axes[0].text(0.5 * (a + b), 1.01, s.label, transform=axes[0].get_xaxis_transform(),
                         ha="center", va="bottom", fontsize=7, clip_on=False)
        else:
            axes[0].text(a, 1.01, s.label, transform=axes[0].get_xaxis_transform(),
                         ha="left", va="bottom", fontsize=7, clip_on=False)


def _draw(axes, run: Run, color=None, label: str | None = None, full: bool = True) -> None:
    t = run.t - run.t0
    ax_x, ax_f, ax_w = axes
    kw = {"lw": 1.0}
    ax_x.plot(t, run.q[:, run.coord("x_s")] * 1e3, color=color or "C0",
              label=f"{label}: sleeve" if label else "sleeve x_s", **kw)
    ax_x.plot(t, run.q[:, run.coord("x_r")] * 1e3, color=color or "C1", ls="--",
              label=f"{label}: ring" if label and full else ("ring x_r" if not label else None), **kw)
    ax_f.step(run.t_cmd - run.t0, run.force_cmd, where="post", color=color or "C0",
              label=label or "shift force", **kw)
    ch = run.internal.get("chamfer_force")
    if ch is not None and full:
        ax_f.plot(t, np.abs(ch), color=color or "C3", ls=":", label=None if label else "chamfer force", **kw)
    names = (("theta_s", "sleeve", "-"), ("theta_r", "ring", "--"), ("theta_g", "gear", "-."))
    for i, (c, nm, ls) in enumerate(names):
        ax_w.plot(t, run.qd[:, run.coord(c)] * RPM, color=color or f"C{i}", ls=ls,
                  label=(f"{label}: {nm}" if label else f"{nm} omega") if (full or i == 0 or not label) else None,
                  **kw)


def _finish(fig: Figure, axes, title: str) -> None:
    ax_x, ax_f, ax_w = axes
    ax_x.set_ylabel("axial position / mm")
    ax_f.set_ylabel("force / N")
    ax_w.set_ylabel("speed / rpm")
    ax_w.set_xlabel("time from first command / s")
    for ax in axes:
        ax.grid(True, lw=0.3, alpha=0.6)
        ax.legend(loc="best", fontsize=7, framealpha=0.8)
    fig.suptitle(title, fontsize=10)


def diagram(run: Run, title: str | None = None) -> Figure:
    """Fig. 3 of one run."""
    fig, axes = _new_figure()
    _bands(axes, run)
    _draw(axes, run)
    _finish(fig, axes, title or f"{run.name}  ({Path(run.bag).name})")
    return fig


def overlay(runs: Sequence[Run], title: str = "comparison") -> Figure:
    """Several runs on one diagram, one colour each (phase bands of the first run)."""
    fig, axes = _new_figure()
    if runs:
        _bands(axes, runs[0])
    for i, r in enumerate(runs):
        _draw(axes, r, color=f"C{i % 10}", label=r.name, full=len(runs) == 1)
    _finish(fig, axes, title)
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
                  groups: Sequence[float] | None = None, group_label: str = "") -> Figure:
    """Metrics against a swept setting, one small panel per metric.

    ``groups`` (one value per run) splits the points into one line per value
    of a second swept setting, so a grid sweep reads as a family of curves.
    """
    n = max(1, len(series))
    fig = Figure(figsize=(8.5, 2.0 * n + 0.5), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(n, 1, sharex=True))
    x = np.asarray(xs, float)
    g = np.zeros(len(x)) if groups is None else np.asarray(groups, float)
    for ax, (name, ys) in zip(axes, series.items()):
        y = np.array([np.nan if v is None else v for v in ys], float)
        for j, gv in enumerate(np.unique(g)):
            sel = np.nonzero(g == gv)[0]
            order = sel[np.argsort(x[sel])]
            label = f"{group_label} = {gv:g}" if groups is not None else None
            ax.plot(x[order], y[order], "o-", ms=4, lw=1, color=f"C{j % 10}", label=label)
        ax.set_ylabel(name, fontsize=8)
        ax.grid(True, lw=0.3)
    if groups is not None:
        axes[0].legend(fontsize=7, loc="best")
    axes[-1].set_xlabel(xlabel)
    return fig
