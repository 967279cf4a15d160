"""Thermal load of the cone (docs/model.md, section 11) against heat-balance and conduction formulas."""
from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from synchro_sim import Params, Stepper, profiles, simulate
from synchro_sim.cli import main
from synchro_sim.shiftcycle import CYCLE_COLUMNS, shift_cycle
from synchro_msgs_py.conversions import internal_values
from synchro_msgs_py.internal import INTERNAL_INDEX
from synchro_sim.thermal import (
    CONE_ENERGY_TERMS,
    DIRECT_MAX,
    cone_thermal,
    LINING_LIMITS,
    contact_temperature,
    friction_area,
)

LOSSLESS = dict(gear_splash_loss=0.0, sleeve_splash_loss=0.0, ring_drag_loss=0.0,
                sleeve_sliding_friction=0.0, ring_sliding_friction=0.0)


@pytest.fixture(scope="module")
def baseline():
    return simulate(Params(), profiles.PaperProfile())


def test_contact_temperature_of_a_semi_infinite_body():
    e = 13000.0
    t = np.linspace(0.0, 0.2, 2001)
    q = np.full_like(t, 2.0e5)
    # constant flux: 2 q sqrt(t / pi) / e (Carslaw & Jaeger, semi-infinite solid)
    np.testing.assert_allclose(contact_temperature(t, q, e), 2 * 2.0e5 * np.sqrt(t / math.pi) / e, rtol=1e-12,
                               atol=1e-12)
    # flux switched off at t1: superposition of +q from 0 and -q from t1
    t1 = 0.1
    q_off = np.where(t < t1 - 1e-12, 2.0e5, 0.0)
    expected = 2 * 2.0e5 / (e * math.sqrt(math.pi)) * (np.sqrt(t) - np.sqrt(np.maximum(t - t1, 0.0)))
    np.testing.assert_allclose(contact_temperature(t, q_off, e), expected, rtol=1e-9, atol=1e-9)


def test_main_synchronization_heat_is_half_j_delta_omega_squared():
    """Losses off, constant force: in 1f-2 the ring turns with the gear (generic layout), so between two
    instants the cone dissipates (I_g + I_r)(slip_a^2 - slip_b^2)/2 and the slip falls at T_c / (I_g + I_r)."""
    p = Params(**LOSSLESS)
    force = 200.0  # reached at 0.1 s by a 2 kN/s ramp, which the presynchronizer follows
    st = Stepper(p)
    rows = []
    k = 0
    while not st.done and k < 2000:
        st.step_to((k + 1) * 1e-3, min(2000.0 * k * 1e-3, force))
        k += 1
        rows.append((st.phase, st.t, float(st.qd[1] - st.qd[4]), st.energy["cone_friction_loss"]))
    assert st.phase == "engaged"
    main_sync = [r for r in rows if r[0] == "2" and r[1] > 0.1 + 1e-9]
    assert len(main_sync) > 20
    (_, ta, sa, ea), (_, tb, sb, eb) = main_sync[0], main_sync[-1]
    j_eff = p.gear_inertia + p.ring_inertia
    assert eb - ea == pytest.approx(0.5 * j_eff * (sa ** 2 - sb ** 2), rel=1e-6)
    torque = p.mu_cone * force * p.cone_radius / math.sin(p.cone_angle)
    assert sa - sb == pytest.approx(torque * (tb - ta) / j_eff, rel=1e-6)


def test_sampled_friction_power_integrates_to_the_ledger(baseline):
    ledger = sum(baseline.energy[k] for k in CONE_ENERGY_TERMS)
    sampled = cone_thermal(baseline.params, baseline.t, baseline.friction_power).friction_work
    assert sampled == pytest.approx(ledger, rel=0.02)
    assert baseline.thermal.friction_work == pytest.approx(ledger, rel=1e-12)
    area = 2 * math.pi * baseline.params.cone_radius * baseline.params.cone_length
    assert friction_area(baseline.params) == pytest.approx(area)
    assert baseline.cone_friction_work_per_area == pytest.approx(ledger / area, rel=1e-12)
    assert baseline.cone_peak_power_per_area == pytest.approx(np.abs(baseline.friction_power).max() / area)


