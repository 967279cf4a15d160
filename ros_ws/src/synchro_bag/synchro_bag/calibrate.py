"""``synchro-bag calibrate``: fit model parameters to recorded runs (the paper's section 5 step).

A recording is a bag (any controller; lockstep bags replay tick by tick,
others as timed commands) or a rig-style CSV with the columns ``t, F_s,
slip`` and optionally ``x_s`` (s, N, rad/s, m). The recorded shift-force
commands are re-simulated with trial parameters, and scipy's
``least_squares`` minimizes the difference of the speed-difference (slip)
trace and, where recorded, the sleeve-position trace, each divided by the
measured trace's range so that both weigh alike. The fit starts from the
parameters' defaults.

The result: fitted values with 95 % confidence intervals from the Jacobian
at the optimum (covariance s^2 (J^T J)^-1, Student t), the residual RMS of
each trace in its unit, and the correlation between the fitted parameters.
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from scipy import optimize, stats

from synchro_sim import Params, profiles, simulate, simulate_commands
from synchro_sim.params import SPEC_BY_NAME

# the bag layer: every import of this module from it is here (reading, and the command stream)
from synchro_msgs_py.bag.reader import BagError
from .resim import lockstep_period_ns, tick_forces
from .run import load_run

CONFIDENCE = 0.95


class CalibrationError(ValueError):
    """Bad input to a calibration (reported in one line, exit 2)."""


@dataclass
class Recording:
    """Measured traces of one run and how to re-simulate its commands."""

    name: str
    t: np.ndarray               # (N,) s, on the simulation clock
    slip: np.ndarray            # (N,) rad/s
    x_s: np.ndarray | None      # (N,) m, or None
    force: np.ndarray           # (N,) N, the shift force held at each sample
    base: Params                # parameters of the run (manifest, or the defaults for a CSV)
    resimulate: Callable        # Params -> SimResult


def _held(t_cmd: np.ndarray, force_cmd: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The command holding at each time ``t`` (zero-order hold; 0 N before the first)."""
    idx = np.searchsorted(t_cmd, t + 1e-12, side="right") - 1
    return np.where(idx >= 0, force_cmd[np.clip(idx, 0, None)], 0.0)


def from_bag(path) -> Recording:
    try:
        run = load_run(path)
    except BagError as exc:
        raise CalibrationError(str(exc)) from None
    if not len(run.force_cmd):
        raise CalibrationError(f"{path}: no shift-force commands to re-simulate")
    try:
        base = Params.from_dict({**run.params, "layout": run.layout})
    except ValueError as exc:
        raise CalibrationError(f"{path}: the manifest's parameters are not valid: {exc}") from None
    dt_max = float(run.manifest.get("dt_max") or 1e-3)
    th_s, th_g = run.coord("theta_s"), run.coord("theta_g")
    slip = run.qd[:, th_s] - run.qd[:, th_g]
    x_s = run.q[:, run.coord("x_s")]
    if run.mode.startswith("lockstep"):
        period_ns = lockstep_period_ns(run)
        forces, _ = tick_forces(run, period_ns)
        t = run.stamp_ns * 1e-9
        t_end = max(float(run.manifest.get("t_end") or 0.0), len(forces) * period_ns * 1e-9)

        def resim(p):
            return simulate(p, profiles.SequenceProfile(list(forces)), control_rate_hz=1e9 / period_ns,
                            dt_max=dt_max, t_end=t_end)
    else:
        t = run.t

        def resim(p):
            return simulate_commands(p, run.t_cmd, run.force_cmd, t_end=float(run.t[-1]), dt_max=dt_max)
    return Recording(run.name, t, slip, x_s, _held(run.t_cmd, run.force_cmd, run.t), base, resim)


def from_csv(path, base: Params | None = None) -> Recording:
    """A rig measurement: header ``t,F_s,slip[,x_s]``; F_s holds from its row to the next."""
    p = Path(path)
    try:
        rows = list(csv.DictReader(p.read_text().splitlines()))
    except OSError as exc:
        raise CalibrationError(f"cannot read {str(p)!r}: {exc.strerror or exc}") from None
    if not rows or not {"t", "F_s", "slip"} <= set(rows[0]):
        raise CalibrationError(f"{p}: expected a header with the columns t, F_s, slip (and optionally x_s)")
    cols = ["t", "F_s", "slip"] + (["x_s"] if "x_s" in rows[0] else [])
    try:
        data = {c: np.array([float(r[c]) for r in rows]) for c in cols}
    except (TypeError, ValueError):
        raise CalibrationError(f"{p}: every t, F_s, slip{', x_s' if 'x_s' in cols else ''} must be a number") \
            from None
    t, f = data["t"], data["F_s"]
    if len(t) < 3 or np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t)):
        raise CalibrationError(f"{p}: t must be finite and increase strictly, with at least 3 rows")
    if np.any(f < 0) or not np.all(np.isfinite(f)):
        raise CalibrationError(f"{p}: F_s must be finite and >= 0 N")

    def resim(params):
        return simulate_commands(params, t, f, t_end=float(t[-1]))
    return Recording(p.stem, t, data["slip"], data.get("x_s"), f, base or Params(), resim)


