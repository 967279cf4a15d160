"""Loop statistics of the simulation node (ROS-free, cheap per tick).

The loop thread calls :meth:`LoopStats.record` once per tick (a few stores into
preallocated rings, no lock: it is the only writer); the diagnostics timer calls
:meth:`LoopStats.snapshot` at about 1 Hz, which computes the percentiles over the
last :data:`WINDOW` ticks (65536: just over a minute at 1 kHz, so a 60 s benchmark
is covered whole). The percentiles are computed in compiled code with the GIL
released: numpy's own sort of 65536 values holds the GIL for a millisecond or more,
which the loop thread, waking at its deadline meanwhile, would wait out; and by
selection of the four ranks they need rather than a sort (a full window's four rings
cost the diagnostics timer about 10 ms of CPU a snapshot sorted).
"""
from __future__ import annotations

import array
import threading
from dataclasses import dataclass
from typing import Optional

import numpy as np
from numba import njit

__all__ = ["WINDOW", "Percentiles", "LoopSnapshot", "LoopStats", "percentiles", "load_compiled"]

WINDOW = 1 << 16


@dataclass(frozen=True)
class Percentiles:
    """p50, p99 and max of a sample, in the sample's unit; ``n`` samples."""

    p50: float = float("nan")
    p99: float = float("nan")
    max: float = float("nan")
    n: int = 0


@njit(cache=True, nogil=True)
def _select(a, lo, hi, k):
    """Reorder ``a[lo:hi + 1]`` so that ``a[k]`` holds the value of rank ``k`` in it, the smaller
    ones before it and the larger ones after (quickselect, median-of-three pivot)."""
    while hi > lo:
        mid = (lo + hi) >> 1
        x, y, z = a[lo], a[mid], a[hi]
        if x > y:
            x, y = y, x
        if y > z:
            y = z
        if x > y:
            y = x
        pivot = y
        i, j = lo, hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:  # between the two parts: equal to the pivot, in place
            return


@njit(cache=True, nogil=True)
def _lerp(a, b, t):
    d = b - a
    return b - d * (1.0 - t) if t >= 0.5 else a + d * t  # numpy's _lerp


@njit(cache=True, nogil=True)
def _summary(values):
    """(p50, p99, max) of a non-empty int64 array, which is left as it is: numpy's default
    ("linear") percentiles, from the values of four ranks found by selection (a third of a sort's
    work on a full window)."""
    a = values.copy()
    n = a.size
    v50, v99 = 0.5 * (n - 1), 0.99 * (n - 1)
    i50, i99 = int(np.floor(v50)), int(np.floor(v99))
    _select(a, 0, n - 1, i50)
    lo50 = a[i50]
    hi50 = a[i50 + 1:].min() if i50 + 1 < n else lo50  # rank i50 + 1: the least of those above
    if i99 > i50:
        _select(a, i50 + 1, n - 1, i99)
        lo99 = a[i99]
        hi99 = a[i99 + 1:].min() if i99 + 1 < n else lo99
    else:
        lo99, hi99 = lo50, hi50
    top = a[max(i99, i50):].max()
    return (_lerp(float(lo50), float(hi50), v50 - i50), _lerp(float(lo99), float(hi99), v99 - i99),
            float(top))


def percentiles(values) -> Percentiles:
    """p50/p99/max of ``values`` (integers; empty -> NaNs), as ``np.percentile`` gives them."""
    a = np.asarray(values, dtype=np.int64)
    if a.size == 0:
        return Percentiles()
    p50, p99, top = _summary(a)
    return Percentiles(p50, p99, top, int(a.size))


def load_compiled() -> None:
    """Load (or compile) the percentile kernel now, not in the first snapshot."""
    percentiles([1, 2])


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


def _ring(size: int) -> tuple[array.array, np.ndarray]:
    """A ring of int64: the array the loop stores into (cheaper per store than numpy's
    scalar assignment) and a numpy view of it for the snapshot."""
    a = array.array("q", bytes(8 * size))
    return a, np.frombuffer(a, dtype=np.int64)


