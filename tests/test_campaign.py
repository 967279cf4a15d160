"""Campaign files and closed-loop laws (no ROS): validation before anything runs."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from synchro_controller.campaign import CampaignError, load_campaign
from synchro_controller.laws import (ChamferLimitProfile, SleevePIProfile, SlipScheduledProfile,
                                     make_profile)
from synchro_sim import Params, simulate
from synchro_sim.profiles import Observation, PaperProfile

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "ros_ws" / "src" / "synchro_controller" / "config"


def write(tmp_path, text: str, name: str = "c.yaml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


@pytest.mark.parametrize("path", sorted(CONFIG.glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_campaigns_are_valid(path):
    c = load_campaign(path)
    assert c.runs and len({r.name for r in c.runs}) == len(c.runs)
    for r in c.runs:
        r.make_profile()


def test_sweep_and_repetitions_expand_into_named_runs(tmp_path):
    c = load_campaign(write(tmp_path, """
        campaign: s
        defaults: {parameters: {mu_cone: 0.15}, end: {timeout: 0.5}}
        runs:
          - name: grid
            profile: {kind: ramp, rate: 2000.0, max: 300.0}
            repetitions: 2
            sweep: {profile.max: [200, 400], parameters.gear_speed_initial: [60.0]}
    """))
    assert [r.name for r in c.runs] == [
        "grid_max200_gear_speed_initial60_r01", "grid_max200_gear_speed_initial60_r02",
        "grid_max400_gear_speed_initial60_r01", "grid_max400_gear_speed_initial60_r02"]
    r = c.runs[2]
    assert r.profile == {"kind": "ramp", "rate": 2000.0, "max": 400.0}
    assert r.parameters == {"mu_cone": 0.15, "gear_speed_initial": 60.0}
    assert r.end.timeout == 0.5 and r.end.stop_on == ("engaged", "clash")
    assert c.mode == "lockstep" and c.publish_rate == 1000.0


BAD = {
    "unknown profile (string)": (
        "runs:\n  - name: a\n    profile: warp:speed=9\n",
        ["runs[0] ('a')", "unknown profile kind 'warp'"]),
    "unknown profile (mapping)": (
        "runs:\n  - name: a\n    profile: {kind: warp}\n",
        ["runs[0] ('a')", "unknown profile kind 'warp'"]),
    "unknown profile setting": (
        "runs:\n  - name: a\n    profile: {kind: slip_scheduled, gain: 3}\n",
        ["runs[0] ('a')", "unknown setting 'gain'"]),
    "bad profile value": (
        "runs:\n  - name: a\n    profile: 'ramp:rate=-5,max=100'\n",
        ["runs[0] ('a')", "rate must be a positive number"]),
    "wrong type": (
        "runs:\n  - name: a\n    profile: paper\n    repetitions: two\n",
        ["runs[0] ('a') repetitions", "wrong type"]),
    "wrong type of a parameter": (
        "runs:\n  - name: a\n    profile: paper\n    parameters: {mu_cone: high}\n",
        ["runs[0] ('a') parameters.mu_cone", "wrong type"]),
    "negative timeout": (
        "runs:\n  - name: a\n    profile: paper\n    end: {timeout: -1.0}\n",
        ["runs[0] ('a') end.timeout", "-1.0 must be > 0"]),
    "negative wall timeout in defaults": (
        "defaults: {end: {wall_timeout: -3}}\nruns:\n  - name: a\n    profile: paper\n",
        ["defaults.end.wall_timeout", "must be > 0"]),
    "zero repetitions": (
        "runs:\n  - name: a\n    profile: paper\n    repetitions: 0\n",
        ["runs[0] ('a') repetitions", "must be >= 1"]),
    "unknown parameter": (
        "runs:\n  - name: a\n    profile: paper\n    parameters: {mu_cones: 0.1}\n",
        ["runs[0] ('a') parameters", "unknown parameter 'mu_cones'", "did you mean 'mu_cone'"]),
    "unknown parameter in a sweep": (
        "runs:\n  - name: a\n    profile: paper\n    sweep: {parameters.sleeve_mas: [1, 2]}\n",
        ["runs[0] ('a') sweep", "unknown parameter 'sleeve_mas'"]),
    "parameter out of range": (
        "runs:\n  - name: a\n    profile: paper\n    parameters: {mu_cone: 3.0}\n",
        ["runs[0] ('a') parameters", "mu_cone = 3.0", "out of range"]),
    "unknown key": (
        "runs:\n  - name: a\n    profile: paper\n    timeout: 3\n",
        ["runs[0] ('a')", "unknown key(s) 'timeout'"]),
    "unknown stop event": (
        "runs:\n  - name: a\n    profile: paper\n    end: {stop_on: [lunch]}\n",
        ["runs[0] ('a') end.stop_on[0]", "lunch"]),
    "bad mode": (
        "mode: turbo\nruns:\n  - name: a\n    profile: paper\n",
        ["mode", "turbo"]),
    "missing table file": (
        "runs:\n  - name: a\n    profile: 'table:nope.csv'\n",
        ["runs[0] ('a') profile", "nope.csv"]),
    "duplicate run names": (
        "runs:\n  - name: a\n    profile: paper\n  - name: a\n    profile: paper\n",
        ["runs[1] ('a')", "unique"]),
    "no runs": ("runs: []\n", ["runs", "non-empty"]),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_campaign_is_refused_naming_file_entry_and_problem(tmp_path, case):
    text, needles = BAD[case]
    p = write(tmp_path, "campaign: bad\n" + text)
    with pytest.raises(CampaignError) as ei:
        load_campaign(p)
    msg = str(ei.value)
    assert msg.startswith(f"{p}: "), msg
    for n in needles:
        assert n in msg, f"{n!r} not in {msg!r}"


def test_not_a_mapping_and_bad_yaml(tmp_path):
    with pytest.raises(CampaignError, match="a campaign is a mapping"):
        load_campaign(write(tmp_path, "- 1\n- 2\n"))
    with pytest.raises(CampaignError, match="not valid YAML"):
        load_campaign(write(tmp_path, "campaign: [\n", "b.yaml"))
    with pytest.raises(CampaignError, match="cannot read"):
        load_campaign(tmp_path / "missing.yaml")


def test_cli_refuses_a_bad_file_before_anything_runs(tmp_path):
    p = write(tmp_path, """
        campaign: bad
        runs:
          - name: ok
            profile: paper
          - name: broken
            profile: paper
            parameters: {not_a_parameter: 1.0}
    """)
    out = tmp_path / "bags"
    res = subprocess.run([sys.executable, "-m", "synchro_controller", "--campaign", str(p),
                          "--output", str(out)], capture_output=True, text=True, timeout=60,
                         cwd=tmp_path, env=dict(os.environ, ROS_DOMAIN_ID="0"))
    assert res.returncode == 2
    assert str(p) in res.stderr and "runs[1] ('broken')" in res.stderr
    assert "unknown parameter 'not_a_parameter'" in res.stderr
    assert not out.exists()          # no bag, no simulation node, nothing
    assert "starting the simulation node" not in res.stdout


def test_cli_refuses_to_overwrite_existing_runs(tmp_path):
    p = write(tmp_path, "campaign: c\nruns:\n  - name: a\n    profile: paper\n")
    (tmp_path / "bags" / "c" / "a").mkdir(parents=True)
    res = subprocess.run([sys.executable, "-m", "synchro_controller", "--campaign", str(p),
                          "--output", str(tmp_path / "bags")], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 2 and "refusing to overwrite" in res.stderr
    assert list((tmp_path / "bags" / "c").iterdir()) == [tmp_path / "bags" / "c" / "a"]


# ---------------------------------------------------------------- closed-loop laws
def obs(t, phase="2", slip=20.0, v_s=0.0, chamfer=0.0, k=0):
    return Observation(k, t, phase, 0.0, (0.0,) * 5, (v_s, 100.0 + slip, 0.0, 0.0, 100.0),
                       chamfer_force=chamfer)


def test_slip_schedule_eases_off_as_the_speeds_meet():
    law = SlipScheduledProfile(rate=4000.0, max=500.0, min=100.0, slip_ref=10.0, after=250.0)
    assert law(obs(0.05, slip=30.0)) == 200.0                  # still on the ramp
    assert law(obs(0.5, slip=30.0)) == 500.0                   # full force at high slip
    assert law(obs(0.5, slip=5.0)) == pytest.approx(300.0)     # half-way down the schedule
    assert law(obs(0.5, slip=0.0)) == pytest.approx(100.0)
    assert law(obs(0.5, phase="3a", slip=0.0)) == 250.0


def test_chamfer_limit_cuts_the_force_and_recovers():
    law = ChamferLimitProfile(base=lambda o: 600.0, limit=300.0, recover_rate=1000.0)
    assert law(obs(0.0)) == 600.0
    f = law(obs(0.001, chamfer=1200.0))                        # 4x over the limit
    assert f == pytest.approx(150.0)
    assert law(obs(0.002, chamfer=300.0)) == pytest.approx(151.0)  # relaxing at 1000 N/s
    for i in range(3, 1000):
        f = law(obs(i * 1e-3, chamfer=0.0))
    assert f == 600.0


def test_sleeve_pi_tracks_the_speed_reference_only_in_free_travel():
    law = SleevePIProfile(base=lambda o: 300.0, v_ref=0.2, kp=1000.0, ki=1e4, min=0.0, max=800.0)
    assert law(obs(0.1, phase="2")) == 300.0
    assert law(obs(0.2, phase="4", v_s=0.1)) == pytest.approx(300.0 + 1000.0 * 0.1)
    f2 = law(obs(0.201, phase="4", v_s=0.1))
    assert f2 == pytest.approx(300.0 + 100.0 + 1e4 * 0.1 * 0.001)
    assert law(obs(0.202, phase="4", v_s=5.0)) == 0.0          # clamped, no wind-up


def test_closed_loop_laws_run_offline_and_react_to_the_state():
    p = Params()
    paper = simulate(p, PaperProfile(max=600.0, rate=4000.0), t_end=1.0)
    limited = simulate(p, make_profile({"kind": "chamfer_limit", "limit": 300.0,
                                        "base": {"kind": "paper", "max": 600.0, "rate": 4000.0}}),
                       t_end=1.0)
    assert paper.feasible and limited.feasible
    assert max(limited.commands) < max(paper.commands)
    assert limited.t_sync > paper.t_sync                      # less force, slower
    sched = simulate(p, make_profile("slip_scheduled"), t_end=1.0)
    assert sched.feasible and math.isfinite(sched.t_sync)
    # deterministic: a fresh law gives the same command stream
    again = simulate(p, make_profile("slip_scheduled"), t_end=1.0)
    assert list(again.commands) == list(sched.commands)