def load(path, base: Params | None = None) -> Recording:
    return from_csv(path, base) if str(path).lower().endswith(".csv") else from_bag(path)


@dataclass
class Fit:
    keys: tuple
    fitted: dict
    ci: dict
    rms: dict
    correlation: dict
    start: dict
    nfev: int
    recordings: list
    simulations: list

    def to_json_dict(self) -> dict:
        return {"fitted": self.fitted, "ci": self.ci, "rms": self.rms, "correlation": self.correlation,
                "start": self.start, "evaluations": self.nfev, "recordings": [r.name for r in self.recordings],
                "confidence_level": CONFIDENCE}

    def text(self) -> str:
        lines = [f"calibrated {', '.join(self.keys)} on {len(self.recordings)} recording(s), "
                 f"{self.nfev} simulations"]
        for k in self.keys:
            lo, hi = self.ci[k]
            lines.append(f"  {k:<24} {self.fitted[k]:.6g}  (95 % CI [{lo:.6g}, {hi:.6g}], start {self.start[k]:.6g})")
        lines.append("  residual RMS: " + ", ".join(f"{k} {v:.3g}" for k, v in self.rms.items()))
        if len(self.keys) > 1:
            for i, a in enumerate(self.keys):
                for b in self.keys[i + 1:]:
                    lines.append(f"  correlation {a} / {b}: {self.correlation[a][b]:+.3f}")
        return "\n".join(lines)


def parse_bounds(items: Sequence[str], keys) -> dict:
    """``KEY=LOW:HIGH`` for fitted keys; every other fitted key gets its allowed range."""
    out = {k: (SPEC_BY_NAME[k].minimum, SPEC_BY_NAME[k].maximum) for k in keys}
    for item in items or ():
        key, eq, rng = str(item).partition("=")
        key = key.strip()
        lo_s, colon, hi_s = rng.partition(":")
        if not eq or not colon:
            raise CalibrationError(f"--bounds expects KEY=LOW:HIGH, got {item!r}")
        if key not in out:
            raise CalibrationError(f"--bounds {key}: not a fitted parameter (fitted: {', '.join(keys)})")
        try:
            lo, hi = float(lo_s), float(hi_s)
        except ValueError:
            raise CalibrationError(f"--bounds {key}: LOW and HIGH must be numbers, got {rng!r}") from None
        spec = SPEC_BY_NAME[key]
        if not lo < hi:
            raise CalibrationError(f"--bounds {key}: empty or inverted range {lo!r}:{hi!r}")
        if lo < spec.minimum or hi > spec.maximum:
            raise CalibrationError(f"--bounds {key}: {lo!r}:{hi!r} leaves the allowed range "
                                   f"[{spec.minimum:g}, {spec.maximum:g}]")
        out[key] = (lo, hi)
    return out


def parse_keys(text: str) -> tuple:
    keys = tuple(k.strip() for k in str(text).split(",") if k.strip())
    if not keys:
        raise CalibrationError("--fit: name at least one parameter")
    for k in keys:
        if k not in SPEC_BY_NAME:
            raise CalibrationError(f"--fit: unknown parameter {k!r} (see 'synchro-sim params')")
        if SPEC_BY_NAME[k].is_choice:
            raise CalibrationError(f"--fit: {k!r} is a choice ({', '.join(SPEC_BY_NAME[k].choices)}), not a "
                                   f"number to fit; give it with --set {k}=VALUE")
    if len(set(keys)) != len(keys):
        raise CalibrationError("--fit: a parameter is named twice")
    return keys


