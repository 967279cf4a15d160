"""The campaign runner: runs a campaign's runs against the simulation node, one bag each.

The command line is :mod:`synchro_controller.cli` (``synchro-controller --campaign FILE``).

One process holds three nodes: ``synchro_controller`` (publishes ``shift_force``),
``synchro_recorder`` (:class:`~synchro_bag.recorder.Recorder`: raw subscriptions to
every contract topic, their messages taken by a wait set of their own,
:class:`~synchro_bag.raw_wait.RawWait`, not an executor) and
``synchro_controller_client`` (the simulation node's parameter and reset services, on
an executor used between ticks). The controller reads ``joint_states`` and
``internal`` from the recorder's bytes, so each message is taken from DDS once.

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

A run with an outside ``controller`` command (:mod:`~synchro_controller.controller_process`)
starts it after its bag is open, waits up to ``ready_timeout`` s until the command's
``shift_force`` publisher is matched with the recorder, then runs as above except that
the command, not the runner, answers the ticks; the runner takes the commands from the
recorder. When the run ends the command is stopped (SIGINT, SIGTERM, SIGKILL), then the
bag is closed. A command that exits before the run ends, never matches or stops
answering (no state for the stall time) fails its run, with the reason in the summary;
the campaign goes on. In lockstep the force the node applied over each of the first
ticks must be the command's answer to the state before (a reset again, after a missed
tick 0, can leave an answer to a state of before it in flight); a run where it is not is
started again, and fails after that happened ``CONTROLLER_RESETS`` times. The run's
commands are the answers to every tick but the last (an answer to the last one, which
the node applies, is recorded in the bag but not counted). The command's output is in ``<output>/logs/<campaign>/<run>/``.

A simulation node started here runs in its own session (a Ctrl-C reaches only us) with
``SYNCHRO_PARENT_PID`` set to our pid: it exits by itself when we are gone, even after
a SIGKILL.

SIGINT / SIGTERM: the current run ends at once, its bag is closed as a finished bag
marked ``interrupted``, the summaries are written with the runs done, a simulation node
started here is stopped, and the exit code is 128 + the signal number.

Write errors (a full disk): the run in progress fails, its bag keeps the chunks written
completely (no summary or ``metadata.yaml``; ``synchro-bag recover`` rebuilds it once
there is room), its row in the summaries says ``failed`` with the path and the OS error,
no temp file is left, and the campaign stops there with one line on stderr naming the
path and the OS error.

Exit codes: 0 campaign done; 1 a run failed (simulation node not reachable, refused
parameters, a stalled loop); 2 bad command line or campaign file, or output that exists
(nothing is run then); 3 a write error ended the campaign; 128 + N interrupted by signal N.
"""
from __future__ import annotations

import math
import signal
import time
from pathlib import Path
from typing import Any, Sequence

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64, String

from synchro_bag.raw_wait import RawWait
from synchro_msgs_py.bag.cdr import decode_clock
from synchro_bag.recorder import Recorder, process_versions
from synchro_msgs_py import conversions as conv
from synchro_msgs_py import topics as ct
from synchro_msgs_py.discovery import default_to_localhost
from synchro_msgs_py.phases import TERMINAL
from synchro_msgs_py.side_channels import DIAGNOSTIC_NAME, node_status_values
from synchro_sim.params import PARAM_SPECS, SPEC_BY_NAME

from .campaign import Campaign, CampaignError, RunSpec
from .controller_process import ControllerProcess
from .run_manifest import run_manifest
from .run_state import EndReason, RunState
from .sim_client import SimClient, SimClientError, SimTimeout
from .forked import can_fork, note_ros_started
from .sim_process import SimProcess, warm_node_kernels
from .stop_flag import StopFlag
from .progress import CampaignProgress, progress_bar
from .summary import RunTrace, campaign_info, in_campaign_order, warm_up_replay, write_campaign_results

__all__ = ["CampaignRunner", "RunFailed"]

#: Default name of the simulation node (synchro_controller.sim_client.DEFAULT_SIM_NODE).
DEFAULT_SIM_NODE = "simulation_node"


#: Seconds between the tick loop's looks at the node and controller processes (each a
#: waitpid: done at every message, they were a tenth of the runner's CPU in a lockstep run).
PROCESS_CHECK_PERIOD = 0.1

#: Exit code of a campaign ended by a write error (e.g. a full disk).
EXIT_WRITE_ERROR = 3

