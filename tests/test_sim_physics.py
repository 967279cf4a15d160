"""Physics of synchro_sim against analytic limits and the paper's trends."""
from __future__ import annotations

import math

import numpy as np
import pytest

from synchro_sim import PHASES, Params, Stepper, profiles, simulate
from synchro_sim.forces import squeeze_film_coefficient
from synchro_sim.params import DEG
from synchro_sim.studies import vibration_phases, vibration_point
from simutil import stepped_paper_run

LOSSLESS = dict(gear_splash_loss=0.0, sleeve_splash_loss=0.0, ring_drag_loss=0.0,
                sleeve_sliding_friction=0.0, ring_sliding_friction=0.0)
#: The start of the modified layout (Fig. 9): the ring rides with the sleeve, centred in its clearance.
RING_WITH_SLEEVE = dict(ring_slip_fraction_initial=1.0, ring_index_start=0.0, presync_force=0.0)


@pytest.fixture(scope="module")
def baseline():
    return simulate(Params(), profiles.PaperProfile())


def phase_slice(res, name):
    span = next(s for s in res.phases if s.name == name)
    sel = (res.t > span.t_start) & (res.t < span.t_end)
    return span, sel


def test_baseline_visits_every_subphase_in_order(baseline):
    assert [s.name for s in baseline.phases] == list(PHASES)
    assert all(s.duration > 0 for s in baseline.phases), baseline.phase_table()
    assert baseline.feasible and baseline.t_sync is not None and baseline.t_engaged > baseline.t_sync
    assert baseline.phases[-1].t_end == pytest.approx(baseline.t_engaged)
    # and from the ring-with-sleeve start (the modified layout's)
    other = simulate(Params(**RING_WITH_SLEEVE), profiles.PaperProfile())
    assert [s.name for s in other.phases] == list(PHASES)
    assert all(s.duration > 0 for s in other.phases), other.phase_table()


def test_baseline_energy_ledger_closes(baseline):
    e = baseline.energy
    largest = max(abs(v) for k, v in e.items() if k != "residual")
    assert abs(e["residual"]) <= 1e-6 * largest
    # every dissipation term is a loss
    for k in ("splash_loss", "squeeze_film_loss", "viscous_torque_loss", "mixed_friction_loss",
              "cone_friction_loss", "chamfer_friction_loss", "impact_loss"):
        assert e[k] >= -1e-12, k


def test_constraints_hold_throughout_baseline():
    st, worst = stepped_paper_run(Params())
    assert st.phase == "engaged"
    assert worst < 1e-8


def test_cone_torque_law_in_main_synchronization():
    p = Params(**LOSSLESS)
    res = simulate(p, profiles.RampProfile(rate=2000.0, max=500.0))
    _, sel = phase_slice(res, "2")
    # sample k shows the contact forces under the force held until t_k: the previous command
    held = np.concatenate([[0.0], res.shift_force[:-1]])
    expected = p.mu_cone * held[sel] * p.cone_radius / math.sin(p.cone_angle)
    # sleeve at rest on the blocked ring: the whole shift force loads the cone
    np.testing.assert_allclose(res.cone_torque[sel], expected, rtol=1e-9)


def test_constant_force_main_sync_matches_rigid_body_limit():
    # a 600 N step at t = 0 outruns the presynchronizer (the film carries the ring onto the gear
    # chamfers before it has indexed), so the ring starts indexed-ready, riding with the sleeve
    p = Params(**LOSSLESS, **RING_WITH_SLEEVE, ring_inertia=1e-6)
    force = 600.0
    res = simulate(p, profiles.StepProfile(force))
    span = next(s for s in res.phases if s.name == "2")
    i0 = np.searchsorted(res.t, span.t_start, side="right")
    d_omega = res.slip[i0 - 1]  # slip where main synchronization starts (gear speed is held before)
    torque = p.mu_cone * force * p.cone_radius / math.sin(p.cone_angle)
    assert span.duration == pytest.approx(p.gear_inertia * d_omega / torque, rel=0.01)
    assert res.energy["cone_friction_loss"] == pytest.approx(0.5 * p.gear_inertia * d_omega ** 2, rel=0.01)


def critical_chamfer_angle(p: Params) -> float:
    """Chamfer angle at which cone torque equals index torque (blocking limit)."""
    c = p.mu_cone * p.cone_radius / (math.sin(p.cone_angle) * p.chamfer_radius)
    return math.atan((1.0 - c * p.mu_chamfer) / (c + p.mu_chamfer))


