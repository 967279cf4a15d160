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
are counted in the result. Parameters come from the run manifest (defaults
otherwise).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .reader import BagError
from .run import Run, load_run

LOCKSTEP_TOLERANCE = 1e-9


class ReplayError(Exception):
    """The run cannot be re-simulated (bad parameters in the manifest, no commands)."""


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
        lines = [f"{self.bag}: {self.mode}, {self.n_compared} states compared, "
                 f"max deviation {self.max_deviation:.3g} ({tol}) -> {verdict}"]
        from .contract import COORDINATE_NAMES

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


@dataclass
class Resimulation:
    """The recorded commands through ``synchro_sim``: what :func:`resimulate` returns."""

    sim: object                    # synchro_sim.SimResult
    lockstep: bool
    period_ns: int                 # tick period (lockstep), 0 otherwise
    dt_max: float
    notes: list[str] = field(default_factory=list)


def _params(run: Run):
    from synchro_sim import Params

    p = run.params
    try:
        return Params.from_dict({k: v for k, v in p.items()}) if p else Params()
    except ValueError as exc:
        raise ReplayError(f"{run.bag}: the manifest's parameters are not valid: {exc}") from None


def applied_mismatch(run: Run) -> int:
    """Commands that differ from the internal ``shift_force_applied`` of the state after them.

    The command answering state k is applied over [t_k, t_k+1), so state k+1
    reports it; in a lockstep run they are equal unless the node clamped or
    refused the command (or reports the applied force late).
    """
    applied = run.internal.get("shift_force_applied")
    if applied is None or len(applied) < 2 or not len(run.force_cmd):
        return 0
    nxt = run.cmd_state + 1
    ok = nxt < len(applied)
    return int(np.count_nonzero(applied[nxt[ok]] != run.force_cmd[ok]))


def lockstep_period_ns(run: Run) -> int:
    """Tick period of a lockstep run: the manifest's ``period_ns``, else its rate, else the stamps'."""
    import synchro_sim

    man = run.manifest
    try:
        if man.get("period_ns"):
            return int(man["period_ns"])
        rate = float(man.get("control_rate_hz") or man.get("publish_rate") or 0) or (
            1.0 / run.period if run.period > 0 else 1000.0)
        return synchro_sim.tick_period_ns(rate)
    except (TypeError, ValueError) as exc:
        raise ReplayError(f"{run.bag}: no usable tick period in the manifest or the stamps ({exc})") from None


def state_ticks(run: Run, period_ns: int) -> np.ndarray:
    """Tick number of every state (its stamp over the period, rounded)."""
    return np.rint(run.stamp_ns / period_ns).astype(np.int64)


def tick_forces(run: Run, period_ns: int) -> tuple[np.ndarray, int]:
    """Lockstep: (force of every tick up to the last one commanded, ticks without a recorded command).

    Command k holds over tick k; a tick whose command is not in the bag holds the one before.
    """
    if not len(run.force_cmd):
        return np.zeros(0), 0
    ticks = state_ticks(run, period_ns)[run.cmd_state]
    n = int(ticks[-1]) + 1
    f = np.full(n, np.nan)
    f[ticks[ticks >= 0]] = run.force_cmd[ticks >= 0]
    gaps = int(np.count_nonzero(np.isnan(f)))
    if gaps:
        idx = np.where(np.isnan(f), 0, np.arange(n))
        np.maximum.accumulate(idx, out=idx)
        f = np.where(np.isnan(f[idx]), 0.0, f[idx])
    return f, gaps


