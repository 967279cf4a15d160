"""Cone stick-slip, what synchronized means, the engaging-teeth flank, and the checks that hold everywhere.

Every expectation is computed from a force law or an invariant of the model
(docs/model.md): the Coulomb capacity of the cone, the chamfer kinematics
omega_g - omega_s = +-d k v_s, the energy ledger and the constraint manifold.
"""
from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from synchro_bag import write
from synchro_bag.run import load_run
from synchro_sim import Params, Stepper, profiles, simulate
from synchro_sim.constraints import chamfer_rate
from synchro_sim.forces import presync_torque, viscous_torque_coefficient
from synchro_sim.params import DEG
from synchro_sim.phases import PHASE_TABLE_VERSION, current_label
from synchro_sim.studies import amplitude_study, plot_study, vibration_draws, vibration_phases, vibration_point

PITCH = Params().engaging_pitch

#: Every scenario the model claims to handle: (name, params, profile factory, late force or None).
SCENARIOS = {
    "baseline": (dict(), None),
    "vibration A=5 f=100": (dict(vibration_amplitude=5.0, vibration_phase=1.3), None),
    "vibration A=20 f=100": (dict(vibration_amplitude=20.0, vibration_phase=4.0), None),
    "vibration A=40 f=100": (dict(vibration_amplitude=40.0, vibration_phase=0.7), None),
    "vibration A=10 f=25": (dict(vibration_amplitude=10.0, vibration_frequency=25.0, vibration_phase=2.2), None),
    "static friction above kinetic": (dict(vibration_amplitude=5.0, vibration_phase=1.3, mu_cone_static=0.22), None),
    "blocker clash": (dict(chamfer_angle=15 * DEG), None),
    "engaging-teeth clash": (dict(engagement_slip_max=0.5), None),
    "reblock (2 N after sync)": (dict(), 2.0),
    "upshift": (dict(gear_speed_initial=1300 * 2 * math.pi / 60), None),
    "upshift with vibration": (dict(gear_speed_initial=1300 * 2 * math.pi / 60, vibration_amplitude=5.0), None),
    "reverse flank": (dict(engaging_tooth_phase=0.75 * PITCH), None),
    "teeth straight into the gaps": (dict(engaging_tooth_phase=0.5 * PITCH), None),
    "ring with the sleeve (Fig. 9 start)": (dict(ring_slip_fraction_initial=1.0, ring_index_start=0.0,
                                                 presync_force=0.0), None),
    "film alone indexes too late": (dict(presync_force=0.0), None),
    "ring carried on the film before indexing": (dict(presync_force=20.0), None),
}


class Run:
    """A stepped run with every tick's outputs and the worst constraint residual."""

    def __init__(self, params: Params, late_force=None, t_max=2.0):
        st = Stepper(params)
        prof = profiles.PaperProfile()
        self.outputs, self.stuck, self.worst_phi = [], [], 0.0
        k = 0
        while not st.done and st.t < t_max:
            late = st.phase in ("3a", "3b", "3c", "4") or st.t_first_zero_slip is not None
            f = late_force if (late_force is not None and late) else prof(st.observation(k))
            st.step_to((k + 1) * 1e-3, f)
            self.worst_phi = max(self.worst_phi, st.constraint_residual())
            if not st.done:
                self.outputs.append(st.outputs())
                self.stuck.append(st.cone_stuck)
            k += 1
        self.st = st


@pytest.fixture(scope="module", params=list(SCENARIOS))
def scenario(request):
    kw, late = SCENARIOS[request.param]
    return request.param, Run(Params(**kw), late)


def test_ledger_closes_and_constraints_hold_in_every_scenario(scenario):
    name, run = scenario
    e = run.st.energy
    largest = max(abs(v) for k, v in e.items() if k != "residual")
    assert abs(e["residual"]) <= 1e-6 * largest, (name, e)
    assert run.worst_phi < 1e-8, name
    for k in ("splash_loss", "squeeze_film_loss", "viscous_torque_loss", "mixed_friction_loss",
              "cone_friction_loss", "chamfer_friction_loss", "impact_loss"):
        assert e[k] >= -1e-9 * largest, (name, k, e[k])


