"""Re-simulation of a recorded run: the regression check for model changes.

The recorded force stream is fed through ``synchro_sim`` offline and the
re-simulated states are compared with the recorded ones, tick by tick.

* lockstep bags: force k holds over tick k, so the stream goes through
  ``synchro_sim.simulate`` with ``profiles.SequenceProfile``; the model is
  deterministic, so the states must agree to 1e-9 (they agree bit for bit
  when nothing changed);
* realtime bags: ``synchro_sim.simulate_commands`` with each command at the
  time it took effect; the deviation is reported, with no tolerance by default.

A lockstep replay fails (``ok`` is false, the reasons in ``failures``) when
any state deviates by more than the tolerance -- a value that is NaN on one
side only counts as an infinite deviation -- and also when the bag holds more
than one state more or less than the re-simulation, when a state's stamp is
not on the tick grid ``k * period_ns``, or when t_sync or t_engaged of the bag
differ from the re-simulation's.

The force stream is the recorded commands; ticks where the internal vector's
``shift_force_applied`` disagrees with them (a clamped or refused command)
are counted in the result. Parameters come from the run manifest, or from
``params`` (``--params FILE``); a bag that records none -- a bag converted to
sqlite3 loses its manifest -- is refused, never re-simulated with the defaults.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import synchro_sim
from synchro_sim.yamlio import load_yaml

from synchro_msgs_py.joints import COORDINATE_NAMES

from .metrics import compute
from .resim import (LOCKSTEP_TOLERANCE, Comparison, ReplayError, Resimulation, applied_mismatch,
                    compare_states, require_parameters, resimulate)
from .run import Run, load_run

__all__ = ["ReplayResult", "replay", "load_params", "ReplayError", "Resimulation", "Comparison", "resimulate",
           "compare_states", "LOCKSTEP_TOLERANCE"]


@dataclass
class ReplayResult:
    bag: str
    run: str
    mode: str
    n_compared: int
    max_dq: list[float]            # per coordinate, max |q_bag - q_sim| (inf where one side is NaN)
    max_dqd: list[float]
    max_deviation: float           # max over all of them
    t_sync_bag: float | None
    t_sync_sim: float | None
    t_engaged_bag: float | None
    t_engaged_sim: float | None
    tolerance: float | None
    commands_clamped: int = 0
    failures: list[str] = field(default_factory=list)   # lockstep checks beyond the deviation
    notes: list[str] = field(default_factory=list)
    layout: str = "generic"        # the synchronizer layout of the re-simulation (the run's, or --params')

    @property
    def ok(self) -> bool:
        if self.tolerance is None:
            return True
        return self.max_deviation <= self.tolerance and not self.failures

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["ok"] = self.ok
        return d

    def text(self) -> str:
        verdict = "ok" if self.ok else "DEVIATES"
        tol = "report only" if self.tolerance is None else f"tolerance {self.tolerance:g}"
        lines = [f"{self.bag}: {self.mode}, layout {self.layout}, {self.n_compared} states compared, "
                 f"max deviation {self.max_deviation:.3g} ({tol}) -> {verdict}"]
        lines.append("  max |dq|:  " + "  ".join(f"{c}={v:.3g}" for c, v in zip(COORDINATE_NAMES, self.max_dq)))
        lines.append("  max |dqd|: " + "  ".join(f"{c}={v:.3g}" for c, v in zip(COORDINATE_NAMES, self.max_dqd)))

        def f(x):
            return "-" if x is None else f"{x:.6f}"

        lines.append(f"  t_sync bag {f(self.t_sync_bag)} sim {f(self.t_sync_sim)};  "
                     f"t_engaged bag {f(self.t_engaged_bag)} sim {f(self.t_engaged_sim)}  (s, simulation clock)")
        for n in self.failures:
            lines.append(f"  FAILED: {n}")
        for n in self.notes:
            lines.append(f"  note: {n}")
        return "\n".join(lines)


def load_params(path) -> synchro_sim.Params:
    """Model parameters for ``--params``: what ``synchro-sim run --params`` reads (``name: value``
    or a ROS params file), or the table ``synchro-sim params`` prints, its ``default`` values edited.

    Raises ValueError (naming the file) for a file that is none of these.
    """
    data = load_yaml(path, "parameter file")
    if isinstance(data, Mapping) and data and all(isinstance(v, Mapping) and "default" in v
                                                  for v in data.values()):
        try:
            return synchro_sim.Params.from_dict({k: v["default"] for k, v in data.items()})
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
    return synchro_sim.Params.from_yaml(path)


def _same_time(a: float | None, b: float | None, tol: float) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return abs(a - b) <= tol


def replay(bag, *, tolerance: float | None = None, dt_max: float | None = None,
           params=None) -> ReplayResult:
    """Re-simulate one bag and compare.

    Parameters
    ----------
    bag : path or Run
    tolerance : float, optional
        Allowed max deviation; default 1e-9 for lockstep bags, none (report
        only) for the others.
    dt_max : float, optional
        Integration substep; default the manifest's ``dt_max`` or synchro_sim's default.
    params : synchro_sim.Params, optional
        Model parameters to use instead of the recorded ones; required for a bag that
        records none (a converted bag without its manifest), which is refused otherwise.
    """
    run = bag if isinstance(bag, Run) else load_run(bag)
    if params is None:
        require_parameters(run)  # never a verdict on the defaults in silence
    rs = resimulate(run, dt_max=dt_max, params=params)
    sim = rs.sim
    differ = applied_mismatch(run)
    notes = list(rs.notes)
    if differ:
        notes.append(f"at {differ} ticks the internal shift_force_applied differs from the command "
                     f"(clamped, refused, or reported late by the node)")
    if run.commands_ignored:
        notes.append(f"{run.commands_ignored} commands answer no state (sent before the first state, or a second "
                     f"one within a tick) and were left out")
    if rs.lockstep and tolerance is None:
        tolerance = LOCKSTEP_TOLERANCE
    cmp = compare_states(run, rs)
    m = compute(run, resim=rs)

    def absolute(key):
        v = m.get(key)
        return None if v is None else v + run.t0

    t_sync_bag, t_eng_bag = absolute("t_sync"), absolute("t_engaged")
    failures = list(cmp.failures)
    if rs.lockstep:
        for name, a, b in (("t_sync", t_sync_bag, sim.t_sync), ("t_engaged", t_eng_bag, sim.t_engaged)):
            if not _same_time(a, b, tolerance):
                failures.append(f"{name} of the bag ({a}) differs from the re-simulation's ({b})")
    n = cmp.n
    max_dq = cmp.dq.max(axis=0).tolist() if n else [math.nan] * 5
    max_dqd = cmp.dqd.max(axis=0).tolist() if n else [math.nan] * 5
    return ReplayResult(
        bag=run.bag, run=run.name, mode=run.mode or "unknown", n_compared=int(n), max_dq=max_dq, max_dqd=max_dqd,
        max_deviation=cmp.max_deviation, t_sync_bag=t_sync_bag, t_sync_sim=sim.t_sync,
        t_engaged_bag=t_eng_bag, t_engaged_sim=sim.t_engaged, tolerance=tolerance,
        commands_clamped=differ, failures=failures, notes=notes, layout=sim.params.layout)
