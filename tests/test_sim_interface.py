"""Parameters, profiles, results and the synchro-sim command line."""
from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import pytest
import yaml

from synchro_sim import CSV_COLUMNS, PARAM_SPECS, PHASES, Params, Stepper, profiles, simulate
from synchro_sim.cli import main

FIXED_KEYS = ("sleeve_mass", "ring_mass", "sleeve_inertia", "ring_inertia", "gear_inertia", "cone_radius",
              "chamfer_radius", "cone_angle", "chamfer_angle", "mu_cone", "mu_chamfer", "sleeve_speed",
              "gear_speed_initial", "vibration_amplitude", "vibration_frequency", "vibration_phase")


def test_fixed_keys_exist_with_table2_values_in_si():
    d = Params().to_dict()
    assert set(FIXED_KEYS) <= set(d)
    assert d["cone_angle"] == pytest.approx(math.radians(7))
    assert d["chamfer_angle"] == pytest.approx(math.radians(60))
    assert d["sleeve_speed"] == pytest.approx(1000 * 2 * math.pi / 60)
    assert d["gear_speed_initial"] == pytest.approx(700 * 2 * math.pi / 60)
    assert d["mu_cone"] == 0.17 and d["gear_inertia"] == 0.2


@pytest.mark.parametrize("key,value,match", [
    ("mu_cone", 1.5, r"'mu_cone' = 1.5 is out of range \[0, 1\]"),
    ("cone_angle", -0.1, r"'cone_angle' = -0.1 rad is out of range"),
    ("sleeve_mass", "heavy", r"'sleeve_mass': expected a number in kg"),
    ("gear_inertia", float("nan"), r"'gear_inertia' = nan"),
    ("nonsense", 1.0, r"unknown parameter 'nonsense'"),
])
def test_invalid_parameters_name_field_value_and_range(key, value, match):
    with pytest.raises(ValueError, match=match):
        Params.from_dict({key: value})


def test_cross_field_validation():
    with pytest.raises(ValueError, match="mixed_clearance"):
        Params(mixed_clearance=2e-3)
    with pytest.raises(ValueError, match="engagement_travel"):
        Params(engagement_travel=2e-3)
    with pytest.raises(ValueError, match="nothing to synchronize"):
        Params(gear_speed_initial=Params().sleeve_speed)
    with pytest.raises(ValueError, match="self-locking"):
        Params(chamfer_angle=math.radians(84), mu_chamfer=0.12)


@pytest.mark.parametrize("changes", [
    {"mu_cone": 1.5}, {"sleeve_mass": "heavy"}, {"gear_inertia": float("nan")}, {"nonsense": 1.0},
    {"mixed_clearance": 2e-3}, {"engagement_travel": 2e-3}, {"gear_speed_initial": Params().sleeve_speed},
    {"chamfer_angle": math.radians(84), "mu_chamfer": 0.12}, {"layout": "other"},
])
def test_replace_refuses_what_construction_refuses(changes):
    with pytest.raises(ValueError) as built:
        Params.from_dict(changes)
    with pytest.raises(ValueError) as replaced:
        Params().replace(**changes)
    assert str(replaced.value) == str(built.value)


def test_replace_equals_a_fresh_construction():
    changes = {"mu_cone": 1, "vibration_phase": 2, "layout": "modified", "gear_speed_initial": 130.0}
    p = Params(mu_cone=0.12).replace(**changes)
    assert p == Params(**changes)
    assert all(type(v) is type(getattr(Params(), k)) for k, v in p.to_dict().items())


