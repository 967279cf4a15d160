"""``internal_named``: the internal quantities by name, stamped with simulation time.

The node publishes it pre-serialized (``NamedValuesWire``); the bytes must be what the
middleware itself sends for the same message object, and independent readers (rosbags,
mcap-ros2-support) must decode them. In a recorded lockstep run every tick's message
carries the contract's names, the joint state's stamp, the internal vector's values bit
for bit, and the command the controller sent for the tick before.
"""
from __future__ import annotations

import io
import math
import subprocess
import sys
import textwrap
from array import array

import numpy as np
import pytest
from mcap.writer import Writer
from mcap_ros2.reader import read_ros2_messages
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState

import synchro_msgs_py as c
from synchro_msgs_py import conversions as conv
from synchro_msgs_py import qos as cqos
from synchro_msgs_py import topics as ct
from synchro_msgs_py.internal import (INTERNAL_FIELDS, INTERNAL_INDEX, INTERNAL_NAMED_FIELDS, NUM_INTERNAL,
                                      NUM_INTERNAL_NAMED, SHIFT_FORCE_COMMAND)
from synchro_msgs_py.runs import run_frame_id, run_of_frame_id
from synchro_msgs_py.wire import NamedValuesWire, cdr_template
from rosutil import Domain, RosClient

TS = get_typestore(Stores.ROS2_JAZZY)
RNG = np.random.default_rng(15)
JS_TYPE = "sensor_msgs/msg/JointState"
NS = 1_000_000_000


def _values():
    vals = array("d", RNG.normal(size=NUM_INTERNAL_NAMED) * 100.0)
    vals[-1] = math.nan  # no command yet: NaN passes through bit for bit
    return vals


def test_the_contract_row():
    spec = ct.topic_spec(ct.INTERNAL_NAMED)
    assert spec.type == JS_TYPE and spec.direction == ct.OUT and spec.resolved() == "/synchro/internal_named"
    assert cqos.qos_spec(ct.INTERNAL_NAMED) == cqos.qos_spec(ct.INTERNAL)  # same rate, same profile
    assert INTERNAL_NAMED_FIELDS[:NUM_INTERNAL] == INTERNAL_FIELDS
    assert INTERNAL_NAMED_FIELDS[NUM_INTERNAL:] == (SHIFT_FORCE_COMMAND,)
    assert len(set(INTERNAL_NAMED_FIELDS)) == NUM_INTERNAL_NAMED == len(c.INTERNAL_NAMED_UNITS)
    assert c.INTERNAL_NAMED_UNITS[:NUM_INTERNAL] == c.INTERNAL_UNITS
    assert c.INTERNAL_NAMED_MEANINGS[:NUM_INTERNAL] == c.INTERNAL_MEANINGS
    assert len(c.INTERNAL_NAMED_MEANINGS) == NUM_INTERNAL_NAMED
    # a role of its own: the bag tools map roles to topics one to one
    assert [t.role for t in ct.TOPICS].count(spec.role) == 1


def test_the_encoder_refuses_a_wrong_length():
    w = NamedValuesWire()
    with pytest.raises(ValueError, match="values for"):
        w.encode(0, array("d", [1.0] * NUM_INTERNAL))
    with pytest.raises(ValueError, match="the contract has"):
        conv.internal_named_msg(0, [1.0] * NUM_INTERNAL)


@pytest.fixture(scope="module")
def wire_vs_rmw():
    """(cases, bytes from the wire encoder, bytes a raw subscriber got from a message-object publisher)."""
    cases = [(s, run_frame_id(r), _values()) for s, r in ((0, 0), (1_000_000, 3), (12_345_678_901, 1234567))]
    with Domain() as dom, RosClient(dom, "named_wire_check") as cl:
        got = []
        cl.node.create_subscription(JointState, "named", got.append, cqos.STATE_QOS, raw=True)
        pub = cl.node.create_publisher(JointState, "named", cqos.STATE_QOS)
        cl.spin_until(lambda: pub.get_subscription_count(), 10, "matching")
        expected = []
        for stamp, fid, vals in cases:
            pub.publish(conv.internal_named_msg(stamp, vals, fid))
            expected.append(NamedValuesWire(fid).encode(stamp, vals))
        cl.spin_until(lambda: len(got) == len(cases), 10, "raw messages")
    return cases, expected, [bytes(b) for b in got]


def test_wire_bytes_equal_what_the_middleware_sends(wire_vs_rmw):
    _cases, expected, got = wire_vs_rmw
    assert got == expected
    # the template is the same layout with zeros
    assert len(cdr_template("internal_named", frame_id=run_frame_id(0))) == len(expected[0])


