"""The simulation node in lockstep mode, as a real process over real DDS.

One node process serves the whole module (tests run in file order and build
on each other's state: a run to engagement, a late subscriber, resets, a
parameter change, a stall, and finally SIGINT).
"""
from __future__ import annotations

import math
import signal

import numpy as np
import pytest

from rosutil import SIM_NODE_NAME, Domain, RosClient, diagnostics_values, start_sim_node

from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, String

import synchro_sim
from synchro_msgs_py import conversions as conv
from synchro_msgs_py import qos as cqos
from synchro_msgs_py.joints import JOINT_NAMES, JOINT_UNITS, JOINT_VELOCITY_UNITS
from synchro_msgs_py.internal import INTERNAL_INDEX
from synchro_msgs_py.phases import phase_label
from synchro_sim.params import Params
from synchro_sim.phases import PHASES
from synchro_sim.profiles import PaperProfile

RATE = 1000.0
PERIOD_NS = 1_000_000
TIMEOUT = 20.0


class Driver:
    """A lockstep controller: answers tick k once joint_states k and internal k are in."""

    def __init__(self, client: RosClient, profile=None, forces=None, stop_after=None):
        self.client = client
        self.pub = client.node.create_publisher(Float64, "/synchro/shift_force", cqos.COMMAND_QOS)
        client.node.create_subscription(JointState, "/synchro/joint_states", self._on_js, cqos.STATE_QOS)
        client.node.create_subscription(Float64MultiArray, "/synchro/internal", self._on_int, cqos.STATE_QOS)
        self.start(profile, forces, stop_after)

    def start(self, profile=None, forces=None, stop_after=None):
        """Begin a new run: forget what was received, answer with ``profile`` or ``forces``."""
        self.js, self.internal, self.forces = [], [], []
        self.profile, self.replay, self.stop_after = profile, forces, stop_after

    def _on_js(self, msg):
        self.js.append(msg)
        self._answer()

    def _on_int(self, msg):
        self.internal.append(msg)
        self._answer()

    def engaged(self) -> bool:
        n = len(self.internal)
        return n > 0 and len(self.js) >= n and self.internal[-1].data[INTERNAL_INDEX["engaged"]] == 1.0

    def _answer(self):
        k = len(self.forces)
        if len(self.js) <= k or len(self.internal) <= k:
            return
        if self.stop_after is not None and k >= self.stop_after:
            return
        if self.replay is not None:
            if k >= len(self.replay):
                return
            f = self.replay[k]
        else:
            if self.internal[k].data[INTERNAL_INDEX["engaged"]] == 1.0:
                return  # done: stop answering (the node then waits)
            label = phase_label(self.internal[k].data[INTERNAL_INDEX["phase_code"]])
            obs = conv.observation_from_messages(k, self.js[k], label, internal=self.internal[k])
            f = float(self.profile(obs))
        self.forces.append(f)
        self.pub.publish(conv.force_msg(f))

    def arrays(self):
        q = np.array([list(m.position) for m in self.js])
        qd = np.array([list(m.velocity) for m in self.js])
        t_ns = np.array([conv.time_to_ns(m.header.stamp) for m in self.js], dtype=np.int64)
        return t_ns, q, qd


@pytest.fixture(scope="module")
def graph():
    with Domain() as dom:
        proc = start_sim_node(dom, mode="lockstep", publish_rate=RATE)
        client = RosClient(dom)
        phases = client.collect("/synchro/phase", String, cqos.PHASE_QOS)
        diags = client.collect("/diagnostics", DiagnosticArray, cqos.DIAGNOSTICS_QOS)
        driver = Driver(client, profile=PaperProfile())
        try:
            yield dict(proc=proc, client=client, driver=driver, phases=phases, diags=diags, domain=dom)
        finally:
            client.close()
            proc.close()


def _latest_diag(g, pred=lambda d: True, timeout=10.0, what="diagnostics"):
    """Wait for a diagnostics message published from now on that satisfies ``pred``."""
    start = len(g["diags"])

    def found():
        for m in g["diags"][start:]:
            d = diagnostics_values(m)
            if d is not None and pred(d):
                return d
        return None

    return g["client"].spin_until(found, timeout, what)


def _offline(params, profile):
    return synchro_sim.simulate(params, profile, control_rate_hz=RATE, t_end=2.0)


