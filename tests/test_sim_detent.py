"""The detent as an axial force element in series with the cone (docs/model.md, I-21).

Expectations come from the force balance of the spring ring on its flank, from
the sleeve's equation of motion under a zero-order-held force, and from the
energy ledger, not from recorded runs.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from synchro_sim import Params, Stepper, profiles, simulate
from synchro_sim.forces import detent_force, detent_force_coefficients, detent_work

DEG = math.pi / 180.0


def _balance(gamma, mu, radial, sense):
    """Axial force on a spring ring sliding in ``sense`` on a flank at gamma to the axis (2x2 solve).

    Unknowns: the flank's normal force N and the axial force F. The flank pushes the
    ring radially by N cos g and axially by N sin g; friction mu N acts along the flank
    against the sliding. Radial: N cos g - sense mu N sin g = radial; axial:
    F = N sin g + sense mu N cos g.
    """
    a = np.array([[math.cos(gamma) - sense * mu * math.sin(gamma), 0.0],
                  [-(math.sin(gamma) + sense * mu * math.cos(gamma)), 1.0]])
    n, f = np.linalg.solve(a, np.array([radial, 0.0]))
    assert n > 0.0
    return f


@pytest.mark.parametrize("gamma_deg, mu, k, u", [(45, 0.12, 0.0, 0.0), (45, 0.12, 5e4, 3e-4), (5, 0.12, 0.0, 1e-4),
                                                  (30, 0.3, 2e4, 2e-4), (70, 0.2, 1e5, 5e-4), (0, 0.12, 0.0, 0.0)])
@pytest.mark.parametrize("sense", [1.0, -1.0])
def test_force_law_is_the_flank_balance(gamma_deg, mu, k, u, sense):
    p = Params(detent_angle=gamma_deg * DEG, mu_detent=mu, detent_spring_rate=k)
    radial = p.detent_spring_force + k * u * math.tan(p.detent_angle)
    assert detent_force(p, u, sense) == pytest.approx(_balance(p.detent_angle, mu, radial, sense), rel=1e-12)
    f0, kk = detent_force_coefficients(p, sense)
    assert f0 + kk * u == pytest.approx(detent_force(p, u, sense), rel=1e-14)


def test_paper_angle_readings_and_self_locking():
    """gamma = 5 deg from the axis gives 10.5 N; 85 deg (5 deg from the transverse plane) self-locks."""
    assert detent_force(Params(detent_angle=5 * DEG)) == pytest.approx(
        50.0 * (math.tan(5 * DEG) + 0.12) / (1 - 0.12 * math.tan(5 * DEG)))
    assert 10.4 < detent_force(Params(detent_angle=5 * DEG)) < 10.6
    with pytest.raises(ValueError, match="detent_angle.*self-locking"):
        Params(detent_angle=85 * DEG)
    with pytest.raises(ValueError, match="detent_travel"):
        Params(detent_travel=2e-3)


def test_work_is_the_integral_of_the_law():
    p = Params(detent_spring_rate=4e4)
    u0, u1 = 1e-4, 4.5e-4
    xs = np.linspace(u0, u1, 20001)
    f = np.array([detent_force(p, x) for x in xs])
    trapezoid = float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(xs)))
    assert detent_work(p, u0, u1) == pytest.approx(trapezoid, rel=1e-9)


def _run(p, profile, t_end=0.4):
    """Tick by tick at 1 kHz; per sample (t, phase, variant, force held, x_s - x_r - d_alpha, F_cone)."""
    st = Stepper(p)
    rows, k = [], 0
    force = 0.0
    while not st.done and st.t < t_end:
        o = st.outputs()
        rows.append((st.t, st.phase, st._variant, force, o.q[0] - o.q[2] - p.cone_clearance,
                     o.cone_normal_force * math.sin(p.cone_angle)))
        force = profile(st.observation(k))
        st.step_to((k + 1) * 1e-3, force)
        k += 1
    return st, rows


@pytest.mark.parametrize("rate", [0.0, 5e4])
def test_cone_force_in_the_override_is_the_law(rate):
    """While the detent gives way, the cone carries the detent's force F_0 + K u at every sample."""
    p = Params(detent_spring_rate=rate)
    st, rows = _run(p, profiles.PaperProfile())
    slide = [r for r in rows if r[1] == "1f" and r[2] == "override"]
    assert len(slide) >= 5
    for _, _, _, _, u, f_cone in slide:
        assert 0.0 <= u <= p.detent_travel
        assert f_cone == pytest.approx(detent_force(p, u), rel=1e-12)
    # before it gives way the sleeve sits on its seat and the cone carries what the detent passes
    held = [r for r in rows if r[1] == "1f" and r[2] == ""]
    assert held and all(r[4] == pytest.approx(0.0, abs=1e-12) and r[5] < detent_force(p) for r in held)
    # seated: from phase 2 on the cone contact holds u = L_det
    after = [r for r in rows if r[1] == "2"]
    assert after and all(r[4] == pytest.approx(p.detent_travel, abs=1e-12) for r in after)
    e = st.energy
    # the seat is located to 10 ns: the sleeve may pass L_det by its speed times that before it is seated
    assert e["detent_work"] == pytest.approx(detent_work(p, 0.0, p.detent_travel), rel=1e-5)


