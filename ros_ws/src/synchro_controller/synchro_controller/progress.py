"""Progress of a campaign: runs done, running and failed, as a bar and a line per run."""
from __future__ import annotations

import sys
from typing import Any, Callable, Mapping, Sequence

from tqdm import tqdm

__all__ = ["CampaignProgress", "progress_bar"]


def progress_bar(total: int, desc: str, unit: str, enabled: bool, position: int = 0, leave=True):
    """A tqdm bar on stderr (shown on a terminal only when ``enabled``)."""

    return tqdm(total=total, desc=desc, unit=unit, disable=None if enabled else True,
                position=position, leave=leave, dynamic_ncols=True, file=sys.stderr)


def _s(v, unit="s"):
    return "-" if v is None else f"{v:.4f} {unit}"


class CampaignProgress:
    """Counts runs done / running / failed; one log line per finished run.

    ``done`` are the rows of runs finished before (``--resume``): counted, not shown again.
    """

    def __init__(self, total: int, name: str, enabled: bool, log: Callable[[str], None],
                 done: Sequence[Mapping[str, Any]] = ()):
        self.total = total
        self.log = log
        self.running: set[str] = set()
        self.done = len(done)
        self.failed = sum(1 for r in done if r.get("status") != "complete")
        self.bar = progress_bar(total, name, "run", enabled, position=0)
        self.bar.update(self.done)
        self._postfix()

    def _postfix(self) -> None:
        self.bar.set_postfix_str(f"{len(self.running)} running, {self.failed} failed", refresh=True)

    def started(self, run: str) -> None:
        self.running.add(run)
        self._postfix()

    def set_running(self, runs) -> None:
        """The runs in progress now (parallel campaigns: as the executor reports them)."""
        runs = set(runs)
        if runs != self.running:
            self.running = runs
            self._postfix()

    def finished(self, row: Mapping[str, Any]) -> None:
        self.running.discard(row["run"])
        self.done += 1
        if row.get("status") != "complete":
            self.failed += 1
        self.bar.update(1)
        self._postfix()
        peak = row.get("peak_force")
        wall = row.get("wall_time")
        self.log(f"[{self.done}/{self.total}] {row['run']}: {row.get('status')}, {row.get('end_reason')}, "
                 f"t_sync {_s(row.get('t_sync'))}, t_engaged {_s(row.get('t_engaged'))}, peak "
                 f"{(peak or 0.0):.1f} N, {row.get('ticks', 0)} ticks in {(wall or 0.0):.2f} s; "
                 f"{self.done} done, {self.total - self.done} left ({len(self.running)} running, "
                 f"{self.failed} failed)" + (f" ({row['error']})" if row.get("error") else ""))

    def close(self) -> None:
        self.bar.close()
