"""Absolute-deadline pacing for the real-time loop thread.

Deadlines are ``t0 + k * period`` on ``CLOCK_MONOTONIC``, computed from the
tick index and never from the previous wake-up, so lateness never accumulates
into drift. When the thread wakes up after one or more further deadlines have
already passed, those deadlines are skipped and counted as *missed*, and the
tick index returned is the newest one that is due: the caller advances the
physics to that tick's time, so late ticks are caught up in simulated time,
never dropped from it.

:func:`set_timer_slack` tightens the calling thread's timer slack (Linux): by
default the kernel may end a timed sleep up to 50 us late to group wake-ups.
"""
from __future__ import annotations

import ctypes
import sys
import threading
import time
from typing import Callable, NamedTuple, Optional

__all__ = ["Tick", "DeadlinePacer", "set_timer_slack", "name_native_thread", "TIMER_SLACK_NS"]

#: The paced loop thread's timer slack, ns (the kernel's default for a thread is 50 000).
TIMER_SLACK_NS = 1_000
_PR_SET_TIMERSLACK = 29  # linux/prctl.h
_PR_SET_NAME = 15


def set_timer_slack(ns: int = TIMER_SLACK_NS) -> bool:
    """Set the calling thread's timer slack to ``ns`` (Linux ``prctl(PR_SET_TIMERSLACK)``; no
    privilege needed). False where that is not available (the default slack stays)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_TIMERSLACK, int(ns), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def name_native_thread(name: str) -> bool:
    """Give the calling thread ``name`` (its first 15 bytes) as the kernel's thread name (Linux
    ``prctl(PR_SET_NAME)``), so ``/proc/<pid>/task/<tid>/comm`` and ``top -H`` tell the node's
    threads apart (Python leaves them all named after the process). False where not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        return ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_NAME, ctypes.c_char_p(name.encode()[:15]),
                                                       0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


class Tick(NamedTuple):
    """One wake-up of the paced loop (a named tuple: made every tick, it must be cheap).

    Attributes
    ----------
    index : int
        Newest due tick index (``deadline(index) <= wake_ns``).
    deadline_ns : int
        Deadline that was waited for (the one right after the previous tick).
    wake_ns : int
        Monotonic time of the wake-up.
    lateness_ns : int
        ``wake_ns - deadline_ns`` (>= 0).
    missed : int
        Deadlines skipped since the previous tick (0 when on time).
    """

    index: int
    deadline_ns: int
    wake_ns: int
    lateness_ns: int
    missed: int


#: ``_tuple_new(Tick, fields)``: a Tick without the NamedTuple's Python-level ``__new__`` (one call
#: less a tick, made right after the sleep).
_tuple_new = tuple.__new__


class DeadlinePacer:
    """Sleep to absolute deadlines with catch-up.

    Parameters
    ----------
    period_ns : int
        Wall-clock period in ns.
    spin_ns : int
        Sleep until this long before the deadline, then busy-wait. 0 (the
        default) sleeps all the way: busy-waiting burns CPU on a shared
        machine for little gain where wake-up latency dominates.
    max_sleep_s : float
        Longest single sleep, so that :meth:`wait` notices a stop request
        within this time even at low rates.
    clock, sleep : callables
        Injectable for tests (``time.monotonic_ns`` and ``time.sleep``).
    """

    def __init__(
        self,
        period_ns: int,
        *,
        spin_ns: int = 0,
        max_sleep_s: float = 0.05,
        clock: Callable[[], int] = time.monotonic_ns,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if int(period_ns) <= 0:
            raise ValueError(f"period_ns must be > 0, got {period_ns}")
        self.period_ns = int(period_ns)
        self.spin_ns = max(0, int(spin_ns))
        self.max_sleep_s = float(max_sleep_s)
        self._clock = clock
        self._sleep = sleep
        self.t0_ns = 0
        self.index = 0
        self.start()

    def start(self, t0_ns: Optional[int] = None) -> int:
        """(Re)anchor tick 0 at ``t0_ns`` (default: now); returns ``t0_ns``."""
        self.t0_ns = self._clock() if t0_ns is None else int(t0_ns)
        self.index = 0
        return self.t0_ns

    def deadline(self, index: int) -> int:
        """Monotonic time in ns of tick ``index``."""
        return self.t0_ns + index * self.period_ns

    def wait(self, stop: Optional[threading.Event] = None) -> Optional[Tick]:
        """Block until the next deadline; return the newest due tick.

        Returns ``None`` when ``stop`` is set while waiting.
        """
        target = self.deadline(self.index + 1)
        clock = self._clock
        while True:
            if stop is not None and stop.is_set():
                return None
            now = clock()
            remaining = target - self.spin_ns - now
            if remaining <= 0:
                break
            self._sleep(min(remaining * 1e-9, self.max_sleep_s))
        now = clock()
        while now < target:  # spin phase (only when spin_ns > 0)
            now = clock()
        newest = (now - self.t0_ns) // self.period_ns
        missed = newest - self.index - 1
        self.index = newest
        return _tuple_new(Tick, (newest, target, now, now - target, missed))
