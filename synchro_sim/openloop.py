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
import weakref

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


#: The base systems (by their output recipe, which every run's copy shares) whose first compiled sample has
#: been compared with Stepper.sample_row in this process: ``id(orec) -> orec`` (an entry goes with its system).
_CHECKED: weakref.WeakValueDictionary = weakref.WeakValueDictionary()


def _checked(orec: np.ndarray) -> bool:
    return _CHECKED.get(id(orec)) is orec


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
        st, fs, ist, stop = self.st, self.fs, self.ist, self.stop
        while not st.done:
            if st.t < fs[kernel.FS_T_TARGET]:  # an event's tick is unfinished: the next stretch finishes it
                self._compiled_stretch(True)
                continue
            if ist[kernel.IS_K] >= self.n_max or (stop is not None and stop(st)):
                break
            self._compiled_stretch(False)

    def _compiled_stretch(self, mid_tick: bool) -> None:
        """Compiled ticks until an event; ``mid_tick``: first the rest of the tick the last event fired in.

        The stretch's first compiled sample is compared with Stepper.sample_row
        once per system and process: a stretch from inside a tick then ends with
        that tick, so that the next one starts at a tick boundary where the
        stepper samples. So does every such stretch when the run has a ``stop``
        (it is asked at every tick boundary after a transition).
        """
        st, fs, ist = self.st, self.fs, self.ist
        s = st._sys
        orec = s.orec
        reference = None
        n_max = self.n_max
        if mid_tick:
            if self.stop is not None or not _checked(orec):
                n_max = int(ist[kernel.IS_K])  # this tick only
        elif not _checked(orec):
            reference = st.sample_row()  # also leaves the evaluation at the start in st._eval
        ev = st._eval
        if ev is None:
            out, ev = s.new_evaluation()
            ist[kernel.IS_VALID] = 0
        else:
            out = ev[0].base  # the buffer (Stepper._buffer) the evaluation views, which drive_ticks carries on
            ist[kernel.IS_VALID] = 1
        ist[kernel.IS_N_MAX] = n_max
        fs[kernel.FS_T] = st.t
        fs[kernel.FS_FORCE] = st.force
        fs[kernel.FS_PHASE_START] = st.phase_start
        ist[kernel.IS_FORCE_DEP] = st._spec.force_dependent
        ist[kernel.IS_PHASE_CLASS] = phase_class(st.phase)
        n0 = int(ist[kernel.IS_NREC])
        status = kernel.drive_ticks(fs, ist, st._q, st._v, st._e, st._g, out, s.fbuf, s.ibuf, st._spec.ebuf,
                                    orec, st._film_rule(), self.code.kind, self.code.fpar, self.code.tab,
                                    self.pstate, self.rec)
        n1 = int(ist[kernel.IS_NREC])
        if n1 > n0:
            self.labels.append((st.phase, n1 - n0))
            if reference is not None:
                self._check(reference, self.rec[n0], st.phase)
                _CHECKED[id(orec)] = orec
        st.t = float(fs[kernel.FS_T])
        st.force = float(fs[kernel.FS_FORCE])
        st._eval = ev if ist[kernel.IS_VALID] else None  # the evaluation at the end, in ``out``
        if status != kernel.DRIVE_EVENT:
            return
        # what Stepper._advance does with the event it returns; the next stretch finishes the tick
        fired = int(ist[kernel.IS_FIRED])
        if fired == -2:  # an event holds at the start of the tick under its new force
            st._immediate()
        else:
            st._eval = None
            target, reason = st._event_table()[fired]
            st._transition(target, reason)
        t_target = float(fs[kernel.FS_T_TARGET])
        if st.done and st.t < t_target:  # as Stepper.step_to: time still advances to the end of the tick
            st.t = t_target

    @staticmethod
    def _check(reference: tuple, row: np.ndarray, phase: str) -> None:
        """A compiled sample that differs from Stepper.sample_row at the same state raises."""
        if _row_bytes(reference, row[_O]) != row.tobytes():
            check = np.empty(_NCOL)
            _put_row(check, reference, row[_O])
            bad = np.flatnonzero(check.view(np.int64) != row.view(np.int64)).tolist()
            raise RuntimeError(f"compiled sample differs from Stepper.sample_row in phase {phase!r} "
                               f"(columns {bad}): kernel._record / pack_output_recipe must follow it")


def run_open_loop(params: Params, profile, code: OpenLoopCode, *, period_ns: int, dt_max: float, n_max: int,
                  stop) -> tuple:
    """The ticks of :func:`synchro_sim.simulate.simulate` for an encoded open-loop profile.

    ``stop(stepper)``: end the run at a tick boundary (None: run on). Returns (stepper, series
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
