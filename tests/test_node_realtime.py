"""The simulation node in realtime mode under good and bad input, as a real process.

One node process serves the module; tests run in file order and end with
SIGTERM.
"""
from __future__ import annotations

import math
import signal
import time

import pytest

from rosutil import Domain, RosClient, diagnostics_values, start_sim_node

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, String

from synchro_msgs_py import conversions as conv
from synchro_msgs_py import qos as cqos
from synchro_msgs_py.internal import INTERNAL_INDEX
from synchro_sim import Params, simulate
from synchro_sim.profiles import SequenceProfile

TIMEOUT = 0.5  # command_timeout of the node under test, s
APPLIED = INTERNAL_INDEX["shift_force_applied"]
WARN = int.from_bytes(DiagnosticStatus.WARN, "little")
OK = int.from_bytes(DiagnosticStatus.OK, "little")


@pytest.fixture(scope="module")
def rt():
    with Domain() as dom:
        proc = start_sim_node(dom, mode="realtime", publish_rate=1000.0, command_timeout=TIMEOUT,
                              diagnostics_rate=10.0)
        client = RosClient(dom)
        g = dict(proc=proc, client=client, domain=dom, sent=0)
        g["js"] = client.collect("/synchro/joint_states", JointState, cqos.STATE_QOS)
        g["internal"] = client.collect("/synchro/internal", Float64MultiArray, cqos.STATE_QOS)
        g["diags"] = client.collect("/diagnostics", DiagnosticArray, cqos.DIAGNOSTICS_QOS)
        g["pub"] = client.node.create_publisher(Float64, "/synchro/shift_force", cqos.COMMAND_QOS)
        try:
            client.spin_until(lambda: g["pub"].get_subscription_count() >= 1 and len(g["js"]) > 10,
                              20.0, "node up and command topic matched")
            yield g
        finally:
            client.close()
            proc.close()


def _send(g, value):
    g["pub"].publish(conv.force_msg(value) if math.isfinite(value) else _raw(value))
    g["sent"] += 1


def _raw(value):
    m = Float64()
    m.data = value
    return m


def _applied_becomes(g, value, timeout=5.0, resend=None):
    """Wait for an internal message with shift_force_applied == value (re-sending ``resend``)."""
    start = len(g["internal"])

    def ok():
        if resend is not None:
            _send(g, resend)
        return any(m.data[APPLIED] == value for m in g["internal"][start:])

    return g["client"].spin_until(ok, timeout, f"applied shift force {value}")


def _diag(g, pred=lambda d: True, timeout=5.0, what="diagnostics", feed=None):
    """Wait for a diagnostics message from now on satisfying ``pred`` (publishing ``feed`` meanwhile)."""
    start = len(g["diags"])

    def found():
        if feed is not None:
            _send(g, feed)
        for m in g["diags"][start:]:
            d = diagnostics_values(m)
            if d is not None and pred(d):
                return d
        return None

    return g["client"].spin_until(found, timeout, what)


def _counts(d):
    keys = ("commands_received", "commands_accepted", "commands_refused", "commands_clamped_negative",
            "commands_clamped_high", "watchdog_trips", "ticks", "commands_lost")
    return {k: int(d[k]) for k in keys}


def test_waiting_start_then_time_counts_from_the_first_command(rt):
    g = rt
    # before any command: the initial state, stamped 0, at publish_rate; diagnostics say so
    g["client"].spin_until(lambda: len(g["js"]) > 100, 20.0, "100 states before any command")
    d = _diag(g, lambda v: v["state"] == "waiting for the first command" and float(v["wall_time"]) > 0.3,
              what="waiting diagnostics")
    assert float(d["sim_time"]) == 0.0 and "waiting for the first command" in d["_message"]
    assert all(conv.time_to_ns(m.header.stamp) == 0 for m in g["js"])
    assert {m.header.frame_id for m in g["js"]} == {"run_000000"}
    n0 = len(g["js"])
    t_cmd = time.monotonic()
    _send(g, 150.0)
    _applied_becomes(g, 150.0)
    d = _diag(g, lambda v: v["state"] == "running" and float(v["sim_time"]) > 0.2, what="running")
    # the run's time started at the command, not at node start (which was > 0.3 s earlier)
    assert float(d["sim_time"]) <= time.monotonic() - t_cmd + 0.05
    stamps = [conv.time_to_ns(m.header.stamp) for m in g["js"][n0:]]
    first = next(i for i, s in enumerate(stamps) if s > 0)
    assert all(s == 0 for s in stamps[:first])
    assert all(b > a for a, b in zip(stamps[first:], stamps[first + 1:]))  # never back within a run


