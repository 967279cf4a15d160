"""Real-time quality of the simulation node, beside baselines measured in the same run.

Runs, one after the other (never concurrently, so they do not disturb each
other), each in its own process on a private ROS domain:

1. the platform floor: a bare Python loop sleeping to absolute 1 ms deadlines
   (the node's own pacer, no ROS, no physics);
2. a plain rclpy ``create_timer`` loop at the same rate publishing the same
   messages (joint_states and internal);
3. a bare rclpy ping-pong between two processes (echo of a Float64);
4. the node in ``realtime`` at 1 kHz against this process as its client:
   simulated against wall time, tick lateness, loop CPU per tick, and the
   command -> state round trip (a new force value, timed until the internal
   vector shows it applied);
5. the node in ``lockstep`` driven by this process: simulated time per wall
   second.

Usage::

    python benchmarks/bench_realtime.py              # 60 s node run, 20 s baselines
    python benchmarks/bench_realtime.py --duration 10 --baseline-duration 5
    python benchmarks/bench_realtime.py --json out/bench_realtime.json

Lateness is ``wake - deadline`` of each tick; a tick is *late* when that
exceeds half a period. Percentiles are over all ticks of a phase.
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # rosutil: domains, node processes, client
sys.path.insert(0, str(ROOT / "ros_ws" / "src" / "synchro_sim_node"))

PERIOD_NS = 1_000_000


def _summary(lateness_ns, period_ns=PERIOD_NS, extra=None):
    a = np.asarray(lateness_ns, dtype=float)
    d = {"ticks": int(a.size)}
    if a.size:
        d.update(p50=float(np.percentile(a, 50)) * 1e-9, p99=float(np.percentile(a, 99)) * 1e-9,
                 max=float(a.max()) * 1e-9, late=int(np.sum(a > period_ns / 2)))
    d.update(extra or {})
    return d


# ----------------------------------------------------------------------------- child roles
def role_bare(duration: float) -> dict:
    from synchro_sim_node.pacing import DeadlinePacer

    pacer = DeadlinePacer(PERIOD_NS)
    lat, missed = [], 0
    end = pacer.t0_ns + int(duration * 1e9)
    while True:
        tick = pacer.wait()
        lat.append(tick.lateness_ns)
        missed += tick.missed
        if tick.wake_ns >= end:
            break
    return _summary(lat, extra={"missed": missed})


def _fake_outputs():
    from synchro_sim import Params, Stepper

    st = Stepper(Params())
    st.step_to(0.01, 300.0)
    return st, st.outputs()


def role_timer(duration: float) -> dict:
    import rclpy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from synchro_msgs_py import conversions as conv
    from synchro_msgs_py import qos as cqos

    rclpy.init()
    node = rclpy.create_node("timer_baseline")
    pj = node.create_publisher(JointState, "joint_states", cqos.STATE_QOS)
    pi = node.create_publisher(Float64MultiArray, "internal", cqos.STATE_QOS)
    st, out = _fake_outputs()
    lat, state = [], {"n": 0, "missed": 0, "js": None, "im": None, "cpu": []}
    t0 = time.monotonic_ns()

    def cb():
        now = time.monotonic_ns()
        c0 = time.thread_time_ns()
        target = t0 + (state["n"] + 1) * PERIOD_NS
        newest = (now - t0) // PERIOD_NS
        state["missed"] += max(0, newest - state["n"] - 1)
        lat.append(now - target)
        state["n"] = max(newest, state["n"] + 1)
        state["im"] = conv.internal_from_outputs(out, state["im"], phase_start_s=0.0)
        pi.publish(state["im"])
        state["js"] = conv.joint_state_from_outputs(out, newest * PERIOD_NS, state["js"])
        pj.publish(state["js"])
        state["cpu"].append(time.thread_time_ns() - c0)

    node.create_timer(PERIOD_NS * 1e-9, cb)
    end = time.monotonic() + duration
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.01)
    node.destroy_node()
    rclpy.try_shutdown()
    cpu = np.asarray(state["cpu"], dtype=float)
    return _summary(lat, extra={"missed": state["missed"],
                                "cpu_p50": float(np.percentile(cpu, 50)) * 1e-9 if cpu.size else None})


def role_echo(duration: float) -> dict:
    import rclpy
    from std_msgs.msg import Float64

    from synchro_msgs_py import qos as cqos

    from rclpy.experimental import EventsExecutor

    rclpy.init()
    node = rclpy.create_node("echo")
    pub = node.create_publisher(Float64, "pong", cqos.STATE_QOS)
    node.create_subscription(Float64, "ping", pub.publish, cqos.COMMAND_QOS)
    ex = EventsExecutor()  # the node's executor
    ex.add_node(node)
    end = time.monotonic() + duration
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    node.destroy_node()
    rclpy.try_shutdown()
    return {}


ROLES = {"bare": role_bare, "timer": role_timer, "echo": role_echo}


def run_role(role: str, duration: float, env: dict) -> dict:
    out = subprocess.run([sys.executable, __file__, "--role", role, "--duration", str(duration)],
                         env=env, capture_output=True, text=True, timeout=duration + 60)
    if out.returncode != 0:
        raise RuntimeError(f"{role} baseline failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# ----------------------------------------------------------------------------- parent phases
def measure_pingpong(domain, duration: float) -> dict:
    from rosutil import NodeProcess, RosClient
    from std_msgs.msg import Float64

    from synchro_msgs_py import qos as cqos

    echo = NodeProcess([sys.executable, __file__, "--role", "echo", "--duration", str(duration + 30)],
                       domain.env())
    rtts, hot = [], []
    try:
        with RosClient(domain, "pingpong_client", events=True) as c:
            pending = {}
            pub = c.node.create_publisher(Float64, "ping", cqos.COMMAND_QOS)

            def on_pong(msg):
                t = pending.pop(msg.data, None)
                if t is not None:
                    rtts.append(time.monotonic_ns() - t)

            c.node.create_subscription(Float64, "pong", on_pong, cqos.STATE_QOS)
            c.spin_until(lambda: pub.get_subscription_count() and c.node.count_publishers("pong"),
                         30.0, "echo process")
            c.spin_for(0.5)
            end = time.monotonic() + duration
            i = 0
            while time.monotonic() < end:
                i += 1
                v = float(i)
                pending[v] = time.monotonic_ns()
                pub.publish(Float64(data=v))
                c.spin_for(0.02)
            # back to back, as a lockstep loop runs: the next ping leaves on the pong
            n_hot = 2000
            state = {"i": 0, "t": 0}

            def on_hot(msg):
                now = time.monotonic_ns()
                if state["t"]:
                    hot.append(now - state["t"])
                state["i"] += 1
                if state["i"] <= n_hot:
                    state["t"] = time.monotonic_ns()
                    pub.publish(Float64(data=-float(state["i"])))

            c.node.create_subscription(Float64, "pong", on_hot, cqos.STATE_QOS)
            state["t"] = time.monotonic_ns()
            pub.publish(Float64(data=-0.5))
            c.spin_until(lambda: state["i"] > n_hot, 60.0, "back-to-back ping-pong")
    finally:
        echo.close()
    a = np.asarray(rtts, dtype=float) * 1e-9
    h = np.asarray(hot, dtype=float) * 1e-9
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "hot_n": int(h.size), "hot_p50": float(np.percentile(h, 50)),
            "hot_p99": float(np.percentile(h, 99))}


def measure_node_realtime(domain, duration: float, priority: int = 0) -> dict:
    from diagnostic_msgs.msg import DiagnosticArray
    from rosutil import RosClient, diagnostics_values, start_sim_node
    from std_msgs.msg import Float64MultiArray

    from synchro_msgs_py import qos as cqos
    from synchro_msgs_py.internal import INTERNAL_INDEX

    applied_idx = INTERNAL_INDEX["shift_force_applied"]
    proc = start_sim_node(domain, mode="realtime", publish_rate=1000.0, command_timeout=1.0,
                          realtime_priority=float(priority))
    rtts, diags = [], []
    try:
        with RosClient(domain, "bench_client") as c:
            pending = {}
            n_state = [0]

            def on_internal(msg):
                n_state[0] += 1
                t = pending.pop(msg.data[applied_idx], None)
                if t is not None:
                    rtts.append(time.monotonic_ns() - t)

            c.node.create_subscription(Float64MultiArray, "/synchro/internal", on_internal, cqos.STATE_QOS)
            c.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, cqos.DIAGNOSTICS_QOS)
            sim = c.sim_client(command_publisher=True)  # the node's client side: shift_force
            c.spin_until(lambda: sim.force_pub.get_subscription_count() and n_state[0] > 100, 60.0,
                         "node up")
            # The node's statistics window (65536 ticks) covers the whole run; the run is
            # measured from the node's start, so the start-up transient is included.
            end = time.monotonic() + duration
            i = 0
            while time.monotonic() < end:
                i += 1
                v = 100.0 + (i % 1000) * 0.25  # a new value each time (at most 1000 pending)
                pending.clear()
                pending[v] = time.monotonic_ns()
                sim.send_force(v)
                c.spin_for(0.02)
            n0 = len(diags)
            c.spin_until(lambda: len(diags) > n0, 5.0, "final diagnostics")
        final = diagnostics_values(diags[-1])
    finally:
        rc, stop_s = proc.stop()
        proc.close()
    a = np.asarray(rtts, dtype=float) * 1e-9
    g = lambda k: float(final[k])  # noqa: E731
    return {
        "sim_time": g("sim_time"), "wall_time": g("wall_time"), "real_time_factor": g("real_time_factor"),
        "ticks": int(final["ticks"]), "missed": int(final["missed_ticks"]), "late": int(final["late_ticks"]),
        "p50": g("tick_lateness_p50"), "p99": g("tick_lateness_p99"), "max": g("tick_lateness_max"),
        "cpu_p50": g("cpu_per_tick_p50"), "cpu_p99": g("cpu_per_tick_p99"),
        "cpu_physics_p50": g("cpu_physics_per_tick_p50"), "cpu_physics_p99": g("cpu_physics_per_tick_p99"),
        "window": int(final["stats_window_ticks"]),
        "rtt_n": int(a.size), "rtt_p50": float(np.percentile(a, 50)), "rtt_p99": float(np.percentile(a, 99)),
        "exit_code": rc, "stop_seconds": stop_s,
    }


def measure_lockstep(domain, sim_seconds: float) -> dict:
    from rosutil import RosClient, start_sim_node
    from sensor_msgs.msg import JointState

    from synchro_msgs_py import conversions as conv
    from synchro_msgs_py import qos as cqos

    n_ticks = int(sim_seconds * 1000)
    proc = start_sim_node(domain, mode="lockstep", publish_rate=1000.0)
    try:
        with RosClient(domain, "lockstep_client", events=True) as c:
            sim = c.sim_client(command_publisher=True)
            st = {"n": 0, "t0": None, "t1": None}

            def on_js(msg):
                if st["t0"] is None:
                    st["t0"] = time.monotonic_ns()
                st["n"] += 1
                if st["n"] > n_ticks:
                    st["t1"] = time.monotonic_ns()
                    return
                t = conv.time_to_ns(msg.header.stamp) * 1e-9
                sim.send_force(min(2000.0 * t, 400.0))

            c.node.create_subscription(JointState, "/synchro/joint_states", on_js, cqos.STATE_QOS)
            c.spin_until(lambda: st["t1"] is not None, 60.0 + 10 * sim_seconds, "lockstep run")
    finally:
        proc.close()
    wall = (st["t1"] - st["t0"]) * 1e-9
    return {"ticks": n_ticks, "sim_time": n_ticks * 1e-3, "wall_time": wall, "speed": n_ticks * 1e-3 / wall}


def _us(x):
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x * 1e6:9.1f} us"


def _ms(x):
    return f"{x * 1e3:8.3f} ms"


def report(r: dict) -> list[str]:
    bare, timer, node, pp, ls = r["bare"], r["timer"], r["node"], r["pingpong"], r["lockstep"]
    lines = []
    add = lines.append
    add(f"synchro_sim_node real-time benchmark (1 kHz; node {node['wall_time']:.1f} s, "
        f"baselines {r['baseline_duration']:g} s)")
    add("")
    add("simulated vs wall time (realtime node):")
    add(f"  sim {node['sim_time']:.6f} s / wall {node['wall_time']:.6f} s -> real-time factor "
        f"{node['real_time_factor']:.6f} (|rtf-1| = {abs(node['real_time_factor'] - 1):.1e})")
    add(f"  ticks {node['ticks']}, missed deadlines {node['missed']} (caught up, no time dropped)")
    add("")
    add("tick lateness             p50          p99          max    late ticks")
    for name, d in (("bare loop (floor)", bare), ("rclpy create_timer", timer), ("node", node)):
        add(f"  {name:20s} {_ms(d['p50'])} {_ms(d['p99'])} {_ms(d['max'])}  {d['late']:6d} / {d['ticks']}")
    add("")
    add("loop CPU per tick (thread CPU time):")
    add(f"  node total      p50 {_us(node['cpu_p50'])}   p99 {_us(node['cpu_p99'])}")
    add(f"  of which physics p50 {_us(node['cpu_physics_p50'])}   p99 {_us(node['cpu_physics_p99'])}")
    add(f"  create_timer baseline (publish only) p50 {_us(timer.get('cpu_p50'))}")
    add("")
    add("command -> state round trip       p50          p99      samples")
    add(f"  bare rclpy ping-pong      {_ms(pp['p50'])} {_ms(pp['p99'])}  {pp['n']}")
    add(f"  node (force -> applied)   {_ms(node['rtt_p50'])} {_ms(node['rtt_p99'])}  {node['rtt_n']}")
    add("")
    add(f"  bare ping-pong back to back  {_ms(pp['hot_p50'])} {_ms(pp['hot_p99'])}  {pp['hot_n']}")
    add("")
    add(f"lockstep: {ls['sim_time']:.1f} s simulated in {ls['wall_time']:.2f} s wall -> "
        f"{ls['speed']:.1f}x real time ({ls['wall_time'] / ls['ticks'] * 1e6:.0f} us per 1 ms tick)")
    add(f"  bound set by the back-to-back ping-pong alone (1 ms / its p50): "
        f"{1e-3 / pp['hot_p50']:.1f}x real time")
    add("")
    targets = [
        ("real-time factor 1.000 within 1e-4", abs(node["real_time_factor"] - 1) <= 1e-4),
        ("lateness p99 <= 1.5x bare-loop p99", node["p99"] <= 1.5 * bare["p99"]),
        ("lateness p99 better than create_timer", node["p99"] < timer["p99"]),
        ("CPU per tick <= 150 us (p50)", node["cpu_p50"] <= 150e-6),
        ("round trip p99 <= 1.5x ping-pong p99", node["rtt_p99"] <= 1.5 * pp["p99"]),
        ("lockstep >= 5x real time", ls["speed"] >= 5.0),
    ]
    add("targets:")
    for text, ok in targets:
        add(f"  [{'met' if ok else 'NOT met'}] {text}")
    r["targets"] = {text: bool(ok) for text, ok in targets}
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="realtime node run, wall s (default 60)")
    ap.add_argument("--baseline-duration", type=float, default=None,
                    help="each baseline, wall s (default: duration / 3, at least 5)")
    ap.add_argument("--lockstep-seconds", type=float, default=5.0, help="simulated s of the lockstep run")
    ap.add_argument("--priority", type=int, default=0,
                    help="realtime_priority of the node's loop thread (SCHED_FIFO; 0: normal scheduler)")
    ap.add_argument("--only", choices=["node", "lockstep"], help=argparse.SUPPRESS)
    ap.add_argument("--json", help="also write the figures to this file")
    ap.add_argument("--role", choices=sorted(ROLES), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.role:
        print(json.dumps(ROLES[a.role](a.duration)))
        return 0
    from rosutil import Domain

    bd = a.baseline_duration if a.baseline_duration is not None else max(5.0, a.duration / 3)
    r = {"baseline_duration": bd, "duration": a.duration}
    with Domain() as dom:
        env = dom.env()
        print(f"[1/5] bare deadline loop, {bd:g} s", file=sys.stderr)
        r["bare"] = run_role("bare", bd, env)
        print(f"[2/5] rclpy create_timer loop, {bd:g} s", file=sys.stderr)
        r["timer"] = run_role("timer", bd, env)
        print(f"[3/5] rclpy ping-pong, {bd:g} s", file=sys.stderr)
        r["pingpong"] = measure_pingpong(dom, bd)
        print(f"[4/5] node realtime 1 kHz, {a.duration:g} s", file=sys.stderr)
        r["node"] = measure_node_realtime(dom, a.duration, a.priority)
        print(f"[5/5] node lockstep, {a.lockstep_seconds:g} s simulated", file=sys.stderr)
        r["lockstep"] = measure_lockstep(dom, a.lockstep_seconds)
    lines = report(r)
    print("\n".join(lines))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
