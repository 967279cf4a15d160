"""synchro-bag play: a subscriber on a private domain receives every recorded message,
byte-identical, with the recorded timing (scaled by the rate factor) within tolerance."""
from __future__ import annotations

import sys
import time

import numpy as np
import pytest

from synchro_sim import Params, profiles

from synchro_bag import write
from synchro_msgs_py.bag.reader import open_bag

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from rosutil import Domain, NodeProcess, RosClient  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, String
import subprocess
from synchro_bag import play

RATE = 0.5


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    rec = write.record_lockstep(Params(), profiles.parse_profile("paper"), t_end=1.0, profile_spec="paper")
    path = tmp_path_factory.mktemp("play") / "run"
    write.write_bag(path, rec.streams, rec.manifest)
    return path


def _qos(depth=1000, latched=False):

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _player(domain, bag, *extra):
    return NodeProcess([sys.executable, "-m", "synchro_bag", "play", str(bag), "--wait-subscribers", "30", *extra],
                       domain.env())


def test_play_reproduces_counts_bytes_and_timing(bag):

    b = open_bag(bag)
    counts = {t: info.count for t, info in b.topics.items()}
    recorded = b.read(["/synchro/joint_states"])["/synchro/joint_states"]
    with Domain() as dom, RosClient(dom, name="play_listener") as cli:
        arrivals = []
        js = cli.collect("/synchro/joint_states", JointState, _qos(),
                         callback=lambda _m: arrivals.append(time.monotonic()))
        got = {
            "/synchro/joint_states": js,
            "/synchro/shift_force": cli.collect("/synchro/shift_force", Float64, _qos()),
            "/synchro/internal": cli.collect("/synchro/internal", Float64MultiArray, _qos()),
            "/synchro/phase": cli.collect("/synchro/phase", String, _qos(latched=True)),
            "/clock": cli.collect("/clock", Clock, _qos()),
        }
        assert set(got) == set(counts)
        proc = _player(dom, bag, "--rate", str(RATE))
        try:
            cli.spin_until(lambda: all(len(got[t]) >= counts[t] for t in counts), timeout=60,
                           what=f"all recorded messages ({counts})")
            proc.wait(timeout=30)
        finally:
            proc.stop()
        assert proc.returncode == 0, proc.output()
        cli.spin_for(0.2)  # nothing beyond the recording arrives
        assert {t: len(v) for t, v in got.items()} == counts
    # the stored bytes went out unchanged
    pos = np.array([m.position for m in js])
    assert np.array_equal(pos, recorded["position"])
    assert [m.data for m in got["/synchro/phase"]][-1] == "engaged"
    # timing: arrival offsets follow the recorded log times / rate
    want = (recorded.log_time - recorded.log_time[0]) * 1e-9 / RATE
    have = np.array(arrivals) - arrivals[0]
    span = want[-1]
    assert have[-1] == pytest.approx(span, abs=max(0.1, 0.2 * span))
    assert float(np.median(np.abs(have - want))) < 0.05


def test_play_topic_filter_and_loop(bag):

    b = open_bag(bag)
    n_phase = b.topics["/synchro/phase"].count
    with Domain() as dom, RosClient(dom, name="play_filter") as cli:
        phase = cli.collect("/synchro/phase", String, _qos(latched=True))
        force = cli.collect("/synchro/shift_force", Float64, _qos())
        proc = _player(dom, bag, "--topics", "/synchro/phase", "--loop", "--loops", "2", "--rate", "4")
        try:
            cli.spin_until(lambda: len(phase) >= 2 * n_phase, timeout=60, what="two passes of the phase topic")
            proc.wait(timeout=30)
        finally:
            proc.stop()
        assert proc.returncode == 0, proc.output()
        cli.spin_for(0.2)
        assert len(phase) == 2 * n_phase
        assert force == []


def test_play_unknown_topic_is_bad_input(bag):

    res = subprocess.run([sys.executable, "-m", "synchro_bag", "play", str(bag), "--topics", "/nope"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert "/nope" in res.stderr and str(bag) in res.stderr and "Traceback" not in res.stderr


@pytest.fixture(scope="module")
def rosbags_bag(tmp_path_factory):
    """The same kind of run written by the rosbags writer, which records no QoS offer."""
    rec = write.record_lockstep(Params(), profiles.parse_profile("paper"), t_end=1.0)
    path = tmp_path_factory.mktemp("play_rosbags") / "run"
    write.write_bag(path, rec.streams, writer="rosbags")
    return path


def test_qos_without_recorded_offers_is_the_contracts(bag, rosbags_bag):


    b = open_bag(rosbags_bag)
    assert b.topics["/synchro/phase"].offered_qos_profiles.strip() in ("", "[]")  # no offer recorded
    chosen = {t: play.topic_qos(t, i.msgtype, i.offered_qos_profiles) for t, i in b.topics.items()}
    prof, src = chosen["/synchro/phase"]
    assert src == "contract"
    assert prof.durability == DurabilityPolicy.TRANSIENT_LOCAL and prof.depth == 13
    prof, src = chosen["/synchro/joint_states"]
    assert src == "contract" and prof.durability == DurabilityPolicy.VOLATILE and prof.depth == 1000
    assert prof.reliability == ReliabilityPolicy.RELIABLE
    # in another namespace too; a topic outside the contract gets the default
    assert play.topic_qos("/bench/synchro/phase", "std_msgs/msg/String", "")[1] == "contract"
    assert play.topic_qos("/chatter", "std_msgs/msg/String", "")[1] == "default"
    assert play.topic_qos("/synchro/phase", "std_msgs/msg/Float64", "")[1] == "default"
    # a recorded offer wins
    info = open_bag(bag).topics["/synchro/phase"]
    prof, src = play.topic_qos("/synchro/phase", info.msgtype, info.offered_qos_profiles)
    assert src == "recorded offer" and prof.durability == DurabilityPolicy.TRANSIENT_LOCAL


def test_play_rosbags_bag_to_a_latched_subscriber(rosbags_bag):

    n_phase = open_bag(rosbags_bag).topics["/synchro/phase"].count
    with Domain() as dom, RosClient(dom, name="play_latched") as cli:
        phase = cli.collect("/synchro/phase", String, _qos(depth=13, latched=True))
        proc = _player(dom, rosbags_bag, "--topics", "/synchro/phase", "--rate", "4")
        try:
            cli.spin_until(lambda: len(phase) >= n_phase, timeout=40, what="every phase message")
            proc.wait(timeout=30)
        finally:
            proc.stop()
        assert proc.returncode == 0, proc.output()
        assert [m.data for m in phase][-1] == "engaged" and len(phase) == n_phase
