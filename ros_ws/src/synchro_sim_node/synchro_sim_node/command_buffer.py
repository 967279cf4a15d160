"""Hand-over of shift-force commands from the thread that takes them to the loop.

Bad-input policy (the node documents the same):

* NaN or +/-inf: refused and counted; the last valid command stays in force.
* negative: clamped to 0 N and counted (the actuator only pushes).
* above ``max_force``: clamped to ``max_force`` and counted.
* a flood: every message is counted as received; the loop reads the latest
  value once per tick, so the rate of the loop does not depend on it. In
  lockstep the node answers each published state with the first command
  received after it and counts the others as extra (:meth:`count_extra`).
* watchdog: when no valid command arrived for ``timeout_ns`` (or none ever
  did), the force handed to the loop is the safe value, 0 N, until valid
  commands return. ``timeout_ns = 0`` disables the watchdog.
* a simulation reset forgets the held command (:meth:`forget`): the safe
  value applies until a new command arrives.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Callable, Optional

__all__ = ["SAFE_FORCE", "CommandCounters", "CommandBuffer"]

#: Force applied when the watchdog has tripped, in N.
SAFE_FORCE = 0.0


@dataclass(frozen=True)
class CommandCounters:
    """Snapshot of the command counters (all since start, reset keeps them)."""

    received: int = 0
    accepted: int = 0
    refused_nonfinite: int = 0
    clamped_negative: int = 0
    clamped_high: int = 0
    watchdog_trips: int = 0
    extra: int = 0   # lockstep: received after the tick's first command, ignored


class CommandBuffer:
    """Thread-safe latest-value buffer with validation and a watchdog.

    Parameters
    ----------
    max_force : float
        Upper clamp in N (> 0).
    timeout_ns : int
        Watchdog timeout in ns; 0 disables it.
    clock : callable
        Monotonic ns clock (injectable for tests).
    """

    def __init__(
        self,
        max_force: float,
        timeout_ns: int,
        *,
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self._lock = threading.Lock()
        self._clock = clock
        self.max_force = float(max_force)
        self.timeout_ns = int(timeout_ns)
        # (force N, monotonic ns) of the last accepted command, None before any: one tuple, so
        # the loop reads force and time of one command without a lock while another thread offers
        self._valid: Optional[tuple[float, int]] = None
        #: Newest command offered, as sent (NaN before any, and after :meth:`forget`); published
        #: in internal_named. A plain attribute: the loop reads it every tick.
        self.last_received = math.nan
        self._tripped = True  # no command yet: the safe value applies
        self._c = dict(received=0, accepted=0, refused_nonfinite=0, clamped_negative=0,
                       clamped_high=0, watchdog_trips=0, extra=0)

    def set_limits(self, max_force: Optional[float] = None, timeout_ns: Optional[int] = None) -> None:
        """Change the clamp or the watchdog timeout (takes effect at once)."""
        with self._lock:
            if max_force is not None:
                self.max_force = float(max_force)
            if timeout_ns is not None:
                self.timeout_ns = int(timeout_ns)

    def offer(self, value: float, now_ns: Optional[int] = None) -> Optional[float]:
        """Take one received command; return the force accepted, or ``None`` if refused."""
        v = float(value)
        now = self._clock() if now_ns is None else now_ns
        with self._lock:
            c = self._c
            c["received"] += 1
            self.last_received = v
            if not math.isfinite(v):
                c["refused_nonfinite"] += 1
                return None
            if v < 0.0:
                c["clamped_negative"] += 1
                v = 0.0
            elif v > self.max_force:
                c["clamped_high"] += 1
                v = self.max_force
            c["accepted"] += 1
            self._valid = (v, now)
            return v

    def count_extra(self, n: int) -> None:
        """``n`` commands were received and ignored (lockstep: not the first of their tick)."""
        if n:
            with self._lock:
                self._c["received"] += n
                self._c["extra"] += n

    def forget(self) -> None:
        """Drop the held command (simulation reset): the safe value until a new command.

        Counters are kept; this is not a watchdog trip.
        """
        with self._lock:
            self._valid = None
            self.last_received = math.nan
            self._tripped = True

    @property
    def last_valid(self) -> float:
        """Last accepted force in N (``SAFE_FORCE`` before any)."""
        valid = self._valid
        return SAFE_FORCE if valid is None else valid[0]

    def current(self, now_ns: Optional[int] = None) -> tuple[float, bool]:
        """Force for the loop to apply now and whether the watchdog has tripped.

        Only the loop thread should call this (it counts the trips); other
        threads use :meth:`peek`.
        """
        force = self.force_at(self._clock() if now_ns is None else now_ns)
        return force, self._tripped

    def force_at(self, now_ns: int) -> float:
        """:meth:`current`'s force alone (the loop's per-tick call: no tuple, no clock read)."""
        valid = self._valid
        timeout = self.timeout_ns
        tripped = valid is None or (timeout > 0 and now_ns - valid[1] > timeout)
        if tripped is not self._tripped:
            # only the trip count, which diagnostics copies, needs the lock
            with self._lock:
                if tripped and valid is not None:
                    self._c["watchdog_trips"] += 1
                self._tripped = tripped
        return SAFE_FORCE if tripped else valid[0]

    def peek(self, now_ns: Optional[int] = None) -> tuple[float, bool]:
        """Like :meth:`current` without updating the watchdog state (for reporting threads)."""
        now = self._clock() if now_ns is None else now_ns
        valid = self._valid
        tripped = valid is None or (self.timeout_ns > 0 and now - valid[1] > self.timeout_ns)
        return (SAFE_FORCE if tripped else valid[0]), tripped

    def age_ns(self, now_ns: Optional[int] = None) -> Optional[int]:
        """Time since the last valid command, ``None`` if there was none."""
        valid = self._valid
        if valid is None:
            return None
        return (self._clock() if now_ns is None else now_ns) - valid[1]

    def counters(self) -> CommandCounters:
        with self._lock:
            return CommandCounters(**self._c)