def test_lumped_temperatures_are_q_over_m_c():
    p = Params(cone_heat_share_ring=0.3, ring_thermal_mass=0.4, ring_specific_heat=380.0, gear_thermal_mass=0.8,
               gear_specific_heat=460.0)
    res = simulate(p, profiles.PaperProfile())
    q = sum(res.energy[k] for k in CONE_ENERGY_TERMS)
    assert q > 50.0
    assert res.cone_temperature_rise == pytest.approx(0.3 * q / (0.4 * 380.0), rel=1e-12)
    th = res.thermal
    # the heat is all accounted for
    assert 0.4 * 380.0 * th.temperature_rise + 0.8 * 460.0 * th.gear_temperature_rise == pytest.approx(q, rel=1e-12)
    # the contact temperature rises well above the bulk within a shift (the heat has no time to spread)
    assert res.cone_flash_temperature_max > 3 * res.cone_temperature_rise


def test_json_reports_the_thermal_figures(baseline, tmp_path):
    d = baseline.to_json_dict()
    json.dumps(d)
    for key in ("cone_friction_work_per_area", "cone_peak_power_per_area", "cone_temperature_rise",
                "cone_flash_temperature_max"):
        assert d[key] == getattr(baseline, key)
    limits = d["cone_lining_limits_exceeded"]
    for name, (w, pw) in LINING_LIMITS.items():
        beyond = d["cone_friction_work_per_area"] > w or d["cone_peak_power_per_area"] > pw
        assert (name in limits) == beyond
    # five times the gear inertia: five times the work, beyond the brass limit
    heavy = simulate(Params(gear_inertia=1.0), profiles.PaperProfile())
    assert heavy.cone_friction_work_per_area > LINING_LIMITS["brass"][0]
    assert "brass" in heavy.thermal.limits_exceeded()


def test_temperature_coefficient_default_leaves_the_paper_run_unchanged(baseline):
    warm = simulate(Params(cone_temperature_start=80.0), profiles.PaperProfile())
    assert warm.t_sync == baseline.t_sync
    assert warm.energy == baseline.energy


def test_temperature_coefficient_scales_mu():
    c, dt = -0.002, 50.0
    hot = simulate(Params(mu_cone_temperature_coefficient=c, cone_temperature_start=dt), profiles.PaperProfile())
    same = simulate(Params(mu_cone=0.17 * (1 + c * dt)), profiles.PaperProfile())
    assert hot.params.cone_mu == pytest.approx(0.17 * (1 + c * dt), rel=1e-15)
    assert hot.t_sync == pytest.approx(same.t_sync, rel=1e-9)
    # a slipperier hot cone synchronizes later
    assert hot.t_sync > simulate(Params(), profiles.PaperProfile()).t_sync


def test_repeated_shifts_cool_exponentially():
    p = Params(cone_cooling_time_constant=5.0)
    interval = 3.0
    cycle = shift_cycle(p, profiles.PaperProfile(), 4, interval)
    rises = [s.ring_temperature_end - s.ring_temperature_start for s in cycle.shifts]
    # mu does not depend on temperature by default, so every shift heats the ring alike
    np.testing.assert_allclose(rises, rises[0], rtol=1e-12)
    duration = simulate(p, profiles.PaperProfile()).t[-1]
    r = math.exp(-(interval - duration) / 5.0)
    for k, s in enumerate(cycle.shifts):
        expected = rises[0] * sum(r ** j for j in range(1, k + 1))
        assert s.ring_temperature_start == pytest.approx(expected, rel=1e-12, abs=1e-15)
        assert s.t_start == pytest.approx(k * interval)
    with pytest.raises(ValueError, match="longer than the interval"):
        shift_cycle(p, profiles.PaperProfile(), 2, 0.1)


