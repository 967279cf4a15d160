"""Real-time quality of the simulation node, beside baselines measured in the same run.

Runs, one after the other (never concurrently, so they do not disturb each
other), each in its own process on a private ROS domain:

1. the platform floor: a bare Python loop sleeping to absolute 1 ms deadlines
   (the node's own pacer, no ROS, no physics); then, as a reference beside it, the
   same loop with the 1 us timer slack the node's loop thread sets;
2. the same loop publishing the node's messages (joint_states, internal, internal_named),
   serialized once ahead, to this process: the CPU-per-tick baseline. It publishes in
   blocks of BLOCK_TICKS ticks, in turn with ``Publisher.publish`` (the target's
   baseline) and through the publishers' handles as the node does (``publish_raw`` with
   the handles held), shown beside it. Blocks rather than odd and even ticks: a tick's
   cost depends on the tick before it (what the middleware's threads and the client do
   after a publish), and a one-tick alternation let the two ways split that unevenly;
3. a plain rclpy ``create_timer`` loop at the same rate publishing the same
   messages as message objects;
4. a bare rclpy ping-pong between two processes (echo of a Float64), sparse
   and back to back;
5. the node in ``realtime`` at 1 kHz against this process as its client (the
   baseline's client: rclpy's EventsExecutor, the same subscriptions):
   simulated against wall time, tick lateness, loop CPU per tick, and the
   command -> state round trip (a new force value, timed until the internal
   vector shows it applied); beside the bare publishing loop, the process's CPU per
   tick by thread (``/proc``: the loop, the intake, the executor, the middleware);
6. the node in ``lockstep`` driven by this process: simulated time per wall
   second, at control_rate = publish_rate and at control_rate = 100 Hz (three whole
   runs each, the node reset between them), over the whole runs and from the median
   command round trip, beside the back-to-back ping-pong bound (the same statistic, by
   the same client loop, in blocks before each run and after the last), and the CPU
   per round trip of every thread of the node, the echo and the client. A round trip
   is sequential, so its wall time depends on where the scheduler puts the threads: on
   a 2-core virtual machine whose idle cores halt, a hand-over to the other core costs
   a wake-up of that core, one on the same core does not. One process pair can run at
   either speed for its whole life (seen here: two node processes of nearly the same
   code, run in turn, at 87 and 139 us per tick, and in the next pair the other way
   round), so read the ratio beside the CPU figures;
   ``taskset -c 0`` on the benchmark puts every process on one core (both the bound
   and the lockstep then run at their CPU cost);
7. a command soak: 1 kHz commands to a realtime node that is stopped
   (SIGSTOP) for 0.2 s every second; every command sent must be either
   received or counted as lost in /diagnostics.

The machine is shared: run it several times and read each figure beside its
same-run baseline.

Usage::

    python benchmarks/bench_realtime.py              # 60 s node run, 20 s baselines
    python benchmarks/bench_realtime.py --duration 10 --baseline-duration 5
    python benchmarks/bench_realtime.py --json out/bench_realtime.json
    python benchmarks/bench_realtime.py --only node --duration 20 --baseline-duration 10   # no lockstep

Lateness is ``wake - deadline`` of each tick; a tick is *late* when that
exceeds half a period. Percentiles are over all ticks of a phase.
"""
from __future__ import annotations

import argparse
import gc
import json
import math
import os
import signal as sig
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.experimental import EventsExecutor
from rclpy.task import Future
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger

from synchro_msgs_py import conversions as conv, qos as cqos
from synchro_msgs_py.bag.cdr import encode_float64
from synchro_msgs_py.internal import INTERNAL_INDEX
from synchro_msgs_py.runs import run_frame_id
from synchro_msgs_py.wire import InternalWire, JointStateWire, NamedValuesWire
from synchro_sim import Params, Stepper

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # rosutil: domains, node processes, client
sys.path.insert(0, str(ROOT / "ros_ws" / "src" / "synchro_sim_node"))
from rosutil import Domain, NodeProcess, RosClient, diagnostics_values, start_sim_node  # noqa: E402 - on the path set above
from synchro_sim_node.pacing import DeadlinePacer, set_timer_slack  # noqa: E402 - on the path set above

PERIOD_NS = 1_000_000
#: The pre-serialized baseline switches between its two ways of publishing every this many ticks.
BLOCK_TICKS = 500


def _summary(lateness_ns, period_ns=PERIOD_NS, extra=None):
    a = np.asarray(lateness_ns, dtype=float)
    d = {"ticks": int(a.size)}
    if a.size:
        d.update(p50=float(np.percentile(a, 50)) * 1e-9, p99=float(np.percentile(a, 99)) * 1e-9,
                 max=float(a.max()) * 1e-9, late=int(np.sum(a > period_ns / 2)))
    d.update(extra or {})
    return d


