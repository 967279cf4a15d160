"""The bytes of one tick's state messages, written straight from the stepper's arrays.

Per tick the node publishes ``internal``, ``internal_named`` and ``joint_states``
(plus ``/clock`` outside realtime, also written here). Right after the loop thread
wakes every Python step costs several times its warm cost, so :class:`TickWire` writes
all the messages' values in one compiled call (:func:`_fill_running`) from the arrays of
:meth:`synchro_sim.Stepper.wire_state`: the simulator's own compiled sample of the
state (``synchro_sim.kernel._record`` with the sub-phase's ``PhaseSystem.orec``, what
``Stepper.sample_row`` gives), the efforts, the cone heat and temperature, then the
stamps. Only ``phi_q^T lam`` of the efforts stays a numpy product (the same BLAS
gemv), so that its summation order and with it every bit is that of
:meth:`Stepper.outputs`. Once the shift is over (engaged or clashed) the state no
longer changes: the values are taken once from :meth:`Stepper.wire_sample` and each
tick patches only the stamps, the applied force and the command.

The byte layouts are those of :mod:`synchro_msgs_py.wire` (the contract's encoder):
the offsets of the stamps and values are found in its output, not restated here.
The values, and so the bytes, are those of ``outputs()`` and
:func:`synchro_msgs_py.conversions.internal_values` (tests/test_node_wire.py
compares both paths in every phase of shifts in both layouts and of a clash).
"""
from __future__ import annotations

import math
import struct
from typing import NamedTuple, Optional

import numpy as np
from numba import njit

from synchro_msgs_py.internal import INTERNAL_INDEX, NUM_INTERNAL
from synchro_msgs_py.phases import PHASE_CODES
from synchro_msgs_py.wire import CDR_LE, InternalWire, JointStateWire, NamedValuesWire, clock_bytes
from synchro_sim.constraints import CONSTRAINTS, TH_S
from synchro_sim.dynamics import ENERGY_TERMS
from synchro_sim.kernel import REC_HEAD, REC_TAIL, _record
from synchro_sim.phases import ENGAGED
from synchro_sim.thermal import CONE_ENERGY_TERMS

__all__ = ["TickBytes", "TickWire", "load_compiled"]

_NS = 1_000_000_000
_pack_stamp = struct.Struct("<iI").pack_into
_pack_double = struct.Struct("<d").pack_into
_N_LAMBDA = len(CONSTRAINTS)
# The staging vector: q, qd, effort, then the internal vector, then the command.
_Q, _QD, _EFF, _INT = 0, 5, 10, 15
_CMD = _INT + NUM_INTERNAL
_APPLIED = _INT + INTERNAL_INDEX["shift_force_applied"]
_LAM = _INT + INTERNAL_INDEX[f"lambda_{CONSTRAINTS[0]}"]
_WORK = _INT + INTERNAL_INDEX["cone_friction_work"]
# The layout vector (byte offsets in the three buffers).
_L_JS_STAMP, _L_JS_POS, _L_JS_VEL, _L_JS_EFF, _L_INT_DATA, _L_NM_STAMP, _L_NM_POS = range(7)
# The per-system integer vector: the cone energy terms (3), m.
_I_E0 = 0
_I_M = _I_E0 + len(CONE_ENERGY_TERMS)
# The per-system float vector: mass (5), cone_temperature_start, the ring's heat share, its heat capacity.
_F_MASS, _F_T0, _F_SHARE, _F_CAP = 0, 5, 6, 7
_CONE_ENERGY_INDEX = tuple(ENERGY_TERMS.index(k) for k in CONE_ENERGY_TERMS)


class TickBytes(NamedTuple):
    """One tick's messages as CDR bytes, and what the node keeps of the state."""

    joint_states: bytes
    internal: Optional[bytes]  # None: filled for joint_states alone (TickWire.fill)
    internal_named: Optional[bytes]
    clock: Optional[bytes]  # rosgraph_msgs/Clock of the stamp (None: the run publishes no clock)
    stamp_ns: int
    phase: str
    shift_force: float  # applied over the tick that ends at the stamp, N
    t_sync: Optional[float]


#: ``_tuple_new(TickBytes, fields)``: a TickBytes without the NamedTuple's Python-level ``__new__``.
_tuple_new = tuple.__new__


@njit(cache=True)
def _stamp(buf, at, stamp_ns):
    """``builtin_interfaces/Time`` (int32 sec, uint32 nanosec, little endian) at ``at``."""
    sec = stamp_ns // 1_000_000_000
    nsec = stamp_ns - sec * 1_000_000_000
    for i in range(4):
        buf[at + i] = (sec >> (8 * i)) & 0xFF
        buf[at + 4 + i] = (nsec >> (8 * i)) & 0xFF