def resimulate(run: Run, *, dt_max: float | None = None) -> Resimulation:
    """Feed the run's recorded commands through ``synchro_sim`` (see the module text).

    Raises
    ------
    BagError
        No commands to replay.
    ReplayError
        Bad parameters or tick period in the manifest.
    """
    import synchro_sim
    from synchro_sim import profiles

    if not len(run.force_cmd):
        raise BagError(run.bag, "no shift-force commands to replay")
    params = _params(run)
    man = run.manifest
    notes = list(run.notes)
    if dt_max is None:
        if man.get("dt_max"):
            dt_max = float(man["dt_max"])
        else:
            dt_max = synchro_sim.DEFAULT_DT_MAX
            notes.append(f"the manifest has no dt_max: synchro_sim.DEFAULT_DT_MAX = {dt_max:g} s was assumed")
    if run.mode.startswith("lockstep"):
        period_ns = lockstep_period_ns(run)
        forces, gaps = tick_forces(run, period_ns)
        if gaps:
            notes.append(f"{gaps} ticks have no recorded command; each holds the command before it")
        t_end = float(man.get("t_end") or 0) or len(forces) * period_ns * 1e-9
        t_end = max(t_end, len(forces) * period_ns * 1e-9)
        try:
            sim = synchro_sim.simulate(params, profiles.SequenceProfile(list(forces)),
                                       control_rate_hz=1e9 / period_ns, dt_max=dt_max, t_end=t_end)
        except ValueError as exc:
            raise ReplayError(f"{run.bag}: cannot re-simulate: {exc}") from None
        return Resimulation(sim, True, period_ns, dt_max, notes)
    sim = synchro_sim.simulate_commands(params, run.t_cmd, run.force_cmd, t_end=float(run.t[-1]), dt_max=dt_max)
    return Resimulation(sim, False, 0, dt_max, notes)


def _absdiff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - b|, 0 where both are NaN (or the same infinity), inf where only one side is NaN."""
    with np.errstate(invalid="ignore"):
        d = np.abs(a - b)
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    d[same] = 0.0
    d[np.isnan(d)] = np.inf
    return d


@dataclass
class Comparison:
    n: int
    dq: np.ndarray                 # (n, 5)
    dqd: np.ndarray
    failures: list[str]

    @property
    def max_deviation(self) -> float:
        if not self.n:
            return math.inf
        return float(max(self.dq.max(), self.dqd.max()))


def compare_states(run: Run, rs: Resimulation) -> Comparison:
    """Recorded against re-simulated states (lockstep: tick by tick, with the grid checks)."""
    sim = rs.sim
    failures = []
    if rs.lockstep:
        ticks = state_ticks(run, rs.period_ns)
        off = np.nonzero(run.stamp_ns != ticks * rs.period_ns)[0]
        if len(off):
            i = int(off[0])
            failures.append(f"{len(off)} state stamps are not on the tick grid k * {rs.period_ns} ns "
                            f"(first: state {i}, stamp {int(run.stamp_ns[i])} ns)")
        # the node may publish the final (frozen) state once more after the run is done
        if abs(len(run.t) - len(sim.t)) > 1:
            failures.append(f"{len(run.t)} recorded states, {len(sim.t)} re-simulated")
        sel = np.nonzero((ticks >= 0) & (ticks < len(sim.t)))[0]
        if len(np.unique(ticks[sel])) != len(sel):
            failures.append("several recorded states carry the same tick")
        dq = _absdiff(run.q[sel], sim.q[ticks[sel]])
        dqd = _absdiff(run.qd[sel], sim.qd[ticks[sel]])
        return Comparison(len(sel), dq, dqd, failures)
    qs = np.column_stack([np.interp(run.t, sim.t, sim.q[:, j]) for j in range(sim.q.shape[1])])
    qds = np.column_stack([np.interp(run.t, sim.t, sim.qd[:, j]) for j in range(sim.qd.shape[1])])
    return Comparison(len(run.t), _absdiff(run.q, qs), _absdiff(run.qd, qds), failures)


def _same_time(a: float | None, b: float | None, tol: float) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return abs(a - b) <= tol


def replay(bag, *, tolerance: float | None = None, dt_max: float | None = None) -> ReplayResult:
    """Re-simulate one bag and compare.

    Parameters
    ----------
    bag : path or Run
    tolerance : float, optional
        Allowed max deviation; default 1e-9 for lockstep bags, none (report
        only) for the others.
    dt_max : float, optional
        Integration substep; default the manifest's ``dt_max`` or synchro_sim's default.
    """
    from .metrics import compute

    run = bag if isinstance(bag, Run) else load_run(bag)
    rs = resimulate(run, dt_max=dt_max)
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
        commands_clamped=differ, failures=failures, notes=notes)
