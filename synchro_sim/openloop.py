"""Problem A under an open-loop profile, with most control ticks in compiled code.

:func:`simulate` hands a profile that :func:`~synchro_sim.profiles.encode_open_loop`
can encode (paper, ramp, step, table, sequence) to :func:`run_open_loop`. The
compiled driver (:func:`synchro_sim.kernel.drive_ticks`) runs the ticks of one
sub-phase -- the profile's command, the sample, the RK4 substeps and the event
search -- and comes back to Python when an event fires. Everything else is the
stepper's own code, so the result is the per-tick path's bit for bit
(tests/test_openloop.py checks that on every profile kind):

- the transition (the new sub-phase's system, its impact, the stick-slip log,
  the verdict) is :meth:`Stepper._transition`; the rest of that tick is
  :meth:`Stepper.step_to`;
- the substep rule is the stepper's: ``dt_max``, or in the sub-phases where
  :meth:`Stepper.step_to` chooses its substep from the state (the squeeze film
  and the presynchronizer of 1a, 1c-1e) the same compiled
  :func:`~synchro_sim.kernel.film_step` with the sub-phase's rule
  (``Stepper._film_rule``);
- the first sample of every compiled stretch is also taken by
  :meth:`Stepper.sample_row`, and a compiled sample that differs from it raises
  (so a change of the sample's quantities cannot silently split the paths).
"""
from __future__ import annotations

import struct

import numpy as np

from . import kernel
from .constraints import CONSTRAINTS
from .params import Params
from .profiles import OpenLoopCode, phase_class, store_open_loop_state
from .stepper import EVENT_TOL, Stepper

_NSLOT = len(CONSTRAINTS)
_NCOL = kernel.REC_HEAD + _NSLOT + kernel.REC_TAIL
_O = kernel.REC_HEAD + _NSLOT
#: The recorded series after the multiplier slots, in the column order of kernel._record.
_TAIL = ("shift_force", "cone_torque", "cone_normal_force", "chamfer_force", "spline_torque", "drive_torque",
         "slip", "friction_power")


def _put_row(row: np.ndarray, sample: tuple, command: float) -> str:
    """One Stepper.sample_row into a record row (the layout of kernel._record); returns its phase label."""
    t, phase, q, qd, lambdas, *rest = sample
    row[0] = t
    row[1:6] = q
    row[6:11] = qd
    row[kernel.REC_HEAD:_O] = lambdas
    row[_O] = command
    row[_O + 1:] = rest  # a sample with other quantities fails here, loudly
    return phase


_ROW = struct.Struct(f"<{_NCOL}d")


def _row_bytes(sample: tuple, command: float) -> bytes:
    """The bytes of the record row that :func:`_put_row` makes of a Stepper.sample_row."""
    t, _, q, qd, lambdas, *rest = sample
    return _ROW.pack(t, *q.tolist(), *qd.tolist(), *lambdas.tolist(), command, *rest)  # other quantities: fails