@njit(cache=True)
def _emit(js, im, nm, ck, lay, stamp_ns, vals):
    """The staging vector ``vals`` and the stamp into the messages' bytes (``ck``: the clock's)."""
    b = vals.view(np.uint8)
    a = lay[_L_JS_POS]
    js[a:a + 40] = b[8 * _Q:8 * _Q + 40]
    a = lay[_L_JS_VEL]
    js[a:a + 40] = b[8 * _QD:8 * _QD + 40]
    a = lay[_L_JS_EFF]
    js[a:a + 40] = b[8 * _EFF:8 * _EFF + 40]
    a = lay[_L_INT_DATA]
    im[a:a + 8 * NUM_INTERNAL] = b[8 * _INT:8 * _CMD]
    a = lay[_L_NM_POS]
    nm[a:a + 8 * NUM_INTERNAL + 8] = b[8 * _INT:8 * _CMD + 8]  # the internal vector, then the command
    _stamp(js, lay[_L_JS_STAMP], stamp_ns)
    _stamp(nm, lay[_L_NM_STAMP], stamp_ns)
    _stamp(ck, len(CDR_LE), stamp_ns)


@njit(cache=True)
def _fill_running(js, im, nm, ck, lay, stamp_ns, q, v, e, out, wl, orec, cf, ci, force, phase_code,
                  phase_start, synced, command, vals, row):
    """:meth:`Stepper.wire_sample`'s values of a running state into ``vals``, then the bytes.

    The sample (state, multiplier slots, derived quantities) is the simulator's own compiled
    one (``kernel._record``, as ``Stepper.sample_row`` builds it) into the scratch ``row``;
    then the efforts, cone heat and temperature in the order of ``Stepper._effort``,
    ``Stepper.cone_friction_work`` and ``ring_temperature``.
    """
    m = ci[_I_M]
    _record(row, 0.0, q, v, out, m, orec, command)
    for i in range(5):
        vals[_Q + i] = row[1 + i]
        vals[_QD + i] = row[6 + i]
    for i in range(_N_LAMBDA):
        vals[_LAM + i] = row[REC_HEAD + i]
    o = REC_HEAD + _N_LAMBDA + 1  # after the command: cone torque, normal force, chamfer, ...
    for i in range(7):
        vals[_INT + i] = row[o + i]
    for i in range(5):
        vals[_EFF + i] = cf[_F_MASS + i] * out[i] + wl[i]
    vals[_EFF + TH_S] += row[o + 4]  # the drive torque
    work = 0.0
    for j in range(_I_E0, _I_M):
        work += e[ci[j]]
    vals[_INT + 7] = force
    vals[_INT + 8] = phase_code
    vals[_INT + 9] = phase_start
    vals[_INT + 10] = 1.0 if synced else 0.0
    vals[_INT + 11] = 0.0  # engaged is a terminal phase: never while running
    vals[_WORK] = work
    vals[_WORK + 1] = cf[_F_T0] + cf[_F_SHARE] * work / cf[_F_CAP]
    vals[_CMD] = command
    _emit(js, im, nm, ck, lay, stamp_ns, vals)


@njit(cache=True)
def _emit_final(js, im, nm, ck, lay, stamp_ns, vals, force, command):
    """A finished shift's staged values with this tick's applied force and command."""
    vals[_APPLIED] = force
    vals[_CMD] = command
    _emit(js, im, nm, ck, lay, stamp_ns, vals)


def _layout(js: JointStateWire, internal: InternalWire, named: NamedValuesWire) -> np.ndarray:
    """Byte offsets of the stamps and value arrays, found in the encoders' own output."""
    stamp_ns = 0x1234_5678 * _NS + 0x0ABC_DEF1
    stamp = struct.pack("<iI", *divmod(stamp_ns, _NS))
    marks = np.arange(1.0, 2.0 + NUM_INTERNAL) * math.pi + 1e6  # distinct bit patterns
    b_js = js.encode(stamp_ns, marks[0:5], marks[5:10], marks[10:15])
    b_int = internal.encode(marks[:NUM_INTERNAL])
    b_nm = named.encode(stamp_ns, marks[:NUM_INTERNAL + 1])

    def at(buf: bytes, raw: bytes) -> int:
        i = buf.find(raw)
        if i < 0 or buf.find(raw, i + 1) >= 0:
            raise RuntimeError("tick_wire: the wire encoder's layout is not the one expected")
        return i

    return np.array([at(b_js, stamp), at(b_js, marks[0:5].tobytes()), at(b_js, marks[5:10].tobytes()),
                     at(b_js, marks[10:15].tobytes()), at(b_int, marks[:NUM_INTERNAL].tobytes()),
                     at(b_nm, stamp), at(b_nm, marks[:NUM_INTERNAL + 1].tobytes())], dtype=np.int64)