def test_cone_torque_within_its_static_capacity_at_every_sample(scenario):
    """|T_cone| <= mu_static F_cone r_c / sin(alpha) wherever the cone is in dry contact (1f-4)."""
    name, run = scenario
    p = run.st.params
    sa = math.sin(p.cone_angle)
    checked = 0
    for o, stuck in zip(run.outputs, run.stuck):
        if o.phase not in ("1f", "2", "3a", "3b", "3c", "4"):
            continue
        f_cone = o.cone_normal_force * sa
        capacity = p.cone_static_mu * f_cone * p.cone_radius / sa
        assert abs(o.cone_torque) <= capacity * (1 + 1e-6) + 1e-9, (name, o.t, o.phase, o.cone_torque, capacity)
        dw = o.qd[1] - o.qd[3]
        if stuck:
            assert abs(dw) < 1e-6, (name, o.t)  # stuck: sleeve and ring turn together
        elif abs(dw) > 1e-6:
            # slipping: the kinetic law, opposing the relative speed
            kinetic = p.mu_cone * f_cone * p.cone_radius / sa
            assert o.cone_torque == pytest.approx(math.copysign(kinetic, dw), rel=1e-9, abs=1e-9), (name, o.t)
        checked += 1
    assert checked > 50 or (run.st.clash is not None and run.st.t_first_zero_slip is None), name


def test_static_friction_must_not_be_below_kinetic():
    with pytest.raises(ValueError, match="mu_cone_static"):
        Params(mu_cone_static=0.1)
    assert Params().cone_static_mu == Params().mu_cone  # 0 means equal to mu_cone
    assert Params(mu_cone_static=0.3).cone_static_mu == 0.3


def test_higher_static_friction_breaks_loose_less_often():
    base = dict(vibration_amplitude=5.0, vibration_phase=1.3)
    n = [simulate(Params(**base, mu_cone_static=m), profiles.PaperProfile()).stick_slip_transitions
         for m in (0.0, 0.25, 0.6)]
    assert n[0] > 0 and n[0] >= n[1] >= n[2]


def test_a_stuck_cone_without_load_breaks_loose_under_vibration():
    """After the ring has passed, the cone's axial force only accelerates the ring: F_cone ~ m_r a.

    A stuck ring then needs I_r * dω_s/dt ~ I_r A 2 pi f of torque, more than
    mu F_cone r_c / sin(alpha) can hold at A = 20 rad/s, so the cone slips there.
    """
    run = Run(Params(vibration_amplitude=20.0, vibration_phase=4.0))
    p = run.st.params
    need = p.ring_inertia * 20.0 * 2 * math.pi * 100.0
    late = [(o, s) for o, s in zip(run.outputs, run.stuck) if o.phase in ("3b", "3c", "4")]
    assert late
    hold = max(p.cone_static_mu * o.cone_normal_force * p.cone_radius for o, _ in late)
    assert need > hold
    assert not all(s for _, s in late)


@pytest.mark.parametrize("kw", [dict(), dict(vibration_amplitude=5.0, vibration_phase=1.3),
                                dict(vibration_amplitude=10.0, vibration_phase=2.0)])
def test_t_sync_is_the_start_of_the_final_stick(kw):
    res = simulate(Params(**kw), profiles.PaperProfile())
    st = Stepper(Params(**kw))
    prof = profiles.PaperProfile()
    k = 0
    rows = []
    while not st.done:
        st.step_to((k + 1) * 1e-3, prof(st.observation(k)))
        k += 1
        if not st.done:
            o = st.outputs()
            rows.append((o.t, o.qd[1] - o.qd[3], st.cone_stuck))
    # (tick times differ in the last bit: k * 1e-3 here, k * period_ns * 1e-9 in simulate)
    assert st.t_sync == pytest.approx(res.t_sync, abs=1e-9)
    assert st.t_first_zero_slip == pytest.approx(res.t_first_zero_slip, abs=1e-9)
    passage = res.t_ring_passed
    if res.feasible:
        assert res.t_first_zero_slip <= res.t_sync < passage
        # from t_sync until the ring has passed, the cone is stuck at every sample
        held = [(t, dw, s) for t, dw, s in rows if res.t_sync < t < passage]
        assert held and all(s and abs(dw) < 1e-6 for _, dw, s in held)
        if res.stick_slip_transitions:
            # it slipped at some sample before: t_sync is not simply the first zero slip
            assert any(not s for t, _, s in rows if res.t_first_zero_slip < t < res.t_sync)
        else:
            assert res.t_sync == res.t_first_zero_slip
    doc = res.to_json_dict()
    assert doc["t_first_zero_slip"] == res.t_first_zero_slip
    assert doc["stick_slip_transitions"] == res.stick_slip_transitions


