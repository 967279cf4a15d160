"""The synchronizer performance diagram (the paper's Fig. 3) and study plots.

matplotlib with the Agg backend: files only, no display needed.
"""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.transforms import offset_copy  # noqa: E402

from .phases import PHASES  # noqa: E402

RAD_S_TO_RPM = 60.0 / (2.0 * np.pi)
_BAND_COLORS = ("#f3f3f3", "#e3ecf7")
#: Resolution of the saved figures, dots per inch.
SAVE_DPI = 110


def phase_bands(ax, spans, *, label: bool = True) -> None:
    """Shade the visited sub-phases on ``ax`` and label them at the top (labels never overlap)."""
    for n, s in enumerate(spans):
        ax.axvspan(s.t_start * 1e3, s.t_end * 1e3, color=_BAND_COLORS[n % 2], zorder=0, lw=0)
    if label:
        place_phase_labels(ax, [((s.t_start + s.t_end) * 0.5e3, s.name) for s in spans if s.duration > 0])


#: gid of every phase label, so that tests and callers can find them.
PHASE_LABEL_GID = "phase-label"
_ROW_PT = 9.0   # row pitch of stacked labels, points (fontsize 7 plus a gap)
_GAP_PT = 2.5   # smallest horizontal gap between two labels in one row, points


def place_phase_labels(ax, labels, *, fontsize: float = 7.0, y: float = 1.01) -> list:
    """Label phase bands above ``ax`` at x = data positions, in as few rows as keep them apart.

    Short sub-phases (1c, 1d, ... last a millisecond or less) sit closer
    together than their labels are wide, so each label goes to the lowest row
    where it clears the labels already placed there. The text extents are
    measured on the figure's renderer, and the placement is repeated until the
    layout (constrained layout moves the axes as rows are added) settles.

    Parameters
    ----------
    labels : sequence of (x, text) or (x, text, ha)
        Anchor of each label in data units (the band's centre, with the
        default ``ha="center"``), its text, and optionally its alignment.

    Returns
    -------
    list of matplotlib.text.Text
        The labels, each with gid :data:`PHASE_LABEL_GID`.
    """
    fig = ax.figure
    base = ax.get_xaxis_transform()
    texts = [ax.text(item[0], y, str(item[1]), transform=base, ha=item[2] if len(item) > 2 else "center",
                     va="bottom", fontsize=fontsize, clip_on=False, gid=PHASE_LABEL_GID) for item in labels]
    if not texts:
        return texts
    gap_px = _GAP_PT * fig.dpi / 72.0
    rows = [0] * len(texts)
    for attempt in range(6):
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        extents = [t.get_window_extent(renderer) for t in texts]
        order = sorted(range(len(texts)), key=lambda i: extents[i].x0)
        right_of_row: list[float] = []
        new_rows = [0] * len(texts)
        for i in order:
            e = extents[i]
            row = next((r for r, right in enumerate(right_of_row) if e.x0 >= right + gap_px), len(right_of_row))
            if row == len(right_of_row):
                right_of_row.append(e.x1)
            else:
                right_of_row[row] = e.x1
            new_rows[i] = row
        if new_rows == rows and attempt > 0:
            break
        rows = new_rows
        for t, r in zip(texts, rows):
            t.set_transform(offset_copy(base, fig=fig, y=r * _ROW_PT, units="points"))
    return texts