def thread_cpu(pid="self") -> dict:
    """``{tid: (name, CPU ns so far)}`` of the threads of process ``pid`` (``/proc``'s schedstat:
    time on a CPU, in ns; the node names its loop and intake threads)."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            name = (task / "comm").read_text().strip()
            out[int(task.name)] = (name, int((task / "schedstat").read_text().split()[0]))
        except (OSError, ValueError, IndexError):  # the thread ended meanwhile
            continue
    return out


def cpu_by_thread(before: dict, after: dict, ticks: int) -> dict:
    """CPU per tick (s) between two :func:`thread_cpu` snapshots, by thread name (the middleware's
    ``dds.*`` threads as one), and ``total``."""
    out = {}
    for tid, (name, ns) in after.items():
        ns -= before.get(tid, (name, 0))[1]
        key = "middleware (dds.*)" if name.startswith("dds.") else name
        out[key] = out.get(key, 0.0) + ns * 1e-9 / max(1, ticks)
    out["total"] = sum(out.values())
    return out


# ----------------------------------------------------------------------------- child roles
def role_bare(duration: float, slack: bool = False) -> dict:
    if slack:
        set_timer_slack()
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


def role_prepub(duration: float) -> dict:
    """The node's pacer publishing joint_states, internal and internal_named as bytes built once ahead."""


    rclpy.init()
    node = rclpy.create_node("prepub_baseline")
    pj = node.create_publisher(JointState, "/synchro/joint_states", cqos.STATE_QOS)
    pi = node.create_publisher(Float64MultiArray, "/synchro/internal", cqos.STATE_QOS)
    pn = node.create_publisher(JointState, "/synchro/internal_named", cqos.STATE_QOS)
    _st, out = _fake_outputs()
    js = JointStateWire(run_frame_id(0)).encode(0, out.q, out.qd, out.effort)
    values = conv.internal_values(out)
    im = InternalWire().encode(values)
    values.append(0.0)  # the command as received
    named = NamedValuesWire(run_frame_id(0)).encode(0, values)
    end_wait = time.monotonic() + 30
    while (min(p.get_subscription_count() for p in (pj, pi, pn)) == 0) and time.monotonic() < end_wait:
        time.sleep(0.01)
    pacer = DeadlinePacer(PERIOD_NS)
    lat, cpu, cpu_h, missed = [], [], [], 0
    end = pacer.t0_ns + int(duration * 1e9)
    thread_time = time.thread_time_ns
    hi, hn, hj = pi.handle, pn.handle, pj.handle
    threads0 = thread_cpu()
    while True:
        tick = pacer.wait()
        if (tick.index // BLOCK_TICKS) % 2 == 0:
            c0 = thread_time()
            pi.publish(im)
            pn.publish(named)
            pj.publish(js)
            cpu.append(thread_time() - c0)
        else:  # the node's way: Publisher.publish's work for bytes without its type dispatch
            c0 = thread_time()
            with hi, hn, hj:
                hi.publish_raw(im)
                hn.publish_raw(named)
                hj.publish_raw(js)
            cpu_h.append(thread_time() - c0)
        lat.append(tick.lateness_ns)
        missed += tick.missed
        if tick.wake_ns >= end:
            break
    threads = cpu_by_thread(threads0, thread_cpu(), tick.index)
    node.destroy_node()
    rclpy.try_shutdown()
    c, h = np.asarray(cpu, dtype=float), np.asarray(cpu_h, dtype=float)
    return _summary(lat, extra={"missed": missed, "cpu_p50": float(np.percentile(c, 50)) * 1e-9,
                                "cpu_p99": float(np.percentile(c, 99)) * 1e-9,
                                "cpu_handle_p50": float(np.percentile(h, 50)) * 1e-9,
                                "cpu_handle_p99": float(np.percentile(h, 99)) * 1e-9,
                                "threads": threads})


def _fake_outputs():

    st = Stepper(Params())
    st.step_to(0.01, 300.0)
    return st, st.outputs()


def role_timer(duration: float) -> dict:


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


def role_bare_slack(duration: float) -> dict:
    """The floor loop with the timer slack the node's loop thread sets (a reference beside the floor)."""
    return role_bare(duration, slack=True)


ROLES = {"bare": role_bare, "bare_slack": role_bare_slack, "timer": role_timer, "echo": role_echo,
         "prepub": role_prepub}


def run_role(role: str, duration: float, env: dict) -> dict:
    out = subprocess.run([sys.executable, __file__, "--role", role, "--duration", str(duration)],
                         env=env, capture_output=True, text=True, timeout=duration + 60)
    if out.returncode != 0:
        raise RuntimeError(f"{role} baseline failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


# ----------------------------------------------------------------------------- parent phases
def measure_prepub(domain, duration: float) -> dict:
    """Run the pre-serialized publishing baseline with this process subscribed to both
    topics, as the node runs with the bench client subscribed."""


    out = []
    proc = NodeProcess([sys.executable, __file__, "--role", "prepub", "--duration", str(duration)],
                       domain.env())
    try:
        with RosClient(domain, "prepub_client", events=True) as c:
            n = [0]
            c.node.create_subscription(JointState, "/synchro/joint_states",
                                       lambda m: n.__setitem__(0, n[0] + 1), cqos.STATE_QOS)
            c.node.create_subscription(Float64MultiArray, "/synchro/internal", lambda m: None, cqos.STATE_QOS)
            c.node.create_subscription(JointState, "/synchro/internal_named", lambda m: None, cqos.STATE_QOS)
            c.spin_until(lambda: not proc.alive(), duration + 60, "pre-serialized baseline")
        out = proc.output().strip().splitlines()
    finally:
        proc.close()
    return json.loads(out[-1])



def measure_pingpong(domain, duration: float) -> dict:


    echo = NodeProcess([sys.executable, __file__, "--role", "echo", "--duration", str(duration + 30)],
                       domain.env())
    rtts, hot = [], []
    try:
        with RosClient(domain, "pingpong_client", events=True) as c:
            pending = {}
            pub = c.node.create_publisher(Float64, "ping", cqos.COMMAND_QOS)

            # back to back, as a lockstep loop runs: the next ping leaves on the pong (negative values)
            n_hot = 2000
            state = {"i": 0, "t": 0}

            def on_pong(msg):
                if msg.data < 0.0:
                    on_hot(msg)
                    return
                t = pending.pop(msg.data, None)
                if t is not None:
                    rtts.append(time.monotonic_ns() - t)

            def on_hot(msg):
                if msg.data != -float(state["i"]) - 0.5 * (state["i"] == 0):
                    return  # the pong of a ping sent again (below), or a stale one
                now = time.monotonic_ns()
                if state["t"]:
                    hot.append(now - state["t"])
                state["i"] += 1
                if state["i"] <= n_hot:
                    state["t"] = time.monotonic_ns()
                    pub.publish(Float64(data=-float(state["i"])))

            # one subscription for both phases: a second one made just before the back-to-back phase
            # could miss the first pong while it is still being matched, and the chain would stop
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
            state["t"] = time.monotonic_ns()
            pub.publish(Float64(data=-0.5))
            deadline = time.monotonic() + 60.0
            while state["i"] <= n_hot:
                seen = state["i"]
                c.spin_for(0.1)
                if state["i"] == seen and state["i"] <= n_hot:
                    # no pong for 0.1 s (a ping lost): send it again, and do not time that round
                    if time.monotonic() > deadline:
                        raise TimeoutError("timed out after 60 s waiting for back-to-back ping-pong")
                    state["t"] = 0
                    pub.publish(Float64(data=-float(seen) - 0.5 * (seen == 0)))
    finally:
        echo.close()
    a = np.asarray(rtts, dtype=float) * 1e-9
    h = np.asarray(hot, dtype=float) * 1e-9
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "hot_n": int(h.size), "hot_p50": float(np.percentile(h, 50)),
            "hot_p99": float(np.percentile(h, 99)), "hot_mean": float(h.mean())}


def measure_node_realtime(domain, duration: float, priority: int = 0) -> dict:


    applied_idx = INTERNAL_INDEX["shift_force_applied"]
    proc = start_sim_node(domain, mode="realtime", publish_rate=1000.0, command_timeout=1.0,
                          realtime_priority=float(priority))
    rtts, diags = [], []
    try:
        # the client of the pre-serialized baseline: rclpy's EventsExecutor, the same subscriptions
        with RosClient(domain, "bench_client", events=True) as c:
            pending = {}
            n_state = [0]

            def on_internal(msg):
                n_state[0] += 1
                t = pending.pop(msg.data[applied_idx], None)
                if t is not None:
                    rtts.append(time.monotonic_ns() - t)

            c.node.create_subscription(Float64MultiArray, "/synchro/internal", on_internal, cqos.STATE_QOS)
            c.node.create_subscription(JointState, "/synchro/joint_states", lambda m: None, cqos.STATE_QOS)
            c.node.create_subscription(JointState, "/synchro/internal_named", lambda m: None, cqos.STATE_QOS)
            c.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, cqos.DIAGNOSTICS_QOS)
            sim = c.sim_client(command_publisher=True)  # the node's client side: shift_force
            c.spin_until(lambda: sim.force_pub.get_subscription_count() and n_state[0] > 100, 60.0,
                         "node up")
            sim.send_force(100.0)  # the run's time starts with the first command
            # The node's statistics window (65536 ticks) covers the whole run; the run is
            # measured from the node's start, so the start-up transient is included.
            threads0, wall0 = thread_cpu(proc.pid), time.monotonic()
            end = time.monotonic() + duration
            i = 0
            while time.monotonic() < end:
                i += 1
                v = 100.0 + (i % 1000) * 0.25  # a new value each time (at most 1000 pending)
                pending.clear()
                pending[v] = time.monotonic_ns()
                sim.send_force(v)
                c.spin_for(0.02)
            threads = cpu_by_thread(threads0, thread_cpu(proc.pid), round((time.monotonic() - wall0) * 1000))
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
        "exit_code": rc, "stop_seconds": stop_s, "threads": threads,
    }