def test_blocking_limit_separates_synchronization_from_clash():
    beta_c = critical_chamfer_angle(Params())
    ok = simulate(Params(chamfer_angle=beta_c + 1 * DEG), profiles.PaperProfile())
    assert ok.feasible and ok.clash is None
    bad = simulate(Params(chamfer_angle=beta_c - 1 * DEG), profiles.PaperProfile())
    assert not bad.feasible
    assert bad.clash is not None and bad.t_sync is None
    assert bad.clash.slip > 1.0  # it clashed with real slip, not at synchronization
    assert bad.phase[-1] == "clash"


def test_too_little_cone_friction_clashes():
    p = Params(mu_cone=0.02)
    assert p.blocking_ratio < 1
    res = simulate(p, profiles.PaperProfile())
    assert res.clash is not None and not res.feasible


def test_upshift_synchronizes_and_engages():
    p = Params(gear_speed_initial=1300 * 2 * math.pi / 60)
    res = simulate(p, profiles.PaperProfile())
    assert [s.name for s in res.phases] == list(PHASES)
    assert res.feasible
    assert res.slip[0] < 0 and abs(res.qd[-1, 4] - res.qd[-1, 1]) < 1e-6


def test_convergence_in_the_step():
    a = simulate(Params(), profiles.PaperProfile(), dt_max=5e-4)
    b = simulate(Params(), profiles.PaperProfile(), dt_max=2.5e-4)
    assert abs(a.t_sync - b.t_sync) < 1e-3 * b.t_sync
    # state events are located, not stepped over: their times agree far below 1 us
    for ea, eb in zip(a.events, b.events):
        assert ea.after == eb.after
        assert abs(ea.t - eb.t) < 1e-6, (ea, eb)


def test_determinism_bit_identical():
    a = simulate(Params(vibration_amplitude=5.0, vibration_phase=1.3), profiles.PaperProfile())
    b = simulate(Params(vibration_amplitude=5.0, vibration_phase=1.3), profiles.PaperProfile())
    assert np.array_equal(a.q, b.q) and np.array_equal(a.qd, b.qd) and a.t_sync == b.t_sync


def t_sync(**kw):
    prof = kw.pop("profile", profiles.PaperProfile())
    return simulate(Params(**kw), prof).t_sync


def test_trend_cone_angle_and_friction():
    by_angle = [t_sync(cone_angle=a * DEG) for a in (6, 7, 8, 10)]
    assert all(x < y for x, y in zip(by_angle, by_angle[1:]))
    by_mu = [t_sync(mu_cone=m) for m in (0.12, 0.15, 0.17, 0.2)]
    assert all(x > y for x, y in zip(by_mu, by_mu[1:]))


def test_trend_force_max_and_rate():
    by_max = [t_sync(profile=profiles.PaperProfile(max=f)) for f in (200, 250, 300, 380)]
    assert all(x > y for x, y in zip(by_max, by_max[1:]))
    by_rate = [t_sync(profile=profiles.PaperProfile(rate=r, max=800)) for r in (1000, 2000, 4000)]
    assert all(x > y for x, y in zip(by_rate, by_rate[1:]))


def test_vibration_brings_the_first_zero_slip_forward_and_sync_follows_it():
    """The vibration's trough touches the gear speed earlier the larger A; t_sync is never before it."""

    phases = vibration_phases(12, seed=1)
    base = simulate(Params(), profiles.PaperProfile())
    small = vibration_point(Params(), profiles.PaperProfile(), 100.0, 5.0, phases, progress=False)
    large = vibration_point(Params(), profiles.PaperProfile(), 100.0, 20.0, phases, progress=False)
    for out in (small, large):
        assert np.all(np.isfinite(out["t_first_zero_slip"]))
        synced = np.isfinite(out["t_sync"])
        assert np.all(out["t_sync"][synced] >= out["t_first_zero_slip"][synced])
        # synchronized only if engaged without a clash (a ring that passed while the cone slipped forced
        # the blocker: engaged, but not synchronized)
        assert np.all(out["engaged"][synced] == 1.0)
        assert np.all(out["engaged"] + out["clash"] <= 1.0)
    assert base.t_first_zero_slip == base.t_sync  # without vibration the first stick is the final one
    assert base.t_sync > small["t_first_zero_slip"].mean() > large["t_first_zero_slip"].mean()
    assert small["t_first_zero_slip"].std() > 0  # the phase shift matters
    assert small["stick_slip_transitions"].min() > 0 and base.stick_slip_transitions == 0


def test_step_to_reports_events_and_rejects_bad_input():
    st = Stepper(Params())
    with pytest.raises(ValueError, match="finite"):
        st.step_to(1e-3, float("nan"))
    with pytest.raises(ValueError, match=">= 0"):
        st.step_to(1e-3, -1.0)
    events = st.step_to(0.03, 10.0)
    assert events and events[0].before == "1a" and events[0].after == "1b"
    with pytest.raises(ValueError, match="before the current time"):
        st.step_to(0.005, 100.0)
    st.reset(Params(mu_cone=0.12))
    assert st.t == 0.0 and st.phase == "1a" and st.params.mu_cone == 0.12


