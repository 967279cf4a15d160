"""The lockstep node reads a command's force from its CDR bytes (CommandWait.take_force): both
byte orders of the CDR encapsulation give the force as sent, and bad values still go through the
input policy. Commands are published as serialized bytes by a plain rclpy publisher."""
from __future__ import annotations

import math
import struct

import pytest

from rosutil import Domain, RosClient, start_sim_node

from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from synchro_msgs_py import qos as cqos
from synchro_msgs_py.internal import INTERNAL_INDEX

APPLIED = INTERNAL_INDEX["shift_force_applied"]
TIMEOUT = 20.0


def cdr_float64(value: float, *, big_endian: bool) -> bytes:
    """std_msgs/Float64 as CDR: the encapsulation (CDR_BE 00 00, CDR_LE 00 01, options 00 00),
    then the double in that byte order (offset 4 is aligned for it)."""
    return (b"\x00\x00\x00\x00" + struct.pack(">d", value) if big_endian
            else b"\x00\x01\x00\x00" + struct.pack("<d", value))


@pytest.fixture(scope="module")
def lockstep():
    with Domain() as dom:
        proc = start_sim_node(dom, mode="lockstep", publish_rate=1000.0, shift_force_max=5000.0)
        try:
            with RosClient(dom, "intake_client") as c:
                internal = c.collect("/synchro/internal", Float64MultiArray, cqos.STATE_QOS)
                c.collect("/synchro/joint_states", JointState, cqos.STATE_QOS)  # the node waits for one
                pub = c.node.create_publisher(Float64, "/synchro/shift_force", cqos.COMMAND_QOS)
                c.spin_until(lambda: internal, TIMEOUT, "tick 0")
                yield c, pub, internal
        finally:
            proc.close()


def _answer(c, pub, internal, raw: bytes) -> float:
    """Answer the state that is out with ``raw``; the force the next tick applied."""
    n = len(internal)
    pub.publish(raw)
    c.spin_until(lambda: len(internal) > n, TIMEOUT, "the next tick")
    assert len(internal) == n + 1
    return internal[-1].data[APPLIED]


@pytest.mark.parametrize("big_endian", [False, True])
def test_force_read_in_either_byte_order(lockstep, big_endian):
    for value in (123.25, 4321.0625, math.pi * 100):
        assert _answer(*lockstep, cdr_float64(value, big_endian=big_endian)) == value


def test_bad_values_from_bytes_follow_the_input_policy(lockstep):
    assert _answer(*lockstep, cdr_float64(250.5, big_endian=True)) == 250.5
    assert _answer(*lockstep, cdr_float64(math.nan, big_endian=True)) == 250.5  # refused: last valid
    assert _answer(*lockstep, cdr_float64(-3.0, big_endian=False)) == 0.0  # clamped to 0 N
    assert _answer(*lockstep, cdr_float64(1e9, big_endian=True)) == 5000.0  # clamped to shift_force_max
