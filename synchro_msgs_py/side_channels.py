"""What the node and its clients agree on beyond the topics: reset reply, diagnostics, parent pid.

* **Reset reply.** ``std_srvs/Trigger`` on ``reset`` answers ``success=True`` with
  :func:`reset_reply_text` (``"reset to the initial conditions (reset #N, wall_time_ns T)"``):
  the node's reset count (the ``resets`` diagnostics key) and its wall clock, in ns,
  taken before the reset published anything. :func:`parse_reset_reply` reads it back
  as a :class:`ResetReply`.
* **Diagnostics.** The node's one ``DiagnosticStatus`` on ``/diagnostics`` is named
  :data:`DIAGNOSTIC_NAME`; its keys are :data:`DIAGNOSTIC_KEYS` (values are text, the
  unit in the key name or in ``docs/interface.md``). :func:`node_status_values` picks
  the node's values out of a ``DiagnosticArray``.
* **Parent pid.** A node started with :data:`PARENT_PID_ENV` set exits by itself when
  its parent process is no longer that pid (the campaign runner sets it).
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

#: Environment variable: the node exits when its parent is no longer this pid.
PARENT_PID_ENV = "SYNCHRO_PARENT_PID"

#: ``DiagnosticStatus.name`` of the simulation node's status.
DIAGNOSTIC_NAME = "synchro_sim_node: simulation"

#: Keys of the node's diagnostics status, in the order the node sends them.
DIAGNOSTIC_KEYS: tuple[str, ...] = (
    "mode", "state", "publish_rate", "control_rate", "ticks_per_command", "run",
    "real_time_factor_setting", "real_time_factor",
    "real_time_factor_window", "sim_time", "wall_time", "tick", "ticks", "missed_ticks",
    "late_ticks", "tick_lateness_p50", "tick_lateness_p99", "tick_lateness_max",
    "loop_period_p50", "loop_period_p99", "loop_period_max", "cpu_per_tick_p50",
    "cpu_per_tick_p99", "cpu_per_tick_max", "cpu_physics_per_tick_p50",
    "cpu_physics_per_tick_p99", "stats_window_ticks", "commands_received",
    "commands_accepted", "commands_refused", "commands_clamped_negative",
    "commands_clamped_high", "commands_ignored_before_start", "commands_extra_in_lockstep",
    "commands_lost", "commands_lost_uncounted_gaps", "command_publishers", "state_publishers",
    "foreign_type_publishers", "watchdog", "watchdog_trips", "command_timeout",
    "last_command_age", "shift_force_max", "shift_force_applied", "phase", "t_sync",
    "t_engaged", "resets", "reset_failures", "last_reset_error",
)
#: Keys a client reads to tie a status to a run and take its outcome.
DIAG_RESETS = "resets"
DIAG_T_SYNC = "t_sync"
DIAG_T_ENGAGED = "t_engaged"


def node_status_values(array_msg: Any, name: str = DIAGNOSTIC_NAME) -> dict[str, str] | None:
    """``{key: value}`` of the status ``name`` in a ``DiagnosticArray``; None when absent."""
    for st in array_msg.status:
        if st.name == name:
            return {kv.key: kv.value for kv in st.values}
    return None


_RESET_RE = re.compile(r"\(reset #(\d+), wall_time_ns (\d+)\)$")


@dataclass(frozen=True)
class ResetReply:
    """The reset service's answer to a reset that was done."""

    #: The node's reset count after this reset (1 for the first).
    count: int
    #: The node's wall clock (``time.time_ns()``) before the reset published anything.
    wall_time_ns: int


def reset_reply_text(count: int, wall_time_ns: int) -> str:
    """The ``message`` of a successful reset (the node's side)."""
    return f"reset to the initial conditions (reset #{int(count)}, wall_time_ns {int(wall_time_ns)})"


def parse_reset_reply(text: str) -> ResetReply | None:
    """:class:`ResetReply` of a reset ``message``; None for text that is not one (a refusal)."""
    m = _RESET_RE.search(text or "")
    if m is None:
        return None
    return ResetReply(int(m.group(1)), int(m.group(2)))


__all__ = ["PARENT_PID_ENV", "DIAGNOSTIC_NAME", "DIAGNOSTIC_KEYS", "DIAG_RESETS", "DIAG_T_SYNC",
           "DIAG_T_ENGAGED", "ResetReply", "node_status_values", "parse_reset_reply",
           "reset_reply_text"]