def test_synchronized_only_if_engaged_without_clash():
    clashed = simulate(Params(engagement_slip_max=0.5), profiles.PaperProfile())
    assert clashed.t_first_zero_slip is not None and clashed.t_sync is None and not clashed.feasible
    timed_out = simulate(Params(), profiles.PaperProfile(), t_end=0.25)
    assert timed_out.t_first_zero_slip is not None and timed_out.t_sync is None and not timed_out.feasible


def test_csv_has_the_axial_cone_force(tmp_path):
    res = simulate(Params(), profiles.PaperProfile())
    f = tmp_path / "r.csv"
    res.to_csv(f)
    rows = list(csv.DictReader(f.read_text().splitlines()))
    p = res.params
    for r in rows:
        assert float(r["F_cone"]) == pytest.approx(float(r["F_cone_normal"]) * math.sin(p.cone_angle), rel=1e-12)
        if r["phase"] == "1a":  # the presynchronizer presses the ring onto its cone
            assert float(r["F_cone"]) == pytest.approx(p.presync_force, rel=1e-12)
        if r["phase"] == "1b":
            assert float(r["F_cone"]) == 0.0  # no contact before the film carries load
        if r["phase"] == "1c":
            assert float(r["F_cone"]) > 0.0  # the film carries the ring
    # in main synchronization the sleeve rests on the blocked ring: the held shift force loads the cone
    two = [i for i, r in enumerate(rows) if r["phase"] == "2"]
    held = [float(rows[i - 1]["F_s"]) for i in two[1:]]
    assert np.allclose([float(rows[i]["F_cone"]) for i in two[1:]], held, rtol=1e-6)


# ------------------------------------------------------------------ engaging teeth


def engaging_samples(res):
    return np.array([ph == "3b" for ph in res.phase])


@pytest.mark.parametrize("fraction,flank", [(0.25, 1.0), (0.1, 1.0), (0.75, -1.0), (0.9, -1.0)])
def test_engaging_flank_follows_the_tooth_phase(fraction, flank):
    """On the flank met, the gear turns as omega_g - omega_s = flank d k v_s (the paper's 3b)."""
    p = Params(engaging_tooth_phase=fraction * PITCH)
    res = simulate(p, profiles.PaperProfile(), t_end=1.0)
    assert res.feasible and res.butted
    sel = engaging_samples(res)
    assert sel.sum() >= 3
    d, k = p.shift_direction, chamfer_rate(p)
    np.testing.assert_allclose(res.omega_g[sel] - res.omega_s[sel], flank * d * k * res.qd[sel, 0],
                               rtol=1e-9, atol=1e-9)
    assert np.all(flank * d * res.chamfer_force[sel] >= -1e-9) or np.all(res.chamfer_force[sel] >= -1e-9)


def test_default_tooth_phase_keeps_the_forward_flank():
    p = Params()
    assert p.engaging_tooth_phase < 0.5 * p.engaging_pitch - 0.5 * p.engaging_backlash


@pytest.mark.parametrize("offset,aligned", [(0.0, True), (0.49, True), (-0.49, True), (0.51, False), (-0.51, False)])
def test_teeth_in_line_with_the_gaps_enter_without_a_second_bump(offset, aligned):
    """Within half the backlash of half a pitch the sleeve teeth fall straight into the gear's gaps."""
    p0 = Params()
    psi = 0.5 * p0.engaging_pitch + offset * p0.engaging_backlash
    res = simulate(p0.replace(engaging_tooth_phase=psi), profiles.PaperProfile(), t_end=1.0)
    assert res.feasible
    names = [s.name for s in res.phases]
    assert res.butted is (not aligned)
    assert ("3b" in names) is (not aligned)
    assert names[-3:] == (["3a", "3c", "4"] if aligned else ["3b", "3c", "4"])


