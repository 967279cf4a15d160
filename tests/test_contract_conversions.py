"""Conversions between synchro_sim state and messages: exact round trips, and fast enough for 1 kHz."""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

import synchro_msgs_py as c
from synchro_msgs_py import conversions as conv
from rclpy.time import Time as RclTime
from synchro_sim import Params, Stepper, profiles, tick_period_ns


@dataclass(frozen=True)
class Outputs:
    """Shaped like synchro_sim.StepOutputs (the conversions read attributes only)."""

    t: float
    phase: str
    q: np.ndarray
    qd: np.ndarray
    effort: np.ndarray
    shift_force: float
    cone_torque: float
    cone_normal_force: float
    chamfer_force: float
    spline_torque: float
    drive_torque: float
    slip: float
    friction_power: float
    lambdas: np.ndarray
    synchronized: bool
    engaged: bool


def make_outputs(seed: int = 0, phase: str = "2") -> Outputs:
    rng = np.random.default_rng(seed)
    return Outputs(
        t=0.123, phase=phase,
        q=rng.normal(size=5), qd=rng.normal(size=5) * 100, effort=rng.normal(size=5) * 1e3,
        shift_force=812.5, cone_torque=-41.25, cone_normal_force=3.5e3, chamfer_force=17.0,
        spline_torque=0.5, drive_torque=-2.0, slip=-12.75, friction_power=523.0,
        lambdas=rng.normal(size=len(c.LAMBDA_FIELDS)), synchronized=False, engaged=True,
    )


STAMPS = [0, 1, 999_999_999, 1_000_000_000, 1_000_000_001, 123_456_789_012, 2**31 * 10**9 - 1,
          -1, -1_500_000_000]


@pytest.mark.parametrize("ns", STAMPS)
def test_time_round_trip_is_exact(ns):
    t = c.ns_to_time(ns)
    assert 0 <= t.nanosec < 10**9
    assert c.time_to_ns(t) == ns
    # Same split as rclpy's own Time.to_msg.

    if ns >= 0:
        ref = RclTime(nanoseconds=ns).to_msg()
        assert (t.sec, t.nanosec) == (ref.sec, ref.nanosec)
    assert c.time_to_ns(c.clock_from_ns(ns).clock) == ns


def test_joint_state_round_trip():
    out = make_outputs(1)
    msg = c.joint_state_from_outputs(out, 4_000_123_456)
    assert list(msg.name) == list(c.JOINT_NAMES)
    assert c.time_to_ns(msg.header.stamp) == 4_000_123_456
    wire = deserialize_message(serialize_message(msg), JointState)
    q, qd, effort = c.joint_arrays(wire)
    assert np.array_equal(q, out.q) and np.array_equal(qd, out.qd) and np.array_equal(effort, out.effort)
    assert c.time_to_ns(wire.header.stamp) == 4_000_123_456

    # Refilling a message gives the same content, in the same object.
    out2 = make_outputs(2)
    again = c.joint_state_from_outputs(out2, 5, msg)
    assert again is msg
    assert np.array_equal(np.asarray(msg.position), out2.q)
    assert c.time_to_ns(msg.header.stamp) == 5
    # Names are repaired if someone changed them.
    msg.name = ["x"]
    assert list(c.joint_state_from_outputs(out2, 5, msg).name) == list(c.JOINT_NAMES)


def test_joint_arrays_matches_by_name():
    out = make_outputs(3)
    msg = c.joint_state_from_outputs(out, 0)
    perm = [4, 2, 0, 3, 1]
    shuffled = JointState()
    shuffled.name = [c.JOINT_NAMES[i] for i in perm]
    shuffled.position = [float(out.q[i]) for i in perm]
    shuffled.velocity = [float(out.qd[i]) for i in perm]
    q, qd, effort = c.joint_arrays(shuffled)
    assert np.array_equal(q, out.q) and np.array_equal(qd, out.qd)
    assert np.all(np.isnan(effort))  # effort left empty
    shuffled.name = shuffled.name[:4]
    with pytest.raises(ValueError, match="lacks joints"):
        c.joint_arrays(shuffled)
    assert np.array_equal(c.joint_arrays(msg)[2], out.effort)


def test_internal_round_trip():
    out = make_outputs(4, phase="3b")
    msg = c.internal_from_outputs(out, phase_start_s=0.0875)
    assert len(msg.data) == c.NUM_INTERNAL == len(c.INTERNAL_FIELDS)
    (dim,) = msg.layout.dim
    assert dim.label == c.INTERNAL_LABEL == ",".join(c.INTERNAL_FIELDS)
    assert dim.size == dim.stride == c.NUM_INTERNAL and msg.layout.data_offset == 0
    wire = deserialize_message(serialize_message(msg), Float64MultiArray)
    d = c.internal_to_dict(wire)
    assert list(d) == list(c.INTERNAL_FIELDS)
    for name in ("cone_torque", "cone_normal_force", "chamfer_force", "spline_torque", "drive_torque",
                 "slip", "friction_power"):
        assert d[name] == getattr(out, name)
    assert d["shift_force_applied"] == out.shift_force
    assert c.phase_label(d["phase_code"]) == "3b"
    assert d["phase_start"] == 0.0875
    assert (d["synchronized"], d["engaged"]) == (0.0, 1.0)
    assert [d[f] for f in c.LAMBDA_FIELDS] == list(out.lambdas)

    # phase_start comes from the outputs when they carry it, NaN when unknown.
    @dataclass(frozen=True)
    class WithStart(Outputs):
        phase_start: float = 0.0

    assert c.internal_to_dict(c.internal_from_outputs(WithStart(**vars(out), phase_start=0.5)))["phase_start"] == 0.5
    assert math.isnan(c.internal_to_dict(c.internal_from_outputs(out))["phase_start"])

    # Refill in place.
    again = c.internal_from_outputs(replace(out, slip=1.0), msg)
    assert again is msg and c.internal_to_dict(msg)["slip"] == 1.0
    with pytest.raises(ValueError, match="CONSTRAINTS"):
        c.internal_from_outputs(replace(out, lambdas=np.zeros(3)))


