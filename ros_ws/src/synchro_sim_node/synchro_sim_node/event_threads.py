"""Lockstep: the middleware's event thread must not preempt the thread that publishes a batch.

Fast DDS wakes its event thread (``dds.ev.<n>``, one per participant) for every sample a
reliable writer sends, to re-arm the writer's heartbeat timer. While the lockstep thread
publishes a command's ticks back to back, each of those wake-ups preempted it (measured at
control_rate 100 Hz: about 20 involuntary context switches of the lockstep thread per
command, its 10 publishes taking 150-200 us of wall time for 70 us of CPU). With the event
thread a few nice levels down it runs when a core is free instead (2-6 switches, the
publishes 50-80 us; the event thread's own CPU per command fell from about 40 to 15 us,
its wake-ups merged). It only re-arms timers (heartbeats, repairs, liveliness,
announcements): none of it is on a command's path, and on loopback nothing waits on it.

Only for batches: with one tick per command (one sample per command when the controller
reads joint_states only) there is nothing to preempt, and on the loaded 2-core machine the
median command round trip was worse with the threads moved down (101-210 us against 124-161
us, four runs each), so the node moves them down only when a command covers several ticks
(at control_rate 100 Hz: 226-274 us against 305-350 us).

Raising a thread's nice value needs no privilege; it lasts for the process (lowering it
again would). Linux only (threads found by name in ``/proc/self/task``); elsewhere, or
when the middleware names its threads otherwise, nothing changes.
"""
from __future__ import annotations

import os
from pathlib import Path

__all__ = ["EVENT_THREAD_PREFIX", "EVENT_THREAD_NICENESS", "lower_event_threads"]

#: Name prefix of Fast DDS's event threads.
EVENT_THREAD_PREFIX = "dds.ev."
#: Nice levels the event threads are moved down by.
EVENT_THREAD_NICENESS = 10


def lower_event_threads(niceness: int = EVENT_THREAD_NICENESS) -> int:
    """Move this process's middleware event threads ``niceness`` nice levels down; how many."""
    done = 0
    tasks = Path("/proc/self/task")
    if not hasattr(os, "setpriority") or not tasks.is_dir():
        return 0
    for task in tasks.iterdir():
        try:
            if not (task / "comm").read_text().startswith(EVENT_THREAD_PREFIX):
                continue
            tid = int(task.name)
            os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + niceness))
            done += 1
        except (OSError, ValueError):  # the thread ended meanwhile, or not allowed: leave it
            continue
    return done
