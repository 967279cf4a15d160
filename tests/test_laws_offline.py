"""The closed-loop laws offline: ``synchro-sim run`` and ``sweep`` take the campaigns' spec
strings, and for every shipped law the offline run equals the lockstep campaign's bit for bit."""
from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from campaignutil import controller, run_states, summary, write_campaign
from rosutil import Domain
from synchro_sim import Params, simulate, studies
from synchro_sim.laws import CLOSED_LOOP_KINDS, make_profile, profile_spec_string

SIM_CLI = str(Path(sys.executable).with_name("synchro-sim"))

#: One spec per shipped law, in the string form a campaign and synchro-sim both read.
LAW_SPECS = {
    "slip_scheduled": "slip_scheduled:max=450,min=150,slip_ref=10",
    "chamfer_limit": "chamfer_limit:limit=300,recover_rate=2000,base=(paper:max=600,rate=4000)",
    "sleeve_pi": "sleeve_pi:v_ref=0.3,kp=2000,ki=200000,base=(paper)",
}


def test_every_shipped_law_has_a_spec_here():
    assert set(LAW_SPECS) == set(CLOSED_LOOP_KINDS)


def test_spec_string_of_a_mapping_reads_back_to_the_same_law():
    spec = {"kind": "chamfer_limit", "limit": 300.0, "base": {"kind": "paper", "max": 600.0}}
    text = profile_spec_string(spec)
    a = simulate(None, make_profile(spec), t_end=0.4)
    b = simulate(None, make_profile(text), t_end=0.4)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.commands, b.commands)
    with pytest.raises(ValueError, match="unbalanced"):
        make_profile("chamfer_limit:base=(paper:max=600")
    with pytest.raises(ValueError, match="unknown profile kind 'nope'; known: .*sleeve_pi"):
        make_profile("nope:x=1")


def test_one_law_object_serves_a_sweep_of_runs():
    """A study reuses one profile object for every point: a law must start afresh each run."""
    law = make_profile(LAW_SPECS["chamfer_limit"])
    res = studies.cone_study(Params(), law, angles_deg=[6.0, 8.0], mus=[0.12, 0.17], progress=False)
    for a, m, t in zip(res.columns["cone_angle_deg"], res.columns["mu_cone"], res.columns["t_sync"]):
        fresh = simulate(Params().replace(cone_angle=np.deg2rad(a), mu_cone=m),
                         make_profile(LAW_SPECS["chamfer_limit"]))  # t_sync is known at engagement
        assert t == fresh.t_sync


def test_sweep_cli_takes_a_law_spec(tmp_path):
    res = subprocess.run([SIM_CLI, "sweep", "amplitude", "--profile",
                          LAW_SPECS["slip_scheduled"], "--samples", "1", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    with open(tmp_path / "amplitude.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    # the smallest amplitude synchronizes under the law; larger ones may clash (docs/model.md §8)
    assert rows and rows[0]["t_sync_mean"] not in ("", "nan")
    assert all(0.0 <= float(r["engaged_fraction"]) <= 1.0 for r in rows)
    bad = subprocess.run([SIM_CLI, "run", "--profile", "slip_scheduled:max=-1"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "max must be > 0" in bad.stderr and bad.stderr.count("\n") == 1


def offline_csv(tmp_path, spec: str, t_end: float) -> tuple[list[tuple], list[float]]:
    """``synchro-sim run --profile SPEC --csv``: positions [x_s, theta_s, x_r, theta_r, theta_g]
    and shift force per sample."""
    out = tmp_path / f"{spec.split(':')[0]}.csv"
    res = subprocess.run([SIM_CLI, "run", "--profile", spec, "--t-end", str(t_end),
                          "--csv", str(out)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    q = [tuple(float(r[c]) for c in ("x_s", "theta_s", "x_r", "theta_r", "theta_g")) for r in rows]
    return q, [float(r["F_s"]) for r in rows]


def test_offline_law_equals_the_lockstep_campaign_bit_for_bit(tmp_path):
    runs = "".join(f"\n  - name: {k}\n    profile: '{v}'" for k, v in LAW_SPECS.items())
    c = write_campaign(tmp_path / "laws.yaml", "campaign: laws\nmode: lockstep\n"
                       "defaults: {end: {timeout: 1.0}}\nruns:" + runs + "\n")
    with Domain() as d:
        rc, log = controller(d.env(), c, tmp_path / "bags")
    assert rc == 0, log
    rows, _ = summary(tmp_path / "bags", "laws")
    assert [r["run"] for r in rows] == list(LAW_SPECS)
    for row in rows:
        spec = LAW_SPECS[row["run"]]
        assert row["status"] == "complete" and row["end_reason"] == "engaged"
        pos, cmds = run_states(tmp_path / "bags" / "laws" / row["run"], row["ticks"])
        q_off, f_off = offline_csv(tmp_path, spec, 1.0)
        assert len(pos) == len(q_off) == row["ticks"]
        assert pos == q_off, row["run"]                              # every state, bit for bit
        assert cmds == f_off[:len(cmds)] and len(cmds) == row["ticks"] - 1
        off = simulate(Params(), make_profile(spec), t_end=1.0)
        assert row["t_sync"] == off.t_sync and row["t_engaged"] == off.t_engaged
