"""synchro-bag calibrate recovers parameters a recording was made with."""
from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from synchro_sim import Params, profiles, simulate

from synchro_bag import write
from synchro_bag.calibrate import calibrate, load
from synchro_bag.cli import main

TRUE = {"mu_cone": 0.14, "gear_splash_loss": 2 * Params().gear_splash_loss}


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    rec = write.record_lockstep(Params(**TRUE), profiles.PaperProfile(), t_end=2.0, profile_spec="paper",
                                run="rig")
    path = tmp_path_factory.mktemp("cal") / "run_000"
    write.write_bag(path, rec.streams, rec.manifest)
    return path


def _noisy_csv(path, seed=3, sd_slip=0.02, sd_x=2e-6):
    r = simulate(Params(**TRUE), profiles.PaperProfile())
    rng = np.random.default_rng(seed)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "F_s", "slip", "x_s"])
        for i in range(len(r.t)):
            w.writerow([repr(float(r.t[i])), repr(float(r.shift_force[i])),
                        repr(float(r.slip[i] + rng.normal(0.0, sd_slip))), repr(float(r.x_s[i] + rng.normal(0.0, sd_x)))])
    return path


def test_calibrating_a_bag_from_the_defaults_recovers_mu_and_gear_drag(bag):
    rec = load(bag)
    assert rec.base.mu_cone == TRUE["mu_cone"]  # the manifest's values, which the fit does not start from
    fit = calibrate([rec], ["mu_cone", "gear_splash_loss"])
    assert fit.start == {"mu_cone": Params().mu_cone, "gear_splash_loss": Params().gear_splash_loss}
    for k, v in TRUE.items():
        assert fit.fitted[k] == pytest.approx(v, rel=0.01)
        lo, hi = fit.ci[k]
        assert lo <= fit.fitted[k] <= hi
    assert fit.rms["slip_rad_s"] < 1e-3
    c = fit.correlation
    assert c["mu_cone"]["mu_cone"] == pytest.approx(1.0) and -1.0 <= c["mu_cone"]["gear_splash_loss"] <= 1.0


def test_calibrating_a_noisy_rig_csv_recovers_both_within_one_percent(tmp_path):
    fit = calibrate([load(_noisy_csv(tmp_path / "rig.csv"))], ["mu_cone", "gear_splash_loss"])
    for k, v in TRUE.items():
        assert fit.fitted[k] == pytest.approx(v, rel=0.01)
    # the residual is the noise that was added
    assert fit.rms["slip_rad_s"] == pytest.approx(0.02, rel=0.25)
    assert fit.rms["x_s_m"] == pytest.approx(2e-6, rel=0.25)


def test_cli_writes_json_and_the_overlay_plot(bag, tmp_path, capsys):
    j, png = tmp_path / "fit.json", tmp_path / "fit.png"
    assert main(["calibrate", str(bag), "--fit", "mu_cone", "--bounds", "mu_cone=0.05:0.3", "--json", str(j),
                 "--plot", str(png)]) == 0
    doc = json.loads(j.read_text())
    assert set(doc) >= {"fitted", "ci", "rms", "correlation"}
    assert doc["fitted"]["mu_cone"] == pytest.approx(0.14, rel=0.01)
    assert len(doc["ci"]["mu_cone"]) == 2
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert "mu_cone" in capsys.readouterr().out


@pytest.mark.parametrize("argv,match", [
    (["--fit", "mu_konus"], "unknown parameter 'mu_konus'"),
    (["--fit", "mu_cone", "--bounds", "mu_cone=0.3:0.1"], "empty or inverted range"),
    (["--fit", "mu_cone", "--bounds", "gear_inertia=0.1:0.3"], "not a fitted parameter"),
])
def test_bad_input_one_line_exit_2(argv, match, bag, capsys):
    assert main(["calibrate", str(bag), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and match in err[0]


def test_bad_csv_one_line_exit_2(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("time,force\n0,1\n")
    assert main(["calibrate", str(bad), "--fit", "mu_cone"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "t, F_s, slip" in err[0]


def test_a_bag_recorded_in_real_time_replays_as_timed_commands(tmp_path):
    """Any controller's bag: without lockstep pairing the commands are placed at their state's time."""
    rec = write.record_lockstep(Params(**TRUE), profiles.PaperProfile(), t_end=2.0, profile_spec="paper",
                                run="rt")
    path = tmp_path / "run_rt"
    write.write_bag(path, rec.streams, {**rec.manifest, "mode": "realtime"})
    recording = load(path)
    fit = calibrate([recording], ["mu_cone"])
    assert fit.fitted["mu_cone"] == pytest.approx(TRUE["mu_cone"], rel=0.01)


def test_a_rig_csv_of_the_modified_layout_is_calibrated_in_it(tmp_path, capsys):
    # the paper's validation rig (Fig. 9): a measurement of the modified layout, fitted in it
    r = simulate(Params(layout="modified", mu_cone=0.14), profiles.PaperProfile())
    path = tmp_path / "rig.csv"
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "F_s", "slip"])
        for i in range(len(r.t)):
            w.writerow([repr(float(r.t[i])), repr(float(r.shift_force[i])), repr(float(r.slip[i]))])
    j = tmp_path / "fit.json"
    assert main(["calibrate", str(path), "--fit", "mu_cone", "--layout", "modified", "--json", str(j)]) == 0
    assert "layout: modified" in capsys.readouterr().out
    assert json.loads(j.read_text())["fitted"]["mu_cone"] == pytest.approx(0.14, rel=1e-3)
    # the generic layout does not explain it as well: its ring adds to the inertia the cone turns
    generic = calibrate([load(path)], ["mu_cone"])
    assert generic.rms["slip_rad_s"] > 10 * calibrate([load(path, Params(layout="modified"))], ["mu_cone"]).rms["slip_rad_s"]


def test_layout_is_refused_as_a_fitted_parameter(bag, capsys):
    assert main(["calibrate", str(bag), "--fit", "layout"]) == 2
    assert "'layout' is a choice" in capsys.readouterr().err
    assert main(["calibrate", str(bag), "--fit", "mu_cone", "--layout", "modified"]) == 2
    assert "recorded in the generic layout" in capsys.readouterr().err