#: Seconds an outside controller may take to answer tick 0 before the run is reset again, and
#: how many times (its endpoints can be in our graph before the node has matched them).
CONTROLLER_FIRST_ANSWER = 2.0
CONTROLLER_RESETS = 3
#: Seconds a finished run waits for the recorder to have every command and the last tick.
SETTLE_TIMEOUT = 30.0

#: Lockstep with an outside controller: the first ticks whose applied force is checked against
#: the controller's answers (a reset again leaves answers to the states before it in flight).
PAIRING_TICKS = 25


class RunFailed(RuntimeError):
    """A run could not be carried out (the campaign goes on with the next one)."""


def write_error_text(exc: OSError, where) -> str:
    """``cannot write <path>: <OS error>`` (the path the error names, else ``where``)."""
    return f"cannot write {exc.filename or where}: {exc.strerror or exc}"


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
    stop : synchro_controller.stop_flag.StopFlag, optional
        Set by SIGINT/SIGTERM.
    owner_check_wait : float, optional
        Passed to a node started here (s; None: its default). A lane passes 0 for the
        node on the ROS domain it reserved (:mod:`.lane` says why that is safe).
    fork_node : bool
        Fork the node started here from this process (:mod:`.forked`) where that is safe:
        :meth:`start_node` before ROS is started here, the kernels warmed first.
    """

    def __init__(self, campaign: Campaign, *, output: str | Path = "bags", connect: bool = False,
                 namespace: str = "synchro", sim_node: str = DEFAULT_SIM_NODE,
                 progress: bool = True, stop=None, sim_args: Sequence[str] = (),
                 startup_timeout: float = 60.0, log=print, runs: Sequence[RunSpec] | None = None,
                 prior_rows: Sequence[dict[str, Any]] = (), sim_log_dir: str | Path | None = None,
                 owner_check_wait: float | None = None, fork_node: bool = False):
        self.c = campaign
        self.out_dir = Path(output) / campaign.name
        self.log_root = Path(output) / "logs" / campaign.name  # beside the bags (controller output)
        self.todo = tuple(campaign.runs if runs is None else runs)
        self.connect = connect
        self.namespace = namespace.strip("/")
        self.sim_node = sim_node if sim_node.startswith("/") else f"/{self.namespace}/{sim_node}"
        self.progress = progress
        self.stop = stop if stop is not None else StopFlag()
        self.sim_args = list(sim_args)
        self.startup_timeout = startup_timeout
        self.log = log
        self.period_ns = int(round(1e9 / campaign.publish_rate))
        self.rows: list[dict[str, Any]] = list(prior_rows)
        self._sim = SimProcess(Path(sim_log_dir) if sim_log_dir is not None else self.out_dir, namespace=self.namespace, mode=campaign.mode,
                               publish_rate=campaign.publish_rate,
                               control_rate=campaign.publish_rate / campaign.hold_ticks,
                               sim_args=self.sim_args, log=log, owner_check_wait=owner_check_wait,
                               fork=fork_node)
        self._run: RunState | None = None
        self._t_start: float | None = None  # start_node's time (start-up figures count from it)
        #: the OS error (a full disk) that ended the campaign, and its one line for stderr
        self.write_error: OSError | None = None
        self.error_line = ""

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
        if not rclpy.ok():
            default_to_localhost()
            note_ros_started()
            rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
            self._owns_rclpy = True
        else:
            self._owns_rclpy = False
        # The tick loop spins no executor: a wait set over the recorder's raw
        # subscriptions (RawWait) sleeps until a message comes and takes the messages in
        # the order an executor would, without an executor's machinery around each one
        # (rebuilding a wait set of every entity, a task per callback: with five messages
        # a tick that was most of the runner's CPU). The controller node only publishes
        # commands. The service clients
        # (parameters, reset) live on their own node and executor, used between ticks
        # only; messages that arrive meanwhile wait in the DDS reader queues. No
        # parameter services and no default QoS-event handlers on our nodes.
        self.node = rclpy.create_node("synchro_controller", namespace=self.namespace,
                                      start_parameter_services=False)
        self.rec_node = rclpy.create_node("synchro_recorder", namespace=self.namespace,
                                          start_parameter_services=False)
        self.srv_node = rclpy.create_node("synchro_controller_client", namespace=self.namespace,
                                          start_parameter_services=False)
        self.srv_executor = SingleThreadedExecutor()
        self.srv_executor.add_node(self.srv_node)
        self.recorder = Recorder(self.rec_node, namespace=self.namespace)
        self.tick_wait = RawWait(self.rec_node.context, self.recorder.subscriptions)
        self.sim = SimClient(self.node, namespace=self.namespace, sim_node=self.sim_node,
                             executor=self.tick_wait, service_node=self.srv_node,
                             service_executor=self.srv_executor, stop=self.stop.is_set)
        self.topic = self.sim.topics
        # the controller takes joint_states and internal from the recorder's bytes
        self.recorder.add_listener(self.topic[ct.JOINT_STATES], self.sim.feed_joint_states)
        self.recorder.add_listener(self.topic[ct.INTERNAL], self.sim.feed_internal)
        self.recorder.add_listener(self.topic[ct.PHASE], self._on_phase)
        self.recorder.add_listener(self.topic[ct.DIAGNOSTICS], self._on_diag)
        self.recorder.add_listener(self.topic[ct.SHIFT_FORCE], self._on_command)
        self.recorder.add_listener(self.topic[ct.CLOCK], self._on_clock)
        self._last_clock: bytes | None = None  # the newest /clock message (decoded when asked)

    def _spin_until(self, pred, timeout: float, what: str, *, allow_stop: bool = True,
                    executor=None):
        try:
            return self.sim.spin_until(pred, timeout, what, allow_stop=allow_stop, executor=executor)
        except SimTimeout as exc:
            raise RunFailed(str(exc)) from None

    # ------------------------------------------------------------------ simulation node
    @property
    def sim_dead(self) -> bool:
        """A simulation node we started has exited."""
        return self._sim.dead

    def _get_params(self, names: Sequence[str]) -> dict[str, Any]:
        try:
            return self.sim.get_parameters(names)
        except SimClientError as exc:
            raise RunFailed(str(exc)) from None

    def _set_params(self, values: dict[str, float]) -> None:
        if not values:
            return
        try:
            results = self.sim.set_parameters({k: SPEC_BY_NAME[k].coerce(v) if k in SPEC_BY_NAME else float(v)
                                               for k, v in values.items()})
        except SimClientError as exc:
            raise RunFailed(str(exc)) from None
        if not results:
            return  # stopped while waiting
        bad = [f"{k}: {r.reason}" for k, r in zip(values, results) if not r.successful]
        if bad:
            raise RunFailed("the simulation node refused parameters: " + "; ".join(bad))
        self._node_params.update(values)

    # ------------------------------------------------------------------ tick handling
    def _on_phase(self, raw: bytes, info) -> None:
        run = self._run
        if run is None or not run.started:
            return
        if int(info.get("source_timestamp", 0) or 0) < run.reset_wall_ns:
            return  # a label of the run before the reset

        run.trace.on_phase_label(deserialize_message(raw, String).data)

    def _on_clock(self, raw: bytes, _info) -> None:
        self._last_clock = raw

    def _on_diag(self, raw: bytes, _info) -> None:
        run = self._run
        if run is None or not run.started:
            return

        values = node_status_values(deserialize_message(raw, DiagnosticArray), DIAGNOSTIC_NAME)
        if values is not None:
            run.trace.on_diagnostics(values)

    def _on_command(self, raw: bytes, info) -> None:
        """A command of an outside controller (the run's commands, see the module docstring)."""
        run = self._run
        if run is None or run.profile is not None or (run.done and self.c.mode != "lockstep"):
            return

        # kept with its source time: it may be delivered before tick 0 is, and the reset
        # time is known exactly only from the reset's answer (older ones are stale)
        run.received_commands.append((int(info.get("source_timestamp", 0) or 0),
                                      deserialize_message(raw, Float64).data))

    def _on_tick(self, tick) -> None:
        """One paired tick (:class:`~synchro_controller.sim_client.Tick`): answer it or end the run."""
        run = self._run
        if run is None or run.done:
            return
        t_ns = tick.t_ns
        if not run.started:
            if t_ns != 0 or tick.source_ns < run.reset_wall_ns:
                return  # a state of before the reset (a late tick 0 included)
            run.started = True
            run.t0_wall = time.monotonic()
        elif t_ns == 0 and run.trace.t_last_ns == 0:
            return  # realtime: the node repeats tick 0 until our first command starts the run
        elif t_ns <= run.trace.t_last_ns:
            run.end(EndReason.FAILED, f"simulated time went back from {run.trace.t_last_ns * 1e-9:g} s "
                                      f"to {t_ns * 1e-9:g} s (reset by someone else?)")
            return
        phase, sync = tick.phase, tick.synchronized
        trace = run.trace
        trace.on_tick(t_ns, phase, tick.value("phase_start"), tick.value("shift_force_applied"), sync,
                      tick.joint_states.position)
        k = t_ns // self.period_ns
        reason = None
        if phase in TERMINAL:
            reason = EndReason(phase)
        elif sync and EndReason.SYNCHRONIZED in run.spec.end.stop_on:
            reason = EndReason.SYNCHRONIZED
        elif k >= run.n_max:
            reason = EndReason.TIMEOUT
        if reason is not None:
            run.end(reason)
            return
        if run.profile is None:  # an outside controller answers
            run.last_tick_wall = time.monotonic()
            if len(run.applied) <= PAIRING_TICKS:
                run.applied.append(tick.value("shift_force_applied"))
            return
        if k % self.c.hold_ticks:
            return  # control_rate: only every hold_ticks-th state asks for a command
        obs = conv.observation_from_messages(int(k // self.c.hold_ticks), tick.joint_states, phase,
                                             internal=tick.internal)
        trace.on_command(self.sim.send_force(run.profile(obs)))
        run.last_tick_wall = time.monotonic()

    # ------------------------------------------------------------------ one run
    def _manifest(self, spec: RunSpec, index: int) -> dict[str, Any]:
        return run_manifest(self.c, spec, index, base_params=self._base_params,
                            period_ns=self.period_ns, dt_max=self._dt_max, sim_node=self.sim_node,
                            started_by_controller=not self.connect)

    def _new_run(self, spec: RunSpec, trace: RunTrace, n_max: int) -> RunState:
        return RunState(spec=spec, trace=trace, profile=spec.make_profile(), n_max=n_max)

    def _state_topics(self) -> tuple[str, str]:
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
        bag_dir = self.out_dir / spec.name
        period_s = self.period_ns * 1e-9
        n_max = int(math.ceil(spec.end.timeout * 1e9 / self.period_ns))
        wall_timeout = spec.end.wall_timeout or (
            30.0 + 50.0 * spec.end.timeout if self.c.mode == "lockstep" else 30.0 + 3 * spec.end.timeout)
        trace = RunTrace(self.period_ns)
        status, error = "complete", ""
        run = self._new_run(spec, trace, n_max)
        wall0 = time.monotonic()
        bar = progress_bar(n_max, spec.name, "tick", self.progress, position=1, leave=False)
        ctrl: ControllerProcess | None = None
        try:
            try:
                self.recorder.start_bag(bag_dir, manifest=self._manifest(spec, index), custom_data={
                    "synchro.campaign": self.c.name, "synchro.run": spec.name,
                    "synchro.profile": spec.profile_text, "synchro.mode": self.c.mode})
            except OSError as exc:  # a full disk before the run began
                self.write_error = exc
                raise RunFailed(write_error_text(exc, bag_dir)) from None
            self._check_state_publishers(wait=10.0)
            if spec.controller is not None:
                ctrl = ControllerProcess(spec.controller, log_dir=self.log_root / spec.name,
                                         namespace=self.namespace, cwd=spec.base_dir)
                self._start_controller(ctrl)
            wanted = {**self._base_params, **spec.parameters}
            self._set_params({k: v for k, v in wanted.items() if self._node_params.get(k) != v})

            def reset() -> float:
                self.sim.clear_states()
                run.reset_wall_ns = time.time_ns()  # our clock: used if the node does not say
                self._run = run
                self.sim.on_tick(self._on_tick)
                try:
                    reply = self.sim.reset()
                except SimClientError as exc:
                    raise RunFailed(str(exc)) from None
                if reply is not None:
                    run.trace.resets = reply.count
                    run.reset_wall_ns = reply.wall_time_ns
                return time.monotonic()

            reset_at = reset()
            stall = 10.0 if self.c.mode == "lockstep" else 5.0
            shown = 0
            retries = 0
            paired = False  # the first ticks' applied forces are the controller's answers
            procs_checked = 0.0
            while not run.done and not self.stop.is_set():
                self.tick_wait.spin_once(timeout_sec=0.05)
                now = time.monotonic()
                again = ""
                if (ctrl is not None and self.c.mode == "lockstep" and run.started and trace.ticks == 1
                        and not run.commands_since_reset() and now - reset_at > CONTROLLER_FIRST_ANSWER
                        and self._no_first_answer(run)):
                    # the command's endpoints were in our graph, not yet matched by the node's:
                    # it missed tick 0
                    again = f"no answer to tick 0 from the controller command in {CONTROLLER_FIRST_ANSWER:g} s"
                elif ctrl is not None and self.c.mode == "lockstep" and not paired and self._unpaired(run):
                    # an answer to a state of before the reset (in flight across it) answered a
                    # state of this run: every answer after it is a tick late
                    again = "the node applied a controller answer to a state of before the reset"
                if again:
                    if retries >= CONTROLLER_RESETS:
                        raise RunFailed(f"{again}, {retries + 1} times")
                    # start the run again (the bag holds both; they are told apart by run
                    # number, see docs/interface.md)
                    retries += 1
                    self.log(f"{spec.name}: {again}; reset again ({retries}/{CONTROLLER_RESETS})")
                    run.trace = trace = RunTrace(self.period_ns)
                    run.started = False
                    run.received_commands.clear()
                    run.applied.clear()
                    reset_at = reset()
                    run.last_tick_wall = reset_at
                    continue
                paired = paired or (ctrl is not None and self.c.mode == "lockstep" and self._paired(run))
                if trace.ticks - shown >= 25 or run.done:
                    bar.update(trace.ticks - shown)
                    shown = trace.ticks
                if now - wall0 > wall_timeout:
                    raise RunFailed(f"run did not end within {wall_timeout:g} s of wall time "
                                    f"(tick {trace.ticks})")
                if now - run.last_tick_wall > stall:
                    what = "tick 0 after reset" if not run.started else f"tick {trace.ticks}"
                    who = (" (the controller command did not answer)" if ctrl is not None and run.started
                           else "")
                    raise RunFailed(f"no state from the simulation node for {stall:g} s "
                                    f"(waiting for {what}){who}")
                if self.recorder.write_error is not None:  # a full disk: the run cannot be recorded
                    raise RunFailed(write_error_text(self.recorder.write_error, bag_dir))
                if now - procs_checked < PROCESS_CHECK_PERIOD:
                    continue
                procs_checked = now
                if ctrl is not None and ctrl.exited:
                    raise RunFailed(f"the controller command exited (code {ctrl.returncode}) before "
                                    f"the run ended; its output is in {ctrl.log_dir}")
                if self.sim_dead:
                    raise RunFailed("the simulation node exited "
                                    f"(code {self._sim.returncode}); see {self._sim.log_dir / 'simulation_node.log'}")
            if run.error:
                raise RunFailed(run.error)
            if self.stop.is_set() and not run.done:
                status = "interrupted"
            # every command we sent must be back from DDS and in the bag, and every message
            # of the last tick (other topics may be delivered after its joint_states)
            rec = self.recorder
            cmd, js_t = self.topic[ct.SHIFT_FORCE], self.topic[ct.JOINT_STATES]
            lockstep = self.c.mode == "lockstep"

            def settled() -> bool:
                # lockstep: the loop has stopped, so every tick must be complete; realtime:
                # the node goes on publishing, there is no last tick to wait for
                if ctrl is not None:
                    # the outside controller's commands: in lockstep, its answers to every
                    # tick but the last (one to the last tick is recorded, not counted)
                    got = run.commands_since_reset()
                    trace.commands = got[:max(0, trace.ticks - 1)] if lockstep else got
                    if lockstep and len(got) < trace.ticks - 1:
                        return False
                if rec.recorded(cmd) < len(trace.commands):
                    return False
                if not lockstep:
                    return True
                # /clock is keep-last 1: a recorder behind the node may lose one of its
                # samples (DDS replaces it before it was acknowledged), never the last one
                last_clock = self._last_clock
                return (rec.recorded(self.topic[ct.INTERNAL]) == rec.recorded(js_t)
                        and last_clock is not None and decode_clock(last_clock) == trace.t_last_ns)
            try:  # returns once they are in: the deadline is for a loaded machine (an
                # interrupted run's last tick may never be complete: no long wait then)
                self._spin_until(settled, SETTLE_TIMEOUT if status == "complete" else 5.0,
                                 "the recorder to receive every command and every message of "
                                 "the last tick", allow_stop=False)
            except RunFailed as exc:
                error = str(exc)
            if status != "interrupted":
                self._check_state_publishers()
        except RunFailed as exc:
            status, error = "failed", str(exc)
        finally:
            if ctrl is not None:
                ctrl.stop()  # before the bag closes: nothing it sends is lost
                try:  # let its publisher leave the graph, so the next command's match is its own
                    self._spin_until(lambda: self.recorder.publisher_count(self.topic[ct.SHIFT_FORCE]) <= 1,
                                     5.0, "the stopped controller command's publisher to go",
                                     allow_stop=False, executor=self.srv_executor)
                except RunFailed:
                    pass
            self._run = None
            self.sim.on_tick(None)
            bar.close()
        wall = time.monotonic() - (run.t0_wall or wall0)
        if self.c.mode == "lockstep" and status == "complete":
            # exact spans of the phases shorter than a tick (see summary.RunTrace.resimulate)
            trace.resimulate({**self._base_params, **spec.parameters}, self._dt_max)
        interrupted = status != "complete"
        end_reason = str(run.end_reason) if run.end_reason is not None else ""
        reason = self.stop.reason if status == "interrupted" else (error or end_reason)
        row = trace.summary(
            run=spec.name, entry=spec.entry, repetition=spec.repetition,
            profile=spec.profile_text, status=status, end_reason=end_reason or status,
            error=error, wall_time=wall,
            sim_per_wall=(trace.t_last_ns * 1e-9 / wall) if wall > 0 else None,
            mode=self.c.mode, parameters=spec.parameters, sweep=spec.sweep_values,
            bag=str(bag_dir), period=period_s,
            controller=spec.controller.text if spec.controller is not None else "",
            controller_stop=ctrl.stopped_by if ctrl is not None else "",
            controller_exit=ctrl.returncode if ctrl is not None else None)
        return self._close_bag(row, interrupted=interrupted, reason=reason)

    def _no_first_answer(self, run: RunState) -> bool:
        """Still only tick 0 and no answer to it once every message already delivered to us is
        taken. The tick loop takes one message at a time: a runner kept off the CPU finds
        the run's later states and commands waiting, and must not take it for a controller
        that missed tick 0 (a reset then would land in the middle of a run that is going on)."""
        while self.tick_wait.spin_once(timeout_sec=0.0):
            if run.done or run.trace.ticks > 1 or run.commands_since_reset():
                return False
        return run.trace.ticks == 1 and not run.commands_since_reset()

    def _pairing(self, run: RunState) -> bool | None:
        """Lockstep, outside controller: whether the force the node applied over each of the
        first :data:`PAIRING_TICKS` ticks (those the run has) is the controller's answer to the
        state before, as the node clamps it; None until they are in."""
        cmds = run.commands_since_reset()
        hold = self.c.hold_ticks
        n = min(PAIRING_TICKS, len(run.applied) - 1, len(cmds) * hold)
        if n < min(PAIRING_TICKS, max(0, run.n_max - 1)) and not run.done:
            return None
        for j in range(1, n + 1):
            c = cmds[(j - 1) // hold]
            if math.isfinite(c) and c >= 0.0 and run.applied[j] != min(c, self._force_max):
                return False
        return True

    def _paired(self, run: RunState) -> bool:
        return self._pairing(run) is True

    def _unpaired(self, run: RunState) -> bool:
        return self._pairing(run) is False

    def _start_controller(self, ctrl: ControllerProcess) -> None:
        """Start the run's controller command; return once its shift_force publisher is matched."""
        cmd, js = self.topic[ct.SHIFT_FORCE], self.topic[ct.JOINT_STATES]
        # endpoints already in the graph (ours, or a stopped command's not yet forgotten)
        pubs0 = {bytes(i.endpoint_gid) for i in self.node.get_publishers_info_by_topic(cmd)}
        state_topics = (js, self.topic[ct.INTERNAL])
        subs0 = {bytes(i.endpoint_gid) for t in state_topics for i in self.node.get_subscriptions_info_by_topic(t)}
        try:
            ctrl.start()
        except OSError as exc:
            raise RunFailed(str(exc)) from None

        def ready() -> bool:
            if ctrl.exited:
                raise RunFailed(f"the controller command exited (code {ctrl.returncode}) before its "
                                f"{cmd} publisher matched; its output is in {ctrl.log_dir}")
            pubs = self.node.get_publishers_info_by_topic(cmd)
            new_pub = any(bytes(i.endpoint_gid) not in pubs0 for i in pubs)
            new_sub = all(any(bytes(i.endpoint_gid) not in subs0 for i in self.node.get_subscriptions_info_by_topic(t))
                          for t in state_topics)
            # matched with the recorder: every publisher in the graph (a stopped command's
            # publisher may still be matched for a while, so a count alone would not do)
            return new_pub and new_sub and self.recorder.publisher_count(cmd) >= max(2, len(pubs))

        try:
            self._spin_until(ready, ctrl.spec.ready_timeout,
                             f"the controller command's {cmd} publisher (and {js} subscription)",
                             executor=self.srv_executor)
        except RunFailed:
            ctrl.stop()
            raise

    def _close_bag(self, row: dict[str, Any], *, interrupted: bool, reason: str) -> dict[str, Any]:
        """Close the run's bag; the recorder's counts go into ``row``, its errors fail it."""
        status_rec = {k: row[k] for k in ("status", "end_reason", "t_sync", "t_engaged", "feasible",
                                          "clash", "peak_force", "ticks", "commands")}
        rec = self.recorder
        if rec.recording:
            try:
                summary = rec.stop_bag(interrupted=interrupted, reason=reason, status=status_rec)
                row["bag_messages"] = summary.message_count
            except Exception as exc:  # noqa: BLE001 - the bag could not be finished
                if not isinstance(exc, OSError) or rec.write_error is None:
                    rec.note_error(f"close: {type(exc).__name__}: {exc}")
                row["bag_messages"] = None
        else:  # it could not be opened
            row["bag_messages"] = None
        if rec.write_error is not None and self.write_error is None:
            self.write_error = rec.write_error
        if self.write_error is not None:
            row["status"] = "failed"
            row["bag_status"] = "failed: complete chunks kept, synchro-bag recover once there is room"
            what = write_error_text(self.write_error, row.get("bag", ""))
            if what not in (row.get("error") or ""):
                row["error"] = f"{row['error']}; {what}" if row.get("error") else what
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
    def open(self) -> bool:
        """Set up ROS, start (or find) the simulation node, read its parameters.

        False when stopped by a signal meanwhile. Raises RunFailed or CampaignError.
        """

        t0 = self._t_start if self._t_start is not None else time.monotonic()
        if not self.connect and self._sim.proc is None:
            self._sim.start()  # first: it boots while we set up
        self._setup_ros()
        steps = [("set up", time.monotonic())]  # where a start-up's time goes, in the log
        if self.c.mode == "lockstep":
            warm_up_replay(self.period_ns)  # at once after start_node (loaded already)
            steps.append(("replay kernels loaded", time.monotonic()))
        process_versions()  # every bag's provenance, looked up while the node boots
        steps.append(("versions", time.monotonic()))
        try:
            self.sim.wait_for_node(self.startup_timeout)
        except SimTimeout as exc:
            raise RunFailed(str(exc)) from None
        if self.stop.is_set():
            return False
        steps.append(("node discovered", time.monotonic()))
        names = [s.name for s in PARAM_SPECS]
        got = self._get_params(["mode", "publish_rate", "dt_max", "shift_force_max"] + names)
        steps.append(("node answered", time.monotonic()))
        if got.get("mode") != self.c.mode:
            raise CampaignError(f"the simulation node {self.sim_node} runs in mode "
                                f"{got.get('mode')!r}, the campaign needs {self.c.mode!r}")
        if abs(float(got.get("publish_rate", 0)) - self.c.publish_rate) > 1e-9:
            raise CampaignError(f"the simulation node publishes at {got.get('publish_rate')} Hz, "
                                f"the campaign needs {self.c.publish_rate:g} Hz")
        self._base_params = {n: SPEC_BY_NAME[n].coerce(got[n]) for n in names}
        self._dt_max = float(got["dt_max"])  # replay needs the node's substep
        self._force_max = float(got["shift_force_max"])  # the node clamps commands to it
        self._node_params = dict(self._base_params)
        if not self.connect and self.c.mode == "lockstep":
            self._take_arming_tick()
        steps.append(("first state", time.monotonic()))
        self.log(f"simulation node {self.sim_node} ready after {steps[-1][1] - t0:.2f} s ("
                 + ", ".join(f"{what} {t - t0:.2f}" for what, t in steps) + ")")
        return True

    def start_node(self) -> None:
        """Start the simulation node now, before :meth:`open` (which otherwise does): a node
        forked from this process (``fork_node``) must start before ROS does here. The
        kernels it and the replay use are loaded first, so it starts with them."""
        self._t_start = time.monotonic()
        if self.connect or self._sim.proc is not None:
            return
        if self._sim.fork and can_fork():
            warm_node_kernels(self.period_ns)
            if self.c.mode == "lockstep":
                warm_up_replay(self.period_ns)
        self._sim.start()

    @staticmethod
    def node_settings(campaign: Campaign) -> tuple:
        """What a started node is started with for ``campaign`` (and cannot change later)."""
        return campaign.mode, campaign.publish_rate, campaign.hold_ticks

    def retarget(self, campaign: Campaign, output: str | Path) -> bool:
        """Serve the runs of ``campaign`` into ``output`` from now on, on the same node (a warm
        lane between campaigns); False, and nothing changed, if its node would be started
        otherwise (mode, rates). The node's parameters are those read at :meth:`open`, each
        run setting its own as in a serial campaign, so the runs equal a fresh runner's."""
        if self.node_settings(campaign) != self.node_settings(self.c):
            return False
        self.c = campaign
        self.out_dir = Path(output) / campaign.name
        self.log_root = Path(output) / "logs" / campaign.name
        self.todo, self.rows = tuple(campaign.runs), []
        self.write_error, self.error_line = None, ""  # another output, maybe another disk
        return True

    def run_spec(self, spec: RunSpec) -> dict[str, Any]:
        """Carry out one run of the campaign (after :meth:`open`) and return its summary row."""
        return self._run_one(spec, self.c.runs.index(spec) + 1)

    def run(self) -> int:
        """The campaign's runs one after another (see the module docstring); the exit code."""
        rc = 0
        try:
            self.log(f"campaign {self.c.name}: {len(self.todo)} run(s), mode {self.c.mode}, "
                     f"{self.c.publish_rate:g} Hz -> {self.out_dir}")
            if not self.open():
                return 128 + (self.stop.signum or signal.SIGINT)
            progress = CampaignProgress(len(self.c.runs), self.c.name, self.progress, self.log,
                                        done=self.rows)
            for spec in self.todo:
                if self.stop.is_set():
                    break
                progress.started(spec.name)
                row = self.run_spec(spec)
                self.rows = in_campaign_order(self.c, [*self.rows, row])
                try:
                    write_campaign_results(self.out_dir, self._campaign_info(), self.rows)
                except OSError as exc:
                    self.write_error = self.write_error or exc
                progress.finished(row)
                if self.write_error is not None:
                    # a full disk: every later run would fail the same way
                    rc = EXIT_WRITE_ERROR
                    self.error_line = (f"{write_error_text(self.write_error, self.out_dir)}; campaign "
                                       f"stopped after run {spec.name!r} ({len(self.rows)} of "
                                       f"{len(self.c.runs)} runs done)")
                    break
                if row["status"] == "failed":
                    rc = 1
                    if self.sim_dead:
                        break
            progress.close()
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
        st = self.recorder.stats
        js = st[self.topic[ct.JOINT_STATES]]
        rest = [st[self.topic[ct.INTERNAL]], st[self.topic[ct.CLOCK]]]
        run_topic = st[self.topic[ct.RUN]]  # the latched number of the node's first run, too
        try:
            self._spin_until(lambda: js.received > 0 and all(r.received >= js.received for r in rest)
                             and run_topic.received > 0,
                             10.0, "the first state of the simulation node")
        except RunFailed as exc:
            self.log(f"note: {exc}; if it comes later, it is recorded in the first bag "
                     f"but not taken as that run's tick 0")

    def _campaign_info(self) -> dict[str, Any]:
        return campaign_info(self.c, len(self.rows))

    def shutdown(self, *, end_ros: bool | None = None) -> None:
        """Close the recorder, stop a node started here, destroy our nodes; ``end_ros``: shut
        rclpy down too (default: if :meth:`open` started it)."""
        rec = getattr(self, "recorder", None)
        if rec is not None:
            rec.close()
        # the node ends its ROS side while we end ours (each takes a few tenths of a second);
        # stop() below waits for it
        self._sim.ask_to_stop()
        node = getattr(self, "node", None)
        if node is not None:
            self.srv_executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
            self.rec_node.destroy_node()
            self.srv_node.destroy_node()
            self.node = None
            if self._owns_rclpy if end_ros is None else end_ros:
                rclpy.try_shutdown()
        self._sim.stop()
