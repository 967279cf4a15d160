"""Lockstep with a controller that reads joint_states alone: the node fills and publishes that
message alone (TickWire.fill joint_states_only), and a reader of the volatile topics that
matches mid-run receives them from then on, every tick."""
from __future__ import annotations

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from synchro_msgs_py import conversions as conv
from synchro_msgs_py import qos as cqos
from synchro_msgs_py.internal import INTERNAL_INDEX
from synchro_msgs_py.runs import run_frame_id
from synchro_sim import Params, Stepper
from synchro_sim_node.tick_wire import TickWire
from rosutil import Domain, RosClient, start_sim_node

PERIOD_NS = 1_000_000
#: The controller answers the states that ask up to this tick, then stops (the node stalls).
LAST_TICK = 3000
APPLIED = INTERNAL_INDEX["shift_force_applied"]


def _force(k: int) -> float:
    """The controller's answer to the state of tick k: a 2000 N/s ramp held at 400 N."""
    return min(2.0 * k, 400.0)


def test_joint_states_only_fill_equals_the_full_fill():
    """Through a whole shift and after it (the finished shift's staged path): the same
    joint_states bytes, the other messages left out, the same kept state."""
    st = Stepper(Params())
    full, alone = TickWire(run_frame_id(3), clock=True), TickWire(run_frame_id(3), clock=True)
    k = 0
    finished = 0
    while finished < 5:
        k += 1
        st.step_to(k * PERIOD_NS * 1e-9, _force(k - 1))
        a = full.fill(st, k * PERIOD_NS, _force(k - 1))
        b = alone.fill(st, k * PERIOD_NS, _force(k - 1), joint_states_only=True)
        assert b.joint_states == a.joint_states, f"tick {k}"
        assert (b.internal, b.internal_named, b.clock) == (None, None, None)
        assert (b.stamp_ns, b.phase, b.shift_force, b.t_sync) == (a.stamp_ns, a.phase, a.shift_force, a.t_sync)
        finished += st.done
        assert k < 2000, "the ramp should engage well within 2 s"


class JointStatesOnlyDriver:
    """A lockstep controller that reads joint_states only (as the benchmark's does)."""

    def __init__(self, c, every: int) -> None:
        self.c, self.every = c, every
        self.js: list = []
        self.named: list = []
        self.forces: list = []
        self.pub = c.node.create_publisher(Float64, "/synchro/shift_force", cqos.COMMAND_QOS)
        c.node.create_subscription(JointState, "/synchro/joint_states", self._on_js, cqos.STATE_QOS)

    def _on_js(self, msg) -> None:
        self.js.append(msg)
        k = len(self.js) - 1
        if k % self.every == 0 and k < LAST_TICK:
            self.forces.append(_force(k))
            self.pub.publish(Float64(data=_force(k)))

    def read_named(self) -> None:
        self.c.node.create_subscription(JointState, "/synchro/internal_named", self.named.append,
                                        cqos.STATE_QOS)


@pytest.mark.parametrize("control_rate, every", [(1000.0, 1), (100.0, 10)])
def test_lockstep_with_a_joint_states_reader_only(control_rate, every):
    with Domain() as dom:
        proc = start_sim_node(dom, mode="lockstep", publish_rate=1000.0, control_rate=control_rate)
        try:
            with RosClient(dom) as c:
                drv = JointStatesOnlyDriver(c, every)
                c.spin_until(lambda: len(drv.js) > 300, 120, "300 ticks")
                drv.read_named()  # mid-run: from now on the node must fill and publish it too
                c.spin_until(lambda: len(drv.js) > LAST_TICK, 120, f"{LAST_TICK} ticks")
                c.spin_for(0.3)  # the last states' internal_named
        finally:
            proc.close()
    n = LAST_TICK + 1
    assert len(drv.js) == n, "one state per tick, none after the last answered one"
    t_ns = np.array([conv.time_to_ns(m.header.stamp) for m in drv.js], dtype=np.int64)
    np.testing.assert_array_equal(t_ns, np.arange(n, dtype=np.int64) * PERIOD_NS)
    # the same run offline: the public stepper, each command held over `every` ticks
    st = Stepper(Params())
    q = [st.outputs().q]
    for k in range(1, n):
        st.step_to(k * PERIOD_NS * 1e-9, drv.forces[(k - 1) // every])
        q.append(st.outputs().q)
    assert st.done, "the run should reach engagement (both fills: running and finished)"
    assert np.array_equal(np.array([list(m.position) for m in drv.js]), np.asarray(q))
    # the late reader: every tick from its first message to the last state, each with its force
    assert drv.named, "internal_named never arrived after its reader matched"
    k0 = conv.time_to_ns(drv.named[0].header.stamp) // PERIOD_NS
    stamps = [conv.time_to_ns(m.header.stamp) for m in drv.named]
    assert stamps == [k * PERIOD_NS for k in range(k0, n)], "internal_named skipped a tick"
    applied = [m.position[APPLIED] for m in drv.named]
    assert applied == [drv.forces[(k - 1) // every] for k in range(k0, n)]