def test_override_starts_and_ends_when_the_dynamics_say():
    """A ramp F = R t held per 1 ms tick: the override starts in the first tick whose force reaches F_ovr
    (the sleeve is at rest, so the cone's multiplier is the held force), and the sleeve, m u'' = F_k - F_ovr
    (sliding friction off), seats when u = L_det; the seat time follows from piecewise-constant accelerations."""
    p = Params(sleeve_sliding_friction=0.0)
    rate = 2000.0
    prof = profiles.RampProfile(rate=rate, max=400.0)
    st = Stepper(p)
    k, seat = 0, None
    while st.t < 0.1:
        for ev in st.step_to((k + 1) * 1e-3, prof(st.observation(k))):
            if ev.before == "1f":
                seat = ev
        k += 1
    f_ovr = detent_force(p)
    k0 = math.ceil(f_ovr / (rate * 1e-3) - 1e-12)  # first tick whose held force rate * k ms >= F_ovr
    assert st.t_detent_override == pytest.approx(k0 * 1e-3, abs=1e-12)
    # the sleeve's motion from rest at k0 ms, one constant acceleration per tick
    m, h = p.sleeve_axial_mass, 1e-3
    u, v, t, kk = 0.0, 0.0, k0 * h, k0
    while True:
        a = (rate * kk * h - f_ovr) / m
        # solve u + v tau + a tau^2 / 2 = L_det within this tick
        disc = v * v + 2.0 * a * (p.detent_travel - u)
        tau = (-v + math.sqrt(disc)) / a if a > 0 else math.inf
        if tau <= h:
            t_seat = t + tau
            break
        u, v, t, kk = u + v * h + 0.5 * a * h * h, v + a * h, t + h, kk + 1
    assert seat is not None and seat.after == "2"
    assert seat.t == pytest.approx(t_seat, abs=2e-8)
    assert seat.t - st.t_detent_override > 5e-3  # a real force build-up, not a relabel


def test_removed_detent_gives_the_threshold_free_dynamics():
    """F_spr = k = 0 and L_det = 0: 1f lasts zero time, the cone carries the full force from dry contact on,
    and the detent's angle and friction no longer matter (bit for bit)."""
    off = dict(detent_spring_force=0.0, detent_spring_rate=0.0, detent_travel=0.0)
    a = simulate(Params(**off), profiles.PaperProfile())
    b = simulate(Params(**off, detent_angle=20 * DEG, mu_detent=0.3), profiles.PaperProfile())
    t_dry = next(e.t for e in a.events if e.after == "1f")
    t_2 = next(e.t for e in a.events if e.after == "2")
    assert t_2 == t_dry
    assert a.energy["detent_work"] == 0.0
    assert np.array_equal(a.slip, b.slip) and np.array_equal(a.x_s, b.x_s) and a.t_sync == b.t_sync
    # the detent at its defaults costs synchronization time (the cone is held at F_ovr during the override)
    assert simulate(Params(), profiles.PaperProfile()).t_sync > a.t_sync


def test_force_drop_holds_the_sleeve_on_the_flank():
    """The force drops to 50 N (between the slide-back force and F_ovr) during the override: the sleeve stops
    on the flank and the detent holds it there; raised again, it gives way from there and seats. The
    work of the partial overrides adds up to F_ovr L_det, and the ledger closes."""
    p = Params()
    f_ovr, f_back = detent_force(p), detent_force(p, 0.0, -1.0)
    assert f_back < 50.0 < f_ovr

    def schedule(obs):
        if obs.t < 0.0385:
            return min(2000.0 * obs.t, 400.0)
        return 50.0 if obs.t < 0.06 else 150.0

    st, rows = _run(p, schedule, t_end=0.5)
    variants = [(r[1], r[2]) for r in rows if r[1] == "1f"]
    held_again = [r for r in rows if r[1] == "1f" and r[2] == "" and r[4] > 1e-6]
    assert ("1f", "override") in variants and held_again
    u_star = held_again[0][4]
    assert 0.0 < u_star < p.detent_travel
    assert all(r[4] == pytest.approx(u_star, abs=1e-12) for r in held_again)
    assert all(r[5] <= f_ovr + 1e-9 for r in held_again)
    e = st.energy
    assert e["detent_work"] == pytest.approx(f_ovr * p.detent_travel, rel=1e-5)  # seat located to 10 ns
    largest = max(abs(v) for k, v in e.items() if k != "residual")
    assert abs(e["residual"]) <= 1e-6 * largest
    assert st.phase == "engaged"


@pytest.mark.parametrize("kw", [dict(detent_spring_rate=1e5), dict(detent_angle=20 * DEG, mu_detent=0.3),
                                dict(vibration_amplitude=20.0), dict(sleeve_speed=700 * 2 * math.pi / 60,
                                                                     gear_speed_initial=1000 * 2 * math.pi / 60)])
def test_ledger_and_constraints_with_the_detent(kw):
    p = Params(**kw)
    st = Stepper(p)
    prof = profiles.PaperProfile()
    worst, k = 0.0, 0
    while not st.done and k < 2000:
        st.step_to((k + 1) * 1e-3, prof(st.observation(k)))
        worst = max(worst, st.constraint_residual())
        k += 1
    e = st.energy
    largest = max(abs(v) for k, v in e.items() if k != "residual")
    assert abs(e["residual"]) <= 1e-6 * largest, e
    assert worst < 1e-8
    assert e["detent_work"] >= 0.0
