"""The node's pre-serialized states: the bytes it publishes are the middleware's own bytes for
the same message, and independent readers (rosbags, mcap-ros2-support) decode them."""
from __future__ import annotations

import io
import math
from array import array

import numpy as np
import pytest
from mcap.writer import Writer
from mcap_ros2.reader import read_ros2_messages
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

import synchro_msgs_py as c
from synchro_msgs_py import conversions as conv
from synchro_msgs_py import qos as cqos
from synchro_msgs_py.internal import INTERNAL_FIELDS, NUM_INTERNAL
from synchro_msgs_py.runs import run_frame_id, run_of_frame_id
from synchro_msgs_py.wire import InternalWire, JointStateWire, NamedValuesWire, clock_bytes
from synchro_sim import Params, Stepper
from synchro_sim_node.tick_wire import TickWire
from rosutil import Domain, RosClient

TS = get_typestore(Stores.ROS2_JAZZY)
RNG = np.random.default_rng(12)


def _sample():
    q, qd, eff = (RNG.normal(size=5) * s for s in (1e-3, 50.0, 300.0))
    vals = array("d", RNG.normal(size=NUM_INTERNAL))
    vals[0] = math.nan  # NaN passes through bit for bit
    return q, qd, eff, vals


def _js_msg(stamp_ns, frame_id, q, qd, eff):
    class _Outputs:  # shaped like StepOutputs for the conversion
        pass
    o = _Outputs()
    o.q, o.qd, o.effort = q, qd, eff
    m = conv.joint_state_from_outputs(o, stamp_ns)
    m.header.frame_id = frame_id
    return m


def _int_msg(vals):
    m = Float64MultiArray()
    m.layout.dim = [conv._new_internal_msg().layout.dim[0]]
    m.data = vals
    return m


@pytest.fixture(scope="module")
def wire_vs_rmw():
    """Pairs (bytes from the wire encoder, bytes a raw subscriber got from a message-object publisher)."""
    cases = [(s, run_frame_id(r), *_sample()) for s, r in ((0, 0), (1_000_000, 3), (12_345_678_901, 1234567))]
    with Domain() as dom, RosClient(dom, "wire_check") as cl:
        got = {"js": [], "int": [], "clock": []}
        pubs = {}
        for key, typ, topic in (("js", JointState, "js"), ("int", Float64MultiArray, "im"), ("clock", Clock, "ck")):
            cl.node.create_subscription(typ, topic, got[key].append, cqos.STATE_QOS, raw=True)
            pubs[key] = cl.node.create_publisher(typ, topic, cqos.STATE_QOS)
        cl.spin_until(lambda: all(p.get_subscription_count() for p in pubs.values()), 10, "matching")
        expected = {"js": [], "int": [], "clock": []}
        for stamp, fid, q, qd, eff, vals in cases:
            pubs["js"].publish(_js_msg(stamp, fid, q, qd, eff))
            pubs["int"].publish(_int_msg(vals))
            pubs["clock"].publish(conv.clock_from_ns(stamp))
            expected["js"].append(JointStateWire(fid).encode(stamp, q, qd, eff))
            expected["int"].append(InternalWire().encode(vals))
            expected["clock"].append(clock_bytes(stamp))
        cl.spin_until(lambda: all(len(v) == len(cases) for v in got.values()), 10, "raw messages")
    return cases, expected, got


def test_wire_bytes_equal_what_the_middleware_sends_for_the_message(wire_vs_rmw):
    _cases, expected, got = wire_vs_rmw
    for key in expected:
        assert [bytes(b) for b in got[key]] == expected[key], key


def test_rosbags_decodes_the_wire_bytes(wire_vs_rmw):
    cases, expected, _ = wire_vs_rmw
    for (stamp, fid, q, qd, eff, vals), js, im, ck in zip(cases, expected["js"], expected["int"], expected["clock"]):
        m = TS.deserialize_cdr(js, "sensor_msgs/msg/JointState")
        assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == stamp
        assert m.header.frame_id == fid and run_of_frame_id(m.header.frame_id) is not None
        assert list(m.name) == list(c.JOINT_NAMES)
        for a, b in ((m.position, q), (m.velocity, qd), (m.effort, eff)):
            assert np.array_equal(np.asarray(a), b)
        i = TS.deserialize_cdr(im, "std_msgs/msg/Float64MultiArray")
        assert i.layout.dim[0].label.split(",") == list(INTERNAL_FIELDS)
        assert i.layout.dim[0].size == i.layout.dim[0].stride == NUM_INTERNAL
        assert np.asarray(i.data).tobytes() == vals.tobytes()
        k = TS.deserialize_cdr(ck, "rosgraph_msgs/msg/Clock")
        assert k.clock.sec * 10**9 + k.clock.nanosec == stamp
        # and rosbags' own encoder produces the same bytes
        assert bytes(TS.serialize_cdr(m, "sensor_msgs/msg/JointState")) == js


