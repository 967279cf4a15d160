"""The compiled sub-phase entry (synchro_sim.entry) against the Python definitions it replaces."""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from synchro_sim import Params, Stepper, entry, profiles
from synchro_sim.assembled import RunSystems, SystemSet
from synchro_sim.dynamics import LockView, PhaseSystem
from synchro_sim.events import EventSpec
from synchro_sim.phases import PhaseEvent, phase_event


def _fma_sum_energy(mass, v) -> float:
    """0.5 sum(m v^2) as entry.kinetic_energy defines it, from exact arithmetic: each square rounded, then each
    m * v^2 + s rounded once (a fused multiply-add), in index order from 0.0."""
    s = 0.0
    for m, x in zip(mass.tolist(), v.tolist()):
        s = float(Fraction(m) * Fraction(x * x) + Fraction(s))
    return 0.5 * s


def test_kinetic_energy_is_a_fused_multiply_add_sum():
    rng = np.random.default_rng(3)
    for _ in range(2000):
        mass = rng.uniform(1e-3, 2.0, 5) * 10.0 ** rng.uniform(-3, 1, 5)
        v = rng.normal(size=5) * 10.0 ** rng.uniform(-3, 3, 5)
        assert entry.kinetic_energy(mass, v) == _fma_sum_energy(mass, v)
    s = PhaseSystem(Params(), "1a", np.zeros(5))
    v = np.array([0.1, 104.7, -0.02, 60.0, 52.3])
    assert s.kinetic_energy(v) == _fma_sum_energy(s.mass, v)
    assert s.kinetic_energy(list(v)) == s.kinetic_energy(v)


def _state_in(p, phase):
    """A stepper of a paper run at its first tick in ``phase``."""
    st = Stepper(p)
    prof = profiles.PaperProfile()
    k = 0
    while st.phase != phase:
        st.step_to((k + 1) * 1e-3, prof(st.observation(k)))
        k += 1
        assert not st.done
    return st


@pytest.mark.parametrize("phase", ["2", "3a", "4"])
def test_enter_is_the_separate_calls_it_replaces(phase):
    """entry.enter: the projection, the drive's impulse work, the kinetic energies, the evaluation and the
    event values as PhaseSystem.project, kinetic_energy, evaluate and EventSpec.values give them."""
    p = Params(vibration_amplitude=5.0, vibration_phase=0.4)
    st = _state_in(p, phase)
    s, spec = st._sys, st._spec
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = st._q + rng.normal(size=5) * 1e-6
        v = st._v + rng.normal(size=5) * 1e-2
        e = rng.normal(size=9)
        qn, vn, imp = s.project(st.t, q, v)
        work = -float(imp[0]) * float(vn[1])
        loss = work - (s.kinetic_energy(vn) - s.kinetic_energy(v))
        acc, lam, powers, aux = s.evaluate(st.t, qn, vn, st.force)
        g = spec.values(qn, vn, lam, st.force)
        out, g_out = np.empty(17 + s.m), np.empty(spec.n)
        e_out = e.copy()
        got_loss, fired = entry.enter(st.t, st.force, q, v, e_out, s.mass, s.fbuf, s.ibuf, spec.ebuf, out, g_out)
        assert q.tobytes() == qn.tobytes() and v.tobytes() == vn.tobytes()
        assert got_loss == loss
        expect_e = e.copy()
        expect_e[1] += work
        assert e_out.tobytes() == expect_e.tobytes()
        assert out.tobytes() == np.concatenate([acc, lam, powers, aux]).tobytes()
        np.testing.assert_allclose(g_out, g, rtol=1e-12, atol=1e-9)  # a matrix product there, a loop here
        assert fired == next((r for r, x in enumerate(g_out) if x >= 0.0), -1)