def test_yaml_round_trip_and_ros_params_file(tmp_path):
    p = Params(mu_cone=0.123, vibration_amplitude=4.0)
    f = tmp_path / "p.yaml"
    f.write_text(p.to_yaml())
    assert Params.from_yaml(f) == p
    ros = tmp_path / "ros.yaml"
    ros.write_text(yaml.safe_dump({"synchro_node": {"ros__parameters": {"mu_cone": 0.15, "mode": "lockstep"}}}))
    assert Params.from_yaml(ros).mu_cone == 0.15
    bad = tmp_path / "bad.yaml"
    bad.write_text("mu_cone: [1, 2\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        Params.from_yaml(bad)


def test_specs_are_consistent():
    for s in PARAM_SPECS:
        if s.is_choice:  # a string parameter: its default is one of its allowed values
            assert s.default in s.choices and isinstance(s.default, str), s.name
        else:
            assert s.minimum <= s.default <= s.maximum, s.name
        assert s.unit and s.description
    assert len({s.name for s in PARAM_SPECS}) == len(PARAM_SPECS)


@pytest.mark.parametrize("spec,t,expected", [
    ("ramp:rate=1000,max=300", 0.1, 100.0),
    ("ramp:rate=1000,max=300", 1.0, 300.0),
    ("step:force=250", 0.0, 250.0),
    ("paper", 0.05, 100.0),
    ("paper:rate=4000,max=500", 0.2, 500.0),
])
def test_profile_specs(spec, t, expected):
    obs = profiles.Observation(k=0, t=t, phase="2", phase_start=0.0, q=(0,) * 5, qd=(0,) * 5)
    assert parse(spec)(obs) == pytest.approx(expected)


def parse(spec):
    return profiles.parse_profile(spec)


@pytest.mark.parametrize("spec,match", [
    ("warp:speed=9", "unknown profile kind 'warp'"),
    ("ramp:rate=1", "needs max"),
    ("ramp:rate=-1,max=3", "rate must be a positive number"),
    ("step:force=abc", "must be a number"),
    ("step:push=3", "unknown setting 'push'"),
    ("table:/no/such/file.csv", "cannot read profile table"),
    ("", "empty profile spec"),
])
def test_bad_profile_specs(spec, match):
    with pytest.raises(ValueError, match=match):
        parse(spec)


def test_table_profile_interpolates_and_validates(tmp_path):
    f = tmp_path / "f.csv"
    f.write_text("t,F\n0,0\n0.1,200\n0.2,200\n")
    prof = parse(f"table:{f}")
    obs = lambda t: profiles.Observation(0, t, "1a", 0.0, (0,) * 5, (0,) * 5)  # noqa: E731
    assert prof(obs(0.05)) == pytest.approx(100.0) and prof(obs(5.0)) == 200.0
    f.write_text("t,F\n0,0\n0,5\n")
    with pytest.raises(ValueError, match="increase strictly"):
        parse(f"table:{f}")


def test_paper_profile_never_exceeds_its_maximum():
    res = simulate(Params(), profiles.PaperProfile(max=200.0))
    assert res.feasible and res.shift_force.max() == pytest.approx(200.0)


def test_paper_profile_drops_at_blocker_release():
    res = simulate(Params(), profiles.PaperProfile())
    i = next(i for i, ph in enumerate(res.phase) if ph == "3a")
    assert res.shift_force[i - 1] == pytest.approx(400.0)
    assert 250.0 < res.shift_force[i] <= 300.0


def test_run_outputs_json_csv_plot(tmp_path, capsys):
    j, c, png = tmp_path / "r.json", tmp_path / "r.csv", tmp_path / "r.png"
    rc = main(["run", "--json", str(j), "--csv", str(c), "--plot", str(png)])
    assert rc == 0
    out = capsys.readouterr().out
    assert "t_sync" in out and "2 " in out
    doc = json.loads(j.read_text())
    for key in ("t_sync", "t_engaged", "feasible", "clash", "phases", "energy", "final"):
        assert key in doc
    assert doc["feasible"] is True and doc["clash"] is None
    assert [ph["name"] for ph in doc["phases"]] == list(PHASES)
    assert "residual" in doc["energy"]
    rows = list(csv.reader(c.read_text().splitlines()))
    assert tuple(rows[0]) == CSV_COLUMNS
    assert len(rows) > 100 and float(rows[-1][0]) == pytest.approx(doc["t_engaged"], abs=1e-3)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_clash_run_reports_in_json(tmp_path):
    j = tmp_path / "c.json"
    assert main(["run", "--set", "mu_cone=0.02", "--json", str(j)]) == 1
    doc = json.loads(j.read_text())
    assert doc["feasible"] is False and doc["clash"]["slip"] > 0 and doc["t_sync"] is None


@pytest.mark.parametrize("argv,match", [
    (["run", "--set", "mu_cone=7"], "out of range"),
    (["run", "--set", "wheel=1"], "unknown parameter 'wheel'"),
    (["run", "--set", "mu_cone=lots"], "expected a number"),
    (["run", "--set", "oops"], "KEY=VALUE"),
    (["run", "--params", "/does/not/exist.yaml"], "cannot read parameter file"),
    (["run", "--profile", "ramp:rate=x,max=1"], "must be a number"),
    (["frobnicate"], "invalid choice"),
])
def test_cli_bad_input_one_line_exit_2(argv, match):
    proc = subprocess.run([sys.executable, "-m", "synchro_sim.cli", *argv], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and match in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr


def test_params_command_prints_valid_yaml(capsys):
    assert main(["params"]) == 0
    doc = yaml.safe_load(capsys.readouterr().out)
    assert set(doc) == {s.name for s in PARAM_SPECS}
    assert doc["mu_cone"]["range"] == [0.0, 1.0] and doc["cone_angle"]["unit"] == "rad"


def test_sweep_writes_csv_and_png(tmp_path):
    assert main(["sweep", "force", "--out", str(tmp_path)]) == 0
    rows = list(csv.DictReader((tmp_path / "force.csv").read_text().splitlines()))
    assert rows and {"force_max", "force_rate", "t_sync"} <= set(rows[0])
    assert (tmp_path / "force.png").stat().st_size > 1000


def test_sample_row_equals_outputs_in_every_phase():
    st = Stepper(Params())
    prof = profiles.PaperProfile()
    seen, k = set(), 0
    while not st.done:
        o = st.outputs()
        row = st.sample_row()
        assert row[0] == o.t and row[1] == o.phase
        assert (row[2] == o.q).all() and (row[3] == o.qd).all() and (row[4] == o.lambdas).all()
        assert row[5:] == (o.cone_torque, o.cone_normal_force, o.chamfer_force, o.spline_torque,
                           o.drive_torque, o.slip, o.friction_power)
        seen.add(o.phase)
        st.step_to((k + 1) * 1e-3, prof(st.observation(k)))
        k += 1
    assert len(seen) >= 9