def test_mcap_ros2_decodes_the_wire_bytes(wire_vs_rmw):
    cases, expected, _ = wire_vs_rmw
    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="ros2", library="test")
    ids = {}
    for key, typ in (("js", "sensor_msgs/msg/JointState"), ("int", "std_msgs/msg/Float64MultiArray")):
        sid = w.register_schema(typ.replace("/msg/", "/"), "ros2msg", c.ros2msg_schema_bytes(typ))
        ids[key] = w.register_channel(f"/{key}", "cdr", sid)
    for n, (js, im) in enumerate(zip(expected["js"], expected["int"])):
        w.add_message(ids["js"], log_time=n, publish_time=n, data=js)
        w.add_message(ids["int"], log_time=n, publish_time=n, data=im)
    w.finish()
    buf.seek(0)
    msgs = list(read_ros2_messages(buf))
    js = [m.ros_msg for m in msgs if m.channel.topic == "/js"]
    im = [m.ros_msg for m in msgs if m.channel.topic == "/int"]
    assert len(js) == len(im) == len(cases)
    for (stamp, fid, q, _qd, eff, vals), a, b in zip(cases, js, im):
        assert a.header.frame_id == fid
        assert a.header.stamp.sec * 10**9 + a.header.stamp.nanosec == stamp
        assert np.array_equal(np.asarray(a.effort), eff) and np.array_equal(np.asarray(a.position), q)
        assert np.asarray(b.data).tobytes() == vals.tobytes()


def test_run_markers_round_trip_and_refuse_nonsense():
    for n in (0, 7, 999999, 1234567):
        assert run_of_frame_id(run_frame_id(n)) == n
    assert run_frame_id(3) == "run_000003"
    assert run_of_frame_id("") is None and run_of_frame_id("base_link") is None
    with pytest.raises(ValueError, match="run number"):
        run_frame_id(-1)


def _critical_chamfer_angle(p):
    """Chamfer angle at which cone torque equals index torque (the blocking limit)."""
    c = p.mu_cone * p.cone_radius / (math.sin(p.cone_angle) * p.chamfer_radius)
    return math.atan((1.0 - c * p.mu_chamfer) / (c + p.mu_chamfer))


@pytest.mark.parametrize("case", ["generic", "modified", "clash"])
def test_tick_wire_bytes_equal_the_outputs_path(case):
    """The node's per-tick fill (compiled, from Stepper.wire_state; a finished shift's values
    staged once) gives the bytes of Stepper.outputs() through the conversions, in every phase
    of a shift, after it ends (engaged or clashed), and for a reset stepper."""
    if case == "clash":
        p = Params(chamfer_angle=_critical_chamfer_angle(Params()) - math.radians(1.0))
    else:
        p = Params(layout=case)
    st = Stepper(p)
    frame = run_frame_id(2)
    tick = TickWire(frame, clock=True)
    js_w, int_w, named_w = JointStateWire(frame), InternalWire(), NamedValuesWire(frame)
    for run in range(2):  # the second run: the same stepper reset, the same TickWire
        phases = set()
        k = 0
        done_ticks = 0
        while done_ticks < 3 and k < 5000:
            stamp = k * 1_000_000
            command = math.nan if k == 0 else 400.0 + k + run  # NaN: before the first command
            got = tick.fill(st, stamp, command)
            out = st.outputs()
            values = conv.internal_values(out)
            assert got.internal == int_w.encode(values), (k, out.phase)
            values.append(command)
            assert got.internal_named == named_w.encode(stamp, values)
            assert got.joint_states == js_w.encode(stamp, out.q, out.qd, out.effort)
            assert got.clock == clock_bytes(stamp)
            assert (got.phase, got.shift_force, got.t_sync) == (out.phase, out.shift_force, st.t_sync)
            phases.add(out.phase)
            done_ticks += st.done
            k += 1
            # the done ticks change the force: the staged values take it
            force = min(2000.0 * k * 1e-3, 400.0) + 25.0 * done_ticks
            st.step_to(k * 1e-3, force)
        assert st.done and len(phases) >= 5, phases
        assert out.phase == ("clash" if case == "clash" else "engaged")
        st.reset(Params(**{**p.to_dict(), "cone_temperature_start": p.cone_temperature_start + 10.0}))
    assert TickWire(frame).fill(st, 0, 1.0).clock is None


@pytest.mark.parametrize("clock", [False, True])
def test_restamp_of_a_finished_shift_gives_the_fills_bytes_at_the_new_stamp(clock):
    """The realtime loop's finished-shift ticks: TickWire.restamp changes only the stamps of the
    last fill's messages (its buffers), giving the bytes a fill at that stamp gives; it refuses
    (and changes nothing) while the shift runs."""
    st = Stepper(Params())
    frame = run_frame_id(5)
    tick = TickWire(frame, clock=clock)
    k = 0
    while not st.done:
        tick.fill(st, k * 1_000_000, 300.0)
        if k == 10:
            before = [bytes(b) for b in tick.buffers if b is not None]
            assert not tick.restamp(99 * 1_000_000)  # running: nothing staged
            assert [bytes(b) for b in tick.buffers if b is not None] == before
        k += 1
        st.step_to(k * 1e-3, 300.0)
        assert k < 5000
    last = tick.fill(st, k * 1_000_000, 300.0)
    for stamp in (k * 1_000_000 + 1_000_000, 4_321_987_654_321, 2**31 * 1_000_000_000 - 1):
        assert tick.restamp(stamp)
        js, internal, named, ck = tick.buffers
        assert (ck is not None) == clock
        again = TickWire(frame, clock=clock).fill(st, stamp, 300.0)  # an independent fill
        assert bytes(js) == again.joint_states and bytes(named) == again.internal_named
        assert bytes(internal) == again.internal == last.internal
        if clock:
            assert bytes(ck) == again.clock == clock_bytes(stamp)