@pytest.mark.parametrize("phase, variant", [("3a", ""), ("3b", ""), ("4", ""), ("2", "stuck")])
def test_relocked_entry_is_at_for_run(phase, variant):
    """A lock-row system entered through its LockView is, attribute for attribute and bit for bit, what
    ``for_run(...).at(q)`` makes of it."""
    base_p = Params()
    run_p = base_p.replace(vibration_amplitude=5.0, vibration_phase=1.1)
    q0 = np.array([1e-3, 0.2, 2e-4, -0.05, 0.3])
    base = PhaseSystem(base_p, phase, q0, variant=variant, flank=-1.0)
    assert base.lock_rows.shape[0] >= 1
    run = RunSystems(run_p, SystemSet())
    view = run.entry_view(base)
    assert isinstance(view, LockView)
    spec = EventSpec(base_p, phase, variant, base.names, cone="stuck" if phase != "2" else "stuck-blocked")
    rng = np.random.default_rng(2)
    for q in [q0.copy(), *(q0 + rng.normal(size=(10, 5)) * [1e-4, 3.0, 1e-4, 3.0, 3.0])]:
        expect = base.for_run(run_p, view.pa, view.pa_bytes).at(q)
        v = np.array([0.01, 104.7, 0.0, 80.0, 60.0])
        fbuf = base.fbuf.copy()
        out, g = np.empty(17 + base.m), np.empty(spec.n)
        _, _, same = entry.enter_relocked(0.1, 100.0, q.copy(), v, np.zeros(9), base.mass, fbuf, base.ibuf,
                                          spec.ebuf, out, g, view.pa, base.lock_rows)
        got = view.settle(fbuf, same)
        assert same == (expect is base or expect.c is base.c)
        assert got.fbuf.tobytes() == expect.fbuf.tobytes()
        assert got.c.tobytes() == expect.c.tobytes() and got.pa.tobytes() == expect.pa.tobytes()
        assert got.p is run_p and got._lock_constants() == expect._lock_constants()
        assert got.at(q + 1e-3).fbuf.tobytes() == expect.at(q + 1e-3).fbuf.tobytes()


@pytest.mark.parametrize("phase, name", [("3a", "chamfer"), ("3b", "engaging_chamfer")])
def test_chamfer_entry_is_the_approach_check_and_the_entry(phase, name):
    """entry.enter_chamfer: the projection's impulse on the chamfer row decides (as PhaseSystem.at and
    project give it) whether the contact closes; if it does, the entry is enter_relocked's (or enter's for
    a system without lock rows) bit for bit, if it opens nothing but the returned constant is made."""
    base_p = Params()
    run_p = base_p.replace(vibration_amplitude=5.0, vibration_phase=1.1)
    q0 = np.array([1e-3, 0.2, 2e-4, -0.05, 0.3])
    rng = np.random.default_rng(4)
    n_open = n_closed = 0
    for cone in ("stuck", "slipping"):
        base = PhaseSystem(base_p, phase, q0, cone_state=cone, flank=-1.0)
        j = base.names.index(name)
        run = RunSystems(run_p, SystemSet())
        view = run.entry_view(base)
        locked = isinstance(view, LockView)
        spec = EventSpec(base_p, phase, "", base.names, cone=cone, flank=-1.0)
        for sense in (1.0, -1.0):
            for _ in range(8):
                q = q0 + rng.normal(size=5) * [1e-4, 3.0, 1e-4, 3.0, 3.0]
                v = np.array([0.01, 104.7, 0.0, 80.0, 60.0]) + rng.normal(size=5) * [0.05, 1.0, 0.05, 5.0, 5.0]
                e = rng.normal(size=9)
                s = view.at(q)
                imp = s.project(0.1, q, v)[2]
                opens = sense * imp[j] < 0.0
                # the reference: the separate entry of the same system, on copies
                q_ref, v_ref, e_ref = q.copy(), v.copy(), e.copy()
                out_ref, g_ref = np.full(17 + base.m, np.nan), np.full(spec.n, np.nan)
                fbuf_ref = base.fbuf.copy() if locked else s.fbuf
                if locked:
                    ref = entry.enter_relocked(0.1, 100.0, q_ref, v_ref, e_ref, base.mass, fbuf_ref, base.ibuf,
                                               spec.ebuf, out_ref, g_ref, view.pa, base.lock_rows)
                else:
                    ref = entry.enter(0.1, 100.0, q_ref, v_ref, e_ref, s.mass, s.fbuf, s.ibuf, spec.ebuf,
                                      out_ref, g_ref)
                out, g = np.full(17 + base.m, np.nan), np.full(spec.n, np.nan)
                q_got, v_got, e_got = q.copy(), v.copy(), e.copy()
                fbuf = base.fbuf.copy() if locked else s.fbuf
                pa = view.pa if locked else s.pa
                loss, fired, same, opened, cj = entry.enter_chamfer(
                    0.1, 100.0, q_got, v_got, e_got, s.mass, fbuf, s.ibuf, spec.ebuf, out, g, pa, s.lock_rows,
                    locked, j, sense)
                assert opened == opens
                assert cj == s.c.item(j)
                assert fbuf.tobytes() == s.fbuf.tobytes()  # this run's pa and the lock constants at q
                if opens:
                    n_open += 1
                    assert q_got.tobytes() == q.tobytes() and v_got.tobytes() == v.tobytes()
                    assert e_got.tobytes() == e.tobytes() and np.isnan(out).all() and np.isnan(g).all()
                else:
                    n_closed += 1
                    assert (loss, fired) == ref[:2] and (not locked or same == ref[2])
                    for got, want in ((q_got, q_ref), (v_got, v_ref), (e_got, e_ref), (out, out_ref), (g, g_ref)):
                        assert got.tobytes() == want.tobytes()
    assert n_open and n_closed


