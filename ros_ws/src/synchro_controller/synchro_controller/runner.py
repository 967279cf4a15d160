"""The controller node and the campaign runner: ``synchro-controller --campaign FILE``.

One process holds two nodes on one executor: ``synchro_controller`` (publishes
``shift_force``, calls the simulation node's parameter and reset services) and
``synchro_recorder`` (:class:`~synchro_controller.recorder.Recorder`: raw subscriptions
to every contract topic). The controller reads ``joint_states`` and ``internal`` from
the recorder's bytes, so each message is taken from DDS once.

A run:

1. open its bag ``<output>/<campaign>/<run>/`` (manifest: campaign, run, profile,
   parameters, mode, package versions, start time);
2. set the model parameters on the simulation node (the node's values at campaign
   start, with the run's overrides) through its ``set_parameters`` service, then call
   ``reset`` (the node applies them and publishes tick 0). The reset's answer carries
   the node's reset count and the node's wall clock before the reset published
   anything: the run takes only a tick 0 whose DDS source timestamp is at or after
   that time (a tick 0 published before the reset, e.g. the one a lockstep node sends
   when our subscriptions match, is not this run's and is never answered), only phase
   labels published since then, and only diagnostics whose ``resets`` is this run's;
3. answer every tick: the observation of tick k (``joint_states`` k with ``internal`` k:
   phase, phase start, chamfer force, ...) goes to the profile, its force is published
   on ``shift_force``. In ``lockstep`` that is exactly one command per state, which is
   :func:`synchro_sim.simulate` with this profile; in ``realtime`` the node holds the
   newest command between ticks. ``joint_states`` k and ``internal`` k are paired on
   their publishers' sequence numbers, so each of the two topics must have exactly one
   publisher (the simulation node): a run refuses to start otherwise, and fails if
   another one shows up;
4. end at ``engaged`` or ``clash`` (the simulation stops there), at ``synchronized`` if
   asked, or at ``timeout`` s of simulated time (at tick ``ceil(timeout / period)``,
   as ``simulate(t_end=timeout)``); no command is sent for the last tick;
5. wait until the recorder has every command back from DDS, close the bag, append the
   run's summary to ``summary.csv`` / ``summary.json`` beside the bags. A bag the
   recorder could not write completely (a failed write or flush) fails the run.

A simulation node started here runs in its own session (a Ctrl-C reaches only us) with
``SYNCHRO_PARENT_PID`` set to our pid: it exits by itself when we are gone, even after
a SIGKILL.

SIGINT / SIGTERM: the current run ends at once, its bag is closed as a finished bag
marked ``interrupted``, the summaries are written with the runs done, a simulation node
started here is stopped, and the exit code is 128 + the signal number.

Exit codes: 0 campaign done; 1 a run failed (simulation node not reachable, refused
parameters, a stalled loop); 2 bad command line or campaign file, or output that exists
(nothing is run then); 128 + N interrupted by signal N.
"""
from __future__ import annotations

import argparse
import hashlib
import math
import os
import platform
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from .campaign import Campaign, CampaignError, RunSpec, load_campaign
from .summary import RunTrace, write_campaign_results

__all__ = ["main", "CampaignRunner", "RunFailed", "parse_reset_message"]

DEFAULT_SIM_NODE = "simulation_node"
#: The simulation node exits when its parent is no longer this pid (see synchro_sim_node).
PARENT_PID_ENV = "SYNCHRO_PARENT_PID"

_RESET_RE = re.compile(r"reset #(\d+)(?:, wall_time_ns (\d+))?")


class RunFailed(RuntimeError):
    """A run could not be carried out (the campaign goes on with the next one)."""


def parse_reset_message(text: str) -> tuple[int | None, int | None]:
    """``(reset count, node wall time in ns)`` from the reset service's answer.

    ``"... (reset #3, wall_time_ns 1700000000123456789)"`` -> ``(3, 1700000000123456789)``;
    ``None`` for what the message does not say.
    """
    m = _RESET_RE.search(text or "")
    if m is None:
        return None, None
    return int(m.group(1)), (int(m.group(2)) if m.group(2) else None)


def _progress(total: int, desc: str, unit: str, enabled: bool, position: int = 0, leave=True):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, disable=None if enabled else True,
                position=position, leave=leave, dynamic_ncols=True, file=sys.stderr)


