"""Loop statistics of the simulation node (ROS-free, cheap per tick).

The loop thread calls :meth:`LoopStats.record` once per tick (a few array
stores); the diagnostics timer calls :meth:`LoopStats.snapshot` at about
1 Hz, which computes the percentiles over the last :data:`WINDOW` ticks
(65536: just over a minute at 1 kHz, so a 60 s benchmark is covered whole).
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

__all__ = ["WINDOW", "Percentiles", "LoopSnapshot", "LoopStats", "percentiles"]

WINDOW = 1 << 16


@dataclass(frozen=True)
class Percentiles:
    """p50, p99 and max of a sample, in the sample's unit; ``n`` samples."""

    p50: float = float("nan")
    p99: float = float("nan")
    max: float = float("nan")
    n: int = 0


def percentiles(values) -> Percentiles:
    """p50/p99/max of ``values`` (empty -> NaNs)."""
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return Percentiles()
    p50, p99 = np.percentile(a, [50.0, 99.0])
    return Percentiles(float(p50), float(p99), float(a.max()), int(a.size))


@dataclass(frozen=True)
class LoopSnapshot:
    """Statistics of the loop as of one moment (times in s unless noted)."""

    ticks: int
    missed: int
    late: int
    lateness: Percentiles
    period: Percentiles
    cpu: Percentiles
    cpu_physics: Percentiles
    sim_time: float
    wall_time: float
    real_time_factor: float
    window_real_time_factor: float


@dataclass
class _Ring:
    size: int
    data: np.ndarray = field(init=False)
    n: int = 0

    def __post_init__(self):
        self.data = np.zeros(self.size, dtype=np.int64)

    def add(self, v: int) -> None:
        self.data[self.n % self.size] = v
        self.n += 1

    def values(self) -> np.ndarray:
        return self.data[: min(self.n, self.size)].copy()


class LoopStats:
    """Per-tick lateness, wake-to-wake period and thread CPU time.

    Parameters
    ----------
    period_ns : int
        Nominal wall period; a tick counts as *late* when it wakes more than
        half a period after its deadline.
    window : int
        Number of most recent ticks the percentiles are taken over.
    """

    def __init__(self, period_ns: int, window: int = WINDOW) -> None:
        self.period_ns = int(period_ns)
        self._lock = threading.Lock()
        self._lateness = _Ring(window)
        self._period = _Ring(window)
        self._cpu = _Ring(window)
        self._cpu_phys = _Ring(window)
        self.ticks = 0
        self.missed = 0
        self.late = 0
        self._last_wake = None
        self._wall0 = None
        self._sim0 = 0
        self._wall_now = None
        self._sim_now = 0
        self._prev_snapshot = None  # (wall, sim) at the previous snapshot

    def start(self, wall_ns: int, sim_ns: int) -> None:
        """Anchor the real-time factor at ``(wall_ns, sim_ns)`` (start and after reset)."""
        with self._lock:
            self._wall0, self._sim0 = wall_ns, sim_ns
            self._wall_now, self._sim_now = wall_ns, sim_ns
            self._last_wake = None
            self._prev_snapshot = (wall_ns, sim_ns)

    def record(self, wake_ns: int, lateness_ns: int, missed: int, cpu_ns: int, sim_ns: int,
               physics_ns: Optional[int] = 0) -> None:
        """One tick: wake time, lateness, deadlines skipped, loop CPU time (of which physics, when
        measured: ``None`` leaves it out), sim time."""
        with self._lock:
            if physics_ns is not None:
                self._cpu_phys.add(physics_ns)
            self.ticks += 1
            self.missed += missed
            if lateness_ns > self.period_ns // 2:
                self.late += 1
            self._lateness.add(lateness_ns)
            self._cpu.add(cpu_ns)
            if self._last_wake is not None:
                self._period.add(wake_ns - self._last_wake)
            self._last_wake = wake_ns
            self._wall_now, self._sim_now = wake_ns, sim_ns

    def record_untimed(self, cpu_ns: int, sim_ns: int, wall_ns: int, physics_ns: Optional[int] = 0) -> None:
        """One lockstep tick (no deadline): CPU time and simulated time only."""
        with self._lock:
            if physics_ns is not None:
                self._cpu_phys.add(physics_ns)
            self.ticks += 1
            self._cpu.add(cpu_ns)
            if self._last_wake is not None:
                self._period.add(wall_ns - self._last_wake)
            self._last_wake = wall_ns
            self._wall_now, self._sim_now = wall_ns, sim_ns

    def snapshot(self) -> LoopSnapshot:
        with self._lock:
            lat = self._lateness.values()
            per = self._period.values()
            cpu = self._cpu.values()
            phys = self._cpu_phys.values()
            wall0, sim0 = self._wall0 or 0, self._sim0
            wall, sim = self._wall_now or wall0, self._sim_now
            pw, ps = self._prev_snapshot or (wall0, sim0)
            self._prev_snapshot = (wall, sim)
            ticks, missed, late = self.ticks, self.missed, self.late
        rtf = (sim - sim0) / (wall - wall0) if wall > wall0 else float("nan")
        wrtf = (sim - ps) / (wall - pw) if wall > pw else float("nan")
        return LoopSnapshot(
            ticks=ticks, missed=missed, late=late,
            lateness=_scaled(percentiles(lat)), period=_scaled(percentiles(per)),
            cpu=_scaled(percentiles(cpu)), cpu_physics=_scaled(percentiles(phys)), sim_time=sim * 1e-9, wall_time=(wall - wall0) * 1e-9,
            real_time_factor=rtf, window_real_time_factor=wrtf,
        )


def _scaled(p: Percentiles) -> Percentiles:
    return Percentiles(p.p50 * 1e-9, p.p99 * 1e-9, p.max * 1e-9, p.n)