def test_phase_event_is_a_phase_event():
    made = phase_event(0.25, "2", "3a", "slip = 0")
    assert type(made) is PhaseEvent
    assert made == PhaseEvent(0.25, "2", "3a", "slip = 0")
    assert hash(made) == hash(PhaseEvent(0.25, "2", "3a", "slip = 0"))
    assert repr(made) == repr(PhaseEvent(0.25, "2", "3a", "slip = 0"))
    with pytest.raises(AttributeError):
        made.t = 0.0


def test_final_outputs_are_those_at_the_end():
    """The outputs of a finished shift, built when first asked for, are the quantities at its last instant:
    the effort M qdd + Phi_q^T lambda (with the drive torque on theta_s) of the last system at the final
    state and force, the sample's multipliers, and the cone heat of the ledger."""
    p = Params(vibration_amplitude=5.0, vibration_phase=0.4)
    st = Stepper(p)
    prof = profiles.PaperProfile()
    k = 0
    while not st.done:
        st.step_to((k + 1) * 1e-3, prof(st.observation(k)))
        k += 1
    row = st.sample_row()
    assert row[2] is st.sample_row()[2]  # the stored final sample, not a new one each time
    assert row[0] == st.t  # the sample's time moves on; its quantities are those at the end
    s = st._sys
    acc, lam, _, _ = s.evaluate(st.t_engaged, st._q, st._v, st.force)
    effort = s.mass * acc + s.phi_q.T @ lam
    effort[1] += -lam[0]
    out = st.outputs()
    assert out.engaged and out.t == st.t > st.t_engaged
    assert out.q.tobytes() == st._q.tobytes() and out.qd.tobytes() == st._v.tobytes()
    assert out.effort.tobytes() == effort.tobytes()
    assert out.lambdas[s.slot_index].tobytes() == lam.tobytes()
    assert out.cone_friction_work == st.cone_friction_work > 0.0
    wire = st.wire_sample()
    assert wire[12].tobytes() == effort.tobytes() and wire[13] == out.cone_friction_work
    assert wire[14] == out.cone_temperature
