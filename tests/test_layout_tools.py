"""The ``layout`` parameter through the tools: a campaign runs both layouts on the real node, and
the bag manifests, ``synchro-bag analyze``, ``replay`` and ``report`` say which layout each run used.

Bags are read with independent clients (``mcap`` for the manifest record, ``rosbags`` for the
joint states); the tools run as their command lines.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from campaignutil import JS, bag_topics, controller, write_campaign
from rosutil import Domain
from synchro_controller.campaign import CampaignError, validate_campaign_dict
from synchro_sim import Params, profiles, simulate

CAMPAIGN = """
    campaign: lay
    mode: lockstep
    defaults: {end: {timeout: 0.5}}
    runs:
      - name: generic
        profile: paper
      - name: modified
        profile: paper
        layout: modified
"""


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("layout")
    c = write_campaign(tmp / "lay.yaml", CAMPAIGN)
    with Domain() as d:
        rc, log = controller(d.env(), c, tmp / "bags")
    assert rc == 0, log
    return tmp / "bags" / "lay"


def manifest(bag: Path) -> dict:
    """The run manifest record of a bag, read with the mcap library (values JSON-encoded)."""
    (f,) = sorted(bag.glob("*.mcap"))
    with open(f, "rb") as fh:
        metas = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    out = {}
    for k, v in metas["synchro_manifest"].items():
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


def tool(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "synchro_bag", *args], stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True, timeout=300)


def speeds_at(bag: Path, t_s: float) -> dict[str, float]:
    """Joint speeds of the bag's state nearest ``t_s`` of simulated time."""
    msgs = bag_topics(bag)[JS]
    m = min(msgs, key=lambda m: abs(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 - t_s))
    return dict(zip(m.name, (float(v) for v in m.velocity)))


def test_manifests_record_the_layout_and_the_node_simulated_it(bags):
    for name in ("generic", "modified"):
        man = manifest(bags / name)
        assert man["layout"] == name
        assert man["parameters"]["layout"] == name
    # main synchronization at 150 ms: the ring turns with the gear (generic) or with the sleeve (modified)
    ring, gear, sleeve = "ring_rotation", "gear_rotation", "sleeve_rotation"
    g, m = speeds_at(bags / "generic", 0.15), speeds_at(bags / "modified", 0.15)
    assert abs(g[ring] - g[gear]) < 1e-6 < abs(g[ring] - g[sleeve])
    assert abs(m[ring] - m[sleeve]) < 1e-6 < abs(m[ring] - m[gear])


def test_analyze_replay_and_report_say_the_layout(bags, tmp_path):
    out = tmp_path / "m.json"
    p = tool("analyze", str(bags / "generic"), str(bags / "modified"), "--json", str(out))
    assert p.returncode == 0, p.stderr
    rows = json.loads(out.read_text())
    assert [r["layout"] for r in rows] == ["generic", "modified"]
    assert all(r["feasible"] for r in rows)
    assert set(rows[1]["phases"]) >= {"1c", "1a", "1f", "1b", "1d", "1e", "2", "3a"}
    # the cone's friction work from the recorded torque and the layout's cone speeds (ring - gear when
    # modified) is the offline run's ledger to a tick's accuracy
    for row in rows:
        e = simulate(Params(layout=row["layout"]), profiles.PaperProfile()).energy
        work = e["viscous_torque_loss"] + e["mixed_friction_loss"] + e["cone_friction_loss"]
        assert row["friction_work"] == pytest.approx(work, rel=0.02), row["layout"]
    head, *lines = p.stdout.splitlines()
    assert "layout" in head.split()
    assert "generic" in lines[0].split() and "modified" in lines[1].split()
    # replay re-simulates each bag in its own layout, bit for bit, and says which
    p = tool("replay", str(bags / "modified"))
    assert p.returncode == 0, p.stdout + p.stderr
    assert "layout modified" in p.stdout and "-> ok" in p.stdout
    html = tmp_path / "r.html"
    p = tool("report", str(bags), "-o", str(html))
    assert p.returncode == 0, p.stderr
    text = html.read_text()
    assert "<td class='l'>modified</td>" in text and "<td class='l'>generic</td>" in text


@pytest.mark.parametrize("doc,needle", [
    ({"campaign": "c", "runs": [{"name": "a", "profile": "paper", "layout": "borg"}]}, "'borg'"),
    ({"campaign": "c", "layout": "x", "runs": [{"name": "a", "profile": "paper"}]}, "generic, modified"),
    ({"campaign": "c", "runs": [{"name": "a", "profile": "paper", "layout": "modified",
                                 "parameters": {"layout": "generic"}}]}, "disagree"),
    ({"campaign": "c", "runs": [{"name": "a", "profile": "paper", "parameters": {"mu_cone": "high"}}]},
     "parameters.mu_cone: 'high' has the wrong type"),
])
def test_campaign_layout_key_is_checked(doc, needle):
    with pytest.raises(CampaignError, match=needle):
        validate_campaign_dict(doc)


def test_campaign_layout_key_sets_the_parameter():
    c = validate_campaign_dict({"campaign": "c", "layout": "modified", "runs": [
        {"name": "a", "profile": "paper"}, {"name": "b", "profile": "paper", "layout": "generic"}]})
    assert [r.parameters["layout"] for r in c.runs] == ["modified", "generic"]
