"""synchro-bag on a run recorded from the live loop: the simulation node in lockstep, the
controller, and its recorder, each a real process on a private ROS_DOMAIN_ID.

The truth is synchro_sim.simulate of the command stream the bag holds (read here with
rosbags, not with synchro_bag): ``synchro-bag analyze --json`` must report its t_sync and
t_engaged and its exact phase spans, and ``synchro-bag replay`` must pass within 1e-9.
"""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from rosutil import Domain  # noqa: E402

from synchro_msgs_py import bag as rb  # noqa: E402
from synchro_sim import Params, simulate  # noqa: E402
from synchro_sim.profiles import SequenceProfile  # noqa: E402
from synchro_bag.run import load_run
import synchro_sim
from synchro_bag.replay import replay

TIMEOUT = 0.6


def _bin(name: str) -> str:
    return str(Path(sys.executable).parent / name)


@pytest.fixture(scope="module")
def live_bag(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("live")
    campaign = tmp / "campaign.yaml"
    campaign.write_text(textwrap.dedent(f"""
        campaign: live
        mode: lockstep
        runs:
          - name: paper
            profile: paper
            end: {{stop_on: [engaged, clash], timeout: {TIMEOUT}}}
    """))
    out = tmp / "bags"
    with Domain() as dom:
        res = subprocess.run([_bin("synchro-controller"), "--campaign", str(campaign), "--output", str(out),
                              "--no-progress"], env=dom.env(), capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stdout + res.stderr
    return out / "live" / "paper"


@pytest.fixture(scope="module")
def truth(live_bag):
    with AnyReader([live_bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        conns = [c for c in r.connections if c.topic == "/synchro/shift_force"]
        forces = [r.deserialize(raw, c.msgtype).data for c, _t, raw in r.messages(connections=conns)]
    man = rb.read_manifest(live_bag)
    assert man["mode"] == "lockstep"
    return simulate(Params.from_dict(man["parameters"]), SequenceProfile(forces), t_end=TIMEOUT)


def test_analyze_a_live_lockstep_bag(live_bag, truth, tmp_path):
    js = tmp_path / "m.json"
    res = subprocess.run([_bin("synchro-bag"), "analyze", str(live_bag), "--json", str(js)],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    (m,) = json.loads(js.read_text())
    assert truth.t_engaged is not None
    assert m["t_sync"] == truth.t_sync and m["t_engaged"] == truth.t_engaged
    assert m["feasible"] is True and m["commands_ignored"] == 0
    assert m["phase_source"] == "resimulation"
    spans = {}
    for s in truth.phases:
        spans[s.name] = spans.get(s.name, 0.0) + (s.t_end - s.t_start)
    assert m["phases"] == spans


def test_replay_a_live_lockstep_bag(live_bag):
    res = subprocess.run([_bin("synchro-bag"), "replay", str(live_bag)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "tolerance 1e-09) -> ok" in res.stdout
    assert "FAILED" not in res.stdout
    # the controller's manifest records the node's substep, so replay needs no assumption
    assert "the manifest has no dt_max" not in res.stdout

    assert load_run(live_bag).manifest["dt_max"] == synchro_sim.DEFAULT_DT_MAX

    r = replay(live_bag)
    assert r.ok and r.max_deviation <= 1e-9 and not r.failures, r.text()
    assert r.n_compared > 200