class _OpenLoopRun:
    """One run: ticks in compiled stretches, one per sub-phase entered, into one record array."""

    def __init__(self, st: Stepper, code: OpenLoopCode, period_ns: int, n_max: int, stop):
        self.st = st
        self.code = code
        self.period_ns = period_ns
        self.n_max = n_max
        self.stop = stop
        self.fs = np.zeros(6)
        self.fs[kernel.FS_H_MAX] = st._h_max
        self.fs[kernel.FS_TOL] = EVENT_TOL
        self.ist = np.zeros(kernel.N_IS, dtype=np.int64)
        self.ist[kernel.IS_N_MAX] = n_max
        self.ist[kernel.IS_PERIOD_NS] = period_ns
        self.pstate = np.array([code.state])
        self.rec = np.empty((n_max + 1, _NCOL))
        self.labels: list[tuple[str, int]] = []  # (label, number of samples) per stretch of samples

    def run(self) -> None:
        st, ist = self.st, self.ist
        while not st.done and ist[kernel.IS_K] < self.n_max:
            if self.stop(st):
                break
            self._compiled_stretch()

    def _compiled_stretch(self) -> None:
        """Compiled ticks from a tick boundary until an event; the event's tick is finished by the stepper."""
        st, fs, ist = self.st, self.fs, self.ist
        s = st._sys
        reference = st.sample_row()  # also leaves the evaluation at the start in st._eval
        out = st._eval[0].base  # its buffer (Stepper._buffer), which drive_ticks carries on
        ist[kernel.IS_VALID] = 1
        fs[kernel.FS_T] = st.t
        fs[kernel.FS_FORCE] = st.force
        fs[kernel.FS_PHASE_START] = st.phase_start
        ist[kernel.IS_FORCE_DEP] = st._spec.force_dependent
        ist[kernel.IS_PHASE_CLASS] = phase_class(st.phase)
        n0 = int(ist[kernel.IS_NREC])
        status = kernel.drive_ticks(fs, ist, st._q, st._v, st._e, st._g, out, s.fbuf, s.ibuf, st._spec.ebuf,
                                    s.orec, st._film_rule(), self.code.kind, self.code.fpar, self.code.tab,
                                    self.pstate, self.rec)
        n1 = int(ist[kernel.IS_NREC])
        if n1 > n0:
            self.labels.append((st.phase, n1 - n0))
            row = self.rec[n0]
            if _row_bytes(reference, row[_O]) != row.tobytes():
                check = np.empty(_NCOL)
                _put_row(check, reference, row[_O])
                bad = np.flatnonzero(check.view(np.int64) != row.view(np.int64)).tolist()
                raise RuntimeError(f"compiled sample differs from Stepper.sample_row in phase {st.phase!r} "
                                   f"(columns {bad}): kernel._record / pack_output_recipe must follow it")
        st.t = float(fs[kernel.FS_T])
        st.force = float(fs[kernel.FS_FORCE])
        if not ist[kernel.IS_VALID]:  # else st._eval, views of ``out``, holds the evaluation at the end
            st._eval = None
        if status != kernel.DRIVE_EVENT:
            return
        # what Stepper._advance does with the event it returns, then the rest of the tick
        fired = int(ist[kernel.IS_FIRED])
        if fired == -2:  # an event holds at the start of the tick under its new force
            st._immediate()
        else:
            st._eval = None
            target, reason = st._event_table()[fired]
            st._transition(target, reason)
        st.step_to(float(fs[kernel.FS_T_TARGET]), st.force)


def run_open_loop(params: Params, profile, code: OpenLoopCode, *, period_ns: int, dt_max: float, n_max: int,
                  stop) -> tuple:
    """The ticks of :func:`synchro_sim.simulate.simulate` for an encoded open-loop profile.

    ``stop(stepper)``: end the run at a tick boundary. Returns (stepper, series
    by name, phase labels, commands), the samples of the per-tick path bit for bit.
    """
    st = Stepper(params, dt_max=dt_max)
    run = _OpenLoopRun(st, code, period_ns, n_max, stop)
    run.run()
    store_open_loop_state(profile, float(run.pstate[0]))
    nrec = int(run.ist[kernel.IS_NREC])
    rows = run.rec[:nrec + 1]
    commands = rows[:nrec, _O].copy()
    # the final sample is the stepper's, under the last command (as simulate() takes it)
    labels = []
    for label, n in run.labels:
        labels += [label] * n
    labels.append(_put_row(rows[nrec], st.sample_row(), float(commands[-1]) if nrec else 0.0))
    series = {"t": rows[:, 0].copy(), "q": rows[:, 1:6].copy(), "qd": rows[:, 6:11].copy(),
              "lambdas": rows[:, kernel.REC_HEAD:_O].copy()}
    series.update({name: rows[:, _O + i].copy() for i, name in enumerate(_TAIL)})
    return st, series, labels, commands