def test_tooth_phase_must_lie_within_one_pitch():
    with pytest.raises(ValueError, match="engaging_tooth_phase"):
        Params(engaging_teeth=40, engaging_tooth_phase=0.2)
    with pytest.raises(ValueError, match="whole number"):
        Params(engaging_teeth=30.5)


# ------------------------------------------------------------------ phase 3 as the paper names it


def test_phase_3_boundaries_are_the_papers():
    """3a: the engaging-teeth clearance closes (the ring passes on the way); 3b: engaging chamfers; 3c: out."""
    p = Params()
    res = simulate(p, profiles.PaperProfile())
    spans = {s.name: s for s in res.phases}
    # the ring passes inside 3a, Table 1's ring-chamfer row is active from its start until then
    assert spans["3a"].t_start < res.t_ring_passed < spans["3a"].t_end
    assert res.t_sync == spans["3a"].t_start
    # sleeve positions at the boundaries: the geometry, to the event tolerance times the sleeve speed
    for label, x in (("3b", p.engaging_teeth_start), ("3c", p.engaging_teeth_end), ("4", p.engaging_mesh_start)):
        i = np.searchsorted(res.t, spans[label].t_start)
        v = abs(res.qd[i, 0]) + 1e-3
        assert res.q[i, 0] == pytest.approx(x, abs=v * 1e-3 + 1e-9), label
    # 3b: the engaging chamfers turn the gear, omega_g - omega_s = d k v_s; 3c: free in the backlash
    in3b = np.array([ph == "3b" for ph in res.phase])
    d, k_ = p.shift_direction, chamfer_rate(p)
    np.testing.assert_allclose(res.omega_g[in3b] - res.omega_s[in3b], d * k_ * res.qd[in3b, 0], atol=1e-9)
    in3c = np.array([ph == "3c" for ph in res.phase])
    assert in3c.any() and np.all(res.chamfer_force[in3c] == 0.0)


def test_old_phase_labels_map_to_the_new_ones():
    assert PHASE_TABLE_VERSION == 2
    assert [current_label(x, 1) for x in ("2", "3a", "3b", "3c", "4")] == ["2", "3a", "3a", "3b", "4"]
    assert [current_label(x, 2) for x in ("3a", "3b", "3c")] == ["3a", "3b", "3c"]


def test_bag_recorded_with_the_old_labels_reads_with_a_note(tmp_path):
    rec = write.record_lockstep(Params(), profiles.PaperProfile(), t_end=1.0, profile_spec="paper", run="x")
    new = write.write_bag(tmp_path / "new", rec.streams, rec.manifest)
    old_manifest = dict(rec.manifest, phase_table_version=1)
    old = write.write_bag(tmp_path / "old", rec.streams, old_manifest)
    run_new, run_old = load_run(new), load_run(old)
    assert run_new.notes == [] and len(run_old.notes) == 1 and "phase table 1" in run_old.notes[0]

    assert run_old.phase == [current_label(x, 1) for x in run_new.phase]


# ------------------------------------------------------------------ the paper's initial state and 1a


def test_default_start_is_the_papers():
    """Ring splines on the far stop ('in contact at top'), ring turning with the gear."""
    p = Params()
    st = Stepper(p)
    assert st.qd[3] == p.gear_speed_initial
    assert st.q[3] - st.q[4] == pytest.approx(-p.shift_direction * p.index_clearance, abs=1e-15)


def test_presynchronizer_indexes_the_ring_in_1a():
    """In 1a the ring turns under T_pre tanh(dw / w0) + the film's Petroff torque - its drag."""

    p = Params()
    t0 = presync_torque(p)
    assert t0 == pytest.approx(p.mu_cone * p.presync_force * p.cone_radius / math.sin(p.cone_angle))
    st = Stepper(p)
    prof = profiles.PaperProfile()
    k, n = 0, 0
    while st.phase == "1a":
        o = st.outputs()
        gap = p.cone_clearance - (o.q[0] - o.q[2])
        dw = o.qd[1] - o.qd[3]
        expected = (t0 * math.tanh(dw / p.presync_speed_scale) + viscous_torque_coefficient(p, gap) * dw
                    - p.ring_drag_loss * o.qd[3])
        assert o.effort[3] == pytest.approx(expected, rel=1e-9)
        n += 1
        st.step_to((k + 1) * 1e-3, prof(st.observation(k)))
        k += 1
    assert n > 10
    # duration: the ring crosses 2 B_ang relative to the gear, which the splash loss slows
    a_rel = t0 / p.ring_inertia + p.gear_splash_loss * p.gear_speed_initial / p.gear_inertia
    t_1a = math.sqrt(2 * 2 * p.index_clearance / a_rel)
    assert st.events[0].t == pytest.approx(t_1a, rel=0.02)