def test_repeated_shifts_with_temperature_dependent_mu_drift():
    tau, interval = 1.0, 1.0
    p = Params(mu_cone_temperature_coefficient=-0.005, cone_temperature_start=20.0, gear_inertia=1.0,
               cone_cooling_time_constant=tau)
    cycle = shift_cycle(p, profiles.PaperProfile(), 3, interval)
    s = cycle.shifts
    assert s[0].ring_temperature_start == 20.0
    for a, b in zip(s, s[1:]):
        assert b.ring_temperature_start == pytest.approx(
            a.ring_temperature_end * math.exp(-(interval - a.duration) / tau), rel=1e-12)
    for x in s:
        assert x.mu_cone_effective == pytest.approx(0.17 * (1 - 0.005 * x.ring_temperature_start), rel=1e-12)
    # the ring cools from its hot start: mu recovers, and each shift is shorter than the one before
    assert s[1].ring_temperature_start < s[0].ring_temperature_start
    assert s[2].ring_temperature_start < s[1].ring_temperature_start
    assert s[0].t_sync > s[1].t_sync > s[2].t_sync


def test_cli_repeat_writes_csv_and_plot(tmp_path, capsys):
    out, png = tmp_path / "cycle.csv", tmp_path / "cycle.png"
    rc = main(["run", "--repeat", "3", "--interval", "2", "--csv", str(out), "--plot", str(png)])
    assert rc == 0
    rows = list(csv.reader(out.read_text().splitlines()))
    assert tuple(rows[0]) == CYCLE_COLUMNS
    assert [r[0] for r in rows[1:]] == ["1", "2", "3"]
    assert png.stat().st_size > 1000
    assert "shift 3/3" in capsys.readouterr().out
    # the rows written as the shifts ran are the cycle's
    again = shift_cycle(Params(), profiles.PaperProfile(), 3, 2.0).to_csv(tmp_path / "again.csv")
    assert again.read_text() == out.read_text()
    assert main(["run", "--repeat", "1", "--interval", "2", "--csv", str(tmp_path / "no/such/dir.csv")]) == 2
    assert main(["run", "--repeat", "0", "--interval", "2"]) == 2
    assert main(["run", "--repeat", "2"]) == 2
    assert main(["run", "--interval", "2"]) == 2
    assert main(["run", "--set", "mu_cone_temperature_coefficient=0.5"]) == 2


def test_internal_topic_carries_the_thermal_state(baseline):
    p = Params(cone_temperature_start=12.0)
    st = Stepper(p)
    prof = profiles.PaperProfile()
    k, works = 0, []
    while not st.done:
        st.step_to((k + 1) * 1e-3, prof(st.observation(k)))
        k += 1
        works.append(st.outputs().cone_friction_work)
    assert np.all(np.diff(works) >= -1e-12)  # heat only accumulates
    out = st.outputs()
    ledger = sum(st.energy[key] for key in CONE_ENERGY_TERMS)
    assert out.cone_friction_work == pytest.approx(ledger, rel=1e-12)
    assert ledger == pytest.approx(baseline.thermal.friction_work, rel=1e-9)
    assert out.cone_temperature == pytest.approx(12.0 + 0.5 * ledger / (0.5 * 460.0), rel=1e-12)
    data = internal_values(out)
    assert data[INTERNAL_INDEX["cone_friction_work"]] == out.cone_friction_work
    assert data[INTERNAL_INDEX["cone_temperature"]] == out.cone_temperature


def test_contact_temperature_of_long_series_by_fft():
    e, q0 = 13000.0, 1.5e5
    n = 3 * DIRECT_MAX
    t = np.arange(n) * 1e-3
    np.testing.assert_allclose(contact_temperature(t, np.full(n, q0), e), 2 * q0 * np.sqrt(t / math.pi) / e,
                               rtol=1e-9, atol=1e-9)
    # a jittered grid (a real-time recording) against the exact sum on the same samples
    rng = np.random.default_rng(1)
    tj = np.cumsum(np.r_[0.0, 1e-3 + rng.uniform(-2e-5, 2e-5, n - 1)])
    qj = q0 * (1 + np.sin(tj * 3))
    fast = contact_temperature(tj, qj, e)
    direct = contact_temperature(tj[:DIRECT_MAX], qj[:DIRECT_MAX], e)  # causal: the prefix is exact
    np.testing.assert_allclose(fast[:DIRECT_MAX], direct, rtol=2e-2, atol=1e-3)
