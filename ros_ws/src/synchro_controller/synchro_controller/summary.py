"""Per-run summaries from what the simulation published, and the campaign CSV/JSON.

Pure Python (no ROS). The controller feeds a :class:`RunTrace` one tick at a time
(the ``internal`` vector carries the phase, its start time, the applied force and the
synchronized/engaged flags of every tick) plus the labels seen on the ``phase`` topic;
:meth:`RunTrace.summary` turns that into the campaign row.

Times are exact where the wire carries them: ``internal.phase_start`` is the
event-located start of the phase current at a tick, so ``t_sync`` (start of blocker
release, 3a) and ``t_engaged`` equal synchro_sim's values whenever that phase is
current at some tick end. A phase that starts and ends between two ticks (e.g. the
short mixed-friction phase 1e) is listed with ``null`` start and duration;
``t_sync_source`` says where ``t_sync`` came from (``phase_start``, ``diagnostics``
when 3a was never current at a tick end, or ``tick`` as the last resort: the first tick
that was synchronized). Diagnostics count only when their ``resets`` value is this run's
(:attr:`RunTrace.resets`, from the reset's answer): a status published before the reset
carries the previous run's ``t_sync``. Without a known reset count none is used.
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from synchro_msgs_py.phases import ALL_PHASES, CLASH, ENGAGED, PHASES, RELEASE
from synchro_msgs_py.side_channels import DIAG_RESETS, DIAG_T_ENGAGED, DIAG_T_SYNC

__all__ = ["RunTrace", "SUMMARY_COLUMNS", "write_campaign_results"]


#: Column order of the campaign CSV (phase durations follow as ``dur_<phase>``).
SUMMARY_COLUMNS = (
    "run", "entry", "repetition", "profile", "status", "end_reason", "feasible", "clash",
    "t_sync", "t_sync_source", "t_engaged", "t_end", "peak_force", "peak_force_applied",
    "ticks", "commands", "wall_time", "sim_per_wall", "mode", "parameters", "sweep", "bag",
    "recorded_messages", "recorder_dropped", "recorder_errors", "recorder_blocked",
)


@dataclass
class RunTrace:
    """What one run published, tick by tick (see the module docstring)."""

    period_ns: int
    ticks: int = 0
    commands: list = field(default_factory=list)      # command of tick k (N)
    t_last_ns: int = 0
    phase: str = ""
    phase_starts: dict = field(default_factory=dict)  # label -> exact start (s)
    phase_seq: list = field(default_factory=list)     # labels in order of appearance
    first_sync_tick_t: float | None = None
    peak_applied: float = 0.0
    diag_t_sync: float | None = None
    diag_t_engaged: float | None = None
    resets: int | None = None    # the node's reset count for this run (None: unknown)

    def on_phase_label(self, label: str) -> None:
        """A label from the ``phase`` topic (latched: the first may repeat the current one)."""
        if not self.phase_seq or self.phase_seq[-1] != label:
            self.phase_seq.append(label)

    def on_tick(self, t_ns: int, phase: str, phase_start: float, applied: float,
                synchronized: bool) -> None:
        """State of one tick (from joint_states' stamp and the internal vector)."""
        self.ticks += 1
        self.t_last_ns = t_ns
        self.phase = phase
        if phase not in self.phase_starts:
            self.phase_starts[phase] = float(phase_start)
        self.on_phase_label(phase)
        if synchronized and self.first_sync_tick_t is None:
            self.first_sync_tick_t = t_ns * 1e-9
        if math.isfinite(applied):
            self.peak_applied = max(self.peak_applied, applied)

    def on_command(self, force: float) -> None:
        self.commands.append(float(force))

    def on_diagnostics(self, values: Mapping[str, str]) -> None:
        """Key/values of the node's status; ignored unless ``resets`` is this run's."""
        if self.resets is None or values.get(DIAG_RESETS) != str(self.resets):
            return
        for key, attr in ((DIAG_T_SYNC, "diag_t_sync"), (DIAG_T_ENGAGED, "diag_t_engaged")):
            v = values.get(key)
            if v:
                try:
                    setattr(self, attr, float(v))
                except ValueError:
                    pass

    # ------------------------------------------------------------------ results
    @property
    def t_sync(self) -> tuple[float | None, str]:
        if RELEASE in self.phase_starts:
            return self.phase_starts[RELEASE], "phase_start"
        if self.diag_t_sync is not None:
            return self.diag_t_sync, "diagnostics"
        if self.first_sync_tick_t is not None:
            return self.first_sync_tick_t, "tick"
        return None, ""

    @property
    def t_engaged(self) -> float | None:
        if ENGAGED in self.phase_starts:
            return self.phase_starts[ENGAGED]
        return self.diag_t_engaged

    def phase_table(self) -> list[dict[str, Any]]:
        """``[{phase, start, duration}]`` in order of appearance (None where unknown)."""
        seq = [p for p in ALL_PHASES if p in self.phase_seq]
        seq.sort(key=lambda p: self.phase_seq.index(p))
        rows = []
        for i, p in enumerate(seq):
            start = self.phase_starts.get(p)
            dur = None
            if p in PHASES:
                nxt = seq[i + 1] if i + 1 < len(seq) else None
                if start is not None and nxt is not None and self.phase_starts.get(nxt) is not None:
                    dur = self.phase_starts[nxt] - start
                elif start is not None and nxt is None:
                    dur = self.t_last_ns * 1e-9 - start  # still in it when the run ended
            rows.append({"phase": p, "start": start, "duration": dur})
        return rows

    def summary(self, **extra: Any) -> dict[str, Any]:
        """The campaign row (plus ``phases``, the full phase table) merged with ``extra``."""
        t_sync, src = self.t_sync
        clash = self.phase == CLASH
        out = {
            "feasible": self.phase == ENGAGED,
            "clash": clash,
            "t_sync": t_sync,
            "t_sync_source": src,
            "t_engaged": self.t_engaged,
            "t_end": self.t_last_ns * 1e-9,
            "peak_force": max(self.commands) if self.commands else 0.0,
            "peak_force_applied": self.peak_applied,
            "ticks": self.ticks,
            "commands": len(self.commands),
            "final_phase": self.phase,
            "phases": self.phase_table(),
        }
        out.update(extra)
        return out


def _csv_value(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (dict, list, tuple)):
        return json.dumps(v, sort_keys=True)
    return v


def write_campaign_results(out_dir: str | Path, campaign: Mapping[str, Any],
                           rows: Sequence[Mapping[str, Any]]) -> tuple[Path, Path]:
    """Write ``summary.csv`` and ``summary.json`` into ``out_dir`` (the campaign's bag dir).

    Rewritten after every run, so an interrupted campaign still has the runs done.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    phase_cols = [f"dur_{p}" for p in PHASES]
    cols = list(SUMMARY_COLUMNS) + phase_cols
    tmp_csv = out / ".summary.csv.tmp"
    with open(tmp_csv, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            durs = {f"dur_{p['phase']}": p["duration"] for p in r.get("phases", ())}
            w.writerow([_csv_value(r.get(c, durs.get(c))) for c in cols])
    tmp_json = out / ".summary.json.tmp"
    tmp_json.write_text(json.dumps({"campaign": dict(campaign), "runs": list(rows)}, indent=2,
                                   default=_json_default), encoding="utf-8")
    csv_path, json_path = out / "summary.csv", out / "summary.json"
    tmp_csv.replace(csv_path)
    tmp_json.replace(json_path)
    return csv_path, json_path


def _json_default(o: Any):
    if isinstance(o, Path):
        return str(o)
    if hasattr(o, "tolist"):
        return o.tolist()
    if isinstance(o, (set, tuple)):
        return list(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")