def _compare(driver, res):
    t_ns, q, qd = driver.arrays()
    n = len(res.t)
    assert len(t_ns) >= n, f"node published {len(t_ns)} ticks, offline run has {n}"
    np.testing.assert_array_equal(t_ns[:n], np.arange(n, dtype=np.int64) * PERIOD_NS)
    assert np.array_equal(q[:n], np.asarray(res.q)), "positions differ from simulate()"
    bad = np.nonzero(np.any(qd[:n] != np.asarray(res.qd), axis=1))[0]
    assert bad.size == 0, f"velocities differ from simulate() at ticks {bad[:5]}: {qd[bad[:1]] - np.asarray(res.qd)[bad[:1]]}"
    np.testing.assert_array_equal(np.asarray(driver.forces[: len(res.commands)]), np.asarray(res.commands))


def test_lockstep_run_equals_offline_simulate(graph):
    g = graph
    d = g["driver"]
    g["client"].spin_until(d.engaged, TIMEOUT, "engagement in lockstep")
    res = _offline(Params(), PaperProfile())
    assert res.t_engaged is not None
    _compare(d, res)
    diag = _latest_diag(g, lambda v: v["t_sync"] != "", what="t_sync in diagnostics")
    assert float(diag["t_sync"]) == res.t_sync
    assert diag["mode"] == "lockstep"
    g["run1_forces"] = list(d.forces)
    g["run1_states"] = d.arrays()


def test_phase_sequence_up_to_engagement(graph):
    g = graph
    g["client"].spin_until(lambda: g["phases"] and g["phases"][-1].data == "engaged", TIMEOUT,
                           "phase 'engaged'")
    labels = [m.data for m in g["phases"]]
    assert labels[0] == "1a"
    res = _offline(Params(), PaperProfile())
    assert labels == ["1a"] + [e.after for e in res.events]
    # every sub-phase once, in the paper's order
    assert labels == list(PHASES) + ["engaged"]


def test_joint_names_and_units(graph):
    d = graph["driver"]
    js0 = d.js[0]
    assert list(js0.name) == list(JOINT_NAMES)
    assert JOINT_UNITS == ("m", "rad", "m", "rad", "rad")
    assert JOINT_VELOCITY_UNITS == ("m/s", "rad/s", "m/s", "rad/s", "rad/s")
    p = Params()
    # SI on the wire: rad/s (not rpm) for the speeds, m (not mm) for the travel
    assert js0.velocity[1] == pytest.approx(p.sleeve_speed)
    assert js0.velocity[4] == pytest.approx(p.gear_speed_initial)
    last = d.js[len(d.forces)]
    assert last.position[0] == pytest.approx(p.engagement_travel, rel=1e-3)
    assert len(js0.position) == len(js0.velocity) == len(js0.effort) == 5


def test_late_subscriber_gets_latched_phase(graph):
    with RosClient(graph["domain"], name="late_subscriber") as late:
        got = late.collect("/synchro/phase", String, cqos.PHASE_QOS)
        # The node is idle (waiting for a command after engagement): anything that arrives is
        # the latched history, which ends with the current phase.
        late.spin_until(lambda: got and got[-1].data == "engaged", 10.0, "latched phase 'engaged'")


def test_reset_replays_bit_identical(graph):
    g = graph
    d = g["driver"]
    d.start(forces=g["run1_forces"])
    res = g["client"].sim.call_reset()
    assert res.success, res.message
    n = len(g["run1_forces"])
    g["client"].spin_until(lambda: len(d.js) > n, TIMEOUT, "replayed run")
    t1, q1, qd1 = g["run1_states"]
    t2, q2, qd2 = d.arrays()
    assert np.array_equal(t1[: n + 1], t2[: n + 1])
    assert np.array_equal(q1[: n + 1], q2[: n + 1])
    assert np.array_equal(qd1[: n + 1], qd2[: n + 1])
    g["client"].spin_until(lambda: g["phases"][-1].data == "engaged", TIMEOUT, "engaged again")


def test_reset_applies_changed_parameter(graph):
    g = graph
    c, d = g["client"], g["driver"]
    new_gear = 600 * 2 * math.pi / 60
    results = c.set_parameters(gear_speed_initial=new_gear, mu_cone=0.15)
    assert all(r.successful for r in results), [r.reason for r in results]
    d.start(profile=PaperProfile())
    res = c.sim.call_reset()
    assert res.success, res.message
    c.spin_until(d.engaged, TIMEOUT, "engagement after the parameter change")
    assert d.js[0].velocity[4] == new_gear
    offline = _offline(Params(gear_speed_initial=new_gear, mu_cone=0.15), PaperProfile())
    _compare(d, offline)
    assert offline.t_sync != _offline(Params(), PaperProfile()).t_sync