def _traces(rec: Recording, sim) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, measured, simulated at the measured times) of each trace of a recording."""
    out = [("slip", rec.slip, np.interp(rec.t, sim.t, sim.slip))]
    if rec.x_s is not None:
        out.append(("x_s", rec.x_s, np.interp(rec.t, sim.t, sim.x_s)))
    return out


def calibrate(recordings: Sequence[Recording], keys, bounds: dict | None = None) -> Fit:
    """Least-squares fit of ``keys`` to the recordings, from the parameters' defaults."""
    keys = tuple(keys)
    bounds = bounds or parse_bounds((), keys)
    defaults = Params()
    start = {k: float(getattr(defaults, k)) for k in keys}
    for k in keys:
        lo, hi = bounds[k]
        start[k] = min(max(start[k], lo), hi)
    # the fit works on x / scale, so that every unknown is of order one
    scale = np.array([abs(start[k]) if start[k] != 0.0 else (bounds[k][1] - bounds[k][0]) / 10.0 for k in keys])
    x0 = np.array([start[k] for k in keys]) / scale
    lo = np.array([bounds[k][0] for k in keys]) / scale
    hi = np.array([bounds[k][1] for k in keys]) / scale
    spans = [[max(np.ptp(m), 1e-12) for _, m, _ in _traces(r, r.resimulate(r.base))] for r in recordings]
    sizes = [sum(len(m) for _, m, _ in _traces(r, r.resimulate(r.base))) for r in recordings]

    def residuals(x):
        values = dict(zip(keys, (x * scale).tolist()))
        out = []
        for rec, span, size in zip(recordings, spans, sizes):
            try:
                sim = rec.resimulate(rec.base.replace(**values))
            except ValueError:  # a combination the cross-field checks refuse
                out.append(np.full(size, 1e3))
                continue
            for (_, meas, model), s in zip(_traces(rec, sim), span):
                out.append((model - meas) / s)
        return np.concatenate(out)

    sol = optimize.least_squares(residuals, x0, bounds=(lo, hi), diff_step=1e-5, x_scale=1.0, xtol=1e-12,
                                 ftol=1e-12, gtol=1e-12, max_nfev=200)
    x = sol.x * scale
    fitted = dict(zip(keys, map(float, x)))
    m, n = len(sol.fun), len(keys)
    dof = max(1, m - n)
    s2 = float(sol.fun @ sol.fun) / dof
    J = sol.jac * (1.0 / scale)  # d residual / d parameter, in the parameters' units
    try:
        cov = np.linalg.inv(J.T @ J) * s2
    except np.linalg.LinAlgError:
        cov = np.full((n, n), math.nan)
    sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    tq = float(stats.t.ppf(0.5 + CONFIDENCE / 2, dof))
    ci = {k: [float(x[i] - tq * sd[i]), float(x[i] + tq * sd[i])] for i, k in enumerate(keys)}
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(sd, sd)
    correlation = {a: {b: float(corr[i, j]) for j, b in enumerate(keys)} for i, a in enumerate(keys)}
    sims = [r.resimulate(r.base.replace(**fitted)) for r in recordings]
    sq: dict[str, list] = {}
    for rec, sim in zip(recordings, sims):
        for name, meas, model in _traces(rec, sim):
            sq.setdefault(name, []).append((model - meas) ** 2)
    units = {"slip": "slip_rad_s", "x_s": "x_s_m"}
    rms = {units[k]: float(np.sqrt(np.mean(np.concatenate(v)))) for k, v in sq.items()}
    return Fit(keys, fitted, ci, rms, correlation, start, int(sol.nfev), list(recordings), sims)


def overlay_plot(fit: Fit, path) -> Path:
    """Fig. 11 style: measured against simulated shift force and speed difference, per recording."""
    from synchro_sim.plotting import plt  # noqa: PLC0415 - pyplot: 0.3 s; only the --plot output needs it

    n = len(fit.recordings)
    fig, axes = plt.subplots(2, n, figsize=(6.5 * n, 6.0), sharex="col", constrained_layout=True, squeeze=False)
    for j, (rec, sim) in enumerate(zip(fit.recordings, fit.simulations)):
        ax_f, ax_w = axes[0, j], axes[1, j]
        ax_f.plot(rec.t * 1e3, rec.force, color="k", lw=1.0, label="measured")
        ax_f.plot(sim.t * 1e3, sim.shift_force, color="C3", lw=1.0, ls="--", label="simulated")
        ax_f.set_ylabel("shift force [N]")
        ax_f.set_title(rec.name)
        ax_w.plot(rec.t * 1e3, rec.slip, color="k", lw=1.0, label="measured")
        ax_w.plot(sim.t * 1e3, sim.slip, color="C0", lw=1.0, ls="--", label="simulated, fitted")
        ax_w.set_ylabel("speed difference [rad/s]")
        ax_w.set_xlabel("time [ms]")
        for ax in (ax_f, ax_w):
            ax.grid(True, lw=0.3)
            ax.legend(fontsize=8)
    fitted = ", ".join(f"{k} = {v:.4g}" for k, v in fit.fitted.items())
    fig.suptitle(f"Measured against simulated (fitted {fitted})")
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def command(a) -> int:
    """``synchro-bag calibrate`` (see synchro_bag.cli)."""
    keys = parse_keys(a.fit)
    bounds = parse_bounds(a.bounds, keys)
    layout = getattr(a, "layout", None)
    recs = [load(p, Params(layout=layout) if layout else None) for p in a.recordings]
    for p, r in zip(a.recordings, recs):
        if layout and r.base.layout != layout:
            raise CalibrationError(f"{p}: recorded in the {r.base.layout} layout, not --layout {layout}")
    print("layout: " + ", ".join(dict.fromkeys(r.base.layout for r in recs)))
    fit = calibrate(recs, keys, bounds)
    print(fit.text())
    if a.json:
        Path(a.json).write_text(json.dumps(fit.to_json_dict(), indent=2))
        print(f"wrote {a.json}")
    if a.plot:
        print(f"wrote {overlay_plot(fit, a.plot)}")
    return 0