class CampaignRunner:
    """Runs a validated :class:`Campaign` (see the module docstring).

    Parameters
    ----------
    campaign : Campaign
    output : path
        Root of the bags; the campaign's runs go to ``output/<campaign>/<run>/``.
    connect : bool
        Use a simulation node that is already running instead of starting one.
    namespace, sim_node : str
        Where the simulation node's topics and services are.
    progress : bool
        Show progress bars (on a terminal).
    stop : synchro_msgs_py.rosbag2.StopFlag, optional
        Set by SIGINT/SIGTERM.
    """

    def __init__(self, campaign: Campaign, *, output: str | Path = "bags", connect: bool = False,
                 namespace: str = "synchro", sim_node: str = DEFAULT_SIM_NODE,
                 progress: bool = True, stop=None, sim_args: Sequence[str] = (),
                 startup_timeout: float = 60.0, log=print):
        from synchro_msgs_py import rosbag2 as rb

        self.c = campaign
        self.out_dir = Path(output) / campaign.name
        self.connect = connect
        self.namespace = namespace.strip("/")
        self.sim_node = sim_node if sim_node.startswith("/") else f"/{self.namespace}/{sim_node}"
        self.progress = progress
        self.stop = stop if stop is not None else rb.StopFlag()
        self.sim_args = list(sim_args)
        self.startup_timeout = startup_timeout
        self.log = log
        self.period_ns = int(round(1e9 / campaign.publish_rate))
        self.rows: list[dict[str, Any]] = []
        self._sim_proc: subprocess.Popen | None = None
        self._run: dict[str, Any] | None = None

    # ------------------------------------------------------------------ checks
    def existing_outputs(self) -> list[Path]:
        """Bags or summaries of this campaign that exist already (nothing may be overwritten)."""
        out = [self.out_dir / r.name for r in self.c.runs if (self.out_dir / r.name).exists()]
        for f in ("summary.csv", "summary.json"):
            if (self.out_dir / f).exists():
                out.append(self.out_dir / f)
        return out

    # ------------------------------------------------------------------ ROS setup
    def _setup_ros(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from rcl_interfaces.srv import GetParameters, SetParameters
        from std_msgs.msg import Float64
        from std_srvs.srv import Trigger

        from synchro_msgs_py import qos as cqos
        from synchro_msgs_py import topics as ct

        from .recorder import Recorder

        if not rclpy.ok():
            from synchro_msgs_py.discovery import default_to_localhost

            default_to_localhost()
            rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
            self._owns_rclpy = True
        else:
            self._owns_rclpy = False
        # Two executors. The run executor serves the tick loop: the recorder's raw
        # subscriptions and the command publisher, nothing else, because rclpy rebuilds
        # the wait set of every entity on every wait (the main cost of a lockstep tick
        # here). The service clients (parameters, reset) live on their own node and
        # executor, used between ticks only; messages that arrive meanwhile wait in the
        # DDS reader queues. No parameter services and no default QoS-event handlers on
        # our nodes, for the same reason. (rclpy's experimental EventsExecutor would be
        # cheaper still, but cannot take raw messages on these wheels.)
        self.node = rclpy.create_node("synchro_controller", namespace=self.namespace,
                                      start_parameter_services=False)
        self.rec_node = rclpy.create_node("synchro_recorder", namespace=self.namespace,
                                          start_parameter_services=False)
        self.srv_node = rclpy.create_node("synchro_controller_client", namespace=self.namespace,
                                          start_parameter_services=False)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.executor.add_node(self.rec_node)
        self.srv_executor = SingleThreadedExecutor()
        self.srv_executor.add_node(self.srv_node)
        self.recorder = Recorder(self.rec_node, namespace=self.namespace)
        self.topic = {n: ct.resolve(n, self.namespace) for n in
                      (ct.SHIFT_FORCE, ct.JOINT_STATES, ct.INTERNAL, ct.PHASE, ct.DIAGNOSTICS,
                       ct.CLOCK)}
        from rclpy.event_handler import PublisherEventCallbacks

        self.pub = self.node.create_publisher(
            Float64, ct.SHIFT_FORCE, cqos.qos_profile(ct.SHIFT_FORCE),
            event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))
        self._cmd = Float64()
        self.reset_client = self.srv_node.create_client(Trigger, ct.RESET)
        self.set_client = self.srv_node.create_client(SetParameters, f"{self.sim_node}/set_parameters")
        self.get_client = self.srv_node.create_client(GetParameters, f"{self.sim_node}/get_parameters")
        self._Trigger, self._SetParameters, self._GetParameters = Trigger, SetParameters, GetParameters
        # publication sequence number -> (raw joint_states, its source timestamp) / raw internal
        self._js_q: dict[int, tuple[bytes, int]] = {}
        self._int_q: dict[int, bytes] = {}
        self.recorder.add_listener(self.topic[ct.JOINT_STATES], self._on_js)
        self.recorder.add_listener(self.topic[ct.INTERNAL], self._on_internal)
        self.recorder.add_listener(self.topic[ct.PHASE], self._on_phase)
        self.recorder.add_listener(self.topic[ct.DIAGNOSTICS], self._on_diag)

    def _spin_until(self, pred, timeout: float, what: str, *, allow_stop: bool = True,
                    executor=None):
        executor = executor or self.executor
        deadline = time.monotonic() + timeout
        while True:
            v = pred()
            if v:
                return v
            if allow_stop and self.stop.is_set():
                return None
            left = deadline - time.monotonic()
            if left <= 0:
                raise RunFailed(f"timed out after {timeout:g} s waiting for {what}")
            executor.spin_once(timeout_sec=min(0.05, left))

    def _call(self, client, request, timeout: float, what: str):
        ex = self.srv_executor
        self._spin_until(client.service_is_ready, timeout, f"service {client.srv_name}",
                         executor=ex)
        if self.stop.is_set():
            return None
        fut = client.call_async(request)
        self._spin_until(fut.done, timeout, what, allow_stop=False, executor=ex)
        return fut.result()

    # ------------------------------------------------------------------ simulation node
    def _start_sim(self) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        log = open(self.out_dir / "simulation_node.log", "ab")
        argv = [sys.executable, "-m", "synchro_sim_node", "--ros-args",
                "-r", f"__ns:=/{self.namespace}",
                "-p", f"mode:={self.c.mode}", "-p", f"publish_rate:={self.c.publish_rate!r}",
                "-p", f"control_rate:={self.c.publish_rate / self.c.hold_ticks!r}",
                *self.sim_args]
        self.log(f"starting the simulation node: {' '.join(argv[1:])}")
        # Own session: a Ctrl-C reaches only us, and we stop the node after closing the
        # bag. SYNCHRO_PARENT_PID: the node goes too if we are killed outright. (No
        # preexec_fn: code run between fork and exec is unsafe once DDS threads exist.)
        env = dict(os.environ, **{PARENT_PID_ENV: str(os.getpid())})
        self._sim_proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                                          stdin=subprocess.DEVNULL, start_new_session=True,
                                          env=env)
        log.close()
        (self.out_dir / "simulation_node.pid").write_text(f"pid {self._sim_proc.pid}\n")

    def _stop_sim(self) -> None:
        p = self._sim_proc
        if p is None or p.poll() is not None:
            return
        p.send_signal(signal.SIGINT)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()

    def _sim_dead(self) -> bool:
        return self._sim_proc is not None and self._sim_proc.poll() is not None

    def _get_params(self, names: Sequence[str]) -> dict[str, Any]:
        from rclpy.parameter import parameter_value_to_python

        req = self._GetParameters.Request()
        req.names = list(names)
        res = self._call(self.get_client, req, 10.0, "get_parameters")
        if res is None:
            return {}
        if len(res.values) != len(names):
            raise RunFailed(f"{self.sim_node} did not return parameters {list(names)}")
        return {n: parameter_value_to_python(v) for n, v in zip(names, res.values)}

    def _set_params(self, values: dict[str, float]) -> None:
        from rclpy.parameter import Parameter

        if not values:
            return
        req = self._SetParameters.Request()
        req.parameters = [Parameter(k, value=float(v)).to_parameter_msg() for k, v in values.items()]
        res = self._call(self.set_client, req, 10.0, "set_parameters")
        if res is None:
            return
        bad = [f"{k}: {r.reason}" for k, r in zip(values, res.results) if not r.successful]
        if bad:
            raise RunFailed("the simulation node refused parameters: " + "; ".join(bad))
        self._node_params.update(values)

    # ------------------------------------------------------------------ tick handling
    def _on_js(self, raw: bytes, info) -> None:
        if self._run is None:
            return
        self._js_q[int(info.get("publication_sequence_number", 0))] = (
            raw, int(info.get("source_timestamp", 0) or 0))
        self._pair()

    def _on_internal(self, raw: bytes, info) -> None:
        if self._run is None:
            return
        self._int_q[int(info.get("publication_sequence_number", 0))] = raw
        self._pair()

    def _on_phase(self, raw: bytes, info) -> None:
        run = self._run
        if run is None or not run["started"]:
            return
        if int(info.get("source_timestamp", 0) or 0) < run["reset_wall_ns"]:
            return  # a label of the run before the reset
        from rclpy.serialization import deserialize_message
        from std_msgs.msg import String

        run["trace"].on_phase_label(deserialize_message(raw, String).data)

    def _on_diag(self, raw: bytes, _info) -> None:
        run = self._run
        if run is None or not run["started"]:
            return
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.serialization import deserialize_message

        msg = deserialize_message(raw, DiagnosticArray)
        for st in msg.status:
            if st.name.startswith("synchro_sim_node"):
                run["trace"].on_diagnostics({kv.key: kv.value for kv in st.values})

    def _pair(self) -> None:
        # The node publishes internal k and joint_states k together, once per tick, so
        # their publishers' sequence numbers are equal for the same tick: pair on that,
        # whatever order DDS and the executor deliver them in, and never with a message
        # left over from before the run (older unpaired ones are dropped).
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray

        jq, iq = self._js_q, self._int_q
        while jq and iq and self._run is not None:
            both = sorted(set(jq) & set(iq))
            if not both:
                return
            seq = both[0]
            for q in (jq, iq):
                for old in [k for k in q if k < seq]:
                    del q[old]
            raw_js, src_ns = jq.pop(seq)
            js = deserialize_message(raw_js, JointState)
            im = deserialize_message(iq.pop(seq), Float64MultiArray)
            self._on_tick(js, im, src_ns)

    def _on_tick(self, js, im, src_ns: int) -> None:
        from synchro_msgs_py import conversions as conv
        from synchro_msgs_py.internal import INTERNAL_INDEX
        from synchro_msgs_py.phases import PHASE_LABELS

        run = self._run
        if run is None or run["done"]:
            return
        t_ns = conv.time_to_ns(js.header.stamp)
        if not run["started"]:
            if t_ns != 0 or src_ns < run["reset_wall_ns"]:
                return  # a state of before the reset (a late tick 0 included)
            run["started"] = True
            run["t0_wall"] = time.monotonic()
        elif t_ns == 0 and run["trace"].t_last_ns == 0:
            return  # realtime: the node repeats tick 0 until our first command starts the run
        elif t_ns <= run["trace"].t_last_ns:
            run["done"], run["end_reason"] = True, "failed"
            run["error"] = (f"simulated time went back from {run['trace'].t_last_ns * 1e-9:g} s "
                            f"to {t_ns * 1e-9:g} s (reset by someone else?)")
            return
        d = im.data
        phase = PHASE_LABELS[int(d[INTERNAL_INDEX["phase_code"]])]
        sync = d[INTERNAL_INDEX["synchronized"]] > 0.5
        trace: RunTrace = run["trace"]
        trace.on_tick(t_ns, phase, d[INTERNAL_INDEX["phase_start"]],
                      d[INTERNAL_INDEX["shift_force_applied"]], sync)
        k = t_ns // self.period_ns
        spec: RunSpec = run["spec"]
        reason = None
        if phase in ("engaged", "clash"):
            reason = phase
        elif sync and "synchronized" in spec.end.stop_on:
            reason = "synchronized"
        elif k >= run["n_max"]:
            reason = "timeout"
        if reason is not None:
            run["done"], run["end_reason"] = True, reason
            return
        if k % self.c.hold_ticks:
            return  # control_rate: only every hold_ticks-th state asks for a command
        obs = conv.observation_from_messages(int(k // self.c.hold_ticks), js, phase, internal=im)
        force = float(run["profile"](obs))
        if not math.isfinite(force):
            force = 0.0  # a law must never send NaN: the node would refuse it anyway
        self._cmd.data = force
        self.pub.publish(self._cmd)
        trace.on_command(force)
        run["last_tick_wall"] = time.monotonic()

    # ------------------------------------------------------------------ one run
    def _manifest(self, spec: RunSpec, index: int) -> dict[str, Any]:
        c = self.c
        text = c.path.read_text(encoding="utf-8") if c.path else ""
        return {
            "campaign": c.name, "campaign_file": str(c.path or ""),
            "campaign_sha256": hashlib.sha256(text.encode()).hexdigest() if text else "",
            "campaign_text": text, "run": spec.name, "run_index": index,
            "runs_total": len(c.runs), "entry": spec.entry, "repetition": spec.repetition,
            "profile": spec.profile, "profile_text": spec.profile_text,
            "parameter_overrides": spec.parameters,
            "parameters": {**self._base_params, **spec.parameters},
            "sweep": spec.sweep_values,
            "end": {"stop_on": list(spec.end.stop_on), "timeout": spec.end.timeout,
                    "wall_timeout": spec.end.wall_timeout},
            "mode": c.mode, "publish_rate": c.publish_rate, "period_ns": self.period_ns,
            "dt_max": self._dt_max,
            "simulation_node": self.sim_node, "simulation_started_by_controller": not self.connect,
            "host": platform.node(), "command_line": " ".join(sys.argv),
        }

    def _new_run(self, spec: RunSpec, trace: RunTrace, n_max: int) -> dict[str, Any]:
        """State of one run; ``reset_wall_ns`` is refined from the reset's answer."""
        return {"spec": spec, "trace": trace, "profile": spec.make_profile(), "n_max": n_max,
                "done": False, "started": False, "end_reason": "", "error": "",
                "t0_wall": None, "last_tick_wall": time.monotonic(),
                "reset_wall_ns": time.time_ns()}

    def _state_topics(self) -> tuple[str, str]:
        from synchro_msgs_py import topics as ct

        return self.topic[ct.JOINT_STATES], self.topic[ct.INTERNAL]

    def _check_state_publishers(self, *, wait: float = 0.0) -> None:
        """joint_states and internal must each have exactly one publisher (see step 3)."""
        for topic in self._state_topics():
            if wait:
                self._spin_until(lambda t=topic: self.recorder.publisher_count(t) >= 1, wait,
                                 f"the publisher of {topic}", executor=self.srv_executor)
                if self.stop.is_set():
                    return
            n = self.recorder.publisher_count(topic)
            if n != 1:
                raise RunFailed(f"{n} publishers on {topic}: states are paired on their "
                                f"publisher's sequence numbers, so the simulation node must be "
                                f"the only one")
            if self.recorder.stats[topic].reordered:
                raise RunFailed(f"the sequence numbers on {topic} went backwards: a second "
                                f"publisher was there during the run")

    def _run_one(self, spec: RunSpec, index: int) -> dict[str, Any]:
        from synchro_msgs_py import topics as ct

        bag_dir = self.out_dir / spec.name
        period_s = self.period_ns * 1e-9
        n_max = int(math.ceil(spec.end.timeout * 1e9 / self.period_ns))
        wall_timeout = spec.end.wall_timeout or (
            30.0 + 50.0 * spec.end.timeout if self.c.mode == "lockstep" else 30.0 + 3 * spec.end.timeout)
        trace = RunTrace(self.period_ns)
        self.recorder.start_bag(bag_dir, manifest=self._manifest(spec, index), custom_data={
            "synchro.campaign": self.c.name, "synchro.run": spec.name,
            "synchro.profile": spec.profile_text, "synchro.mode": self.c.mode})
        status, error = "complete", ""
        run = self._new_run(spec, trace, n_max)
        wall0 = time.monotonic()
        bar = _progress(n_max, spec.name, "tick", self.progress, position=1, leave=False)
        try:
            self._check_state_publishers(wait=10.0)
            wanted = {**self._base_params, **spec.parameters}
            self._set_params({k: v for k, v in wanted.items() if self._node_params.get(k) != v})
            self._js_q.clear()
            self._int_q.clear()
            run["reset_wall_ns"] = time.time_ns()  # our clock: used if the node does not say
            self._run = run
            res = self._call(self.reset_client, self._Trigger.Request(), 10.0, "reset")
            if res is not None and not res.success:
                raise RunFailed(f"reset refused: {res.message}")
            if res is not None:
                resets, node_wall = parse_reset_message(res.message)
                trace.resets = resets
                if node_wall is not None:
                    run["reset_wall_ns"] = node_wall
            stall = 10.0 if self.c.mode == "lockstep" else 5.0
            shown = 0
            while not run["done"] and not self.stop.is_set():
                self.executor.spin_once(timeout_sec=0.05)
                now = time.monotonic()
                if trace.ticks - shown >= 25 or run["done"]:
                    bar.update(trace.ticks - shown)
                    shown = trace.ticks
                if now - wall0 > wall_timeout:
                    raise RunFailed(f"run did not end within {wall_timeout:g} s of wall time "
                                    f"(tick {trace.ticks})")
                if now - run["last_tick_wall"] > stall:
                    what = "tick 0 after reset" if not run["started"] else f"tick {trace.ticks}"
                    raise RunFailed(f"no state from the simulation node for {stall:g} s "
                                    f"(waiting for {what})")
                if self._sim_dead():
                    raise RunFailed("the simulation node exited "
                                    f"(code {self._sim_proc.returncode}); see simulation_node.log")
            if run["error"]:
                raise RunFailed(run["error"])
            if self.stop.is_set() and not run["done"]:
                status = "interrupted"
            # every command we sent must be back from DDS and in the bag, and every message
            # of the last tick (other topics may be delivered after its joint_states)
            rec = self.recorder
            cmd, js_t = self.topic[ct.SHIFT_FORCE], self.topic[ct.JOINT_STATES]
            same_tick = [self.topic[ct.INTERNAL]] + (
                [self.topic[ct.CLOCK]] if self.c.mode == "lockstep" else [])

            lockstep = self.c.mode == "lockstep"

            def settled() -> bool:
                # lockstep: the loop has stopped, so every tick must be complete; realtime:
                # the node goes on publishing, there is no last tick to wait for
                if rec.recorded(cmd) < len(trace.commands):
                    return False
                n = rec.recorded(js_t)
                return not lockstep or all(rec.recorded(t) == n for t in same_tick)
            try:
                self._spin_until(settled, 5.0, "the recorder to receive every command and "
                                 "every message of the last tick", allow_stop=False)
            except RunFailed as exc:
                error = str(exc)
            if status != "interrupted":
                self._check_state_publishers()
        except RunFailed as exc:
            status, error = "failed", str(exc)
        finally:
            self._run = None
            bar.close()
        wall = time.monotonic() - (run["t0_wall"] or wall0)
        interrupted = status != "complete"
        reason = self.stop.reason if status == "interrupted" else (error or run["end_reason"])
        row = trace.summary(
            run=spec.name, entry=spec.entry, repetition=spec.repetition,
            profile=spec.profile_text, status=status, end_reason=run["end_reason"] or status,
            error=error, wall_time=wall,
            sim_per_wall=(trace.t_last_ns * 1e-9 / wall) if wall > 0 else None,
            mode=self.c.mode, parameters=spec.parameters, sweep=spec.sweep_values,
            bag=str(bag_dir), period=period_s)
        return self._close_bag(row, interrupted=interrupted, reason=reason)

    def _close_bag(self, row: dict[str, Any], *, interrupted: bool, reason: str) -> dict[str, Any]:
        """Close the run's bag; the recorder's counts go into ``row``, its errors fail it."""
        status_rec = {k: row[k] for k in ("status", "end_reason", "t_sync", "t_engaged", "feasible",
                                          "clash", "peak_force", "ticks", "commands")}
        rec = self.recorder
        try:
            summary = rec.stop_bag(interrupted=interrupted, reason=reason, status=status_rec)
            row["bag_messages"] = summary.message_count
        except Exception as exc:  # noqa: BLE001 - the bag could not be finished
            rec.note_error(f"close: {type(exc).__name__}: {exc}")
            row["bag_messages"] = None
        counts = rec.counts()
        row["recorded_messages"] = sum(v["recorded"] for v in counts.values())
        row["recorder_counts"] = {t: v["recorded"] for t, v in counts.items()}
        row["recorder_gaps"] = {t: v["gaps"] for t, v in counts.items()}  # None: unknown
        row["recorder_dropped"] = rec.dropped
        row["recorder_errors"] = rec.errors
        row["recorder_error_messages"] = list(rec.error_messages)
        row["recorder_blocked"] = rec.blocked
        row["recorder_max_queue"] = rec.max_queue
        if rec.errors:
            what = (f"the recorder could not write the bag completely: {rec.errors} error(s), "
                    f"{rec.dropped} message(s) missing; first: {rec.error_messages[0]}")
            row["status"] = "failed"
            row["error"] = f"{row['error']}; {what}" if row.get("error") else what
        return row

    # ------------------------------------------------------------------ campaign
    def run(self) -> int:
        from synchro_sim.params import PARAM_SPECS

        self._setup_ros()
        rc = 0
        try:
            if not self.connect:
                self._start_sim()
            self.log(f"campaign {self.c.name}: {len(self.c.runs)} run(s), mode {self.c.mode}, "
                     f"{self.c.publish_rate:g} Hz -> {self.out_dir}")
            self._spin_until(self.get_client.service_is_ready, self.startup_timeout,
                             f"the simulation node {self.sim_node}", executor=self.srv_executor)
            if self.stop.is_set():
                return 128 + (self.stop.signum or signal.SIGINT)
            names = [s.name for s in PARAM_SPECS]
            got = self._get_params(["mode", "publish_rate", "dt_max"] + names)
            if got.get("mode") != self.c.mode:
                raise CampaignError(f"the simulation node {self.sim_node} runs in mode "
                                    f"{got.get('mode')!r}, the campaign needs {self.c.mode!r}")
            if abs(float(got.get("publish_rate", 0)) - self.c.publish_rate) > 1e-9:
                raise CampaignError(f"the simulation node publishes at {got.get('publish_rate')} Hz, "
                                    f"the campaign needs {self.c.publish_rate:g} Hz")
            self._base_params = {n: float(got[n]) for n in names}
            self._dt_max = float(got["dt_max"])  # replay needs the node's substep
            self._node_params = dict(self._base_params)
            if not self.connect and self.c.mode == "lockstep":
                self._take_arming_tick()
            bar = _progress(len(self.c.runs), self.c.name, "run", self.progress, position=0)
            for i, spec in enumerate(self.c.runs, 1):
                if self.stop.is_set():
                    break
                row = self._run_one(spec, i)
                self.rows.append(row)
                write_campaign_results(self.out_dir, self._campaign_info(), self.rows)
                bar.update(1)
                self._report(i, row)
                if row["status"] == "failed":
                    rc = 1
                    if self._sim_dead():
                        break
            bar.close()
            if self.stop.is_set():
                rc = 128 + (self.stop.signum or signal.SIGINT)
                self.log(f"campaign {self.c.name} interrupted ({self.stop.reason}) after "
                         f"{len(self.rows)} of {len(self.c.runs)} run(s)")
        finally:
            self.shutdown()
        return rc

    def _take_arming_tick(self) -> None:
        """A lockstep node we started publishes a tick 0 once our endpoints match: let it
        arrive before the first bag opens, so that bag holds only its own run. (Runs never
        answer it either way: it was published before their reset.)"""
        from synchro_msgs_py import topics as ct

        st = self.recorder.stats
        js = st[self.topic[ct.JOINT_STATES]]
        rest = [st[self.topic[ct.INTERNAL]], st[self.topic[ct.CLOCK]]]
        try:
            self._spin_until(lambda: js.received > 0 and all(r.received >= js.received for r in rest),
                             10.0, "the first state of the simulation node")
        except RunFailed as exc:
            self.log(f"note: {exc}; if it comes later, it is recorded in the first bag "
                     f"but not taken as that run's tick 0")

    def _campaign_info(self) -> dict[str, Any]:
        return {"name": self.c.name, "file": str(self.c.path or ""), "mode": self.c.mode,
                "publish_rate": self.c.publish_rate, "runs_total": len(self.c.runs),
                "runs_done": len(self.rows), "description": self.c.description}

    def _report(self, i: int, row: dict[str, Any]) -> None:
        def f(v, unit="s"):
            return "-" if v is None else f"{v:.4f} {unit}"

        left = len(self.c.runs) - i
        self.log(f"[{i}/{len(self.c.runs)}] {row['run']}: {row['status']}, {row['end_reason']}, "
                 f"t_sync {f(row['t_sync'])}, t_engaged {f(row['t_engaged'])}, peak "
                 f"{row['peak_force']:.1f} N, {row['ticks']} ticks in {row['wall_time']:.2f} s; "
                 f"{i} done, {left} left" + (f" ({row['error']})" if row.get("error") else ""))

    def shutdown(self) -> None:
        rec = getattr(self, "recorder", None)
        if rec is not None:
            rec.close()
        self._stop_sim()
        node = getattr(self, "node", None)
        if node is not None:
            import rclpy

            self.executor.shutdown(timeout_sec=1.0)
            self.srv_executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
            self.rec_node.destroy_node()
            self.srv_node.destroy_node()
            self.node = None
            if self._owns_rclpy:
                rclpy.try_shutdown()


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="synchro-controller",
        description="Run a campaign of shift-force profiles against the synchronizer simulation "
                    "node and record every run as a rosbag2 (Jazzy, MCAP) bag.")
    ap.add_argument("--campaign", required=True, metavar="FILE", help="campaign YAML file")
    ap.add_argument("--output", default="bags", metavar="DIR",
                    help="root of the bags (default: bags); runs go to DIR/<campaign>/<run>/")
    ap.add_argument("--connect", action="store_true",
                    help="use a simulation node that is already running (default: start one)")
    ap.add_argument("--namespace", default="synchro", help="namespace of the simulation node")
    ap.add_argument("--sim-node", default=DEFAULT_SIM_NODE,
                    help="name of the simulation node (default: simulation_node)")
    ap.add_argument("--sim-arg", action="append", default=[], metavar="ARG",
                    help="extra --ros-args argument for a started node (repeatable), "
                         "e.g. --sim-arg=-p --sim-arg=dt_max:=0.0005")
    ap.add_argument("--validate", action="store_true",
                    help="only validate the campaign file and list its runs")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    ap.add_argument("--startup-timeout", type=float, default=60.0,
                    help="seconds to wait for the simulation node (default: 60)")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point: ``synchro-controller`` / ``ros2 run synchro_controller controller``."""
    from synchro_msgs_py.rosbag2 import StopFlag

    argv = list(sys.argv[1:] if argv is None else argv)
    if "--ros-args" in argv:  # ros2 run may append ROS arguments; they are not ours
        argv = argv[:argv.index("--ros-args")]
    args = build_parser().parse_args(argv)
    try:
        campaign = load_campaign(args.campaign)
    except CampaignError as exc:
        print(f"synchro-controller: invalid campaign: {exc}", file=sys.stderr)
        return 2
    if args.validate:
        print(f"{args.campaign}: campaign {campaign.name!r} is valid: {len(campaign.runs)} run(s), "
              f"mode {campaign.mode}, {campaign.publish_rate:g} Hz")
        for r in campaign.runs:
            print(f"  {r.name}: {r.profile_text}; parameters {r.parameters or '{}'}; "
                  f"end {list(r.end.stop_on)} / timeout {r.end.timeout:g} s")
        return 0
    stop = StopFlag().install()
    runner = CampaignRunner(campaign, output=args.output, connect=args.connect,
                            namespace=args.namespace, sim_node=args.sim_node,
                            progress=not args.no_progress, stop=stop, sim_args=args.sim_arg,
                            startup_timeout=args.startup_timeout,
                            log=lambda s: print(s, flush=True))
    existing = runner.existing_outputs()
    if existing:
        print(f"synchro-controller: refusing to overwrite existing output of campaign "
              f"{campaign.name!r}: " + ", ".join(str(p) for p in existing)
              + " (choose another --output or remove them)", file=sys.stderr)
        return 2
    try:
        return runner.run()
    except CampaignError as exc:
        print(f"synchro-controller: {exc}", file=sys.stderr)
        return 2
    except RunFailed as exc:
        print(f"synchro-controller: {exc}", file=sys.stderr)
        return 1
    finally:
        stop.restore()


if __name__ == "__main__":
    sys.exit(main())
