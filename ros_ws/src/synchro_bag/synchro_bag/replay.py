"""Re-simulation of a recorded run: the regression check for model changes.

The recorded force stream is fed through ``synchro_sim`` offline and the
re-simulated states are compared with the recorded ones, tick by tick.

* lockstep bags: force k holds over tick k, so the stream goes through
  ``synchro_sim.simulate`` with ``profiles.SequenceProfile``; the model is
  deterministic, so the states must agree to 1e-9 (they agree bit for bit
  when nothing changed);
* realtime bags: ``synchro_sim.simulate_commands`` with each command at the
  time it took effect; the deviation is reported, with no tolerance by default.

The force stream is the recorded commands; ticks where the internal vector's
``shift_force_applied`` disagrees with them (a clamped or refused command)
are counted in the result. Parameters come from the run manifest (defaults
otherwise).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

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
    max_dq: list[float]            # per coordinate, max |q_bag - q_sim|
    max_dqd: list[float]
    max_deviation: float           # max over all of them
    t_sync_bag: float | None
    t_sync_sim: float | None
    t_engaged_bag: float | None
    t_engaged_sim: float | None
    tolerance: float | None
    force_source: str
    commands_clamped: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.tolerance is None or (self.max_deviation <= self.tolerance)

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
        for n in self.notes:
            lines.append(f"  note: {n}")
        return "\n".join(lines)


def _params(run: Run):
    from synchro_sim import Params

    p = run.params
    try:
        return Params.from_dict({k: v for k, v in p.items()}) if p else Params()
    except ValueError as exc:
        raise ReplayError(f"{run.bag}: the manifest's parameters are not valid: {exc}") from None


def _first(run: Run, key: str) -> float | None:
    from .metrics import compute

    m = compute(run)
    v = m.get(key)
    return None if v is None else v + run.t0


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


def tick_forces(run: Run) -> np.ndarray:
    """Lockstep: the force of every tick up to the last one commanded (command k holds over tick k)."""
    if not len(run.force_cmd):
        return np.zeros(0)
    return run.force_at_states()[:int(run.cmd_state[-1]) + 1]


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
    run = bag if isinstance(bag, Run) else load_run(bag)
    import synchro_sim
    from synchro_sim import profiles

    params = _params(run)
    man = run.manifest
    dt = dt_max or float(man.get("dt_max") or synchro_sim.DEFAULT_DT_MAX)
    forces = run.force_cmd
    source = "commands"
    differ = applied_mismatch(run)
    if not len(forces):
        raise BagError(run.bag, "no shift-force commands to replay")
    notes = []
    if differ:
        notes.append(f"at {differ} ticks the internal shift_force_applied differs from the command "
                     f"(clamped, refused, or reported late by the node)")
    if run.commands_ignored:
        notes.append(f"{run.commands_ignored} commands answer no state (sent before the first state, or a second "
                     f"one within a tick) and were left out")
    lockstep = run.mode.startswith("lockstep")
    if lockstep:
        forces = tick_forces(run)
    if lockstep:
        if man.get("period_ns"):
            rate = 1e9 / float(man["period_ns"])
        else:
            rate = (float(man.get("control_rate_hz") or man.get("publish_rate") or 0)
                    or (1.0 / run.period if run.period > 0 else 1000.0))
        period_ns = synchro_sim.tick_period_ns(rate)
        t_end = float(man.get("t_end") or 0) or len(forces) * period_ns * 1e-9
        t_end = max(t_end, len(forces) * period_ns * 1e-9)
        sim = synchro_sim.simulate(params, profiles.SequenceProfile(list(forces)), control_rate_hz=rate,
                                   dt_max=dt, t_end=t_end)
        if tolerance is None:
            tolerance = LOCKSTEP_TOLERANCE
    else:
        t_cmd = run.t_cmd[:len(forces)]
        sim = synchro_sim.simulate_commands(params, t_cmd, forces, t_end=float(run.t[-1]), dt_max=dt)
    # compare at the recorded state times
    n = min(len(sim.t), len(run.t))
    if lockstep:
        dq = np.abs(run.q[:n] - sim.q[:n])
        dqd = np.abs(run.qd[:n] - sim.qd[:n])
        if not np.allclose(run.t[:n], sim.t[:n], atol=1e-12, rtol=0):
            notes.append("recorded stamps do not fall on the simulation's ticks")
        # the node may publish the final (frozen) state once more after the run is done
        if not (len(run.t) - 1 <= len(sim.t) <= len(run.t)):
            notes.append(f"{len(run.t)} recorded states, {len(sim.t)} re-simulated")
    else:
        qs = np.column_stack([np.interp(run.t, sim.t, sim.q[:, j]) for j in range(sim.q.shape[1])])
        qds = np.column_stack([np.interp(run.t, sim.t, sim.qd[:, j]) for j in range(sim.qd.shape[1])])
        n = len(run.t)
        dq = np.abs(run.q - qs)
        dqd = np.abs(run.qd - qds)
    max_dq = np.nanmax(dq, axis=0).tolist() if n else [math.nan] * 5
    max_dqd = np.nanmax(dqd, axis=0).tolist() if n else [math.nan] * 5
    dev = float(max(max(max_dq), max(max_dqd))) if n else math.inf
    return ReplayResult(
        bag=run.bag, run=run.name, mode=run.mode or "unknown", n_compared=int(n), max_dq=max_dq, max_dqd=max_dqd,
        max_deviation=dev, t_sync_bag=_first(run, "t_sync"), t_sync_sim=sim.t_sync,
        t_engaged_bag=_first(run, "t_engaged"), t_engaged_sim=sim.t_engaged, tolerance=tolerance,
        force_source=source, commands_clamped=differ, notes=notes)


def replay_many(paths) -> list[ReplayResult | str]:
    from .batch import expand

    out: list[ReplayResult | str] = []
    for p in expand(paths):
        try:
            out.append(replay(Path(p)))
        except (BagError, ReplayError) as exc:
            out.append(str(exc))
    return out