def _spin_until_done(c, done, timeout: float, what: str) -> None:
    """Spin ``c``'s executor until the future ``done`` is set: the executor runs its callbacks
    back to back in its own loop, with no Python between two of them (a ``spin_once`` per
    message costs the client about as much again as its callback)."""
    c.executor.spin_until_future_complete(done, timeout_sec=timeout)
    if not done.done():
        raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")


def _thread_cpu(pid: int) -> dict:
    """CPU time so far of each thread of process ``pid``: ``{tid: (name, ns)}`` (Linux
    ``/proc/<pid>/task/<tid>/schedstat``, in ns; empty elsewhere)."""
    out = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            name = Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
            out[tid] = (name, int(Path(f"/proc/{pid}/task/{tid}/schedstat").read_text().split()[0]))
        except (OSError, ValueError, IndexError):  # the thread ended meanwhile
            continue
    return out


class CpuTally:
    """CPU per round trip of a process's threads over some measured stretches (its busiest
    thread apart: the lockstep thread, the echo's executor thread), from :func:`_thread_cpu`."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.by_tid: dict = {}  # tid -> [name, ns]
        self.rounds = 0
        self._start: dict = {}

    def begin(self) -> None:
        self._start = _thread_cpu(self.pid)

    def end(self, rounds: int) -> None:
        for tid, (name, ns) in _thread_cpu(self.pid).items():
            d = ns - self._start.get(tid, (name, 0))[1]
            self.by_tid.setdefault(tid, [name, 0])[1] += d
        self.rounds += rounds

    def summary(self) -> dict:
        n = max(1, self.rounds)
        per = sorted(((ns / n * 1e-9, name) for name, ns in self.by_tid.values()), reverse=True)
        middleware = sum(v for v, name in per if name.startswith("dds."))
        return {"total": sum(v for v, _ in per), "busiest": per[0][0] if per else 0.0,
                "middleware": middleware, "rounds": self.rounds}


#: ``builtin_interfaces/Time`` (int32 sec, uint32 nanosec) read from CDR bytes.
_STAMP = struct.Struct("<iI").unpack_from


class LockstepDriver:
    """The controller of a lockstep node started here: a plain rclpy client (EventsExecutor,
    ``joint_states`` raw, commands published as CDR bytes on the SimClient's ``shift_force``
    publisher) that answers each state asking for a command at once. :meth:`run` drives one
    whole run; the node is reset between runs.

    Its callback is as lean as the ping-pong's (a stamp read, a clock read, one publish through
    ``Publisher.publish``, the same call the ping-pong makes): the figure is the node's and the
    transport's, not the client's bookkeeping. It is still an independent client: another
    process, rclpy's own executor and publisher, nothing shared with the node.
    """

    def __init__(self, domain, control_rate: float = 0.0) -> None:
        self.control_rate = control_rate or 1000.0
        self.every = 1 if not control_rate else int(round(1000.0 / control_rate))
        self.proc = start_sim_node(domain, mode="lockstep", publish_rate=1000.0,
                                   control_rate=float(control_rate))
        self.client = RosClient(domain, "lockstep_client", events=True)
        self.sim = self.client.sim_client(command_publisher=True)
        self._publish = self.sim.force_pub.publish
        self.cpu_node, self.cpu_client = CpuTally(self.proc.pid), CpuTally(os.getpid())
        self.runs = []
        # the run under way: states seen, states to see (-1: none, between runs), first and
        # last state's time, the times of the states that ask for a command, its end
        self._n, self._ticks, self._t0, self._t1, self._asks, self._done = 0, -1, 0, 0, [], None
        self.client.node.create_subscription(JointState, "/synchro/joint_states", self._on_js,
                                             cqos.STATE_QOS, raw=True)

    def _on_js(self, raw, _stamp=_STAMP, _now=time.monotonic_ns) -> None:
        # raw bytes: the client reads only the stamp (offset 4, after the CDR header)
        now = _now()
        n = self._n = self._n + 1
        if n > self._ticks:
            if self._ticks >= 0 and n == self._ticks + 1:  # the run's last state
                self._t1 = now
                self.cpu_node.end(len(self._asks))
                self.cpu_client.end(len(self._asks))
                self._done.set_result(True)
            return
        if n == 1:  # the run's first state: the CPU tallies start (their reads outside the run's time)
            self.cpu_node.begin()
            self.cpu_client.begin()
            now = self._t0 = _now()
        sec, nsec = _stamp(raw, 4)
        ms = sec * 1000 + nsec // 1_000_000
        if ms % self.every:
            return  # this state does not ask for a command
        self._asks.append(now)
        self._publish(encode_float64(min(2.0 * ms, 400.0)))  # 2000 N/s ramp, held at 400 N

    def run(self, sim_seconds: float) -> None:
        """One whole run of ``sim_seconds`` simulated (the first from the node's start, the
        others from a reset, its reply awaited in the same spin)."""
        self._n, self._asks, self._done = 0, [], Future()
        self._ticks = int(sim_seconds * 1000)
        reset = None
        if self.runs:
            self.client.spin_until(self.sim.reset_client.service_is_ready, 30.0, "the reset service")
            reset = self.sim.reset_client.call_async(Trigger.Request())
        _spin_until_done(self.client, self._done, 60.0 + 10 * sim_seconds, "lockstep run")
        ticks = self._ticks
        self._ticks = -1
        if reset is not None:
            self.client.spin_until(reset.done, 10.0, "the reset reply")
            if not reset.result().success:
                raise RuntimeError(f"reset refused: {reset.result().message}")
        self.runs.append({"ticks": ticks, "t0": self._t0, "t1": self._t1, "asks": self._asks})

    def close(self) -> dict:
        self.client.close()
        self.proc.close()
        ticks = sum(st["ticks"] for st in self.runs)
        wall = sum(st["t1"] - st["t0"] for st in self.runs) * 1e-9
        # one command's round trip (state that asks -> the next one), robust to the machine's stalls
        rt = np.concatenate([np.diff(np.asarray(st["asks"], dtype=float)) for st in self.runs]) * 1e-9
        return {"runs": len(self.runs), "ticks": ticks, "sim_time": ticks * 1e-3, "wall_time": wall,
                "speed": ticks * 1e-3 / wall, "control_rate": self.control_rate,
                "run_speeds": [st["ticks"] * 1e-3 / ((st["t1"] - st["t0"]) * 1e-9) for st in self.runs],
                "command_p50": float(np.percentile(rt, 50)),
                "speed_p50": self.every * 1e-3 / float(np.percentile(rt, 50)),
                "command_p99": float(np.percentile(rt, 99)), "command_max": float(rt.max()),
                "cpu_node": self.cpu_node.summary(), "cpu_client": self.cpu_client.summary()}


class HotPingPong:
    """The back-to-back ping-pong against an echo process, by the lockstep driver's client loop
    (the next ping leaves from the pong's callback), in blocks run between the lockstep runs:
    the bound and the lockstep figures see the same machine."""

    def __init__(self, domain, duration: float) -> None:
        self.echo = NodeProcess([sys.executable, __file__, "--role", "echo", "--duration", str(duration)],
                                domain.env())
        self.client = RosClient(domain, "pingpong_hot_client", events=True)
        self.rtts: list[int] = []
        self.blocks: list[float] = []  # each block's median, s
        self._state = {"left": 0, "t": 0, "done": None, "block": []}
        self.pub = self.client.node.create_publisher(Float64, "ping", cqos.COMMAND_QOS)
        self.client.node.create_subscription(Float64, "pong", self._on_pong, cqos.STATE_QOS, raw=True)
        self.client.spin_until(lambda: self.pub.get_subscription_count()
                               and self.client.node.count_publishers("pong"), 30.0, "echo process")
        self.client.spin_for(0.5)
        self.cpu_echo, self.cpu_client = CpuTally(self.echo.pid), CpuTally(os.getpid())

    def _on_pong(self, _raw) -> None:
        st = self._state
        t = time.monotonic_ns()
        st["block"].append(t - st["t"])
        st["left"] -= 1
        if st["left"] > 0:
            st["t"] = time.monotonic_ns()
            self.pub.publish(encode_float64(float(st["left"])))
        elif st["done"] is not None and not st["done"].done():
            st["done"].set_result(True)

    def block(self, rounds: int) -> None:
        st = self._state
        st.update(left=rounds, block=[], done=Future())
        st["t"] = time.monotonic_ns()
        self.cpu_echo.begin()
        self.cpu_client.begin()
        self.pub.publish(encode_float64(float(rounds)))
        _spin_until_done(self.client, st["done"], 60.0, "back-to-back ping-pong")
        self.cpu_echo.end(rounds)
        self.cpu_client.end(rounds)
        self.rtts += st["block"][1:]  # the first leaves from an idle client
        self.blocks.append(float(np.median(st["block"][1:])) * 1e-9)

    def close(self) -> dict:
        self.client.close()
        self.echo.close()
        h = np.asarray(self.rtts, dtype=float) * 1e-9
        return {"n": int(h.size), "p50": float(np.percentile(h, 50)), "p99": float(np.percentile(h, 99)),
                "mean": float(h.mean()), "blocks_p50": self.blocks,
                "cpu_echo": self.cpu_echo.summary(), "cpu_client": self.cpu_client.summary()}


def measure_lockstep_phase(domain, sim_seconds: float, runs: int = 3, rounds: int = 2000) -> dict:
    """``runs`` whole lockstep runs of ``sim_seconds`` simulated at control_rate = publish_rate,
    then as many at 100 Hz (one node each, reset between runs), with a block of ``rounds``
    back-to-back ping-pong round trips before each run and after the last: the bound and the
    lockstep figures see the same moments of the machine."""
    # this process's objects so far out of the collector's reach, as a controller would keep its
    # start-up's: a full collection of them (some 0.1 s) would land in a run of 0.2 s
    gc.collect()
    gc.freeze()
    hot = HotPingPong(domain, duration=600.0)
    out = {}
    try:
        for key, rate in (("lockstep", 0.0), ("lockstep_100", 100.0)):
            driver = LockstepDriver(domain, rate)
            try:
                for _ in range(runs):
                    hot.block(rounds)
                    driver.run(sim_seconds)
            finally:
                out[key] = driver.close()
        hot.block(rounds)
    finally:
        out["pingpong_hot"] = hot.close()
    return out


def _stall_node(pid: int, t0: float, duration: float, stalls: list) -> None:
    """Stop ``pid`` (SIGSTOP) from 0.5 to 0.7 s of every second after ``t0`` until ``duration``.

    A thread of its own: the publishing loop cannot time the stalls, because a reliable
    publish to a stopped reader blocks (up to 1 s measured), which stretched a 0.2 s stall
    to 2-3 s and, at the end of a run, past the last command that got through.
    """
    k = 0
    while True:
        stop_at = t0 + k + 0.5
        if stop_at + 0.2 > t0 + duration:
            return
        time.sleep(max(0.0, stop_at - time.monotonic()))
        os.kill(pid, sig.SIGSTOP)
        try:
            time.sleep(max(0.0, stop_at + 0.2 - time.monotonic()))
        finally:
            os.kill(pid, sig.SIGCONT)
        stalls.append(k)
        k += 1


def measure_soak(domain, duration: float) -> dict:
    """1 kHz commands to a realtime node stopped (SIGSTOP) 0.2 s of every second."""
    proc = start_sim_node(domain, mode="realtime", publish_rate=1000.0, command_timeout=0.0,
                          diagnostics_rate=2.0)
    diags, sent, stalls = [], 0, []
    try:
        with RosClient(domain, "soak_client") as c:
            c.node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, cqos.DIAGNOSTICS_QOS)
            pub = c.node.create_publisher(Float64, "/synchro/shift_force", cqos.COMMAND_QOS)
            c.spin_until(lambda: pub.get_subscription_count() and diags, 60.0, "node up")
            t0 = time.monotonic()
            staller = threading.Thread(target=_stall_node, args=(proc.pid, t0, duration, stalls), daemon=True)
            staller.start()
            while (now := time.monotonic()) - t0 < duration:
                due = int((now - t0) * 1000)
                while sent < due:
                    sent += 1
                    pub.publish(Float64(data=100.0 + sent % 100))
                c.spin_once(0.0005)
            staller.join()

            def settled():
                d = diagnostics_values(diags[-1])
                return int(d["commands_received"]) + int(d["commands_lost"]) >= sent

            try:
                c.spin_until(settled, 5.0, "every command received or counted as lost")
            except TimeoutError:
                pass
            n0 = len(diags)
            c.spin_until(lambda: len(diags) > n0, 5.0, "final diagnostics")
            d = diagnostics_values(diags[-1])
    finally:
        proc.close()
    rec, lost = int(d["commands_received"]), int(d["commands_lost"])
    return {"sent": sent, "received": rec, "lost": lost, "unaccounted": sent - rec - lost,
            "stalls": len(stalls), "uncounted_gaps": int(d["commands_lost_uncounted_gaps"])}


def _us(x):
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x * 1e6:9.1f} us"


def _ms(x):
    return f"{x * 1e3:8.3f} ms"


def _us_short(x: float) -> str:
    return f"{x * 1e6:.1f} us"


def _cpu_line(what: str, cpu: dict, busiest: str) -> str:
    return (f"{what} {_us_short(cpu['total'])} ({busiest} {_us_short(cpu['busiest'])}, middleware threads "
            f"{_us_short(cpu['middleware'])})")


def _lockstep_bound(r: dict) -> tuple[float, float]:
    """The back-to-back ping-pong bound on the lockstep speed: 1 ms over its median round trip,
    and over its mean (what the whole run's speed, a mean, is set beside)."""
    hot = r["pingpong_hot"]
    return 1e-3 / hot["p50"], 1e-3 / hot["mean"]


def report_lockstep(r: dict) -> list[str]:
    ls, ls100, hot = r["lockstep"], r["lockstep_100"], r["pingpong_hot"]
    bound, bound_mean = _lockstep_bound(r)
    blocks = ", ".join(f"{b * 1e6:.0f}" for b in hot["blocks_p50"])
    return [
        f"lockstep: {ls['runs']} whole runs, {ls['sim_time']:.1f} s simulated in {ls['wall_time']:.2f} s wall -> "
        f"{ls['speed']:.1f}x real time ({ls['wall_time'] / ls['ticks'] * 1e6:.0f} us per 1 ms tick; "
        f"runs {', '.join(f'{v:.1f}x' for v in ls['run_speeds'])})",
        f"  median tick {ls['command_p50'] * 1e6:.0f} us -> {ls['speed_p50']:.1f}x real time "
        f"(p99 {ls['command_p99'] * 1e6:.0f} us, max {ls['command_max'] * 1e6:.0f} us)",
        f"  back-to-back ping-pong by the same client loop, in a block before each lockstep run and "
        f"after the last: p50 {_ms(hot['p50'])}, p99 {_ms(hot['p99'])}, mean {_ms(hot['mean'])} "
        f"({hot['n']} round trips; block medians {blocks} us)",
        f"  bound set by that ping-pong alone: 1 ms / its p50 {bound:.1f}x real time, "
        f"1 ms / its mean {bound_mean:.1f}x",
        "  CPU per round trip (all threads, /proc schedstat): "
        + _cpu_line("node", ls["cpu_node"], "lockstep thread") + "; its client " + _us_short(ls["cpu_client"]["total"])
        + "; ping-pong " + _cpu_line("echo", hot["cpu_echo"], "executor thread") + ", its client "
        + _us_short(hot["cpu_client"]["total"]),
        f"  control_rate 100 Hz: {ls100['runs']} whole runs, {ls100['sim_time']:.1f} s simulated in "
        f"{ls100['wall_time']:.2f} s -> {ls100['speed']:.1f}x real time "
        f"(runs {', '.join(f'{v:.1f}x' for v in ls100['run_speeds'])}; median command "
        f"{ls100['command_p50'] * 1e6:.0f} us -> {ls100['speed_p50']:.1f}x; p99 {ls100['command_p99'] * 1e6:.0f} us, "
        f"max {ls100['command_max'] * 1e6:.0f} us)",
        "    CPU per command: " + _cpu_line("node", ls100["cpu_node"], "lockstep thread") + "; its client "
        + _us_short(ls100["cpu_client"]["total"]),
        "",
    ]


def lockstep_targets(r: dict) -> list[tuple]:
    ls, ls100 = r["lockstep"], r["lockstep_100"]
    bound, bound_mean = _lockstep_bound(r)
    return [
        ("lockstep >= 0.9x back-to-back ping-pong bound (median tick vs median round trip)",
         ls["speed_p50"] >= 0.9 * bound,
         f"{ls['speed_p50'] / bound:.2f}x of the bound (whole run vs mean round trip: "
         f"{ls['speed'] / bound_mean:.2f}x)"),
        ("lockstep at control_rate 100 Hz >= 25x real time", ls100["speed"] >= 25.0, f"{ls100['speed']:.1f}x"),
    ]


def report(r: dict) -> list[str]:
    bare, pre, timer, node, pp = r["bare"], r["prepub"], r["timer"], r["node"], r["pingpong"]
    soak = r["soak"]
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
    for name, d in (("bare loop (floor)", bare), ("  with 1 us slack", r["bare_slack"]),
                    ("bare loop publishing", pre),
                    ("rclpy create_timer", timer), ("node", node)):
        add(f"  {name:20s} {_ms(d['p50'])} {_ms(d['p99'])} {_ms(d['max'])}  {d['late']:6d} / {d['ticks']}")
    add("")
    add("loop CPU per tick (thread CPU time):")
    add(f"  node total      p50 {_us(node['cpu_p50'])}   p99 {_us(node['cpu_p99'])}")
    add(f"  physics of a tick that steps p50 {_us(node['cpu_physics_p50'])}   p99 {_us(node['cpu_physics_p99'])}")
    add("    (one step in eight timed; once the shift is over a tick steps only when the force changes)")
    add(f"  bare loop publishing pre-serialized bytes p50 {_us(pre['cpu_p50'])}   p99 {_us(pre['cpu_p99'])}")
    add("    the same through the publishers' handles, as the node publishes (other blocks of that loop):")
    add(f"                                            p50 {_us(pre['cpu_handle_p50'])}   p99 {_us(pre['cpu_handle_p99'])}")
    add("  (the node's commands come in on its intake thread, which takes each when it arrives;")
    add("   that take, at the client's 50 Hz, is CPU of that thread, not of the loop's tick)")
    add(f"  create_timer publishing message objects  p50 {_us(timer.get('cpu_p50'))}")
    add("process CPU per tick by thread (time on a CPU over the run, all ticks; the bare loop's")
    add("  publishing thread is its main thread, python):")
    for name, d in (("node", node["threads"]), ("bare loop publishing", pre["threads"])):
        parts = ", ".join(f"{k} {v * 1e6:.1f}" for k, v in sorted(d.items(), key=lambda kv: -kv[1])
                          if k != "total" and v * 1e6 >= 0.05)
        add(f"  {name:21s} {d['total'] * 1e6:6.1f} us ({parts})")
    add("")
    add("command -> state round trip       p50          p99      samples")
    add(f"  bare rclpy ping-pong      {_ms(pp['p50'])} {_ms(pp['p99'])}  {pp['n']}")
    add(f"  node (force -> applied)   {_ms(node['rtt_p50'])} {_ms(node['rtt_p99'])}  {node['rtt_n']}")
    add("")
    add(f"  bare ping-pong back to back  {_ms(pp['hot_p50'])} {_ms(pp['hot_p99'])}  {pp['hot_n']}"
        f"   (mean {_ms(pp['hot_mean'])})")
    add("")
    if "lockstep" in r:  # not with --only node
        lines.extend(report_lockstep(r))
    add(f"command soak ({soak['stalls']} stalls of 0.2 s): sent {soak['sent']}, received {soak['received']}, "
        f"counted lost {soak['lost']}, unaccounted {soak['unaccounted']}")
    add("")
    ratio = node["cpu_p50"] / pre["cpu_p50"]
    add(f"CPU per tick p50 against the bare loop publishing through the handles: "
        f"{node['cpu_p50'] / pre['cpu_handle_p50']:.2f}x")
    add("")
    targets = [
        ("real-time factor 1.000 within 1e-4", abs(node["real_time_factor"] - 1) <= 1e-4,
         f"|rtf-1| = {abs(node['real_time_factor'] - 1):.1e}"),
        ("CPU per tick p50 <= 1.3x bare loop publishing pre-serialized", ratio <= 1.3, f"{ratio:.2f}x"),
        ("lateness p99 <= 1.2x bare-loop floor p99", node["p99"] <= 1.2 * bare["p99"],
         f"{node['p99'] / bare['p99']:.2f}x"),
        ("round trip p99 <= ping-pong p99 + 1 tick", node["rtt_p99"] <= pp["p99"] + 1e-3,
         f"{node['rtt_p99'] * 1e3:.3f} ms vs {(pp['p99'] + 1e-3) * 1e3:.3f} ms"),
        *(lockstep_targets(r) if "lockstep" in r else ()),
        ("every soak command received or counted lost", soak["unaccounted"] == 0,
         f"{soak['unaccounted']} unaccounted"),
    ]
    add("targets:")
    for text, ok, fig in targets:
        add(f"  [{'met' if ok else 'MISSED'}] {text}: {fig}")
    r["targets"] = {text: {"met": bool(ok), "figure": fig} for text, ok, fig in targets}
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="realtime node run, wall s (default 60)")
    ap.add_argument("--baseline-duration", type=float, default=None,
                    help="each baseline, wall s (default: duration / 3, at least 5)")
    ap.add_argument("--lockstep-seconds", type=float, default=5.0, help="simulated s of the lockstep run")
    ap.add_argument("--soak-seconds", type=float, default=10.0, help="command soak with stalls, wall s")
    ap.add_argument("--priority", type=int, default=0,
                    help="realtime_priority of the node's loop thread (SCHED_FIFO; 0: normal scheduler)")
    ap.add_argument("--only", choices=["node", "lockstep"],
                    help="only the realtime phases (node: floor, baselines, realtime node, soak) or only "
                         "the lockstep phase")
    ap.add_argument("--json", help="also write the figures to this file")
    ap.add_argument("--role", choices=sorted(ROLES), help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.role:
        print(json.dumps(ROLES[a.role](a.duration)))
        return 0

    bd = a.baseline_duration if a.baseline_duration is not None else max(5.0, a.duration / 3)
    r = {"baseline_duration": bd, "duration": a.duration}
    if a.only == "lockstep":  # the lockstep phase alone (while working on it)
        with Domain() as dom:
            r.update(measure_lockstep_phase(dom, a.lockstep_seconds))
        print("\n".join(report_lockstep(r)))
        for text, ok, fig in lockstep_targets(r):
            print(f"  [{'met' if ok else 'MISSED'}] {text}: {fig}")
        return 0
    with Domain() as dom:
        env = dom.env()
        print(f"[1/8] bare deadline loop, {bd:g} s", file=sys.stderr)
        r["bare"] = run_role("bare", bd, env)
        r["bare_slack"] = run_role("bare_slack", bd, env)
        print(f"[2/8] bare loop publishing pre-serialized states, {bd:g} s", file=sys.stderr)
        r["prepub"] = measure_prepub(dom, bd)
        print(f"[3/8] rclpy create_timer loop, {bd:g} s", file=sys.stderr)
        r["timer"] = run_role("timer", bd, env)
        print(f"[4/8] rclpy ping-pong, {bd:g} s", file=sys.stderr)
        r["pingpong"] = measure_pingpong(dom, bd)
        print(f"[5/8] node realtime 1 kHz, {a.duration:g} s", file=sys.stderr)
        r["node"] = measure_node_realtime(dom, a.duration, a.priority)
        if a.only != "node":
            print(f"[6/8] node lockstep, {a.lockstep_seconds:g} s simulated, then [7/8] at control_rate "
                  f"100 Hz, between blocks of back-to-back ping-pong", file=sys.stderr)
            r.update(measure_lockstep_phase(dom, a.lockstep_seconds))
        print(f"[8/8] command soak with stalls, {a.soak_seconds:g} s", file=sys.stderr)
        r["soak"] = measure_soak(dom, a.soak_seconds)
    lines = report(r)
    print("\n".join(lines))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
