"""Compiled entry into a sub-phase: the plastic impact, its energy, and the new sub-phase's events.

Entering a sub-phase (:meth:`synchro_sim.stepper.Stepper._enter`) projects the
state onto the new constraint set, books the kinetic energy the projection
removes and the work of the drive's impulse, then evaluates the new system and
its event functions at the new state. A vibrating run enters some fifty
sub-phase variants (the cone sticks and slips, the chamfer contacts open and
close), and as separate calls from Python (two kinetic energies, the
projection, the evaluation, the event scan) each entry cost more than the
compiled ticks between two of them. :func:`enter` does it in one call, with
the same operations as those calls, so the numbers are the same bit for bit.
:func:`enter_relocked` first takes a shared system's lock-row constants at the
state, and :func:`enter_chamfer` first checks that a chamfer contact being
made is compressive (the impulse of the projection on its row), entering only
if it is (else the stepper enters the contact's open variant).

The kinetic energy is summed as numpy's ``mass @ (v * v)`` is through
OpenBLAS's ddot on a CPU with fused multiply-add (a sequence of fma from
0.0): :func:`kinetic_energy` is the one definition, used by
:meth:`PhaseSystem.kinetic_energy <synchro_sim.dynamics.PhaseSystem.kinetic_energy>`
too, so every path books the same numbers on every machine.
"""
from __future__ import annotations

import numpy as np
from numba import njit, types
from numba.extending import intrinsic

from .kernel import N_PACKED, _split_events, _unpack, evaluate, event_values, project

#: Index of the drive's work in the energy ledger (dynamics.ENERGY_TERMS, which checks it).
DRIVE_WORK = 1


@intrinsic
def _fma(_typingctx, a, b, c):
    """a * b + c rounded once (LLVM's llvm.fma: the hardware instruction, or an exact emulation)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, _signature, args):
        f64 = context.get_value_type(types.float64)
        fnty = type(builder.function.function_type)(f64, [f64, f64, f64])  # llvmlite's ir.FunctionType
        fn = builder.module.declare_intrinsic("llvm.fma", [f64], fnty)
        return builder.call(fn, args)

    return sig, codegen


@njit(cache=True, _nrt=False)
def _kinetic_energy(mass, v):
    s = 0.0
    for i in range(5):
        s = _fma(mass[i], v[i] * v[i], s)
    return 0.5 * s


@njit(cache=True)
def kinetic_energy(mass, v):
    """0.5 sum(mass v^2), J: the squares rounded, then summed by fused multiply-adds in index order."""
    return _kinetic_energy(mass, v)


@njit(cache=True, _nrt=False)
def _relock(fbuf, ibuf, pa, locks, q):
    """This run's ``pa`` and the lock rows' constants a . q into ``fbuf`` (a copy of the shared system's).

    The constants are summed from 0.0 in index order (a zero coefficient adds a +-0.0 that changes no bit
    of the sum, as PhaseSystem.at leaves those terms out). If all equal the shared system's (==), its
    constants stay as they are. Returns whether they all did.
    """
    for i in range(pa.shape[0]):
        fbuf[i] = pa[i]
    m = ibuf[0]
    nf = ibuf[1]
    o = N_PACKED + 25 + 5 + 16 * m + 5 * nf  # where kernel.pack_phase puts c
    same = True
    for r in range(locks.shape[0]):
        s = 0.0
        for i in range(5):
            s += locks[r, 1 + i] * q[i]
        if s != fbuf[o + int(locks[r, 0])]:
            same = False
    if not same:
        for r in range(locks.shape[0]):
            s = 0.0
            for i in range(5):
                s += locks[r, 1 + i] * q[i]
            fbuf[o + int(locks[r, 0])] = s
    return same


@njit(cache=True)
def enter_relocked(t, force, q, v, e, mass, fbuf, ibuf, ebuf, out, g, pa, locks):
    """:func:`enter` into a system whose ``fbuf`` (a copy of the shared one) first receives this run's ``pa`` and
    the lock-row constants at (q) (``locks``: rows [j, a_0 .. a_4] of the lock rows). Returns (impact loss,
    first holding event row or -1, whether the constants were the shared system's)."""
    same = _relock(fbuf, ibuf, pa, locks, q)
    loss, fired = enter(t, force, q, v, e, mass, fbuf, ibuf, ebuf, out, g)
    return loss, fired, same


@njit(cache=True)
def enter(t, force, q, v, e, mass, fbuf, ibuf, ebuf, out, g):
    """Impact into the system (fbuf, ibuf) and its evaluation and events (ebuf) at the new state, in place.

    (q, v) are projected onto the system's constraints; the drive's impulse work
    is added to the ledger ``e``; ``out`` (acc | lam | powers | aux) and ``g``
    receive the evaluation and the event functions at (t, q, v, force).
    Returns (impact loss J: the drive's impulse work minus the change of kinetic
    energy, the first event row that already holds or -1).
    """
    pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S = _unpack(fbuf, ibuf)
    m = lg.shape[0]
    ke_before = _kinetic_energy(mass, v)
    imp = np.empty(m)
    project(t, q, v, pa, G, phi, c, S, imp, np.empty(2 * m))
    ke_after = _kinetic_energy(mass, v)
    # the drive holds the sleeve speed through the impact: its impulse does work
    work = -imp[0] * v[1]
    e[DRIVE_WORK] += work
    evaluate(t, q, v, force, pa, flags, P, pg, L, lg, fj, fkind, fw, out[0:5], out[5:5 + m],
             out[5 + m:14 + m], out[14 + m:17 + m])
    rows, rows2, use_min = _split_events(ebuf)
    event_values(rows, rows2, use_min, q, v, out[5:5 + m], force, g)
    fired = -1
    for r in range(g.shape[0]):
        if g[r] >= 0.0:
            fired = r
            break
    return work - (ke_after - ke_before), fired


@njit(cache=True)
def enter_chamfer(t, force, q, v, e, mass, fbuf, ibuf, ebuf, out, g, pa, locks, relock, j, sense):
    """:func:`enter` (``relock``: :func:`enter_relocked`'s) into a sub-phase that makes a chamfer contact (row
    ``j``), if the bodies approach: when the impulse of the projection on row ``j``, times ``sense``, is tensile
    (< 0), they part and nothing is entered (q, v, e, out and g stay as they were).

    Returns (impact loss, first holding event row or -1, whether the lock rows' constants were the shared
    system's, whether the contact opened, the chamfer row's constant c_j at the state).
    """
    same = True
    if relock:
        same = _relock(fbuf, ibuf, pa, locks, q)
    pa_, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S = _unpack(fbuf, ibuf)
    m = lg.shape[0]
    cj = c[j]
    # the projection on copies of the state: the impulse it takes (PhaseSystem.project's)
    imp = np.empty(m)
    project(t, q.copy(), v.copy(), pa_, G, phi, c, S, imp, np.empty(2 * m))
    if sense * imp[j] < 0.0:
        return 0.0, -1, same, True, cj
    loss, fired = enter(t, force, q, v, e, mass, fbuf, ibuf, ebuf, out, g)
    return loss, fired, same, False, cj
