"""What a study writes: CSV tables, ``result.json`` and its figure (matplotlib, Agg)."""
from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from ..plotting import plt
from .runs import OUTPUTS

#: Display scale and unit of each output in plots.
_SCALE = {"t_sync": (1e3, "ms"), "t_engaged": (1e3, "ms"), "peak_force": (1.0, "N"),
          "cone_friction_work": (1.0, "J"), "clash": (1.0, "")}


def label(output: str) -> str:
    unit = _SCALE.get(output, (1.0, OUTPUTS.get(output, "")))[1]
    return f"{output} [{unit}]" if unit else output


def scaled(output: str, values) -> np.ndarray:
    return np.asarray(values, dtype=float) * _SCALE.get(output, (1.0, ""))[0]


def _cell(v):
    if isinstance(v, float):
        return repr(v)
    return v


def write_csv(path: Path, header, rows) -> Path:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r in rows:
            w.writerow([_cell(v) for v in r])
    return path


def _json_safe(x):
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    return x


def write_json(path: Path, doc: dict) -> Path:
    """``doc`` as JSON; NaN becomes null."""
    path.write_text(json.dumps(_json_safe(doc), indent=2))
    return path


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def sobol_bars(path: Path, keys, outputs, table: dict, *, runs: int) -> Path:
    """S1 and ST per parameter with their confidence intervals, one panel per output."""
    width, height = max(6.0, 1.2 * len(keys) + 3), 2.8 * len(outputs)
    fig, axes = plt.subplots(len(outputs), 1, figsize=(width, height), squeeze=False)
    # fixed margins in inches (title above, tick labels below, the y label left): the constrained layout
    # would draw the figure twice, 0.1 s more at the end of every study
    fig.subplots_adjust(left=0.75 / width, right=1.0 - 0.15 / width, top=1.0 - 0.55 / height,
                        bottom=0.35 / height, hspace=0.35)
    x = np.arange(len(keys))
    for ax, out in zip(axes[:, 0], outputs):
        t = table[out]
        ax.bar(x - 0.2, t["S1"], 0.4, yerr=t["S1_conf"], capsize=3, label="first order S1")
        ax.bar(x + 0.2, t["ST"], 0.4, yerr=t["ST_conf"], capsize=3, label="total ST")
        ax.set_xticks(x, keys, fontsize=8)
        ax.set_ylabel(f"index of {out}")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.grid(True, axis="y", lw=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Sobol sensitivity indices ({runs} runs, 95 % confidence intervals)")
    return _save(fig, path)


def histograms(path: Path, outputs, Y: np.ndarray, *, clash_text: str) -> Path:
    """One histogram per output over the samples (clash: the count of each outcome)."""
    names = [o for o in outputs if o != "clash"] or list(outputs)
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.4), constrained_layout=True,
                             squeeze=False)
    for ax, out in zip(axes[0], names):
        y = scaled(out, Y[:, list(outputs).index(out)])
        y = y[np.isfinite(y)]
        if y.size:
            ax.hist(y, bins=min(40, max(5, int(np.sqrt(y.size)))), color="C0", alpha=0.8)
        ax.set_xlabel(label(out))
        ax.set_ylabel("samples")
        ax.grid(True, lw=0.3)
    fig.suptitle(f"Monte Carlo over the tolerances ({len(Y)} samples); {clash_text}")
    return _save(fig, path)


def front_plot(path: Path, objectives, F_all: np.ndarray, feasible: np.ndarray, F_front: np.ndarray) -> Path:
    """The evaluated designs and the non-dominated front in the plane of the first two objectives."""
    a, b = objectives[0], objectives[1] if len(objectives) > 1 else objectives[0]
    ia, ib = 0, 1 if len(objectives) > 1 else 0
    fig, ax = plt.subplots(figsize=(6.5, 4.8), constrained_layout=True)
    ok = feasible & np.all(np.isfinite(F_all), axis=1)
    ax.scatter(scaled(a, F_all[ok, ia]), scaled(b, F_all[ok, ib]), s=8, color="0.7", label="evaluated, no clash")
    bad = ~feasible & np.all(np.isfinite(F_all), axis=1)
    if bad.any():
        ax.scatter(scaled(a, F_all[bad, ia]), scaled(b, F_all[bad, ib]), s=8, marker="x", color="C3", alpha=0.5,
                   label="clash or not synchronized")
    if len(F_front):
        order = np.argsort(F_front[:, ia])
        ax.plot(scaled(a, F_front[order, ia]), scaled(b, F_front[order, ib]), "o-", ms=4, color="C0",
                label="non-dominated front")
    ax.set_xlabel(label(a))
    ax.set_ylabel(label(b))
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Pareto front (NSGA-II)")
    return _save(fig, path)