def test_rosbags_decodes_the_wire_bytes(wire_vs_rmw):
    cases, expected, _ = wire_vs_rmw
    for (stamp, fid, vals), raw in zip(cases, expected):
        m = TS.deserialize_cdr(raw, JS_TYPE)
        assert m.header.stamp.sec * NS + m.header.stamp.nanosec == stamp
        assert m.header.frame_id == fid and run_of_frame_id(fid) is not None
        assert list(m.name) == list(INTERNAL_NAMED_FIELDS)
        assert np.asarray(m.position).tobytes() == vals.tobytes()
        assert len(m.velocity) == len(m.effort) == 0
        assert bytes(TS.serialize_cdr(m, JS_TYPE)) == raw  # rosbags' own encoder agrees
        assert list(conv.internal_named_to_dict(m)) == list(INTERNAL_NAMED_FIELDS)


def test_mcap_ros2_decodes_the_wire_bytes(wire_vs_rmw):
    cases, expected, _ = wire_vs_rmw
    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="ros2", library="test")
    sid = w.register_schema("sensor_msgs/JointState", "ros2msg", c.ros2msg_schema_bytes(JS_TYPE))
    ch = w.register_channel("/synchro/internal_named", "cdr", sid)
    for n, raw in enumerate(expected):
        w.add_message(ch, log_time=n, publish_time=n, data=raw)
    w.finish()
    buf.seek(0)
    msgs = [m.ros_msg for m in read_ros2_messages(buf)]
    assert len(msgs) == len(cases)
    for (stamp, fid, vals), m in zip(cases, msgs):
        assert m.header.frame_id == fid and m.header.stamp.sec * NS + m.header.stamp.nanosec == stamp
        assert list(m.name) == list(INTERNAL_NAMED_FIELDS)
        assert np.asarray(m.position).tobytes() == vals.tobytes()


# ---------------------------------------------------------------------------------------------- a recorded run
@pytest.fixture(scope="module")
def lockstep_bag(tmp_path_factory):
    """One short lockstep run recorded by the controller (its own node, a private domain)."""
    tmp = tmp_path_factory.mktemp("named")
    campaign = tmp / "campaign.yaml"
    campaign.write_text(textwrap.dedent("""
        campaign: named
        mode: lockstep
        runs:
          - name: ramp
            profile: 'ramp:rate=4000,max=400'
            end: {timeout: 0.08}
    """))
    out = tmp / "bags"
    with Domain() as dom:
        p = subprocess.run([sys.executable, "-m", "synchro_controller", "--campaign", str(campaign),
                            "--output", str(out), "--no-progress"], env=dom.env(),
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=120)
    assert p.returncode == 0, p.stdout
    return out / "named" / "ramp"


def _by_topic(bag):
    """Per topic, the messages in file order, decoded with rosbags (strict CDR sizes)."""
    out: dict[str, list] = {}
    with AnyReader([bag], default_typestore=TS) as r:
        for conn, _t, raw in r.messages():
            out.setdefault(conn.topic, []).append(r.deserialize(raw, conn.msgtype))
    return out


def test_recorded_lockstep_run_carries_the_internal_vector_by_name(lockstep_bag):
    msgs = _by_topic(lockstep_bag)
    named = msgs["/synchro/internal_named"]
    internal = msgs["/synchro/internal"]
    states = msgs["/synchro/joint_states"]
    commands = [m.data for m in msgs["/synchro/shift_force"]]
    n = len(states)
    assert n > 50 and len(named) == len(internal) == n and len(commands) == n - 1
    period_ns = (states[1].header.stamp.sec * NS + states[1].header.stamp.nanosec)
    for k, (m, im, js) in enumerate(zip(named, internal, states)):
        stamp = m.header.stamp.sec * NS + m.header.stamp.nanosec
        # the tick's simulation time, the joint state's stamp and run marker
        assert stamp == k * period_ns == js.header.stamp.sec * NS + js.header.stamp.nanosec
        assert m.header.frame_id == js.header.frame_id == states[0].header.frame_id
        assert run_of_frame_id(m.header.frame_id) is not None
        assert list(m.name) == list(INTERNAL_NAMED_FIELDS)
        assert len(m.velocity) == len(m.effort) == 0
        # the internal vector at the same tick, bit for bit
        assert np.asarray(m.position[:NUM_INTERNAL]).tobytes() == np.asarray(im.data).tobytes()
        # the command as received: the controller's answer to the tick before (none at tick 0)
        cmd = m.position[INTERNAL_NAMED_FIELDS.index(SHIFT_FORCE_COMMAND)]
        if k == 0:
            assert math.isnan(cmd)
        else:
            assert cmd == commands[k - 1]
            # valid and below the clamp: applied as sent
            assert m.position[INTERNAL_INDEX["shift_force_applied"]] == cmd
    assert max(commands) > 0.0  # the ramp did push


def test_mcap_ros2_reads_the_recorded_topic(lockstep_bag):
    with open(next(lockstep_bag.glob("*.mcap")), "rb") as f:
        named = [m for m in read_ros2_messages(f, topics=["/synchro/internal_named"])]
    assert named and named[0].channel.message_encoding == "cdr"
    assert named[0].schema.name == JS_TYPE
    assert all(list(m.ros_msg.name) == list(INTERNAL_NAMED_FIELDS) for m in named)
