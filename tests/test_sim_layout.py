"""The two synchronizer layouts (docs/model.md, sections 4 and 12) against formulas and invariants."""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from synchro_sim import Params, profiles, simulate
from synchro_sim.params import DEG
from synchro_sim.phases import LAYOUT_PHASES
from simutil import stepped_paper_run

LOSSLESS = dict(gear_splash_loss=0.0, sleeve_splash_loss=0.0, ring_drag_loss=0.0,
                sleeve_sliding_friction=0.0, ring_sliding_friction=0.0)
LAYOUTS = ("generic", "modified")
#: The synchro-sim command of this interpreter's environment.
SIM = str(Path(sys.executable).with_name("synchro-sim"))


def effective_inertia(p: Params) -> float:
    """What the cone must turn in main synchronization: gear and ring (generic), the gear alone (modified)."""
    return p.gear_inertia if p.layout == "modified" else p.gear_inertia + p.ring_inertia


@pytest.mark.parametrize("layout", LAYOUTS)
def test_main_synchronization_lasts_j_eff_slip_over_cone_torque(layout):
    p = Params(layout=layout, **LOSSLESS)
    force, t_const = 120.0, 0.06  # the ramp reaches its plateau at 60 ms, in dry cone contact in both layouts
    res = simulate(p, profiles.RampProfile(rate=force / t_const, max=force))
    k = int(np.flatnonzero(np.isclose(res.t, t_const, rtol=0, atol=1e-12))[0])
    assert res.phase[k] in ("1f", "2") and res.shift_force[k] == force
    torque = p.mu_cone * force * p.cone_radius / math.sin(p.cone_angle)
    expected = effective_inertia(p) * res.slip[k] / torque
    assert res.t_first_zero_slip - t_const == pytest.approx(expected, rel=1e-6)
    # and the two layouts differ by the ring's inertia, I_r / I_g = 2 % here
    assert abs(expected - p.gear_inertia * res.slip[k] / torque) > 0.01 * expected or layout == "modified"


def critical_chamfer_angle(p: Params) -> float:
    """Chamfer angle at which the cone torque equals the chamfer's index torque (blocking limit)."""
    c = p.mu_cone * p.cone_radius / (math.sin(p.cone_angle) * p.chamfer_radius)
    return math.atan((1.0 - c * p.mu_chamfer) / (c + p.mu_chamfer))


@pytest.mark.parametrize("layout", LAYOUTS)
def test_blocking_holds_above_the_critical_chamfer_angle_and_clashes_below(layout):
    beta_c = critical_chamfer_angle(Params(layout=layout))
    ok = simulate(Params(layout=layout, chamfer_angle=beta_c + 0.5 * DEG), profiles.PaperProfile())
    assert ok.clash is None and ok.feasible
    bad = simulate(Params(layout=layout, chamfer_angle=beta_c - 0.5 * DEG), profiles.PaperProfile())
    assert bad.clash is not None and not bad.feasible and bad.t_sync is None
    assert bad.clash.slip > 1.0  # the blocker let the sleeve through with real slip
    assert bad.events[-1].before in ("1f", "2") and bad.events[-1].reason == "cone torque below index torque"


@pytest.fixture(scope="module")
def modified_baseline():
    return stepped_paper_run(Params(layout="modified"))


def test_modified_baseline_visits_its_subphases_in_order_and_engages(modified_baseline):
    st, _ = modified_baseline
    visited = [e.before for e in st.events]
    assert visited == list(LAYOUT_PHASES["modified"])
    assert visited[:6] == ["1c", "1a", "1f", "1b", "1d", "1e"]  # paper section 5
    assert st.phase == "engaged" and st.clash is None and st.t_sync is not None
    assert all(b.t > a.t for a, b in zip(st.events, st.events[1:]))
    # the ring turned with the sleeve through main synchronization (indexed in the hub)
    res = simulate(Params(layout="modified"), profiles.PaperProfile())
    assert [s.name for s in res.phases] == list(LAYOUT_PHASES["modified"])
    assert all(s.duration > 0 for s in res.phases), res.phase_table()
    assert "free flight of the sleeve to the ring chamfers" in res.phase_table()
    span = next(s for s in res.phases if s.name == "2")
    sel = (res.t > span.t_start) & (res.t < span.t_end)
    np.testing.assert_allclose(res.qd[sel, 3], res.qd[sel, 1], rtol=0, atol=1e-9)
    assert res.t_sync == pytest.approx(st.t_sync, abs=1e-9)