def performance_figure(result, *, title: str | None = None):
    """Fig. 3 for one run as a pyplot figure: axial positions, shift force, speeds, phase bands.

    The caller closes it (``matplotlib.pyplot.close``); :func:`performance_diagram` saves it.
    """
    t = result.t * 1e3
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 8), constrained_layout=True)
    ax_x, ax_f, ax_w = axes
    ax_x.plot(t, result.x_s * 1e3, label="sleeve $x_s$")
    ax_x.plot(t, result.x_r * 1e3, label="ring $x_r$")
    ax_x.set_ylabel("axial position [mm]")
    ax_f.plot(t, result.shift_force, label="shift force $F_s$", color="C3")
    ax_f.plot(t, result.chamfer_force, label="chamfer axial force", color="C4", lw=0.8)
    ax_f.set_ylabel("force [N]")
    ax_t = ax_f.twinx()
    ax_t.plot(t, result.cone_torque, label="cone torque", color="C2", lw=0.8)
    ax_t.set_ylabel("cone torque [N m]")
    ax_w.plot(t, result.omega_s * RAD_S_TO_RPM, label="sleeve")
    ax_w.plot(t, result.omega_r * RAD_S_TO_RPM, label="ring", ls="--")
    ax_w.plot(t, result.omega_g * RAD_S_TO_RPM, label="gear")
    ax_w.set_ylabel("speed [rpm]")
    ax_w.set_xlabel("time [ms]")
    for ax in axes:
        phase_bands(ax, result.phases, label=False)
        ax.grid(True, lw=0.3)
    ax_x.legend(loc="upper left", fontsize=8)
    h1, l1 = ax_f.get_legend_handles_labels()
    h2, l2 = ax_t.get_legend_handles_labels()
    ax_f.legend(h1 + h2, l1 + l2, loc="upper left", fontsize=8)
    ax_w.legend(loc="lower right", fontsize=8)
    for name, tt in (("t_sync", result.t_sync), ("t_engaged", result.t_engaged)):
        if tt is not None:
            for ax in axes:
                ax.axvline(tt * 1e3, color="k", lw=0.6, ls=":")
            ax_w.annotate(name, (tt * 1e3, 0.02), xycoords=("data", "axes fraction"), fontsize=7, rotation=90)
    if result.clash is not None:
        for ax in axes:
            ax.axvline(result.clash.t * 1e3, color="r", lw=1.2)
        ax_x.set_title("CLASH: infeasible synchronization", color="r")
    fig.suptitle(title or "Synchronizer performance diagram")
    fig.set_dpi(SAVE_DPI)
    # last, once everything that moves the axes is drawn
    place_phase_labels(ax_x, [((s.t_start + s.t_end) * 0.5e3, s.name) for s in result.phases if s.duration > 0])
    return fig


def performance_diagram(result, path: str | Path, *, title: str | None = None) -> Path:
    """Write Fig. 3 for one run (see :func:`performance_figure`)."""
    fig = performance_figure(result, title=title)
    out = Path(path)
    fig.savefig(out, dpi=SAVE_DPI)
    plt.close(fig)
    return out


def line_plot(path, x, series: dict, *, xlabel: str, ylabel: str, title: str, bands: dict | None = None) -> Path:
    """A family of lines ``series[label] = y`` over ``x``; ``bands[label] = (lo, hi)`` shaded."""
    fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
    for n, (label, y) in enumerate(series.items()):
        xs = x[label] if isinstance(x, dict) else x
        ax.plot(xs, y, marker="o", ms=3, label=label, color=f"C{n}")
        if bands and label in bands:
            lo, hi = bands[label]
            ax.fill_between(xs, lo, hi, alpha=0.2, color=f"C{n}")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, lw=0.3)
    if len(series) > 1 or bands:
        ax.legend(fontsize=8)
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def vibration_plot(path, x, c: dict, *, xlabel: str, title: str, samples="") -> Path:
    """A vibration study: t_sync mean with its std band and min-max range, and the clash fraction.

    ``c`` holds the study's columns (t_sync_mean, _std, _min, _max in s;
    engaged_fraction, clash_fraction, butting_fraction in [0, 1]).
    """
    fig, (ax, ax_f) = plt.subplots(2, 1, sharex=True, figsize=(7, 6), constrained_layout=True,
                                   gridspec_kw={"height_ratios": (2, 1)})
    mean, std = c["t_sync_mean"] * 1e3, c["t_sync_std"] * 1e3
    ax.fill_between(x, c["t_sync_min"] * 1e3, c["t_sync_max"] * 1e3, color="C0", alpha=0.12, label="min - max")
    ax.fill_between(x, mean - std, mean + std, color="C0", alpha=0.3, label="mean +/- std")
    ax.plot(x, mean, marker="o", ms=3, color="C0", label=f"mean over the synchronized runs of {samples}")
    if "t_first_zero_slip_mean" in c:
        ax.plot(x, c["t_first_zero_slip_mean"] * 1e3, ls="--", color="C1", lw=0.9, label="first zero slip (mean)")
    ax.set_ylabel("t_sync [ms]")
    ax.set_title(title)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    ax_f.plot(x, c["clash_fraction"], marker="s", ms=3, color="C3", label="clash fraction")
    ax_f.plot(x, c["engaged_fraction"], marker="o", ms=3, color="C2", label="engaged fraction")
    if "butting_fraction" in c:
        ax_f.plot(x, c["butting_fraction"], ls=":", color="C4", label="butting fraction")
    ax_f.set_ylim(-0.03, 1.03)
    ax_f.set_ylabel("fraction of runs")
    ax_f.set_xlabel(xlabel)
    ax_f.grid(True, lw=0.3)
    ax_f.legend(fontsize=8)
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


__all__ = ["PHASES", "PHASE_LABEL_GID", "line_plot", "SAVE_DPI", "performance_diagram", "performance_figure",
           "phase_bands", "place_phase_labels", "vibration_plot"]
