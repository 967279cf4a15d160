"""The middleware's own threads in this process, out of the paced loop's way.

Fast DDS wakes its event thread (``dds.ev.<n>``) on publishes of its reliable
writers: measured on the node, about two wake-ups per message, six per tick of its
three messages. Under the normal policy each such wake-up may preempt the
publishing thread on its core (the loop thread counted some 6000 involuntary
context switches a second), and the loop thread pays them and the caches they cost
inside its tick. Under ``SCHED_BATCH`` a woken thread does not preempt a running
one: the event thread runs when the loop thread sleeps or on the other core, its
work unchanged, a fraction of a millisecond later (timers of the reliability
protocol, whose periods are far longer). Lowering a thread's policy this way needs
no privilege (Linux); :func:`restore_middleware_threads` undoes it before the
middleware shuts down.
"""
from __future__ import annotations

import os
import sys

__all__ = ["EVENT_THREAD_PREFIXES", "batch_middleware_threads", "restore_middleware_threads",
           "set_threads_policy"]

#: Names (``/proc/<pid>/task/<tid>/comm``) of the threads moved to SCHED_BATCH.
EVENT_THREAD_PREFIXES = ("dds.ev",)


def batch_middleware_threads(prefixes: tuple[str, ...] = EVENT_THREAD_PREFIXES) -> list[str]:
    """Put this process's threads whose names start with one of ``prefixes`` under
    ``SCHED_BATCH``; the names of those it moved (empty where that is not available)."""
    if not hasattr(os, "SCHED_BATCH"):
        return []
    return set_threads_policy(os.SCHED_BATCH, prefixes)


def restore_middleware_threads(prefixes: tuple[str, ...] = EVENT_THREAD_PREFIXES) -> list[str]:
    """Back to ``SCHED_OTHER`` before the middleware shuts down (a precaution: its teardown
    waits on the event thread, which under SCHED_BATCH would not preempt a busy core)."""
    return set_threads_policy(os.SCHED_OTHER, prefixes)


def set_threads_policy(policy: int, prefixes: tuple[str, ...]) -> list[str]:
    """Set the scheduling ``policy`` (priority 0: ``SCHED_OTHER``, ``SCHED_BATCH``,
    ``SCHED_IDLE``) of this process's threads whose names start with one of ``prefixes``;
    the names of those set (empty where that is not available: not Linux)."""
    if not sys.platform.startswith("linux"):
        return []
    done = []
    try:
        tids = os.listdir("/proc/self/task")
    except OSError:
        return []
    for tid in tids:
        try:
            with open(f"/proc/self/task/{tid}/comm") as fh:
                name = fh.read().strip()
            if name.startswith(prefixes):
                os.sched_setscheduler(int(tid), policy, os.sched_param(0))
                done.append(name)
        except OSError:  # the thread ended meanwhile, or the policy is refused: leave it
            continue
    return done
