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

Phase durations: the ticks cannot tell how long a phase shorter than a tick lasted (nor
the one before it), so for a lockstep run the commands are fed through ``synchro_sim``
again (:meth:`RunTrace.resimulate`, as ``synchro-bag analyze`` does with the bag): when
the re-simulated positions equal the published ones (within 1e-9), the phase spans are
the re-simulation's exact ones (``phase_source`` ``resimulation``), and ``summary.csv``
has every ``dur_<phase>`` that ``analyze`` has. Outcome and durations come from
:func:`synchro_sim.outcome.run_outcome` in both.
"""
from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import synchro_sim
from synchro_sim.outcome import run_outcome
from synchro_sim.profiles import SequenceProfile

from synchro_msgs_py.phases import ALL_PHASES, CLASH, ENGAGED, PHASES, RELEASE, TERMINAL
from synchro_msgs_py.side_channels import DIAG_RESETS, DIAG_T_ENGAGED, DIAG_T_SYNC

__all__ = ["RunTrace", "SUMMARY_COLUMNS", "write_campaign_results", "campaign_info", "in_campaign_order",
           "to_json", "warm_up_replay"]


#: Column order of the campaign CSV (phase durations follow as ``dur_<phase>``).
SUMMARY_COLUMNS = (
    "run", "entry", "repetition", "profile", "status", "end_reason", "feasible", "clash",
    "t_sync", "t_sync_source", "t_engaged", "t_end", "peak_force", "peak_force_applied",
    "ticks", "commands", "wall_time", "sim_per_wall", "mode", "parameters", "sweep", "bag",
    "recorded_messages", "recorder_dropped", "recorder_errors", "recorder_blocked",
    "error", "controller", "controller_stop", "controller_exit",
)


#: Largest |q| difference at which a re-simulation counts as the recorded run (as synchro-bag's).
RESIM_TOLERANCE = 1e-9


def warm_up_replay(period_ns: int) -> None:
    """Load the compiled kernels :meth:`RunTrace.resimulate` uses (about 1 s of CPU the first
    time in a process), e.g. while a simulation node starts, not in a campaign's first run."""
    synchro_sim.simulate(synchro_sim.Params(), SequenceProfile([0.0, 0.0]), control_rate_hz=1e9 / period_ns,
                         t_end=2 * period_ns * 1e-9)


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
    positions: list = field(default_factory=list)     # q of tick k (joint_states), for resimulate()
    exact_spans: list | None = None  # the re-simulation's phase spans once it reproduced the run

    def on_phase_label(self, label: str) -> None:
        """A label from the ``phase`` topic (latched: the first may repeat the current one)."""
        if not self.phase_seq or self.phase_seq[-1] != label:
            self.phase_seq.append(label)

    def on_tick(self, t_ns: int, phase: str, phase_start: float, applied: float,
                synchronized: bool, position=None) -> None:
        """State of one tick (from joint_states' stamp and position, and the internal vector)."""
        self.ticks += 1
        if position is not None:
            self.positions.append(tuple(position))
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

    def resimulate(self, params: Mapping[str, float], dt_max: float) -> bool:
        """Lockstep: feed the commands through ``synchro_sim``; keep its exact phase spans if it
        reproduces every published position (see the module text). True when it did."""
        n = len(self.positions)
        if not self.commands or n != self.ticks:
            return False
        try:
            sim = synchro_sim.simulate(synchro_sim.Params.from_dict(dict(params)),
                                       SequenceProfile(self.commands),
                                       control_rate_hz=1e9 / self.period_ns, dt_max=dt_max,
                                       t_end=len(self.commands) * self.period_ns * 1e-9)
        except ValueError:
            return False
        m = min(n, len(sim.t))
        if abs(n - len(sim.t)) > 1 or not m:
            return False
        dq = np.abs(np.asarray(self.positions[:m], float) - np.asarray(sim.q[:m], float))
        if not (dq <= RESIM_TOLERANCE).all():
            return False
        self.exact_spans = list(sim.phases)
        return True

    def spans(self) -> list[tuple[str, float | None, float | None]]:
        """``(phase, start, end)`` in order of appearance (None where unknown; terminal: no end)."""
        if self.exact_spans is not None:
            out = [(sp.name, sp.t_start, sp.t_end) for sp in self.exact_spans]
            if self.phase in TERMINAL:
                out.append((self.phase, self.phase_starts.get(self.phase), None))
            return out
        seq = [p for p in ALL_PHASES if p in self.phase_seq]
        seq.sort(key=lambda p: self.phase_seq.index(p))
        out = []
        for i, p in enumerate(seq):
            start = self.phase_starts.get(p)
            end = None
            if p in PHASES and start is not None:
                nxt = seq[i + 1] if i + 1 < len(seq) else None
                if nxt is None:
                    end = self.t_last_ns * 1e-9  # still in it when the run ended
                elif self.phase_starts.get(nxt) is not None:
                    end = self.phase_starts[nxt]
            out.append((p, start, end))
        return out

    def phase_table(self) -> list[dict[str, Any]]:
        """``[{phase, start, duration}]`` in order of appearance (None where unknown)."""
        return [{"phase": p, "start": start,
                 "duration": end - start if p in PHASES and start is not None and end is not None else None}
                for p, start, end in self.spans()]

    def summary(self, **extra: Any) -> dict[str, Any]:
        """The campaign row (plus ``phases``, the full phase table) merged with ``extra``."""
        t_sync, src = self.t_sync
        outcome = run_outcome(self.spans(), t_sync=t_sync, t_engaged=self.t_engaged,
                              clash=self.phase == CLASH)
        out = {
            "feasible": outcome.feasible,
            "clash": outcome.clash,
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
            "durations": outcome.durations,
            "phase_source": "resimulation" if self.exact_spans is not None else "ticks",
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

    Rewritten after every run, so an interrupted campaign still has the runs done. On an
    OS error (a full disk) the temp files are removed, the previous summaries stay, and
    the OSError names the file.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    phase_cols = [f"dur_{p}" for p in PHASES]
    cols = list(SUMMARY_COLUMNS) + phase_cols
    tmp_csv = out / ".summary.csv.tmp"
    tmp_json = out / ".summary.json.tmp"
    csv_path, json_path = out / "summary.csv", out / "summary.json"
    target = csv_path
    try:
        with open(tmp_csv, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(cols)
            for r in rows:
                durs = {f"dur_{p}": d for p, d in (r.get("durations") or {}).items()}
                w.writerow([_csv_value(r.get(c, durs.get(c))) for c in cols])
        target = json_path
        tmp_json.write_text(json.dumps({"campaign": dict(campaign), "runs": list(rows)}, indent=2,
                                       default=_json_default), encoding="utf-8")
        tmp_csv.replace(csv_path)
        tmp_json.replace(json_path)
    except OSError as exc:  # a full disk: no temp file left behind, the error names the file
        tmp_csv.unlink(missing_ok=True)
        tmp_json.unlink(missing_ok=True)
        raise OSError(exc.errno, exc.strerror, str(target)) from None
    return csv_path, json_path


def campaign_info(c, runs_done: int) -> dict[str, Any]:
    """The ``campaign`` record of ``summary.json`` for a :class:`~.campaign.Campaign`."""
    return {"name": c.name, "file": str(c.path or ""), "mode": c.mode,
            "publish_rate": c.publish_rate, "runs_total": len(c.runs),
            "runs_done": runs_done, "description": c.description}


def in_campaign_order(c, rows: Sequence[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
    """``rows`` sorted as the campaign lists its runs (parallel runs finish in any order)."""
    index = {r.name: i for i, r in enumerate(c.runs)}
    return sorted(rows, key=lambda r: index.get(r["run"], len(index)))


def to_json(obj: Any) -> str:
    """One line of JSON for a summary row (NaN and infinities as Python's json writes them)."""
    return json.dumps(obj, default=_json_default)


def _json_default(o: Any):
    if isinstance(o, Path):
        return str(o)
    if hasattr(o, "tolist"):
        return o.tolist()
    if isinstance(o, (set, tuple)):
        return list(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")
