"""The compiled substep loop: what it saves must not change a bit.

kernel.advance takes over the evaluation it is given (or the one the previous
substep made at its end) as the first RK4 stage instead of repeating it. These
tests run the same substeps with and without that, from states of real runs
(a shaft that vibrates, where the sleeve's acceleration makes the time matter,
and one that does not), through substeps that end in an event search, and
compare the bits.
"""
from __future__ import annotations

import numpy as np
import pytest

from synchro_sim import Params, Stepper, kernel, profiles
from synchro_sim.stepper import EVENT_TOL


def states(p, n_ticks=400):
    """Stepper snapshots at every tick of a paper-profile run, with the force of the next tick."""
    st = Stepper(p)
    prof = profiles.PaperProfile()
    out = []
    for k in range(n_ticks):
        if st.done:
            break
        f = prof(st.observation(k))
        out.append((st.t, (k + 1) * 1e-3, f, st._sys, st._spec, st._q.copy(), st._v.copy(), st._e.copy(),
                    st._g.copy() if len(st._g) else np.zeros(0)))
        st.step_to((k + 1) * 1e-3, f)
    return out


def run_advance(snap, fresh, n):
    """kernel.advance from a snapshot; the evaluation at the start is made first when ``fresh`` says so.

    EVAL_STATE: it is made at another time (what the kernel may take over only when that does not matter).
    """
    t0, t1, f, s, spec, q, v, e, g = snap
    q, v, e, g = q.copy(), v.copy(), e.copy(), g.copy()
    pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S = kernel._unpack(s.fbuf, s.ibuf)
    rows, rows2, use_min = kernel._split_events(spec.ebuf)
    m = lg.shape[0]
    out = np.full(17 + m, np.nan)
    acc, lam, pw, aux = out[0:5], out[5:5 + m], out[5 + m:14 + m], out[14 + m:17 + m]
    if fresh != kernel.EVAL_NONE:
        t_eval = t0 if fresh == kernel.EVAL_EXACT else t0 + 0.37e-3
        kernel.evaluate(t_eval, q, v, f, pa, flags, P, pg, L, lg, fj, fkind, fw, acc, lam, pw, aux)
    scratch = kernel.advance_scratch(g.shape[0], m)
    scratch.fill(np.nan)  # nothing left over from an earlier call can pass for a stage
    res = kernel.advance(t0, t1, n, q, v, e, g, f, pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S, rows,
                         rows2, use_min, EVENT_TOL, out, scratch, fresh)
    return res[:2], [x.tobytes() for x in (q, v, e, g, out)]


CASES = {"steady shaft": Params(), "vibrating shaft": Params(vibration_amplitude=20.0, vibration_phase=1.3)}


@pytest.mark.parametrize("name", CASES)
def test_taking_over_the_first_stage_changes_no_bit(name):
    p = CASES[name]
    snaps = [s for s in states(p) if len(s[8])]
    fired = 0
    for snap in snaps:
        for n in (1, 3):
            ref = run_advance(snap, kernel.EVAL_NONE, n)  # every stage evaluated, except within a substep run
            fired += ref[0][1] >= 0
            assert run_advance(snap, kernel.EVAL_EXACT, n) == ref
            # taken over only if the shaft does not vibrate (then the time does not enter the right-hand side)
            assert run_advance(snap, kernel.EVAL_STATE, n) == ref
    assert fired >= 3  # the event search was part of it


def test_advance_without_an_event_is_the_public_rk4_substep():
    """advance's n substeps are n calls of kernel.rk4 (which evaluates every stage), bit for bit."""
    p = Params(vibration_amplitude=5.0, vibration_phase=0.7)
    n_checked = 0
    for snap in states(p, 150):
        (t, fired), bits = run_advance(snap, kernel.EVAL_NONE, 4)
        if fired >= 0:
            continue
        t0, t1, f, s, spec, q, v, e, g = snap
        pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S = kernel._unpack(s.fbuf, s.ibuf)
        m = lg.shape[0]
        out = np.empty(17 + m)
        h = (t1 - t0) / 4
        tk = t0
        for k in range(4):
            qn, vn, en = np.empty(5), np.empty(5), np.empty(9)
            kernel.rk4(tk, q, v, e, h, f, pa, flags, P, pg, L, lg, fj, fkind, fw, G, phi, c, S, qn, vn, en,
                       out[0:5], out[5:5 + m], out[5 + m:14 + m], out[14 + m:17 + m], np.empty(kernel.WORK_SIZE))
            q, v, e = qn, vn, en
            tk = t1 if k == 3 else tk + h
        assert t == tk
        assert bits[:3] == [x.tobytes() for x in (q, v, e)]
        assert bits[4] == out.tobytes()
        n_checked += 1
    assert n_checked > 100
