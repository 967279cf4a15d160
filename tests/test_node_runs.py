"""Run boundaries, one owner per topic and multi-rate lockstep, against real node processes."""
from __future__ import annotations


import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, UInt32

import synchro_sim
from synchro_msgs_py import conversions as conv
from synchro_msgs_py import qos as cqos
from synchro_msgs_py.internal import INTERNAL_INDEX
from synchro_msgs_py.phases import phase_label
from synchro_msgs_py.runs import run_frame_id, run_of_frame_id
from synchro_sim.params import Params
from synchro_sim.profiles import PaperProfile, ZeroOrderHold
from rosutil import SIM_NODE_NAME, Domain, RosClient, diagnostics_values, start_sim_node
from synchro_sim.profiles import hold_ticks
import subprocess
import sys
import textwrap
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

WARN = int.from_bytes(DiagnosticStatus.WARN, "little")


def _diag(c, diags, pred, timeout=10.0, what="diagnostics", feed=None):
    start = len(diags)

    def found():
        if feed is not None:
            feed()
        for m in diags[start:]:
            d = diagnostics_values(m)
            if d is not None and pred(d):
                return d
        return None

    return c.spin_until(found, timeout, what)


def test_realtime_runs_are_marked_restart_at_zero_and_never_go_back():
    with Domain() as dom:
        proc = start_sim_node(dom, mode="realtime", diagnostics_rate=10.0, command_timeout=0.0)
        try:
            with RosClient(dom) as c:
                js = c.collect("/synchro/joint_states", JointState, cqos.STATE_QOS)
                diags = c.collect("/diagnostics", DiagnosticArray, cqos.DIAGNOSTICS_QOS)
                pub = c.node.create_publisher(Float64, "/synchro/shift_force", cqos.COMMAND_QOS)
                c.spin_until(lambda: pub.get_subscription_count() and len(js) > 20, 20, "node up")
                for run in range(3):
                    if run:
                        res = c.sim_client().call_reset()
                        assert res.success and f"reset #{run}," in res.message
                        # waiting again: stamped 0, this run's marker
                        _diag(c, diags, lambda v, r=run: v["run"] == str(r)
                              and v["state"] == "waiting for the first command", what=f"run {run} waiting")
                    n = len(js)
                    c.spin_until(lambda n=n: len(js) > n + 50, 10, "states while waiting")
                    pub.publish(Float64(data=100.0 + run))
                    c.spin_until(lambda r=run: conv.time_to_ns(js[-1].header.stamp) > 200_000_000
                                 and js[-1].header.frame_id == run_frame_id(r), 10, f"run {run} running")
                # a late subscriber of the latched run topic gets the current run
                late = c.collect("/synchro/run", UInt32, cqos.RUN_QOS)
                c.spin_until(lambda: late, 10, "latched run number")
                assert late[-1].data == 2
        finally:
            proc.close()
    runs = [run_of_frame_id(m.header.frame_id) for m in js]
    assert None not in runs and runs == sorted(runs) and set(runs) == {0, 1, 2}
    for r in range(3):
        stamps = [conv.time_to_ns(m.header.stamp) for m, k in zip(js, runs) if k == r]
        assert stamps[0] == 0 and stamps.count(0) > 50  # the waiting start, stamped 0
        assert all(b >= a for a, b in zip(stamps, stamps[1:])), f"run {r}: a stamp went back"
        assert all(s % 1_000_000 == 0 for s in stamps)


def test_a_second_node_in_the_namespace_refuses_to_start():
    with Domain() as dom:
        first = start_sim_node(dom, mode="realtime")
        try:
            with RosClient(dom) as c:
                js = c.collect("/synchro/joint_states", JointState, cqos.STATE_QOS)
                c.spin_until(lambda: len(js) > 10, 20, "first node up")
            second = start_sim_node(dom, mode="lockstep", owner_check_wait=5.0)
            try:
                rc = second.wait(30.0)
                out = second.output()
            finally:
                second.close()
            assert rc == 2, out
            line = [ln for ln in out.splitlines() if ln.startswith("synchro-node:")]
            assert len(line) == 1 and "namespace /synchro" in line[0] and SIM_NODE_NAME in line[0], out
            assert first.alive()
            # in another namespace it starts
            other = start_sim_node(dom, mode="realtime", ros_args=("-r", "__ns:=/rig2/synchro"))
            try:
                with RosClient(dom) as c:
                    js2 = c.collect("/rig2/synchro/joint_states", JointState, cqos.STATE_QOS)
                    c.spin_until(lambda: len(js2) > 10, 20, "node in /rig2/synchro up")
            finally:
                other.close()
        finally:
            first.close()