def test_realtime_runs_at_wall_speed_without_clock(rt):
    g = rt
    d = _diag(g, lambda v: float(v["wall_time"]) > 1.0, what="1 s of running", feed=150.0)
    assert d["mode"] == "realtime"
    assert abs(float(d["real_time_factor"]) - 1.0) < 2e-3
    # stamps are simulation time on the tick grid
    stamps = [conv.time_to_ns(m.header.stamp) for m in g["js"][-50:]]
    assert all(s % 1_000_000 == 0 for s in stamps) and stamps == sorted(stamps)
    assert g["client"].node.count_publishers("/clock") == 0


def test_bad_values_refused_or_clamped_and_counted(rt):
    g = rt
    c0 = _counts(_diag(g))
    _applied_becomes(g, 100.0, resend=100.0)
    for bad in (math.nan, math.inf, -math.inf):
        _send(g, bad)
    _send(g, 100.0)  # keeps the watchdog fed
    d = _diag(g, lambda v: int(v["commands_refused"]) >= c0["commands_refused"] + 3, what="3 refusals")
    assert float(d["shift_force_applied"]) == 100.0  # the last valid command stayed in force
    _applied_becomes(g, 0.0, resend=-5.0)
    _applied_becomes(g, 5000.0, resend=1e9)
    d = _diag(g, lambda v: int(v["commands_clamped_high"]) > c0["commands_clamped_high"])
    c1 = _counts(d)
    assert c1["commands_clamped_negative"] > c0["commands_clamped_negative"]
    assert c1["commands_refused"] == c0["commands_refused"] + 3
    assert c1["commands_received"] >= c1["commands_accepted"] + 3
    assert all(math.isfinite(v) for m in g["internal"][-200:] for v in m.data[:8])
    assert all(math.isfinite(v) for m in g["js"][-200:] for v in m.position)


def test_shift_force_max_applies_at_once(rt):
    g = rt
    (r,) = g["client"].set_parameters(shift_force_max=1000.0)
    assert r.successful, r.reason
    _applied_becomes(g, 1000.0, resend=2000.0)
    (r,) = g["client"].set_parameters(shift_force_max=-1.0)
    assert not r.successful and "shift_force_max" in r.reason
    (r,) = g["client"].set_parameters(shift_force_max=5000.0)
    assert r.successful


def test_flood_of_50khz_is_counted_and_harmless(rt):
    g = rt
    s0 = g["sent"]
    # nothing in flight from the tests before (only this client publishes commands)
    # (an empty age: no command has arrived yet, when this test runs alone)
    c0 = _counts(_diag(g, lambda v: v["last_command_age"] == "" or float(v["last_command_age"]) > 0.1,
                       what="no command in flight"))
    js0 = len(g["js"])
    duration, rate = 0.5, 50_000
    total = int(duration * rate)   # sent at 50 kHz, or as fast as a shared machine lets us
    n_sent = 0
    t0 = time.monotonic()
    while n_sent < total:
        due = min(total, int((time.monotonic() - t0) * rate))
        while n_sent < due:
            g["pub"].publish(conv.force_msg(200.0 + (n_sent % 7)))
            n_sent += 1
            g["sent"] += 1
        g["client"].spin_once(0.0)
    wall = time.monotonic() - t0
    _send(g, 321.0)
    _applied_becomes(g, 321.0, resend=321.0)
    # one last command once nothing is in flight: nothing newer can overwrite it, and its
    # arrival shows the node any gap left before it (a gap is seen only at a later command)
    _diag(g, lambda v: v["last_command_age"] != "" and float(v["last_command_age"]) > 0.1,
          what="no command in flight after the flood")
    _send(g, 322.0)
    _applied_becomes(g, 322.0)
    sent = g["sent"] - s0

    def settled(v) -> bool:
        # the node's status once the last commands (the 321 N ones) are in: what arrived plus
        # what the queue dropped (a gap is seen only when a later command arrives) is what was sent
        got = int(v["commands_received"]) - c0["commands_received"]
        return got > 1000 and got + int(v["commands_lost"]) - c0["commands_lost"] == sent

    d = _diag(g, settled, what="flood counted: received + lost = sent")
    c1 = _counts(d)
    assert n_sent / wall >= 0.5 * rate, n_sent / wall   # a flood: tens of commands per tick
    # The loop kept ticking through the flood and simulated time kept pace exactly (late
    # ticks are caught up). On a 2-core machine the flood's sender and DDS's receive threads
    # take most of the CPU, so some deadlines are missed (measured: about half at 50 kHz).
    ticks_during = c1["ticks"] - c0["ticks"]
    assert ticks_during > 0.3 * wall * 1000, (ticks_during, wall)
    assert abs(float(d["real_time_factor"]) - 1.0) < 5e-3
    assert len(g["js"]) - js0 > 0.3 * wall * 1000
    # every message that arrived was counted once, and nothing else: at most what was sent
    # since c0; what the keep-last-10 queue dropped of the burst is counted as lost, so
    # the two add up to what was sent (one publisher, no command in flight at c0)
    lost = int(d["commands_lost"]) - c0["commands_lost"]
    assert c1["commands_received"] - c0["commands_received"] <= g["sent"] - s0
    assert c1["commands_received"] - c0["commands_received"] + lost == g["sent"] - s0
    assert lost > 0  # tens of commands per tick against a queue of 10


