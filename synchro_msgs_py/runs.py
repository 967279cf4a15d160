"""Run boundaries: how every message tells which run of the simulation node it belongs to.

A *run* starts at node start and at every successful reset; its number is the node's
reset count (0 for the run from node start, then 1, 2, ... — the ``resets`` key of
``/diagnostics`` and the ``#N`` of the reset's answer). Simulation time restarts at 0
with every run, so a stamp that goes back is never the only sign of a new run.

Two markers carry the number (``docs/interface.md``, "Run boundaries"):

* ``header.frame_id`` of every ``joint_states`` message is ``run_NNNNNN`` (the run
  number, zero-padded to six digits, more digits past 999999): a reader splits a bag
  message by message, whatever order the topics were recorded in. ``internal`` and
  ``/clock`` messages carry no frame id; each belongs to the ``joint_states`` message
  with the same stamp published right after it (the node publishes internal, /clock,
  joint_states for each tick, one of each).
* the latched topic ``run`` (``std_msgs/UInt32``, transient_local, depth 1) carries the
  number, published when a run begins and before any state of that run: a late
  subscriber learns the current run, and a recorder holds one message per run.

Nothing here imports rclpy.
"""
from __future__ import annotations

import re

__all__ = ["RUN_FRAME_PREFIX", "run_frame_id", "run_of_frame_id"]

#: Prefix of the run marker in ``header.frame_id``.
RUN_FRAME_PREFIX = "run_"
_DIGITS = 6
_RE = re.compile(r"run_(\d{6,})\Z")


def run_frame_id(run: int) -> str:
    """``header.frame_id`` of run ``run`` (>= 0): ``run_000003``."""
    if isinstance(run, bool) or not isinstance(run, int) or run < 0:
        raise ValueError(f"run number must be an integer >= 0, got {run!r}")
    return f"{RUN_FRAME_PREFIX}{run:0{_DIGITS}d}"


def run_of_frame_id(frame_id: str):
    """The run number a ``header.frame_id`` carries, ``None`` if it carries none
    (a message from before run markers, or from another publisher)."""
    m = _RE.match(frame_id or "")
    return int(m.group(1)) if m else None