def test_modified_baseline_energy_and_constraints_close(modified_baseline):
    st, worst = modified_baseline
    e = st.energy
    assert abs(e["residual"]) <= 1e-6 * max(abs(v) for k, v in e.items() if k != "residual")
    for k in ("splash_loss", "squeeze_film_loss", "viscous_torque_loss", "mixed_friction_loss",
              "cone_friction_loss", "chamfer_friction_loss", "impact_loss"):
        assert e[k] >= -1e-12, k
    assert worst < 1e-8


@pytest.mark.parametrize("kw", [dict(vibration_amplitude=5.0, vibration_phase=0.7), dict(gear_speed_initial=130.0)],
                         ids=["stick-slip", "upshift"])
def test_modified_ledger_closes_under_vibration_and_upshift(kw):
    res = simulate(Params(layout="modified", **kw), profiles.PaperProfile())
    e = res.energy
    assert abs(e["residual"]) <= 1e-6 * max(abs(v) for k, v in e.items() if k != "residual")
    assert res.feasible
    if "vibration_amplitude" in kw:  # the ring-gear cone broke loose and stuck again
        assert res.stick_slip_transitions > 0


def test_modified_blocker_release_moves_ring_and_gear_together():
    res = simulate(Params(layout="modified"), profiles.PaperProfile())
    sel = np.array([ph == "3a" for ph in res.phase]) & (res.t < res.t_ring_passed)
    sel &= res.t > res.t_sync
    assert sel.sum() > 10
    np.testing.assert_allclose(res.qd[sel, 3], res.qd[sel, 4], rtol=0, atol=1e-9)  # the cone is stuck
    # the sleeve chamfer turns the ring by k per metre of its travel past the ring
    p = res.params
    k = math.tan(p.chamfer_angle) / p.chamfer_radius
    rel = (res.q[sel, 1] - res.q[sel, 3]) + k * (res.q[sel, 0] - res.q[sel, 2])
    np.testing.assert_allclose(rel, p.index_clearance + k * p.chamfer_clearance, rtol=0, atol=1e-9)


def test_layout_is_validated_with_its_allowed_values():
    with pytest.raises(ValueError, match=r"'layout' = 'borg'.*generic, modified"):
        Params(layout="borg")
    with pytest.raises(ValueError, match="layout"):
        Params(layout=1.0)
    assert Params.from_dict({"layout": "modified"}).layout == "modified"
    assert Params(layout="modified").to_dict()["layout"] == "modified"


def test_modified_presynchronization_fails_without_the_struts_force():
    res = simulate(Params(layout="modified", presync_force=0.0), profiles.PaperProfile())
    assert res.clash is not None and not res.feasible
    assert res.events[-1].before == "1a" and "presynchronization failed" in res.events[-1].reason


def test_cli_runs_the_validation_procedure_on_the_modified_layout(tmp_path):
    out = tmp_path / "run.json"
    table = Path(__file__).resolve().parents[1] / "docs" / "examples" / "rig_force.csv"
    p = subprocess.run([SIM, "run", "--set", "layout=modified", "--profile",
                        f"table:{table}", "--json", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "layout    modified" in p.stdout
    doc = json.loads(out.read_text())
    assert doc["layout"] == "modified" and doc["params"]["layout"] == "modified" and doc["feasible"]
    assert [ph["name"] for ph in doc["phases"]] == list(LAYOUT_PHASES["modified"])
    bad = subprocess.run([SIM, "run", "--set", "layout=borg"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=300)
    assert bad.returncode == 2 and bad.stdout == ""
    assert bad.stderr.strip().count("\n") == 0 and "'borg'" in bad.stderr and "generic, modified" in bad.stderr


def test_yaml_parameter_file_takes_the_layout(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text(Params(layout="modified", mu_cone=0.15).to_yaml())
    p = Params.from_yaml(f)
    assert p.layout == "modified" and p.mu_cone == 0.15


@pytest.mark.parametrize("layout", LAYOUTS)
def test_thermal_figures_follow_the_ledger_in_both_layouts(layout):
    res = simulate(Params(layout=layout), profiles.PaperProfile())
    p = res.params
    e = res.energy
    work = e["viscous_torque_loss"] + e["mixed_friction_loss"] + e["cone_friction_loss"]
    area = 2 * math.pi * p.cone_radius * p.cone_length
    assert res.cone_friction_work_per_area == pytest.approx(work / area, rel=1e-12)
    assert res.cone_temperature_rise == pytest.approx(
        p.cone_heat_share_ring * work / (p.ring_thermal_mass * p.ring_specific_heat), rel=1e-12)
    # friction power on the samples is the cone's: its integral is the ledger's work to a tick's accuracy
    assert np.trapezoid(res.friction_power, res.t) == pytest.approx(work, rel=0.02)