def test_two_command_publishers_are_counted_and_warned():
    with Domain() as dom:
        proc = start_sim_node(dom, mode="realtime", diagnostics_rate=10.0)
        try:
            with RosClient(dom, "controller_a") as a, RosClient(dom, "controller_b") as b:
                diags = a.collect("/diagnostics", DiagnosticArray, cqos.DIAGNOSTICS_QOS)
                pa = a.node.create_publisher(Float64, "/synchro/shift_force", cqos.COMMAND_QOS)
                d = _diag(a, diags, lambda v: v["command_publishers"] == "1", what="one publisher")
                assert d["_level"] < WARN or "watchdog" in d["_message"]
                pb = b.node.create_publisher(Float64, "/synchro/shift_force", cqos.COMMAND_QOS)
                d = _diag(a, diags, lambda v: v["command_publishers"] == "2", what="two publishers",
                          feed=lambda: (pa.publish(Float64(data=10.0)), pb.publish(Float64(data=90.0)),
                                        b.spin_once(0.0)))
                assert d["_level"] == WARN and "2 publishers on /synchro/shift_force" in d["_message"]
                b.node.destroy_publisher(pb)
                d = _diag(a, diags, lambda v: v["command_publishers"] == "1", what="back to one",
                          feed=lambda: pa.publish(Float64(data=10.0)))
                assert "publishers on" not in d["_message"]
        finally:
            proc.close()


