"""The realtime reset hand-over between the service callback and the loop thread, in process.

The node runs in this process (its own rclpy context and domain) and the tests call the
reset service callback directly, as the executor thread would; holding the node's lock
from the test stands for a loop thread that is busy, so every outcome is forced, not
waited for by luck.
"""
from __future__ import annotations

import os
import threading
import time

import pytest

from rosutil import Domain, wait_until

from std_srvs.srv import Trigger
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from synchro_sim_node.simulation_node import SimulationNode
from synchro_msgs_py.side_channels import DIAGNOSTIC_KEYS, DIAGNOSTIC_NAME, node_status_values


@pytest.fixture
def node():


    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    with Domain() as dom:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=dom.id)
        exit_event = threading.Event()
        n = SimulationNode(exit_event=exit_event, context=ctx, parameter_overrides=[
            Parameter("mode", value="realtime"), Parameter("diagnostics_rate", value=0.1)])
        n.test_exit_event = exit_event
        diags = []
        n._pub_diag.publish = diags.append   # keep what diagnostics would publish
        n.test_diags = diags
        try:
            wait_until(lambda: n.stats.ticks > 10, 10.0, "the loop thread to tick")
            yield n
        finally:
            n.stop()
            n.destroy_node()
            rclpy.try_shutdown(context=ctx)


def _reset(n):
    return n._on_reset(Trigger.Request(), Trigger.Response())


def _diag_values(n) -> dict:
    n._publish_diagnostics()
    return {kv.key: kv.value for kv in n.test_diags[-1].status[0].values}


def test_reset_in_the_loop_thread_answers_with_its_count_and_wall_time(node):
    t0 = time.time_ns()
    res = _reset(node)
    assert res.success, res.message
    count, wall = res.message.rsplit("(", 1)[1].rstrip(")").split(", ")
    assert count == "reset #1"
    assert t0 <= int(wall.split()[1]) <= time.time_ns()
    assert _diag_values(node)["resets"] == "1"


def test_diagnostics_keys_and_name_are_the_contracts(node):

    node._publish_diagnostics()
    arr = node.test_diags[-1]
    assert [kv.key for kv in arr.status[0].values] == list(DIAGNOSTIC_KEYS)
    assert node_status_values(arr) == {kv.key: kv.value for kv in arr.status[0].values}
    assert arr.status[0].name == DIAGNOSTIC_NAME


def test_an_exception_while_resetting_is_reported_and_the_loop_keeps_running(node, monkeypatch):
    def broken(_params=None):
        raise RuntimeError("stepper is broken")

    monkeypatch.setattr(node._stepper, "reset", broken)
    res = _reset(node)
    assert not res.success and "RuntimeError: stepper is broken" in res.message
    assert node._thread.is_alive()
    ticks = node.stats.ticks
    wait_until(lambda: node.stats.ticks > ticks + 10, 5.0, "the loop to go on ticking")
    d = _diag_values(node)
    assert d["reset_failures"] == "1" and "stepper is broken" in d["last_reset_error"]
    assert d["resets"] == "0"
    assert node.test_diags[-1].status[0].level == b"\x02"   # ERROR: the state is held
    monkeypatch.undo()
    res = _reset(node)   # a good reset clears the fault
    assert res.success, res.message
    assert node._fault is None and _diag_values(node)["resets"] == "1"


def test_a_signal_ends_the_wait_for_a_busy_loop_at_once_and_withdraws_the_request(node):
    with node._lock:   # the loop thread cannot take the request
        threading.Timer(0.1, node.test_exit_event.set).start()
        t0 = time.monotonic()
        res = _reset(node)
        took = time.monotonic() - t0
        assert node._reset_request is None   # withdrawn while the loop was busy
    assert not res.success and "shutting down" in res.message
    assert took < 0.5
    ticks = node.stats.ticks
    wait_until(lambda: node.stats.ticks > ticks + 20, 5.0, "ticks after the lock is free")
    assert node._resets == 0   # the withdrawn request was never carried out


def test_a_loop_that_does_not_answer_in_time_gets_its_request_withdrawn(node):
    node.reset_timeout = 0.3
    with node._lock:
        t0 = time.monotonic()
        res = _reset(node)
        took = time.monotonic() - t0
    assert not res.success and "did not answer within 0.3 s" in res.message
    assert 0.3 <= took < 1.0
    ticks = node.stats.ticks
    wait_until(lambda: node.stats.ticks > ticks + 20, 5.0, "ticks after the lock is free")
    assert node._resets == 0
    assert _diag_values(node)["reset_failures"] == "1"
    res = _reset(node)   # the next call is served normally
    assert res.success and node._resets == 1
