"""synchro-bag play --clock [HZ], --start-offset S, --remap FROM:=TO, as in ``ros2 bag play``.

A plain rclpy subscriber on a private domain checks what goes out: the
remapped topic carries the states from the offset on (and the recorded name
carries nothing), and /clock, generated for a bag that records none, carries
the bag time of the playback position at the asked rate.
"""
from __future__ import annotations

import subprocess
import sys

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

OFFSET_S = 0.1
CLOCK_HZ = 50.0
STATES = "/synchro/joint_states"
TARGET = "/bench/states"


def _qos(depth=1000, latched=False):

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    rec = write.record_lockstep(Params(), profiles.parse_profile("paper"), t_end=1.0, profile_spec="paper")
    root = tmp_path_factory.mktemp("play_opts")
    write.write_bag(root / "with_clock", rec.streams, rec.manifest)
    write.write_bag(root / "no_clock", [s for s in rec.streams if s.topic != "/clock"], rec.manifest)
    return root


def _player(domain, bag, *extra):
    return NodeProcess([sys.executable, "-m", "synchro_bag", "play", str(bag), "--wait-subscribers", "30", *extra],
                       domain.env())


def test_clock_offset_and_remap(bags):

    bag = bags / "no_clock"
    b = open_bag(bag)
    assert "/clock" not in b.topics
    first = min(b.topic_span(t)[0] for t in b.topics)
    js_log = b.read([STATES])[STATES].log_time
    start = first + int(OFFSET_S * 1e9)          # bag time at which playback starts
    last = int(js_log[-1])
    want_states = int(np.count_nonzero(js_log >= start))
    span_s = (last - start) * 1e-9
    want_ticks = len(np.arange(0.0, span_s + 0.5 / CLOCK_HZ, 1.0 / CLOCK_HZ))
    with Domain() as dom, RosClient(dom, name="play_opts_listener") as cli:
        moved = cli.collect(TARGET, JointState, _qos())
        original = cli.collect(STATES, JointState, _qos())
        clock = cli.collect("/clock", Clock, _qos(depth=100))
        proc = _player(dom, bag, "--clock", str(CLOCK_HZ), "--start-offset", str(OFFSET_S), "--topics", STATES,
                       "--remap", f"{STATES}:={TARGET}")
        try:
            cli.spin_until(lambda: len(moved) >= want_states and len(clock) >= want_ticks, timeout=60,
                           what=f"{want_states} states on {TARGET} and {want_ticks} clock ticks")
            proc.wait(timeout=30)
        finally:
            proc.stop()
        assert proc.returncode == 0, proc.output()
        cli.spin_for(0.2)
    assert original == []
    assert len(moved) == want_states
    # the states from the offset on, unchanged
    stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in moved], np.int64)
    recorded = b.read([STATES])[STATES]
    keep = recorded.log_time >= start
    assert np.array_equal(stamps, np.asarray(recorded["stamp_ns"])[keep])
    assert np.array_equal(np.array([m.position for m in moved]), recorded["position"][keep])
    # /clock: the bag time of the playback position, from the offset to the end, at CLOCK_HZ
    ck = np.array([m.clock.sec * 10**9 + m.clock.nanosec for m in clock], np.int64)
    assert len(ck) == want_ticks
    assert ck[0] == start
    assert np.all(np.diff(ck) > 0)
    assert ck[-1] <= last + 1e9 / CLOCK_HZ
    assert np.allclose(np.diff(ck), 1e9 / CLOCK_HZ, atol=1.0)
    # (the wall-clock pacing of play is tested in test_bag_play.py)


def test_clock_is_not_doubled_when_recorded(bags):

    bag = bags / "with_clock"
    n = open_bag(bag).topics["/clock"].count
    with Domain() as dom, RosClient(dom, name="play_opts_clock") as cli:
        clock = cli.collect("/clock", Clock, _qos())
        proc = _player(dom, bag, "--topics", "/clock", "--clock", "--rate", "4")
        try:
            cli.spin_until(lambda: len(clock) >= n, timeout=60, what=f"{n} recorded clock messages")
            proc.wait(timeout=30)
        finally:
            proc.stop()
        assert proc.returncode == 0, proc.output()
        cli.spin_for(0.2)
        assert len(clock) == n
    assert "records /clock" in proc.output()


@pytest.mark.parametrize("args, words", [
    (["--remap", "/nope:=/x"], ["/nope", "remap"]),
    (["--remap", "/synchro/phase=/x"], ["FROM:=TO"]),
    (["--remap", "/synchro/phase:=relative"], ["absolute"]),
    (["--start-offset", "100"], ["past the end"]),
    (["--start-offset", "-1"], [">= 0"]),
    (["--clock", "0"], ["clock rate"]),
])
def test_bad_play_options(bags, args, words):
    res = subprocess.run([sys.executable, "-m", "synchro_bag", "play", str(bags / "no_clock"), *args],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.stderr
    for w in words:
        assert w in res.stderr