class HoldDriver:
    """Lockstep controller at control_rate: answers only the states that ask (k % every == 0)."""

    def __init__(self, c, profile, every):
        self.c, self.profile, self.every = c, profile, every
        self.js, self.internal, self.forces = [], [], []
        self.pub = c.node.create_publisher(Float64, "/synchro/shift_force", cqos.COMMAND_QOS)
        c.node.create_subscription(JointState, "/synchro/joint_states", self._js, cqos.STATE_QOS)
        c.node.create_subscription(Float64MultiArray, "/synchro/internal", self._im, cqos.STATE_QOS)

    def _js(self, m):
        self.js.append(m)
        self._answer()

    def _im(self, m):
        self.internal.append(m)
        self._answer()

    def engaged(self):
        return bool(self.internal) and self.internal[-1].data[INTERNAL_INDEX["engaged"]] == 1.0

    def _answer(self):
        k = len(self.forces) * self.every  # the next state that asks for a command
        if len(self.js) <= k or len(self.internal) <= k:
            return
        im = self.internal[k]
        if im.data[INTERNAL_INDEX["engaged"]] == 1.0:
            return
        label = phase_label(im.data[INTERNAL_INDEX["phase_code"]])
        obs = conv.observation_from_messages(k // self.every, self.js[k], label, internal=im)
        f = float(self.profile(obs))
        self.forces.append(f)
        self.pub.publish(conv.force_msg(f))


def test_lockstep_at_control_rate_equals_simulate_with_a_zero_order_hold():
    every = 10
    with Domain() as dom:
        proc = start_sim_node(dom, mode="lockstep", publish_rate=1000.0, control_rate=100.0,
                              diagnostics_rate=10.0)
        try:
            with RosClient(dom) as c:
                diags = c.collect("/diagnostics", DiagnosticArray, cqos.DIAGNOSTICS_QOS)
                drv = HoldDriver(c, PaperProfile(), every)
                c.spin_until(drv.engaged, 120, "engagement at 100 Hz control")
                d = _diag(c, diags, lambda v: v["t_engaged"] != "", what="final diagnostics")
        finally:
            proc.close()
    res = synchro_sim.simulate(Params(), ZeroOrderHold(PaperProfile(), every), control_rate_hz=1000.0,
                               t_end=2.0)
    n = len(res.t)
    t_ns = np.array([conv.time_to_ns(m.header.stamp) for m in drv.js[:n]], dtype=np.int64)
    np.testing.assert_array_equal(t_ns, np.arange(n, dtype=np.int64) * 1_000_000)  # every tick published
    q = np.array([list(m.position) for m in drv.js[:n]])
    qd = np.array([list(m.velocity) for m in drv.js[:n]])
    assert np.array_equal(q, np.asarray(res.q)) and np.array_equal(qd, np.asarray(res.qd))
    held = np.asarray(res.commands)[::every]
    np.testing.assert_array_equal(np.asarray(drv.forces[:len(held)]), held)
    assert float(d["t_engaged"]) == res.t_engaged
    assert d["control_rate"] == "100.0" and d["ticks_per_command"] == "10"
    assert d["commands_extra_in_lockstep"] == "0"


def test_control_rate_that_does_not_divide_publish_rate_is_refused():
    with Domain() as dom:
        proc = start_sim_node(dom, mode="lockstep", publish_rate=1000.0, control_rate=300.0)
        try:
            rc = proc.wait(60.0)
            out = proc.output()
        finally:
            proc.close()
    assert rc == 2
    assert "control_rate" in out and "300" in out and "does not divide" in out


@pytest.mark.parametrize("bad", [0.0, -1.0, 3000.0])
def test_zero_order_hold_rates_are_validated(bad):

    with pytest.raises(ValueError, match="control rate"):
        hold_ticks(1000.0, bad)
    assert hold_ticks(1000.0, 100.0) == 10 and hold_ticks(1000.0, 1000.0) == 1


def test_campaign_at_control_rate_records_the_zero_order_hold_run(tmp_path):


    camp = tmp_path / "c.yaml"
    camp.write_text(textwrap.dedent("""
        campaign: multirate
        mode: lockstep
        publish_rate: 1000.0
        control_rate: 100.0
        runs:
          - name: paper
            profile: paper
            end: {timeout: 1.0}
    """))
    out = tmp_path / "bags"
    with Domain() as dom:
        p = subprocess.run([sys.executable, "-m", "synchro_controller", "--campaign", str(camp),
                            "--output", str(out), "--no-progress"], env=dom.env(),
                           capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stdout + p.stderr
    res = synchro_sim.simulate(Params(), ZeroOrderHold(PaperProfile(), 10), control_rate_hz=1000.0, t_end=1.0)
    ts = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([out / "multirate" / "paper"], default_typestore=ts) as r:
        msgs = {}
        for c, _t, raw in r.messages():
            msgs.setdefault(c.topic, []).append(r.deserialize(raw, c.msgtype))
    js, cmd = msgs["/synchro/joint_states"], msgs["/synchro/shift_force"]
    n = len(res.t)
    assert len(js) >= n and {m.header.frame_id for m in js} == {js[0].header.frame_id}
    assert run_of_frame_id(js[0].header.frame_id) is not None
    # the latched run topic: the run of these states last (a recorder that subscribes before the
    # reset also gets the previous run's latched number first)
    assert msgs["/synchro/run"][-1].data == run_of_frame_id(js[0].header.frame_id)
    q = np.array([list(m.position) for m in js[:n]])
    assert np.array_equal(q, np.asarray(res.q))
    held = np.asarray(res.commands)[::10]
    np.testing.assert_array_equal(np.array([m.data for m in cmd])[:len(held)], held[:len(cmd)])
    assert abs(len(cmd) - len(held)) <= 1


def test_free_running_start_on_request():
    with Domain() as dom:
        proc = start_sim_node(dom, mode="realtime", wait_for_command=False, diagnostics_rate=10.0)
        try:
            with RosClient(dom) as c:
                js = c.collect("/synchro/joint_states", JointState, cqos.STATE_QOS)
                diags = c.collect("/diagnostics", DiagnosticArray, cqos.DIAGNOSTICS_QOS)
                # no command at all: the run's time still starts at once
                c.spin_until(lambda: js and conv.time_to_ns(js[-1].header.stamp) > 300_000_000, 20,
                             "time running without a command")
                d = _diag(c, diags, lambda v: True)
                assert d["state"] == "running" and d["watchdog"].startswith("tripped")
                assert float(d["shift_force_applied"]) == 0.0
        finally:
            proc.close()
