"""The validation procedure of the paper's Figs. 10-11: a measured shift force in, the speed difference out."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from synchro_sim import Params, profiles, simulate
from synchro_sim.cli import main

TABLE = Path(__file__).resolve().parents[1] / "docs/examples/rig_force.csv"


def test_rig_force_table_drives_the_model(tmp_path):
    prof = profiles.parse_profile(f"table:{TABLE}")
    raw = np.loadtxt(TABLE, delimiter=",", comments="#", skiprows=1)
    res = simulate(Params(), prof)
    # the force the model held at each tick is the table's, interpolated at the tick
    np.testing.assert_allclose(res.commands, np.interp(res.t[:len(res.commands)], raw[:, 0], raw[:, 1]), rtol=0,
                               atol=1e-12)
    # and the speed difference comes out: from the initial slip to zero at t_sync, then engaged
    p = res.params
    assert res.slip[0] == p.sleeve_speed - p.gear_speed_initial
    assert res.feasible and res.t_sync is not None
    i = int(np.searchsorted(res.t, res.t_sync))  # first sample after the cone stuck
    # within one tick of main synchronization (T_c dt / (I_g + I_r) < 0.3 rad/s) of zero just before
    assert 0 < res.slip[i - 1] < 0.02 * res.slip[0]
    in2 = np.array([ph == "2" for ph in res.phase])
    assert np.all(np.diff(res.slip[in2]) < 0)  # the speed difference only falls in main synchronization
    out = tmp_path / "rig.csv"
    assert main(["run", "--profile", f"table:{TABLE}", "--csv", str(out)]) == 0
    header = out.read_text().splitlines()[0].split(",")
    assert "slip" in header and "F_s" in header