def test_silent_controller_stalls_and_is_reported(graph):
    g = graph
    c, d = g["client"], g["driver"]
    d.start(profile=PaperProfile(), stop_after=20)
    assert c.sim.call_reset().success
    c.spin_until(lambda: len(d.js) >= 21, TIMEOUT, "20 ticks")
    diag = _latest_diag(g, lambda v: v["state"] == "stalled", what="stall report")
    assert "waiting" in diag["_message"] and diag["_level"] == 1  # WARN
    assert int(diag["tick"]) == 20
    c.spin_for(0.3)
    assert len(d.js) == 21  # the simulation waited: no tick was skipped


APPLIED = INTERNAL_INDEX["shift_force_applied"]


def _counter(diag, key):
    return int(diag[key])


def test_bad_input_and_a_second_publisher_in_lockstep(graph):
    """NaN/inf answered with the last valid force (0 N right after a reset), negative and
    too-high forces clamped, and a burst from a second publisher advances one tick per state, never two."""
    g = graph
    c, d = g["client"], g["driver"]
    assert d.forces and d.forces[-1] > 0.0  # the stalled run held a non-zero command
    replay = [math.nan, 100.0, math.nan, math.inf, -5.0, 1e9, -math.inf, 200.0]
    d.start(forces=replay)
    assert c.sim.call_reset().success
    n = len(replay)
    c.spin_until(lambda: len(d.js) > n and len(d.internal) > n, TIMEOUT, f"{n} answered ticks")
    applied = [m.data[APPLIED] for m in d.internal[1:n + 1]]
    # tick k+1 applies the command of tick k after the policy
    assert applied == [0.0, 100.0, 100.0, 100.0, 0.0, 5000.0, 5000.0, 200.0]
    assert all(math.isfinite(v) for m in d.js for v in m.position)
    before = _latest_diag(g, lambda v: int(v["tick"]) == n, what="diagnostics at the stall")
    # The driver is silent now (replay done); a second publisher sends a burst at once.
    with RosClient(g["domain"], name="second_publisher") as other:
        pub = other.node.create_publisher(Float64, "/synchro/shift_force", cqos.COMMAND_QOS)
        other.spin_until(lambda: pub.get_subscription_count() >= 1, 10.0, "second publisher matched")
        burst = 10
        for i in range(burst):
            pub.publish(conv.force_msg(300.0 + i))
        after = _latest_diag(
            g, lambda v: _counter(v, "commands_received")
            >= _counter(before, "commands_received") + burst, what="the burst received")
    advanced = _counter(after, "tick") - n
    extra = _counter(after, "commands_extra_in_lockstep") - _counter(before, "commands_extra_in_lockstep")
    # the first command of the burst answers the stalled tick; of the rest, what was received
    # while a tick was computed (before its state went out) is counted, never a tick, and
    # what arrived after a state went out answers it (the node cannot tell whose it is): so
    # each command of the burst is either one tick or one extra, and no state gets two
    assert 1 <= advanced <= burst, advanced
    assert extra == burst - advanced
    c.spin_until(lambda: len(d.js) == n + 1 + advanced, TIMEOUT, "the states of the burst")
    assert _counter(after, "commands_accepted") - _counter(before, "commands_accepted") == advanced


def test_invalid_parameters_refused_with_reason(graph):
    c = graph["client"]
    (r,) = c.set_parameters(sleeve_mass=-1.0)
    assert not r.successful and "sleeve_mass" in r.reason
    (r,) = c.set_parameters(viscous_clearance=0.01)  # above cone_clearance: a relation, not a range
    assert not r.successful and "viscous_clearance" in r.reason and "cone_clearance" in r.reason
    (r,) = c.set_parameters(mu_cone="high")
    assert not r.successful
    (r,) = c.set_parameters(mode="realtime")
    assert not r.successful and "read-only" in r.reason.lower().replace("read only", "read-only")
    (r,) = c.set_parameters(shift_force_max=float("nan"))
    assert not r.successful
    (r,) = c.set_parameters(max_wall_time=5.0)  # read at start only: refused, not ignored
    assert not r.successful and "read-only" in r.reason.lower().replace("read only", "read-only")
    assert c.get_parameters(SIM_NODE_NAME, "sleeve_mass", "viscous_clearance", "mode",
                            "max_wall_time") == [
        Params().sleeve_mass, Params().viscous_clearance, "lockstep", 0.0]
    # the node still works after the refusals
    res = c.sim.call_reset()
    assert res.success


def test_sigint_exits_cleanly(graph):
    # the node is up (its timer publishes diagnostics): alone, this test would signal it mid-start-up
    _latest_diag(graph, timeout=60.0, what="the node's diagnostics")
    rc, seconds = graph["proc"].stop(signal.SIGINT, timeout=5.0)
    assert rc == 0, graph["proc"].output()
    assert seconds < 1.0