def test_ring_with_sleeve_start_indexes_in_the_clearance_over_the_slip():
    """The documented option for the modified layout: 1a lasts B_ang / (omega_s - omega_g)."""
    p = Params(ring_slip_fraction_initial=1.0, ring_index_start=0.0, presync_force=0.0)
    res = simulate(p, profiles.PaperProfile())
    span = res.phases[0]
    assert span.name == "1a"
    assert span.duration == pytest.approx(p.index_clearance / (p.sleeve_speed - p.gear_speed_initial), rel=0.01)
    assert res.feasible


# ------------------------------------------------------------------ the studies of section 4


def test_vibration_study_statistics_are_over_the_engaged_runs(tmp_path):
    """mean/std/min/max of t_sync over the runs that engaged; fractions over all runs, phase and tooth drawn."""

    base = Params()
    res = amplitude_study(base, amplitudes=(0.0, 20.0), samples=6, seed=3, progress=False)
    c = res.columns
    theta, teeth = vibration_draws(6, 3, base.engaging_pitch)
    for i, a in enumerate((0.0, 20.0)):
        runs = [simulate(base.replace(vibration_amplitude=a, vibration_phase=float(th), engaging_tooth_phase=float(tp)),
                         profiles.PaperProfile()) for th, tp in zip(theta, teeth)]
        t = np.array([r.t_sync for r in runs if r.t_sync is not None])
        engaged = np.mean([r.t_engaged is not None and r.clash is None for r in runs])
        clash = np.mean([r.clash is not None for r in runs])
        assert c["engaged_fraction"][i] == pytest.approx(engaged) and c["clash_fraction"][i] == pytest.approx(clash)
        assert c["butting_fraction"][i] == pytest.approx(np.mean([r.butted for r in runs]))
        if t.size:
            assert c["t_sync_mean"][i] == pytest.approx(t.mean(), rel=1e-12)
            assert c["t_sync_std"][i] == pytest.approx(t.std(), rel=1e-9, abs=1e-15)
            assert (c["t_sync_min"][i], c["t_sync_max"][i]) == (t.min(), t.max())
        assert c["n_synchronized"][i] == t.size
    assert c["engaged_fraction"][0] == 1.0 and c["t_sync_std"][0] < 1e-15  # no vibration: the phase is moot
    f = tmp_path / "amplitude.csv"
    res.to_csv(f)
    header = f.read_text().splitlines()[0].split(",")
    assert {"t_sync_mean", "t_sync_std", "t_sync_min", "t_sync_max", "engaged_fraction", "clash_fraction"} <= set(header)
    assert plot_study(res, tmp_path / "a.png").read_bytes()[:4] == b"\x89PNG"


def test_first_zero_slip_collapses_to_cone_contact_above_the_slip_there():
    """The knee: once A exceeds the slip at cone contact, the vibration alone zeroes the slip at contact."""
    base = simulate(Params(), profiles.PaperProfile())
    i = np.searchsorted(base.t, next(s for s in base.phases if s.name == "1f").t_start)
    slip_contact = base.slip[i]
    t_contact = next(s for s in base.phases if s.name == "1f").t_start

    phases = vibration_phases(8, seed=2)
    above = vibration_point(Params(), profiles.PaperProfile(), 100.0, 1.2 * slip_contact, phases, progress=False)
    below = vibration_point(Params(), profiles.PaperProfile(), 100.0, 0.5 * slip_contact, phases, progress=False)
    assert np.all(above["t_first_zero_slip"] < t_contact + 1 / 100.0)  # within a vibration period of contact
    assert np.all(below["t_first_zero_slip"] > t_contact + 1 / 100.0)
