"""Outside controller commands per campaign run: the shipped example drives a lockstep run
bit for bit like the law offline; commands that exit early, never match or hang fail their
run with the reason, and the campaign goes on."""
from __future__ import annotations

import json

from pathlib import Path

import pytest

from campaignutil import controller, run_states, summary, write_campaign
from rosutil import Domain
from synchro_sim import Params, simulate
from synchro_sim.laws import make_profile

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "tcu_controller.py"
LAW = "slip_scheduled:max=450,min=150"


@pytest.fixture(scope="module")
def domain():
    with Domain() as d:
        yield d


def test_controller_commands_per_run(domain, tmp_path):
    ignore_sigint = "import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); time.sleep(120)"
    c = write_campaign(tmp_path / "cmds.yaml", f"""
        campaign: cmds
        mode: lockstep
        defaults: {{end: {{timeout: 1.0}}}}
        runs:
          - name: tcu
            controller:
              command: [python, {json.dumps(str(EXAMPLE))}, --profile, {json.dumps(LAW)}]
              ready_timeout: 30
          - name: early
            controller: {{command: [python, -c, "import sys; sys.exit(3)"]}}
          - name: never
            controller: {{command: [python, -c, {json.dumps(ignore_sigint)}], ready_timeout: 2,
                          stop_timeout: 1}}
          - name: after
            profile: paper
            end: {{timeout: 0.05}}
    """)
    out = tmp_path / "bags"
    rc, log = controller(domain.env(), c, out)
    assert rc == 1, log                               # a run failed; the campaign went on
    rows = {r["run"]: r for r in summary(out, "cmds")[0]}
    assert list(rows) == ["tcu", "early", "never", "after"]

    tcu = rows["tcu"]
    assert tcu["status"] == "complete" and tcu["end_reason"] == "engaged", tcu
    assert tcu["controller"].endswith(f"--profile {LAW}") and tcu["controller_stop"] == "SIGINT"
    assert tcu["controller_exit"] == 0
    off = simulate(Params(), make_profile(LAW), t_end=1.0)
    pos, cmds = run_states(out / "cmds" / "tcu", tcu["ticks"])
    assert len(pos) == tcu["ticks"] == len(off.t)
    assert pos == [tuple(map(float, q)) for q in off.q]        # bit for bit
    # the answers to every tick but the last are the run's commands (and the law's)
    assert cmds[:tcu["commands"]] == list(off.commands) and tcu["commands"] == tcu["ticks"] - 1
    assert tcu["t_sync"] == off.t_sync and tcu["t_engaged"] == off.t_engaged
    logs = out / "logs" / "cmds" / "tcu"
    text = (logs / "stdout.log").read_text()
    assert f"ROS_DOMAIN_ID {domain.id}" in text and "on /synchro" in text and "stopped" in text
    # the bag folder holds only the bag
    assert {p.suffix for p in (out / "cmds" / "tcu").iterdir()} <= {".mcap", ".yaml", ".json"}

    early = rows["early"]
    assert early["status"] == "failed" and "exited (code 3)" in early["error"]
    assert early["controller_exit"] == 3 and early["controller_stop"] == "exited"
    never = rows["never"]
    assert never["status"] == "failed" and "timed out" in never["error"] and "publisher" in never["error"]
    assert never["controller_stop"] == "SIGTERM"              # SIGINT ignored, SIGTERM after 1 s
    assert rows["after"]["status"] == "complete" and rows["after"]["end_reason"] == "timeout"


def test_profile_and_controller_together_are_refused(tmp_path):
    c = write_campaign(tmp_path / "bad.yaml", """
        campaign: bad
        runs:
          - name: a
            profile: paper
            controller: {command: [python, x.py]}
    """)
    rc, log = controller({}, c, tmp_path / "bags", "--validate")
    assert rc == 2 and "give 'profile' or 'controller', not both" in log

