"""A campaign's runs carried out in parallel (``--jobs N``) or on a Dask cluster (``--scheduler``).

The runs go to an executor (:mod:`.executors`); each lane there runs them exactly as a
serial campaign does, with its own simulation node on its own ROS domain, so rows and
bags equal a serial campaign's (but for the wall-clock fields and the node's reset
count). Rows are written to ``summary.csv`` / ``summary.json`` in campaign order after
every finished run. A run whose lane or worker is lost is a failed row with the reason;
the campaign goes on.

SIGINT/SIGTERM: runs not started are cancelled; local runs in progress end as
``interrupted`` with finished bags (Dask tasks in progress finish on their workers, but
are not waited for); the summaries hold the runs done; exit code 128 + N.
"""
from __future__ import annotations

import concurrent.futures as cf
import signal
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from .campaign import Campaign, RunSpec
from .progress import CampaignProgress
from .summary import campaign_info, in_campaign_order, write_campaign_results

__all__ = ["ParallelCampaign", "lost_row"]

#: Seconds to wait for the runs in progress after an interrupt.
INTERRUPT_WAIT = 60.0


def lost_row(c: Campaign, spec: RunSpec, reason: str) -> dict[str, Any]:
    """The summary row of a run that was lost with its lane or worker."""
    return {"run": spec.name, "entry": spec.entry, "repetition": spec.repetition,
            "profile": spec.profile_text, "status": "failed", "end_reason": "failed", "error": reason,
            "mode": c.mode, "parameters": spec.parameters, "sweep": spec.sweep_values, "ticks": 0,
            "commands": 0, "controller": spec.controller.text if spec.controller else ""}


def _is_cancel(exc: BaseException) -> bool:
    return "Cancelled" in type(exc).__name__


class ParallelCampaign:
    """Drives ``todo`` through ``executor`` (see the module docstring)."""

    def __init__(self, campaign: Campaign, executor, *, output: str | Path, todo: Sequence[RunSpec],
                 prior_rows: Sequence[dict[str, Any]] = (), progress: bool = True,
                 log: Callable[[str], None] = print, stop=None):
        self.c = campaign
        self.executor = executor
        self.out_dir = Path(output) / campaign.name
        self.todo = list(todo)
        self.rows: list[dict[str, Any]] = list(prior_rows)
        self.progress = progress
        self.log = log
        self.stop = stop

    def run(self) -> int:
        self.log(f"campaign {self.c.name}: {len(self.todo)} run(s), mode {self.c.mode}, "
                 f"{self.c.publish_rate:g} Hz, {self.executor.slots} at once -> {self.out_dir}")
        prog = CampaignProgress(len(self.c.runs), self.c.name, self.progress, self.log, done=self.rows)
        pending = {self.executor.submit(s.name): s for s in self.todo}
        rc, deadline = 0, None
        try:
            while pending:
                done, _ = cf.wait(pending, timeout=0.5, return_when=cf.FIRST_COMPLETED)
                prog.set_running(self.executor.running())
                for f in done:
                    spec = pending.pop(f)
                    exc = None if f.cancelled() else f.exception()
                    if f.cancelled() or (exc is not None and _is_cancel(exc)):
                        continue
                    row = f.result() if exc is None else lost_row(self.c, spec, f"{type(exc).__name__}: {exc}")
                    row["bag"] = str(self.out_dir / spec.name)  # as the serial runner names it
                    self.rows = in_campaign_order(self.c, [*self.rows, row])
                    write_campaign_results(self.out_dir, campaign_info(self.c, len(self.rows)), self.rows)
                    prog.finished(row)
                    if row["status"] == "failed":
                        rc = 1
                if self.stop is not None and self.stop.is_set() and deadline is None:
                    deadline = time.monotonic() + INTERRUPT_WAIT
                    self.executor.interrupt()
                if deadline is not None and time.monotonic() > deadline:
                    break
        finally:
            prog.close()
            self.executor.close()
        if self.stop is not None and self.stop.is_set():
            self.log(f"campaign {self.c.name} interrupted ({self.stop.reason}) after "
                     f"{len(self.rows)} of {len(self.c.runs)} run(s)")
            return 128 + (self.stop.signum or signal.SIGINT)
        return rc
