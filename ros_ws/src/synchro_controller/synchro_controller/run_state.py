"""State of one campaign run while it is carried out, and why it ended."""
from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field
from typing import Callable

from .campaign import RunSpec
from .summary import RunTrace


class EndReason(enum.StrEnum):
    """Why a run ended (``end_reason`` in the summaries and the bag's status record)."""

    ENGAGED = "engaged"            # the simulation reached full engagement
    CLASH = "clash"                # the blocker could not hold (infeasible)
    SYNCHRONIZED = "synchronized"  # asked to stop at synchronization
    TIMEOUT = "timeout"            # the campaign's simulated-time limit
    FAILED = "failed"              # the run could not go on (see the error)


@dataclass
class RunState:
    """One run in progress. ``reset_wall_ns`` is refined from the reset's answer."""

    spec: RunSpec
    trace: RunTrace
    profile: Callable
    n_max: int                               # tick of the timeout
    done: bool = False
    started: bool = False                    # this run's tick 0 has arrived
    end_reason: EndReason | None = None
    error: str = ""
    t0_wall: float | None = None             # monotonic time of tick 0
    last_tick_wall: float = field(default_factory=time.monotonic)
    reset_wall_ns: int = field(default_factory=time.time_ns)
    #: an outside controller's commands as received: (DDS source timestamp ns, force N)
    received_commands: list[tuple[int, float]] = field(default_factory=list)
    #: lockstep, outside controller: the force the node applied up to each of the first ticks
    applied: list[float] = field(default_factory=list)

    def commands_since_reset(self) -> list[float]:
        """The outside controller's commands sent since this run's reset, in order."""
        return [f for ts, f in self.received_commands if ts >= self.reset_wall_ns]

    def end(self, reason: EndReason, error: str = "") -> None:
        self.done, self.end_reason = True, reason
        if error:
            self.error = error
