"""The recorded commands of a run fed through ``synchro_sim`` again, and the states compared.

Shared by :mod:`.replay` (the regression check) and :mod:`.metrics` (exact phase spans
of a lockstep run): a lockstep run goes through ``synchro_sim.simulate`` with
``profiles.SequenceProfile`` (force k holds over tick k; the model is deterministic, so
the states agree to :data:`LOCKSTEP_TOLERANCE`), a realtime one through
``synchro_sim.simulate_commands`` with each command at the time it took effect.
Parameters come from the run manifest or are given (``--params``); without either the
defaults are used with a note, and :func:`require_parameters` is how replay refuses that.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import synchro_sim
from synchro_sim import profiles

from synchro_msgs_py.bag.reader import BagError

from .run import Run, recorded_layout, recorded_parameters

LOCKSTEP_TOLERANCE = 1e-9


class ReplayError(Exception):
    """The run cannot be re-simulated (no or bad parameters, no usable tick period)."""



@dataclass
class Resimulation:
    """The recorded commands through ``synchro_sim``: what :func:`resimulate` returns."""

    sim: object                    # synchro_sim.SimResult
    lockstep: bool
    period_ns: int                 # tick period (lockstep), 0 otherwise
    dt_max: float
    notes: list[str] = field(default_factory=list)


def require_parameters(run: Run) -> None:
    """Refuse a run that records no model parameters (:class:`ReplayError`, one line).

    For :func:`synchro_bag.replay.replay`, whose verdict would otherwise rest on the
    defaults: a bag without its run manifest (a conversion to sqlite3 loses it) or with a
    manifest that lacks them needs ``--params FILE``.
    """
    if recorded_parameters(run.manifest) is None:
        what = ("has no run manifest (a converted bag loses it)" if not run.manifest
                else "has a run manifest without the model parameters")
        raise ReplayError(f"{run.bag}: the bag {what}; give the parameters it was run with as "
                          f"--params FILE (YAML as `synchro-sim run --params` reads)")


def _params(run: Run, given: "synchro_sim.Params | None", notes: list[str]):
    """The model parameters to re-simulate with: ``given``, else the recorded ones, else the defaults
    (with a note; :mod:`.metrics` uses such a re-simulation only when it reproduces the recorded
    states, :func:`require_parameters` keeps replay from resting on it)."""
    if given is not None:
        if recorded_parameters(run.manifest) is not None:
            notes.append("the given --params replace the parameters recorded in the manifest")
        return given
    p = recorded_parameters(run.manifest)
    if p is None:
        notes.append("the bag records no model parameters: the defaults were assumed")
        return synchro_sim.Params()
    if "layout" not in p:  # parameters recorded before the layout existed, or beside a top-level layout
        p = {**p, "layout": recorded_layout(run.manifest)}
    try:
        return synchro_sim.Params.from_dict(p)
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


def resimulate(run: Run, *, dt_max: float | None = None,
               params: "synchro_sim.Params | None" = None) -> Resimulation:
    """Feed the run's recorded commands through ``synchro_sim`` (see the module text).

    ``params`` replaces the recorded model parameters; without either, the defaults are
    used and a note says so (see :func:`require_parameters`).

    Raises
    ------
    BagError
        No commands to replay.
    ReplayError
        Bad parameters or tick period in the manifest.
    """
    if not len(run.force_cmd):
        raise BagError(run.bag, "no shift-force commands to replay")
    notes = list(run.notes)
    model = _params(run, params, notes)
    man = run.manifest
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
            sim = synchro_sim.simulate(model, profiles.SequenceProfile(list(forces)),
                                       control_rate_hz=1e9 / period_ns, dt_max=dt_max, t_end=t_end)
        except ValueError as exc:
            raise ReplayError(f"{run.bag}: cannot re-simulate: {exc}") from None
        return Resimulation(sim, True, period_ns, dt_max, notes)
    sim = synchro_sim.simulate_commands(model, run.t_cmd, run.force_cmd, t_end=float(run.t[-1]), dt_max=dt_max)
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