class _System(NamedTuple):
    """What the compiled fill needs of one sub-phase system (under one parameter set)."""

    system: object
    params: object
    phi_q_t: np.ndarray  # one view, so the product takes the same BLAS path every tick
    # (``phi_q_t.dot(lam)``: the gemv of ``Stepper._effort``'s ``phi_q.T @ lam``, the same bits,
    # at a third of the matmul ufunc's overhead)
    floats: np.ndarray
    ints: np.ndarray


def _pack_system(system, params) -> _System:
    ints = np.array([*_CONE_ENERGY_INDEX, system.m], dtype=np.int64)
    p = params
    floats = np.array([*system.mass, p.cone_temperature_start, p.cone_heat_share_ring,
                       p.ring_thermal_mass * p.ring_specific_heat])
    return _System(system, params, system.phi_q.T, floats, ints)


class TickWire:
    """The state messages of one run (``frame_id``: its run marker), refilled every tick;
    ``clock``: also the ``/clock`` message of each tick's stamp.

    The values of a finished shift are staged by the first :meth:`fill` that finds the
    stepper done, and reused while the stepper, its parameters, its terminal phase and
    that phase's start stay the same; a fill of a running state drops them.
    """

    def __init__(self, frame_id: str, *, clock: bool = False) -> None:
        js, internal, named = JointStateWire(frame_id), InternalWire(), NamedValuesWire(frame_id)
        self._lay = _layout(js, internal, named)
        self._js_buf, self._int_buf, self._nm_buf = js.buffer, internal.buffer, named.buffer
        self._ck_buf = bytearray(clock_bytes(0))
        self._ck = np.frombuffer(self._ck_buf, dtype=np.uint8)
        lay = self._lay
        applied = 8 * INTERNAL_INDEX["shift_force_applied"]
        # where a finished shift's messages change: the stamps, the applied force, the command
        self._at = (int(lay[_L_JS_STAMP]), int(lay[_L_NM_STAMP]), len(CDR_LE), int(lay[_L_INT_DATA]) + applied,
                    int(lay[_L_NM_POS]) + applied, int(lay[_L_NM_POS]) + 8 * NUM_INTERNAL)
        self._with_clock = clock
        self._js = np.frombuffer(self._js_buf, dtype=np.uint8)
        self._int = np.frombuffer(self._int_buf, dtype=np.uint8)
        self._nm = np.frombuffer(self._nm_buf, dtype=np.uint8)
        self._vals = np.zeros(_CMD + 1)
        self._row = np.zeros(REC_HEAD + _N_LAMBDA + REC_TAIL)  # the simulator's sample (kernel._record)
        self._systems: dict[int, _System] = {}
        self._final: Optional[tuple] = None  # (stepper, params, phase, phase_start, t_sync) staged

    def fill(self, stepper, stamp_ns: int, command: float, joint_states_only: bool = False) -> TickBytes:
        """The messages of ``stepper``'s current state stamped ``stamp_ns``; ``command``: the
        newest command taken, as sent (the last field of ``internal_named``).

        ``joint_states_only``: the tick's ``joint_states`` alone (``internal``, ``internal_named``
        and ``clock`` None), for a tick whose other messages have no reader.
        """
        force = stepper.force
        final = self._final
        if (final is not None and final[0] is stepper and final[3] == stepper.phase_start
                and final[1] is stepper.params and final[2] == stepper.phase):
            if joint_states_only:  # a finished shift's joint_states change only with the stamp
                _pack_stamp(self._js_buf, self._at[0], *divmod(stamp_ns, _NS))
                return _tuple_new(TickBytes, (bytes(self._js_buf), None, None, None, stamp_ns, final[2], force,
                                              final[4]))
            # the stamps, the applied force and the command patched in (cheaper than a compiled
            # call with all the buffers as arguments)
            self.restamp(stamp_ns)
            at = self._at
            _pack_double(self._int_buf, at[3], force)
            _pack_double(self._nm_buf, at[4], force)
            _pack_double(self._nm_buf, at[5], command)
            return _tuple_new(TickBytes, (bytes(self._js_buf), bytes(self._int_buf), bytes(self._nm_buf),
                                          bytes(self._ck_buf) if self._with_clock else None,
                                          stamp_ns, final[2], force, final[4]))
        state = stepper.wire_state()
        phase = stepper.phase
        t_sync = stepper.t_sync
        if state is None:
            self._stage_final(stepper, phase, t_sync)
            _emit_final(self._js, self._int, self._nm, self._ck, self._lay, stamp_ns, self._vals, force,
                        command)
        else:
            self._final = None
            system, q, v, e, acc, lam, _powers, _aux = state
            s = self._systems.get(id(system))
            if s is None or s.system is not system or s.params is not stepper.params:
                s = self._system(system, stepper.params)
            _fill_running(self._js, self._int, self._nm, self._ck, self._lay, stamp_ns, q, v, e, acc.base,
                          s.phi_q_t.dot(lam), system.orec, s.floats, s.ints, force, PHASE_CODES[phase],
                          stepper.phase_start, t_sync is not None, command, self._vals, self._row)
        if joint_states_only:
            return _tuple_new(TickBytes, (bytes(self._js_buf), None, None, None, stamp_ns, phase, force, t_sync))
        return _tuple_new(TickBytes, (bytes(self._js_buf), bytes(self._int_buf), bytes(self._nm_buf),
                                      bytes(self._ck_buf) if self._with_clock else None,
                                      stamp_ns, phase, force, t_sync))

    def _system(self, system, params) -> _System:
        if len(self._systems) > 64:  # systems of earlier parameter sets
            self._systems.clear()
        s = self._systems[id(system)] = _pack_system(system, params)
        return s

    def _stage_final(self, stepper, phase: str, t_sync) -> None:
        """Stage the values of a finished shift: from now on they change only with the force
        and the command."""
        vals = self._vals
        (_t, _phase, q, qd, lambdas, cone_torque, cone_normal, chamfer, spline, drive, slip, power,
         effort, work, temperature) = stepper.wire_sample()
        vals[_Q:_Q + 5] = q
        vals[_QD:_QD + 5] = qd
        vals[_EFF:_EFF + 5] = effort
        vals[_INT:_INT + 7] = (cone_torque, cone_normal, chamfer, spline, drive, slip, power)
        vals[_INT + 8:_INT + 12] = (PHASE_CODES[phase], stepper.phase_start, 0.0 if t_sync is None else 1.0,
                                    1.0 if phase == ENGAGED else 0.0)
        vals[_LAM:_LAM + _N_LAMBDA] = lambdas
        vals[_WORK:_WORK + 2] = (work, temperature)
        self._final = (stepper, stepper.params, phase, stepper.phase_start, t_sync)

    @property
    def buffers(self) -> tuple:
        """The messages of the last fill as the buffers they are written in (refilled by the next
        call): ``(joint_states, internal, internal_named, clock)`` bytearrays, the clock ``None``
        when the run publishes none."""
        return (self._js_buf, self._int_buf, self._nm_buf, self._ck_buf if self._with_clock else None)

    def restamp(self, stamp_ns: int) -> bool:
        """The last fill's messages stamped ``stamp_ns`` in place (:attr:`buffers`), all else as they
        are, when that fill was of a finished shift (whose state no longer changes); False, and
        nothing changed, otherwise. After a fill for ``joint_states`` alone only that message is
        the fill's (the others keep the force and command of the fill before)."""
        if self._final is None:
            return False
        sec, nsec = divmod(stamp_ns, _NS)
        at = self._at
        _pack_stamp(self._js_buf, at[0], sec, nsec)
        _pack_stamp(self._nm_buf, at[1], sec, nsec)
        if self._with_clock:
            _pack_stamp(self._ck_buf, at[2], sec, nsec)
        return True


def load_compiled(stepper) -> None:
    """Load (or compile) the fill's compiled functions now, not in a run's first tick (the first
    call of each costs 0.1-0.3 s); ``stepper``: any stepper whose shift is in progress."""
    w = TickWire("", clock=True)
    w.fill(stepper, 0, 0.0)
    _emit_final(w._js, w._int, w._nm, w._ck, w._lay, 0, w._vals, 0.0, 0.0)


if __name__ == "__main__":  # scripts/setup.sh: compile and cache the fill once
    from synchro_sim import Params, Stepper  # noqa: PLC0415 - only for this entry point
    from synchro_sim_node.diagnostics import load_compiled as load_stats_compiled  # noqa: PLC0415 - only for this entry point

    _st = Stepper(Params())
    _st.step_to(1e-3, 0.0)
    load_compiled(_st)
    load_stats_compiled()  # the loop statistics' percentile kernel, compiled likewise