def test_film_laws_in_viscous_and_mixed_friction():
    """1c-1e: narrow-band squeeze film and Petroff torque on the normal gap h_n = s sin(alpha).

    1c: the film carries the ring, m_r x_r'' = F_film - ring sliding friction.
    1d/1e cone torque = Petroff shear torque + mu * asperity share * film load * r_c / sin(alpha).
    """
    p = Params()
    st = Stepper(p)
    seen = {"1c": 0, "1d": 0, "1e": 0}
    k = 0
    sa = math.sin(p.cone_angle)
    eta = p.film_viscosity
    while st.phase not in ("1f", "2") and k < 100000:
        k += 1
        st.step_to(k * 2e-5, min(2000.0 * k * 2e-5, 400.0))  # 50 kHz control: samples inside 1d and 1e
        o = st.outputs()
        if o.phase not in seen:
            continue
        seen[o.phase] += 1
        gap = p.cone_clearance - (o.q[0] - o.q[2])
        h = max(gap, p.mixed_clearance)
        d_omega = o.qd[1] - o.qd[3]
        viscous = 2 * math.pi * eta * p.cone_radius ** 3 * p.cone_length * d_omega / (h * sa)
        film_load = o.cone_normal_force * sa
        squeeze = 2 * math.pi * eta * p.cone_radius * p.cone_length ** 3 / (h ** 3 * sa)
        assert film_load == pytest.approx(squeeze * (o.qd[0] - o.qd[2]), rel=1e-9)
        if o.phase == "1c":
            friction = p.ring_sliding_friction * math.tanh(o.qd[2] / p.sliding_velocity_scale)
            assert o.effort[2] == pytest.approx(film_load - friction, rel=1e-9)
        share = 0.0 if o.phase != "1e" else min(max(1.0 - gap / p.mixed_clearance, 0.0), 1.0)
        mixed = p.mu_cone * share * film_load * p.cone_radius / sa
        assert o.cone_torque == pytest.approx(viscous + mixed, rel=1e-9)
    assert seen["1c"] > 5 and seen["1d"] > 2 and seen["1e"] > 5


def test_squeeze_law_on_the_normal_gap_is_8_times_the_axial_one():
    """2 pi eta r_c b^3 / (s^3 sin a) over 16 pi eta sin a r_c (b/s)^3 = 1 / (8 sin^2 a) = 8.4 at 7 deg."""

    p = Params()
    s = 1e-3
    old = 16 * math.pi * p.film_viscosity * math.sin(p.cone_angle) * p.cone_radius * (p.cone_length / s) ** 3
    assert squeeze_film_coefficient(p, s) / old == pytest.approx(1 / (8 * math.sin(p.cone_angle) ** 2), rel=1e-12)
    assert 8.3 < squeeze_film_coefficient(p, s) / old < 8.5


def test_too_little_force_after_release_reblocks_instead_of_sliding_back():
    """With 2 N held after blocker release the gear's drag pushes the ring back onto its index."""
    st = Stepper(Params())
    prof = profiles.PaperProfile()
    k, lowest = 0, math.inf
    while not st.done and st.t < 0.6:
        late = st.phase in ("3a", "3b", "3c", "4")
        st.step_to((k + 1) * 1e-3, 2.0 if late or st.t_sync else prof(st.observation(k)))
        if st.t_sync is not None:
            lowest = min(lowest, st.q[2])
        k += 1
    p = st.params
    assert st.reblocks >= 1
    assert lowest >= p.chamfer_clearance - 1e-9  # the ring never passes back behind its blocking position
    e = st.energy
    assert e["chamfer_friction_loss"] >= 0.0
    assert abs(e["residual"]) <= 1e-6 * max(abs(v) for n, v in e.items() if n != "residual")


def test_engaging_with_slip_is_a_clash():
    res = simulate(Params(engagement_slip_max=0.5), profiles.PaperProfile())
    # the cone stuck at zero slip, but a run that clashes is not synchronized
    assert res.t_first_zero_slip is not None and res.t_sync is None
    assert res.clash is not None and not res.feasible
    assert any("engaging teeth" in ev.reason for ev in res.events)
    assert abs(res.clash.slip) > 0.5


def test_substep_resolves_high_frequency_vibration():
    p = Params(vibration_amplitude=5.0, vibration_frequency=2000.0, vibration_phase=0.4)
    coarse = simulate(p, profiles.PaperProfile(), dt_max=5e-4, stop_at_sync=True)
    fine = simulate(p, profiles.PaperProfile(), dt_max=2e-5, stop_at_sync=True)
    assert coarse.t_first_zero_slip == pytest.approx(fine.t_first_zero_slip, rel=1e-3)
