"""Problem A under an open-loop profile, with most control ticks in compiled code.

:func:`simulate` hands a profile that :func:`~synchro_sim.profiles.encode_open_loop`
can encode (paper, ramp, step, table, sequence) to :func:`run_open_loop`. The
compiled driver (:func:`synchro_sim.kernel.drive_ticks`) runs the ticks of one
sub-phase -- the profile's command, the sample, the RK4 substeps and the event
search -- and comes back to Python when an event fires. Everything else is the
stepper's own code, so the result is the per-tick path's bit for bit
(tests/test_openloop.py checks that on every profile kind):

- the transition (the new sub-phase's system, its impact, the stick-slip log,
  the verdict) is :meth:`Stepper._transition`; the rest of that tick is the
  next call's, which takes it as :meth:`Stepper.step_to` would;
- the substep rule is the stepper's: ``dt_max``, or in the sub-phases where
  :meth:`Stepper.step_to` chooses its substep from the state (the squeeze film
  and the presynchronizer of 1a, 1c-1e) the same compiled
  :func:`~synchro_sim.kernel.film_step` with the sub-phase's rule
  (``Stepper._film_rule``);
- the compiled sample (:func:`~synchro_sim.kernel._record`) of every system
  is compared once per process with :meth:`Stepper.sample_row` at the state
  the system's first stretch starts from, and one that differs raises (so a
  change of the sample's quantities cannot silently split the paths).
"""
from __future__ import annotations

import struct

import numpy as np

from . import kernel
from .constraints import CONSTRAINTS
from .params import Params
from .phases import PHASES, TERMINAL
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


#: The systems whose compiled sample has been compared with Stepper.sample_row in this process, by their
#: output recipe (which every run's copy of a system shares): ``id(orec) -> orec``. The entry holds the
#: recipe, so that its id cannot come back for another; the dict is emptied when it grows past _MAX_CHECKED.
_CHECKED: dict[int, np.ndarray] = {}
_MAX_CHECKED = 4096
#: Event rows a run's driver scratch has room for at first (it grows for a sub-phase with more).
_NE = 16

_PHASE_CLASS = {phase: phase_class(phase) for phase in PHASES}
# the driver's state layout as plain names (each stretch reads and writes a dozen of them)
_FS_T, _FS_T_TARGET = kernel.FS_T, kernel.FS_T_TARGET
_DRIVE_EVENT = kernel.DRIVE_EVENT


class _OpenLoopRun:
    """One run: ticks in compiled stretches, one per sub-phase entered, into one record array."""

    def __init__(self, st: Stepper, code: OpenLoopCode, period_ns: int, n_max: int, stop):
        self.st = st
        self.n_max = n_max
        self.stop = stop
        fs = self.fs = np.zeros(kernel.FS_FPAR + code.fpar.shape[0])
        fs[kernel.FS_H_MAX] = st._h_max
        fs[kernel.FS_TOL] = EVENT_TOL
        fs[_FS_T] = st.t
        fs[kernel.FS_FORCE] = st.force
        fs[kernel.FS_PSTATE] = code.state
        fs[kernel.FS_FPAR:] = code.fpar
        self.tab = code.tab
        self.rec = np.empty((_NCOL, n_max + 1))  # a column per sample (kernel._record's layout down it)
        ist = self.ist = np.zeros(kernel.N_IS + _NE, dtype=np.int64)
        ist[kernel.IS_PERIOD_NS] = period_ns
        ist[kernel.IS_OKIND] = code.kind
        self.ne = _NE
        self.work = np.empty(kernel.drive_scratch(_NE, _NSLOT))  # m <= the number of constraint slots
        self.labels: list[tuple[str, int]] = []  # (label, number of samples) per stretch of samples

    def _grow(self, ne: int) -> None:
        """Room in ``ist`` and ``work`` for sub-phases of up to ``ne`` event rows (drive_ticks allocates none)."""
        ist = np.zeros(kernel.N_IS + ne, dtype=np.int64)
        ist[:kernel.N_IS] = self.ist[:kernel.N_IS]
        self.ist = ist
        self.ne = ne
        self.work = np.empty(kernel.drive_scratch(ne, _NSLOT))

    def run(self) -> None:
        """Compiled stretches until the run ends: one to each event, the next one from there.

        A stretch that starts inside a tick (an event fired in it) first
        finishes that tick; with a ``stop``, which is asked at every tick
        boundary, it then ends there. Each system's compiled sample is checked
        (:func:`_check_sample`) before its first stretch in this process.
        The driver's state between stretches (time, force, tick, samples) is
        kept here as Python numbers, as drive_ticks returns them.
        """
        st, fs, stop, n_max, rec, tab = self.st, self.fs, self.stop, self.n_max, self.rec, self.tab
        labels = self.labels
        drive = kernel.drive_ticks
        q, v, e = st._q, st._v, st._e
        t, t_target, k, nrec = st.t, fs[_FS_T_TARGET].item(), 0, 0
        while st.phase not in TERMINAL:
            mid_tick = t < t_target  # an event's tick is unfinished
            if not mid_tick and (k >= n_max or (stop is not None and stop(st))):
                break
            s = st._sys
            orec = s.orec
            if _CHECKED.get(id(orec)) is not orec:
                _check_sample(st, s)
            spec = st._spec
            if spec.n > self.ne:
                self._grow(spec.n)
            ev = st._eval
            if ev is None:
                out, ev = s.new_evaluation()
                valid = 0
            else:
                out = ev[0].base  # the buffer (Stepper._buffer) the evaluation views, which drive_ticks carries on
                valid = 1
            rule = st._rule
            if rule is None:
                rule = st._film_rule()
            phase = st.phase
            # (a transition changes neither the time nor the force: fs[FS_T] and fs[FS_FORCE] are the driver's)
            status, t, force, t_target, k, n, fired, valid = drive(
                fs, self.ist, q, v, e, st._g, out, s.fbuf, s.ibuf, spec.ebuf, orec, rule, tab, rec, self.work,
                st.phase_start, k if mid_tick and stop is not None else n_max,  # (this tick only)
                spec.force_dependent, _PHASE_CLASS[phase], valid)
            if n != nrec:
                labels.append((phase, n - nrec))
                nrec = n
            st.t = t
            st.force = force
            st._eval = ev if valid else None  # the evaluation at the end, in ``out``
            if status != _DRIVE_EVENT:
                continue
            # what Stepper._advance does with the event it returns; the next stretch finishes the tick
            if fired == -2:  # an event holds at the start of the tick under its new force
                st._immediate()
            else:
                st._eval = None
                target, reason = spec.table[fired]
                st._transition(target, reason)
            if st.phase in TERMINAL and t < t_target:  # as Stepper.step_to: time still advances to the end of the tick
                st.t = t = t_target
                fs[_FS_T] = t_target