def test_wrong_type_publisher_is_detected_and_harmless(rt):
    g = rt
    # its own participant: one participant cannot hold two types on one topic
    other = RosClient(g["domain"], name="wrong_type_publisher")
    wrong = other.node.create_publisher(String, "/synchro/shift_force", cqos.COMMAND_QOS)
    try:
        for _ in range(5):
            wrong.publish(String(data="400"))
        d = _diag(g, lambda v: v["foreign_type_publishers"] == "1", what="foreign publisher reported")
        assert d["_level"] >= WARN and "another type" in d["_message"]
        c0 = _counts(d)
        for _ in range(5):
            wrong.publish(String(data="400"))
        d = _diag(g, lambda v: int(v["ticks"]) > c0["ticks"] + 100, what="loop still running")
        assert _counts(d)["commands_received"] == c0["commands_received"]
    finally:
        other.close()
    _diag(g, lambda v: v["foreign_type_publishers"] == "0", what="foreign publisher gone")


def test_watchdog_trips_and_recovers(rt):
    g = rt
    c0 = _counts(_diag(g, lambda v: v["watchdog"] == "ok" and float(v["shift_force_applied"]) == 200.0,
                       feed=200.0, what="watchdog ok at 200 N"))
    t_last = time.monotonic()  # no command from here on
    d = _diag(g, lambda v: v["watchdog"] == "tripped", what="watchdog trip")
    assert time.monotonic() - t_last >= TIMEOUT * 0.9
    assert d["_level"] >= WARN and "watchdog" in d["_message"]
    assert float(d["shift_force_applied"]) == 0.0
    assert int(d["watchdog_trips"]) == c0["watchdog_trips"] + 1
    _applied_becomes(g, 0.0)
    _applied_becomes(g, 200.0, resend=200.0)
    d = _diag(g, lambda v: v["watchdog"] == "ok", feed=200.0, what="watchdog recovered")
    assert float(d["shift_force_applied"]) == 200.0


def test_reset_restarts_from_the_initial_state_with_changed_parameters(rt):
    g = rt
    c = g["client"]
    before = conv.time_to_ns(g["js"][-1].header.stamp)
    assert before > 1_000_000_000
    new_gear = 600 * 2 * math.pi / 60
    (r,) = c.set_parameters(gear_speed_initial=new_gear)
    assert r.successful, r.reason
    resets0 = int(_diag(g)["resets"])
    _applied_becomes(g, 300.0, resend=300.0)  # a command is held; the watchdog is fed
    start_js, start_diag = len(g["js"]), len(g["diags"])
    res = c.sim.call_reset()  # right away: well within command_timeout
    assert res.success, res.message
    assert f"reset #{resets0 + 1}" in res.message

    def tick0():
        return next((m for m in g["js"][start_js:] if conv.time_to_ns(m.header.stamp) == 0), None)

    js0 = c.spin_until(tick0, 5.0, "tick 0 after the reset")
    # tick 0 is the initial state of the changed parameters, exactly
    init = simulate(Params(gear_speed_initial=new_gear), SequenceProfile([0.0]), t_end=0.001)
    assert list(js0.position) == list(init.q[0])
    assert list(js0.velocity) == list(init.qd[0])
    assert js0.velocity[4] == new_gear
    # the held 300 N did not survive the reset: 0 N until a new command arrives
    d = _diag(g, lambda v: int(v["resets"]) == resets0 + 1, what="diagnostics after the reset")
    assert float(d["shift_force_applied"]) == 0.0
    assert d["watchdog"] == "tripped (no command yet)"
    after = [m for m in g["diags"][start_diag:]
             if int(diagnostics_values(m)["resets"]) == resets0 + 1]
    assert after and all(float(diagnostics_values(m)["shift_force_applied"]) == 0.0 for m in after)
    stamps = [conv.time_to_ns(m.header.stamp) for m in g["js"][g["js"].index(js0):]]
    assert stamps == sorted(stamps)
    _applied_becomes(g, 250.0, resend=250.0)  # commands work again


def test_sigterm_exits_cleanly(rt):
    # a long stop timeout: under load the wall time of the exit is long, its own time (seconds) is not
    rc, seconds = rt["proc"].stop(signal.SIGTERM, timeout=30.0)
    assert rc == 0, rt["proc"].output()
    assert seconds < 1.0
