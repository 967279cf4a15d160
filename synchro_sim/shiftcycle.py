"""Repeated shifts: the shift-cycle test of a synchronizer durability rig.

N shifts, ``interval`` seconds apart (start to start). Each starts from the
bulk temperatures the last one left: the ring's cone enters the next shift at
Delta T_ring,k+1 = (Delta T_ring,k + rise_k) exp(-(interval - duration_k) / tau),
and so does the gear's cone; the ring's temperature scales mu through
``mu_cone_temperature_coefficient`` (docs/model.md, section 11). Within a shift
the cones do not cool (a shift lasts a few hundredths of tau).
"""
from __future__ import annotations

import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .params import Params
from .profiles import Profile
from .result import SimResult
from .simulate import simulate
from .thermal import cooled

#: CSV columns of :meth:`ShiftCycle.to_csv`, SI units.
CYCLE_COLUMNS: tuple[str, ...] = (
    "shift", "t_start", "duration", "t_sync", "t_engaged", "feasible", "mu_cone_effective", "ring_temperature_start",
    "ring_temperature_end", "gear_temperature_start", "cone_friction_work", "cone_friction_work_per_area",
    "cone_peak_power_per_area", "cone_flash_temperature_max",
)


@dataclass(frozen=True)
class CycleShift:
    """One shift of a cycle; temperatures are bulk temperatures above the oil, K."""

    index: int
    t_start: float
    duration: float
    t_sync: float | None
    t_engaged: float | None
    feasible: bool
    mu_cone_effective: float
    ring_temperature_start: float
    ring_temperature_end: float
    gear_temperature_start: float
    cone_friction_work: float
    cone_friction_work_per_area: float
    cone_peak_power_per_area: float
    cone_flash_temperature_max: float

    def row(self) -> list:
        return [getattr(self, "index" if c == "shift" else c) for c in CYCLE_COLUMNS]

    def csv_row(self) -> list:
        """:meth:`row` as CSV cells: empty for None, 0/1 for flags."""
        return ["" if v is None else (int(v) if isinstance(v, bool) else v) for v in self.row()]


@dataclass(frozen=True)
class ShiftCycle:
    """The shifts of one cycle test, in order."""

    interval: float
    shifts: tuple[CycleShift, ...]

    def column(self, name: str) -> list:
        i = CYCLE_COLUMNS.index(name)
        return [s.row()[i] for s in self.shifts]

    def to_csv(self, path: str | Path) -> Path:
        """One row per shift, columns :data:`CYCLE_COLUMNS` (empty where a shift has no t_sync)."""
        path = Path(path)
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(CYCLE_COLUMNS)
            for s in self.shifts:
                w.writerow(s.csv_row())
        return path


def shift_cycle(params: Params, profile: Profile, n: int, interval: float, *,
                progress: Callable[[CycleShift, SimResult], None] | None = None, **run_options) -> ShiftCycle:
    """Run ``n`` shifts ``interval`` s apart, each from the thermal state the last one left.

    ``params.cone_temperature_start`` is the ring's temperature before the
    first shift (the gear's starts at 0 K above the oil). ``run_options`` go
    to :func:`~synchro_sim.simulate.simulate`. ``progress`` is called with
    each shift as soon as it is done. Raises ``ValueError`` if ``n`` is below
    1, or if a shift lasts longer than ``interval``.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"repeat count {n!r} must be a whole number >= 1")
    if not (isinstance(interval, (int, float)) and math.isfinite(interval) and interval > 0):
        raise ValueError(f"shift interval {interval!r} s must be a positive number")
    tau = params.cone_cooling_time_constant
    ring, gear = params.cone_temperature_start, 0.0
    shifts = []
    for k in range(n):
        p = params.replace(cone_temperature_start=ring)
        res = simulate(p, profile, **run_options)
        duration = float(res.t[-1])
        if duration > interval:
            raise ValueError(f"shift {k + 1} lasted {duration:.3f} s, longer than the interval {interval:g} s")
        th = res.thermal
        shift = CycleShift(
            index=k + 1, t_start=k * interval, duration=duration, t_sync=res.t_sync, t_engaged=res.t_engaged, feasible=res.feasible,
            mu_cone_effective=p.cone_mu, ring_temperature_start=ring, ring_temperature_end=th.temperature_end,
            gear_temperature_start=gear, cone_friction_work=th.friction_work,
            cone_friction_work_per_area=th.friction_work_per_area, cone_peak_power_per_area=th.peak_power_per_area,
            cone_flash_temperature_max=th.flash_temperature_max)
        shifts.append(shift)
        if progress is not None:
            progress(shift, res)
        ring = cooled(th.temperature_end, interval - duration, tau)
        gear = cooled(gear + th.gear_temperature_rise, interval - duration, tau)
    return ShiftCycle(interval=float(interval), shifts=tuple(shifts))


def plot_cycle(cycle: ShiftCycle, path: str | Path) -> Path:
    """t_sync, ring temperature and specific friction work per shift, one panel each (PNG)."""
    from .plotting import plt  # noqa: PLC0415 - matplotlib takes ~0.5 s to import: only when plotting

    path = Path(path)
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7), constrained_layout=True)
    x = cycle.column("shift")
    t_sync = [float("nan") if v is None else v * 1e3 for v in cycle.column("t_sync")]
    axes[0].plot(x, t_sync, "o-")
    axes[0].set_ylabel("t_sync / ms")
    axes[1].plot(x, cycle.column("ring_temperature_start"), "o-", label="at start")
    axes[1].plot(x, cycle.column("ring_temperature_end"), "s--", label="at end")
    axes[1].set_ylabel("ring cone above oil / K")
    axes[1].legend()
    axes[2].plot(x, [w * 1e-6 for w in cycle.column("cone_friction_work_per_area")], "o-")
    axes[2].set_ylabel("friction work / (J/mm²)")
    axes[2].set_xlabel(f"shift (every {cycle.interval:g} s)")
    axes[0].set_title("Shift-cycle test: each shift from the thermal state the last one left")
    for ax in axes:
        ax.ticklabel_format(axis="y", useOffset=False)
        ax.grid(alpha=0.3)
    axes[2].set_xticks(x if len(x) <= 20 else x[:: max(1, len(x) // 10)])
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