class LoopStats:
    """Per-tick lateness, wake-to-wake period and thread CPU time.

    One thread records (the loop thread; lockstep: whoever holds the node's lock);
    :meth:`snapshot` may run on another thread at any time, and sees every tick
    recorded before it (a tick being recorded meanwhile may be in or out).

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
        self._half = self.period_ns // 2
        self._size = int(window)
        self._lock = threading.Lock()  # start() against snapshot(): one anchor, one previous sample
        self._lat, self._lat_v = _ring(window)
        self._per, self._per_v = _ring(window)
        self._cpu, self._cpu_v = _ring(window)
        self._phys, self._phys_v = _ring(window)
        self._n_lat = self._n_per = self._n_cpu = self._n_phys = 0
        self.ticks = 0
        self.missed = 0
        self.late = 0
        self._last_wake = None
        self._anchor = (None, 0)  # (wall, sim) the real-time factor counts from
        self._now = (None, 0)  # (wall, sim) of the newest tick
        self._prev_snapshot = None  # (wall, sim) at the previous snapshot

    def start(self, wall_ns: int, sim_ns: int) -> None:
        """Anchor the real-time factor at ``(wall_ns, sim_ns)`` (start and after reset)."""
        with self._lock:
            self._anchor = self._now = self._prev_snapshot = (wall_ns, sim_ns)
            self._last_wake = None

    def record(self, wake_ns: int, lateness_ns: int, missed: int, cpu_ns: int, sim_ns: int,
               physics_ns: Optional[int] = 0) -> None:
        """One tick: wake time, lateness, deadlines skipped, loop CPU time (of which physics, when
        measured: ``None`` leaves it out), sim time."""
        n = self._n_lat
        self._lat[n % self._size] = lateness_ns
        self._n_lat = n + 1
        self.record_untimed(cpu_ns, sim_ns, wake_ns, physics_ns)
        if missed:
            self.missed += missed
        if lateness_ns > self._half:
            self.late += 1

    def record_untimed(self, cpu_ns: int, sim_ns: int, wall_ns: int, physics_ns: Optional[int] = 0) -> None:
        """One tick without a deadline (lockstep), and the rest of :meth:`record`'s: CPU time, the period
        since the last tick and simulated time."""
        size = self._size
        n = self._n_cpu
        self._cpu[n % size] = cpu_ns
        self._n_cpu = n + 1
        if physics_ns is not None:
            n = self._n_phys
            self._phys[n % size] = physics_ns
            self._n_phys = n + 1
        last = self._last_wake
        if last is not None:
            n = self._n_per
            self._per[n % size] = wall_ns - last
            self._n_per = n + 1
        self._last_wake = wall_ns
        self.ticks += 1
        self._now = (wall_ns, sim_ns)

    def _values(self, view: np.ndarray, n: int) -> Percentiles:
        return _scaled(percentiles(view[:min(n, self._size)]))

    def snapshot(self) -> LoopSnapshot:
        with self._lock:
            (wall0, sim0), (wall, sim) = self._anchor, self._now
            wall0 = wall0 or 0
            wall = wall or wall0
            pw, ps = self._prev_snapshot or (wall0, sim0)
            self._prev_snapshot = (wall, sim)
        ticks, missed, late = self.ticks, self.missed, self.late
        lat = self._values(self._lat_v, self._n_lat)
        per = self._values(self._per_v, self._n_per)
        cpu = self._values(self._cpu_v, self._n_cpu)
        phys = self._values(self._phys_v, self._n_phys)
        rtf = (sim - sim0) / (wall - wall0) if wall > wall0 else float("nan")
        wrtf = (sim - ps) / (wall - pw) if wall > pw else float("nan")
        return LoopSnapshot(
            ticks=ticks, missed=missed, late=late, lateness=lat, period=per, cpu=cpu,
            cpu_physics=phys, sim_time=sim * 1e-9, wall_time=(wall - wall0) * 1e-9,
            real_time_factor=rtf, window_real_time_factor=wrtf,
        )


def _scaled(p: Percentiles) -> Percentiles:
    return Percentiles(p.p50 * 1e-9, p.p99 * 1e-9, p.max * 1e-9, p.n)