def test_internal_labels_are_checked():
    msg = c.internal_from_outputs(make_outputs(5))
    msg.layout.dim[0].label = "a,b"
    with pytest.raises(ValueError, match="carries"):
        c.internal_to_dict(msg)
    msg.layout.dim = []
    with pytest.raises(ValueError, match="no field labels"):
        c.internal_to_dict(msg)


def test_phase_and_force_messages():
    for label in c.ALL_PHASES:
        assert c.phase_msg(label).data == label
        assert c.phase_label(c.phase_code(label)) == label
    with pytest.raises(ValueError, match="known"):
        c.phase_msg("5")
    for bad in (3.5, math.inf, -math.inf, math.nan, 0, 99, "2"):
        with pytest.raises(ValueError, match="unknown phase code"):
            c.phase_label(bad)
    assert c.phase_label(7.0) == "2"
    assert c.force_msg(12).data == 12.0


def test_observation_from_messages():
    out = make_outputs(6, phase="1f")
    js = deserialize_message(serialize_message(c.joint_state_from_outputs(out, 37_000_000)), JointState)
    internal = c.internal_from_outputs(out, phase_start_s=0.031)
    obs = c.observation_from_messages(37, js, "1f", internal=internal)
    assert (obs.k, obs.phase) == (37, "1f")
    assert obs.t == 37_000_000 * 1e-9
    assert obs.phase_start == 0.031
    assert tuple(obs.q) == tuple(out.q) and tuple(obs.qd) == tuple(out.qd)
    assert (obs.cone_torque, obs.chamfer_force) == (out.cone_torque, out.chamfer_force)
    assert (obs.omega_s, obs.omega_g, obs.x_s) == (out.qd[1], out.qd[4], out.q[0])

    bare = c.observation_from_messages(37, js, "1f", 0.02)
    assert bare.phase_start == 0.02 and bare.cone_torque == 0.0
    with pytest.raises(ValueError, match="phase_start"):
        c.observation_from_messages(37, js, "1f")
    with pytest.raises(ValueError, match="NaN"):
        c.observation_from_messages(37, js, "1f", internal=c.internal_from_outputs(out))
    with pytest.raises(ValueError, match="unknown phase"):
        c.observation_from_messages(37, js, "9z", 0.0)


def test_closed_loop_observation_equals_the_steppers():
    """Through the wire and back, a controller sees exactly what synchro_sim's own loop sees."""

    stepper = Stepper(Params())
    profile = profiles.parse_profile("paper")
    period = tick_period_ns(1000.0)
    phases = []
    for k in range(2000):
        out = stepper.outputs()
        js = deserialize_message(serialize_message(c.joint_state_from_outputs(out, k * period)), JointState)
        internal = deserialize_message(
            serialize_message(c.internal_from_outputs(out, phase_start_s=stepper.phase_start)), Float64MultiArray)
        label = c.phase_label(c.internal_to_dict(internal)["phase_code"])
        obs = c.observation_from_messages(k, js, label, internal=internal)
        assert obs == stepper.observation(k), k
        if not phases or phases[-1] != label:
            phases.append(label)
        if stepper.done:
            break
        stepper.step_to((k + 1) * period * 1e-9, profile(obs))
    assert stepper.done and phases[-1] in ("engaged", "clash")
    assert phases[0] == "1a"


def _per_call_us(fn, n=2000, repeats=5):
    """CPU time per call (this thread's clock: a batch preempted on a loaded machine does not
    count the time it waited), median of ``repeats`` batches."""
    fn()
    best = []
    for _ in range(repeats):
        t0 = time.thread_time()
        for _ in range(n):
            fn()
        best.append((time.thread_time() - t0) / n * 1e6)
    return sorted(best)[len(best) // 2]


def test_tick_conversions_are_fast():
    """The node converts every tick at 1 kHz: well under 30 us per call (median of batches)."""
    out = make_outputs(7)
    js = c.joint_state_from_outputs(out, 0)
    im = c.internal_from_outputs(out)
    clock = c.clock_from_ns(0)
    figures = {
        "joint_state(new)": _per_call_us(lambda: c.joint_state_from_outputs(out, 123_456_789)),
        "joint_state(refill)": _per_call_us(lambda: c.joint_state_from_outputs(out, 123_456_789, js)),
        "internal(new)": _per_call_us(lambda: c.internal_from_outputs(out)),
        "internal(refill)": _per_call_us(lambda: c.internal_from_outputs(out, im)),
        "clock(refill)": _per_call_us(lambda: c.clock_from_ns(123_456_789, clock)),
        "ns_to_time": _per_call_us(lambda: c.ns_to_time(123_456_789)),
    }
    print(" ".join(f"{k}={v:.2f}us" for k, v in figures.items()))
    for name, us in figures.items():
        assert us < 30.0, (name, us)


def test_time_type_is_builtin_interfaces():
    assert isinstance(c.ns_to_time(5), Time)
    reuse = Time()
    assert conv.ns_to_time(7, reuse) is reuse and reuse.nanosec == 7