def _check_sample(st: Stepper, s) -> None:
    """Raise if kernel._record, the compiled loop's sample, differs from Stepper.sample_row at the current state.

    Once per system and process (the formulas are the system's; the state does
    not matter), so that a change of the sample's quantities on one side only
    cannot silently split the two paths.
    """
    reference = st.sample_row()  # leaves the evaluation at the current state in st._eval
    row = np.empty(_NCOL)
    kernel._record(row, st.t, st._q, st._v, st._eval[0].base, s.m, s.orec, st.force)
    if _row_bytes(reference, st.force) != row.tobytes():
        check = np.empty(_NCOL)
        _put_row(check, reference, st.force)
        bad = np.flatnonzero(check.view(np.int64) != row.view(np.int64)).tolist()
        raise RuntimeError(f"compiled sample differs from Stepper.sample_row in phase {st.phase!r} "
                           f"(columns {bad}): kernel._record / pack_output_recipe must follow it")
    if len(_CHECKED) >= _MAX_CHECKED:
        _CHECKED.clear()
    _CHECKED[id(s.orec)] = s.orec


def _run_ticks(params: Params, profile, code: OpenLoopCode, period_ns: int, dt_max: float, n_max: int,
               stop) -> _OpenLoopRun:
    """A run of the encoded profile to its end (or ``stop``), its paper state written back into ``profile``."""
    st = Stepper(params, dt_max=dt_max)
    run = _OpenLoopRun(st, code, period_ns, n_max, stop)
    run.run()
    store_open_loop_state(profile, float(run.fs[kernel.FS_PSTATE]))
    return run


def run_open_loop(params: Params, profile, code: OpenLoopCode, *, period_ns: int, dt_max: float, n_max: int,
                  stop) -> tuple:
    """The ticks of :func:`synchro_sim.simulate.simulate` for an encoded open-loop profile.

    ``stop(stepper)``: end the run at a tick boundary (None: run on). Returns (stepper, series
    by name, phase labels, commands), the samples of the per-tick path bit for bit.
    """
    run = _run_ticks(params, profile, code, period_ns, dt_max, n_max, stop)
    st = run.st
    nrec = int(run.ist[kernel.IS_NREC])
    cols = run.rec[:, :nrec + 1]
    commands = cols[_O, :nrec].copy()
    # the final sample is the stepper's, under the last command (as simulate() takes it)
    labels = []
    for label, n in run.labels:
        labels += [label] * n
    labels.append(_put_row(cols[:, nrec], st.sample_row(), float(commands[-1]) if nrec else 0.0))
    series = {"t": cols[0].copy(), "q": cols[1:6].T.copy(), "qd": cols[6:11].T.copy(),
              "lambdas": cols[kernel.REC_HEAD:_O].T.copy()}
    series.update({name: cols[_O + i].copy() for i, name in enumerate(_TAIL)})
    return st, series, labels, commands


def final_open_loop(params: Params, profile, code: OpenLoopCode, *, period_ns: int, dt_max: float,
                    n_max: int) -> Stepper:
    """The stepper at the end of :func:`run_open_loop`'s run, without building its series."""
    return _run_ticks(params, profile, code, period_ns, dt_max, n_max, None).st
