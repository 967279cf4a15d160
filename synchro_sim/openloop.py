"""Problem A under an open-loop profile, with the control ticks in compiled code.

:func:`simulate` hands a profile that :func:`~synchro_sim.profiles.encode_open_loop`
can encode (paper, ramp, step, table, sequence) to :func:`simulate_open_loop`.
The compiled driver (:func:`synchro_sim.kernel.drive_ticks`) runs the ticks of
one sub-phase -- the profile's command, the sample, the RK4 substeps and the
event search -- and comes back to Python only when an event fires. The
transition (the new sub-phase's system, assembled and factored once, its
impact, the verdict) is the stepper's own code, so the result is the per-tick
path's bit for bit (tests/test_openloop.py checks that on every profile kind).
"""
from __future__ import annotations

import math

import numpy as np

from . import kernel
from .constraints import CONSTRAINTS
from .params import Params
from .profiles import OpenLoopCode, phase_class, store_open_loop_state
from .result import SimResult, spans_from_events
from .stepper import EVENT_TOL, Stepper

_NSLOT = len(CONSTRAINTS)
_NCOL = kernel.REC_HEAD + _NSLOT + kernel.REC_TAIL


class _Driver:
    """The compiled driver's state for one stepper, kept in sync with the stepper around transitions."""

    def __init__(self, st: Stepper, code: OpenLoopCode, period_ns: int, n_max: int):
        self.st = st
        self.code = code
        self.fs = np.zeros(6)
        self.fs[kernel.FS_H_MAX] = st._h_max
        self.fs[kernel.FS_TOL] = EVENT_TOL
        self.ist = np.zeros(10, dtype=np.int64)
        self.ist[kernel.IS_N_MAX] = n_max
        self.ist[kernel.IS_PERIOD_NS] = period_ns
        self.pstate = np.array([code.state])
        self.rec = np.empty((n_max + 1, _NCOL))
        self.phase = []  # (label, number of samples) per stretch of samples
        self._sin_alpha = math.sin(st.params.cone_angle)

    def run(self, stop_at_sync: bool) -> None:
        st, fs, ist = self.st, self.fs, self.ist
        while not st.done:
            s = st._sys
            m = s.m
            if st._eval is not None:
                out = np.concatenate(st._eval)
                ist[kernel.IS_VALID] = 1
            else:
                out = np.empty(17 + m)
                ist[kernel.IS_VALID] = 0
            fs[kernel.FS_T] = st.t
            fs[kernel.FS_FORCE] = st.force
            fs[kernel.FS_PHASE_START] = st.phase_start
            ist[kernel.IS_FORCE_DEP] = st._spec.force_dependent
            ist[kernel.IS_PHASE_CLASS] = phase_class(st.phase)
            ist[kernel.IS_STOP] = stop_at_sync and st.t_sync is not None
            n0 = int(ist[kernel.IS_NREC])
            status = kernel.drive_ticks(fs, ist, st._q, st._v, st._e, st._g, out, s.fbuf, s.ibuf, st._spec.ebuf,
                                        kernel.pack_output_recipe(s, self._sin_alpha), self.code.kind,
                                        self.code.fpar, self.code.tab, self.pstate, self.rec)
            n1 = int(ist[kernel.IS_NREC])
            if n1 > n0:
                self.phase.append((st.phase, n1 - n0))
            st.t = float(fs[kernel.FS_T])
            st.force = float(fs[kernel.FS_FORCE])
            st._eval = ((out[0:5], out[5:5 + m], out[5 + m:14 + m], out[14 + m:17 + m])
                        if ist[kernel.IS_VALID] else None)
            if status != kernel.DRIVE_EVENT:
                return
            fired = int(ist[kernel.IS_FIRED])
            st._pending = []
            if fired == -2:  # an event holds at the start of the tick under its new force
                st._immediate()
            else:
                st._eval = None
                target, reason = st._event_table()[fired]
                st._transition(target, reason)
        # terminal within a tick: time still runs to the tick's end (Stepper.step_to)
        if ist[kernel.IS_MID_TICK] and st.t < fs[kernel.FS_T_TARGET]:
            st.t = float(fs[kernel.FS_T_TARGET])


def simulate_open_loop(params: Params, profile, code: OpenLoopCode, *, period_ns: int, dt_max: float,
                       t_end: float, stop_at_sync: bool) -> SimResult:
    """:func:`synchro_sim.simulate.simulate` for an encoded open-loop profile (same arguments, same result)."""
    st = Stepper(params, dt_max=dt_max)
    n_max = int(math.ceil(t_end * 1e9 / period_ns))
    drv = _Driver(st, code, period_ns, n_max)
    drv.run(stop_at_sync)
    store_open_loop_state(profile, float(drv.pstate[0]))
    nrec = int(drv.ist[kernel.IS_NREC])
    rows = drv.rec[:nrec + 1]
    last_command = float(rows[nrec - 1, kernel.REC_HEAD + _NSLOT]) if nrec else 0.0
    # the final sample is the stepper's own (terminal states are Python's)
    t, phase, q, qd, lambdas, *rest = st.sample_row()
    rows[nrec, 0] = t
    rows[nrec, 1:6] = q
    rows[nrec, 6:11] = qd
    rows[nrec, kernel.REC_HEAD:kernel.REC_HEAD + _NSLOT] = lambdas
    rows[nrec, kernel.REC_HEAD + _NSLOT] = last_command
    rows[nrec, kernel.REC_HEAD + _NSLOT + 1:] = rest
    labels = [label for label, n in drv.phase for _ in range(n)] + [phase]
    o = kernel.REC_HEAD + _NSLOT
    col = lambda j: rows[:, j].copy()  # noqa: E731
    stopped = stop_at_sync and st.t_sync is not None and not st.done
    return SimResult(
        params=st.params, t=col(0), phase=labels, q=rows[:, 1:6].copy(), qd=rows[:, 6:11].copy(),
        lambdas=rows[:, kernel.REC_HEAD:o].copy(), shift_force=col(o), cone_torque=col(o + 1),
        cone_normal_force=col(o + 2), chamfer_force=col(o + 3), spline_torque=col(o + 4),
        drive_torque=col(o + 5), slip=col(o + 6), friction_power=col(o + 7), events=list(st.events),
        phases=spans_from_events(st.events, st.t), t_sync=st.t_sync, t_engaged=st.t_engaged, clash=st.clash,
        energy=st.energy, commands=rows[:nrec, o].copy(), t_end=t_end, timed_out=not st.done and not stopped,
        stopped_at_sync=stopped, reblocks=st.reblocks)
