"""The sensitivity studies of the paper's section 4 (Figs. 4-7).

Each study returns a :class:`StudyResult` (named columns) and can write a
CSV and a PNG. Runs are independent; ``jobs > 1`` spreads them over Dask
workers (synchro_sim.explore.engine). Progress goes to stderr through tqdm.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
from tqdm import tqdm

from .outputs import csv_number
from .explore.engine import local_engine
from .params import DEG, Params
from .plotting import line_plot, vibration_plot
from .profiles import PaperProfile
from .simulate import final_t_sync, simulate_final

STUDIES = ("cone", "force", "frequency", "amplitude")


@dataclass
class StudyResult:
    """Named columns of a study, one row per run (or per point for vibration studies)."""

    name: str
    columns: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    def to_csv(self, path: str | Path) -> Path:
        keys = list(self.columns)
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(keys)
            for i in range(len(self.columns[keys[0]])):
                w.writerow([csv_number(self.columns[k][i]) for k in keys])  # not finite: empty
        return Path(path)


#: What one run of a study reports (see :func:`run_outcomes`).
OUTCOME_FIELDS = ("t_sync", "t_first_zero_slip", "engaged", "clash", "butted", "stick_slip_transitions")


def _outcome(job) -> tuple:
    """One run to its end (t_sync is known only at engagement): the OUTCOME_FIELDS.

    The values of simulate()'s result, read from the final state (no series to record).
    """
    params, profile = job
    st = simulate_final(params, profile)
    t_sync = final_t_sync(st)
    first = st.t_first_zero_slip
    nan = float("nan")
    return (nan if t_sync is None else t_sync, nan if first is None else first,
            float(st.t_engaged is not None and st.clash is None), float(st.clash is not None), float(st.butted),
            float(st.stick_log.transitions))


def run_outcomes(jobs_list: Sequence, *, jobs: int = 1, desc: str = "runs",
                 progress: bool = True) -> dict[str, np.ndarray]:
    """Every (params, profile) job run to its end: arrays keyed by :data:`OUTCOME_FIELDS`.

    ``t_sync`` is NaN where the run did not synchronize (no engagement, or a clash).
    The runs go through the exploration engine: in this process for ``jobs`` = 1,
    else in batches on a Dask LocalCluster of ``jobs`` workers (one per session,
    shared by every study).
    """
    out = local_engine(jobs, progress=progress).map(_outcome, jobs_list, desc=desc)
    arr = np.array(out, dtype=float).reshape(-1, len(OUTCOME_FIELDS))
    return {k: arr[:, i] for i, k in enumerate(OUTCOME_FIELDS)}


def run_jobs(jobs_list: Sequence, *, jobs: int = 1, desc: str = "runs", progress: bool = True) -> np.ndarray:
    """t_sync of every (params, profile) job, NaN where it did not synchronize."""
    return run_outcomes(jobs_list, jobs=jobs, desc=desc, progress=progress)["t_sync"]


def cone_study(base: Params, profile=None, *, angles_deg=None, mus=None, jobs=1, progress=True) -> StudyResult:
    """Fig. 4: t_sync against cone angle for several cone friction coefficients."""
    profile = profile or PaperProfile()
    angles = np.asarray(angles_deg if angles_deg is not None else np.arange(5.0, 12.01, 1.0))
    mus = np.asarray(mus if mus is not None else (0.10, 0.13, 0.17, 0.20))
    grid = [(a, m) for m in mus for a in angles]
    t = run_jobs([(base.replace(cone_angle=a * DEG, mu_cone=m), profile) for a, m in grid], jobs=jobs,
                 desc="cone study", progress=progress)
    return StudyResult("cone", {"cone_angle_deg": np.array([g[0] for g in grid]),
                                "mu_cone": np.array([g[1] for g in grid]), "t_sync": t})


def force_study(base: Params, *, maxima=None, rates=None, jobs=1, progress=True) -> StudyResult:
    """Fig. 5: t_sync against F_s,max for several force rates (paper profile)."""
    maxima = np.asarray(maxima if maxima is not None else np.arange(200.0, 1001.0, 100.0))
    rates = np.asarray(rates if rates is not None else (1000.0, 2000.0, 4000.0, 8000.0))
    grid = [(fm, r) for r in rates for fm in maxima]
    t = run_jobs([(base, PaperProfile(rate=r, max=fm)) for fm, r in grid], jobs=jobs, desc="force study",
                 progress=progress)
    return StudyResult("force", {"force_max": np.array([g[0] for g in grid]),
                                 "force_rate": np.array([g[1] for g in grid]), "t_sync": t})


def vibration_phases(samples: int, seed: int) -> np.ndarray:
    """``samples`` phase shifts uniform in [0, 2 pi), reproducible from ``seed``."""
    return np.random.default_rng(seed).uniform(0.0, 2.0 * math.pi, samples)


def vibration_draws(samples: int, seed: int, pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """Phase shifts in [0, 2 pi) and engaging-teeth phases in [0, pitch), drawn together from ``seed``.

    The phase shifts are those of :func:`vibration_phases` with the same seed.
    """
    theta = vibration_phases(samples, seed)
    teeth = np.random.default_rng([seed, 1]).uniform(0.0, pitch, samples)
    return theta, teeth


def vibration_point(base: Params, profile, frequency: float, amplitude: float, phases: np.ndarray,
                    tooth_phases: np.ndarray | None = None, *, jobs=1, progress=True,
                    desc="vibration") -> dict[str, np.ndarray]:
    """Outcomes (:data:`OUTCOME_FIELDS`) for each phase shift (and tooth phase) at one (f, A)."""
    teeth = [None] * len(phases) if tooth_phases is None else tooth_phases

    def params(ph, tooth):
        kw = dict(vibration_frequency=frequency, vibration_amplitude=amplitude, vibration_phase=float(ph))
        if tooth is not None:
            kw["engaging_tooth_phase"] = float(tooth)
        return base.replace(**kw)

    return run_outcomes([(params(ph, tooth), profile) for ph, tooth in zip(phases, teeth)],
                        jobs=jobs, desc=desc, progress=progress)


#: Columns of a vibration study, one row per (f, A) point.
VIBRATION_COLUMNS = ("frequency_hz", "amplitude_rad_s", "t_sync_mean", "t_sync_std", "t_sync_min", "t_sync_max",
                     "engaged_fraction", "clash_fraction", "butting_fraction", "t_first_zero_slip_mean",
                     "stick_slip_transitions_mean", "n_synchronized")


def summarize_point(out: dict[str, np.ndarray]) -> dict[str, float]:
    """Statistics of one point: t_sync over the synchronized runs (engaged, no clash, cone stuck at the
    ring's passage), fractions over all runs."""
    t = out["t_sync"]
    ok = t[np.isfinite(t)]
    nan = math.nan
    first = out["t_first_zero_slip"]
    return {
        "t_sync_mean": ok.mean() if ok.size else nan, "t_sync_std": ok.std() if ok.size else nan,
        "t_sync_min": ok.min() if ok.size else nan, "t_sync_max": ok.max() if ok.size else nan,
        "engaged_fraction": float(out["engaged"].mean()), "clash_fraction": float(out["clash"].mean()),
        "butting_fraction": float(out["butted"].mean()),
        "t_first_zero_slip_mean": float(np.nanmean(first)) if np.isfinite(first).any() else nan,
        "stick_slip_transitions_mean": float(out["stick_slip_transitions"].mean()),
        "n_synchronized": float(ok.size),
    }


def _vibration_study(name, base, profile, points, samples, seed, jobs, progress):
    phases, teeth = vibration_draws(samples, seed, base.engaging_pitch)
    rows = {k: [] for k in VIBRATION_COLUMNS}
    for f, a in tqdm(points, desc=f"{name} study", unit="point", disable=not progress):
        stats = summarize_point(vibration_point(base, profile, f, a, phases, teeth, jobs=jobs, progress=False))
        stats.update(frequency_hz=f, amplitude_rad_s=a)
        for k in VIBRATION_COLUMNS:
            rows[k].append(stats[k])
    return StudyResult(name, {k: np.asarray(v, dtype=float) for k, v in rows.items()},
                       {"samples": samples, "seed": seed})


def frequency_study(base: Params, profile=None, *, frequencies=None, amplitude=5.0, samples=200, seed=0,
                    jobs=1, progress=True) -> StudyResult:
    """Fig. 6: t_sync statistics, engaged and clash fractions over random phase shifts and tooth phases vs f."""
    freqs = frequencies if frequencies is not None else (10, 25, 50, 75, 100, 150, 200, 300)
    return _vibration_study("frequency", base, profile or PaperProfile(), [(float(f), amplitude) for f in freqs],
                            samples, seed, jobs, progress)


def amplitude_study(base: Params, profile=None, *, amplitudes=None, frequency=100.0, samples=200, seed=0,
                    jobs=1, progress=True) -> StudyResult:
    """Fig. 7: t_sync statistics, engaged and clash fractions over random phase shifts and tooth phases vs A."""
    amps = amplitudes if amplitudes is not None else (0, 5, 10, 20, 30, 38, 45, 60)
    return _vibration_study("amplitude", base, profile or PaperProfile(), [(frequency, float(a)) for a in amps],
                            samples, seed, jobs, progress)


def _families(c: dict, group: str, x: str, label: str):
    """One t_sync curve (ms) over ``x`` per value of ``group``: (xs, series) keyed by label."""
    xs, series = {}, {}
    for g in np.unique(c[group]):
        sel = c[group] == g
        xs[label.format(g)] = c[x][sel]
        series[label.format(g)] = c["t_sync"][sel] * 1e3
    return xs, series


def plot_study(res: StudyResult, path: str | Path) -> Path:
    """The study's figure, in the paper's layout."""
    c = res.columns
    if res.name == "cone":
        xs, series = _families(c, "mu_cone", "cone_angle_deg", "mu = {:g}")
        return line_plot(path, xs, series, xlabel="cone angle alpha [deg]", ylabel="t_sync [ms]",
                         title="Synchronization time vs cone angle and friction (Fig. 4)")
    if res.name == "force":
        xs, series = _families(c, "force_rate", "force_max", "rate = {:g} N/s")
        return line_plot(path, xs, series, xlabel="F_s,max [N]", ylabel="t_sync [ms]",
                         title="Synchronization time vs maximum shift force and force rate (Fig. 5)")
    key, label = (("frequency_hz", "vibration frequency [Hz]") if res.name == "frequency"
                  else ("amplitude_rad_s", "vibration amplitude [rad/s]"))
    return vibration_plot(path, c[key], c, xlabel=label, samples=res.meta.get("samples", ""),
                          title=f"Synchronization time vs {label.split(' [')[0]} "
                                f"(Fig. {6 if res.name == 'frequency' else 7})")

