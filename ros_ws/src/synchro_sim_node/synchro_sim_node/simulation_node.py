"""The synchronizer simulation as a ROS 2 node: a thin adapter around synchro_sim.Stepper.

Topics (names relative, under the ``synchro`` namespace; see synchro_msgs_py):

* in ``shift_force`` (std_msgs/Float64, N)
* out ``joint_states`` (sensor_msgs/JointState), ``internal``
  (std_msgs/Float64MultiArray), ``internal_named`` (sensor_msgs/JointState: the
  internal quantities by name, stamped), ``phase`` (std_msgs/String, latched, on every
  change), ``run`` (std_msgs/UInt32, latched, when a run begins),
  ``/diagnostics`` (1 Hz), ``/clock`` (scaled and lockstep modes)
* service ``reset`` (std_srvs/Trigger): back to the initial conditions with
  the model parameters as they are now (model parameter changes take effect
  here, not before); the held command is dropped, so the force is the safe
  0 N until a new command arrives. The response message ends with
  ``(reset #N, wall_time_ns T)``: the reset count (the ``resets`` key of
  ``/diagnostics``) and the wall clock (``time.time_ns``) taken before any
  message of the reset went out, so a client can tell this run's messages
  (DDS source timestamp >= T) from older ones.

Runs: a run begins at node start and at every successful reset; its number is the
reset count. ``run`` carries it (published before any state of the run) and so does
``header.frame_id`` of every ``joint_states`` message (``run_NNNNNN``, see
synchro_msgs_py.runs). Simulation time restarts at 0 with every run, and within a
run stamps never go back. In realtime and scaled (``wait_for_command``, default) the
run's time starts at the first valid command received after the run began (a command
whose DDS source timestamp is older than the reset is stale and ignored): until then
the initial state goes out stamped 0 at ``publish_rate`` and diagnostics say
"waiting for the first command"; the first command is applied from the next tick.

One owner per topic: at start the node looks ``owner_check_wait`` s for another node
publishing ``joint_states`` in its namespace and exits 2 naming it if there is one.
More than one publisher on ``shift_force`` (or on ``joint_states`` later) makes
diagnostics WARN with the count; the node cannot keep to one of several command
publishers (rclpy's message info carries no publisher id on these wheels), so it
applies them all and says so.

States are published pre-serialized (synchro_msgs_py.wire): the bytes are the
middleware's own CDR for the same message.

Within one tick the node publishes, in this order: the phase (when it
changed), ``internal``, ``internal_named``, ``/clock``, then ``joint_states``. ``joint_states`` is
the last message of a tick, so a controller that answers on it has the rest.
The field ``shift_force_applied`` of ``internal`` is the shift force the model
applied over the tick interval that ends at the stamp (after refusal,
clamping and the watchdog); ``internal_named`` carries the same values by name,
stamped, plus ``shift_force_command``, the newest command taken, as sent.

Modes (parameter ``mode``):

``realtime``
    A dedicated thread sleeps to absolute deadlines ``t0 + k / publish_rate``
    on the monotonic clock (not rclpy timers). Each tick it advances the
    physics to the tick's time ``k * period`` with the newest valid command
    and publishes. If it wakes late by more than a period, the skipped
    deadlines are counted as missed and the physics advances straight to the
    newest due tick: simulated time never falls behind, no tick's time span is
    dropped. The loop thread sleeps in ``time.sleep`` with a 1 us timer slack
    (pacing.set_timer_slack) and takes no lock in a tick; the middleware's event
    thread is moved a few nice levels down (event_threads), so its wake-up on each
    publish does not preempt the loop thread. The commands come in
    on a second thread (intake) that sleeps in a wait set on the ``shift_force``
    subscription (command_wait) and takes a command when it arrives; a command that
    comes less than a quarter period after the last take (a flood) waits until
    shortly before the next deadline (a flood is taken once a period, just before
    the tick), and a tick never asks the middleware for a command. ``internal``,
    ``internal_named`` (and ``/clock`` when scaled), volatile, go out only while a
    subscriber of theirs is matched (the publishers' matched events, on the executor
    thread), ``joint_states`` always. Once the shift is over its state no longer
    changes: while the force and the command stay the same, a tick restamps the
    messages of the tick that found it finished, in place, and publishes them, with
    no physics call.
``scaled``
    The same with ``real_time_factor`` simulated seconds per wall second
    (``publish_rate`` stays the wall-clock message rate), publishing ``/clock``.
``lockstep``
    Deterministic co-simulation. The node publishes the state of tick k
    (stamp ``t_k = k * period_ns``, ``period_ns = round(1e9 / publish_rate)``)
    and ``/clock`` ``t_k``; the first ``shift_force`` received after that is
    the command ``F_k`` of tick k; then ``Stepper.step_to(t_{k+1}, F_k)`` and
    tick k+1 is published. This is ``synchro_sim.simulate`` with the
    controller as the profile, so the states equal its offline result bit for
    bit. A dedicated thread waits on the ``shift_force`` subscription itself: a
    command is stepped and its state published at once, with no executor or
    timer in between. ``internal``, ``internal_named`` and ``/clock`` are
    volatile: they go out only while a subscriber of theirs is matched (asked
    once per command, before its ticks are computed; a command none of them
    reads fills and publishes ``joint_states`` alone). With ``control_rate`` below ``publish_rate`` (N = publish_rate /
    control_rate ticks per command) the node waits for a command only after
    ticks k = 0, N, 2N, ...: the command holds over the N ticks that follow,
    all stepped first, then published back to back (each tick's messages in the
    order above), which is ``simulate`` with
    ``synchro_sim.profiles.ZeroOrderHold(profile, N)``. A silent controller
    stalls the simulation (it is never skipped) and diagnostics say so. With
    ``wait_for_peers`` (default), tick 0 goes out only once a ``joint_states``
    subscriber and a ``shift_force`` publisher are matched. Commands received
    before tick 0 is out are ignored (counted). Each published state is
    answered by one command only: commands received while a tick is being
    computed (a second publisher, a flood, a stale answer) are taken off the
    queue just before the next state goes out and counted as
    ``commands_extra_in_lockstep``; they never advance a tick. A command that
    arrives after a state went out answers it, whoever sent it (the node cannot
    tell publishers apart): a burst from a second publisher advances at most one
    tick per state it finds out. Nothing of the start-up lands in a run: the node
    steps one whole shift at start (synchro_sim_node.warm), the lockstep thread
    freezes the start-up's objects out of the garbage collector's reach and, when a
    command covers several ticks, moves the middleware's event threads down
    (event_threads).

Bad input policy (all counted in ``/diagnostics``):

* NaN or +/-inf: refused; the last valid command stays in force (in lockstep
  the tick is still answered, with the last valid force; 0 N after a reset).
* negative: clamped to 0 N.
* above ``shift_force_max`` (default 5000 N): clamped to ``shift_force_max``.
* a flood (e.g. 50 kHz): realtime and scaled take the waiting commands once a
  period (the intake thread, not the executor: a command less than a quarter
  period after the last take waits until shortly before the next tick) and use
  the newest, so the loop keeps its rate;
  the command queue is keep-last 10, so DDS drops the
  oldest of a burst, and those are counted as ``commands_lost`` from the
  publisher's sequence numbers (see sequence_gaps for the limits).
* a publisher of another type on ``shift_force``: DDS does not match it, so
  nothing is received; the node counts such publishers from the ROS graph
  (``foreign_type_publishers``) and goes WARN.
* watchdog (realtime, scaled): no valid command for ``command_timeout`` s (or
  none yet) -> the force is the safe value 0 N and diagnostics go WARN, until
  valid commands return. ``command_timeout = 0`` disables it.

Discovery: the node sets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` when the
variable is unset; set it to ``SUBNET`` (with ``ROS_DOMAIN_ID``) to reach other
machines.

Exit: SIGINT or SIGTERM -> clean exit with code 0 (within 1 s). Parameters
``max_wall_time`` and ``exit_after_engaged`` end a run on their own (code 0).
Invalid parameters at start (including a name the node does not declare) ->
message on stderr and exit code 2. With the environment variable
``SYNCHRO_PARENT_PID`` set (the campaign runner sets it to its own pid), the
node exits (code 0) as soon as its parent process is no longer that pid.
"""
from __future__ import annotations

import contextlib
import gc
import numbers
import os
import signal
import struct
import sys
import threading
import time
from typing import Optional

import rclpy
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, String, UInt32
from std_srvs.srv import Trigger

from synchro_msgs_py import conversions as conv
from synchro_msgs_py import qos as cqos
from synchro_msgs_py import topics as ct
from synchro_msgs_py.discovery import default_to_localhost
from synchro_msgs_py.side_channels import DIAGNOSTIC_NAME, PARENT_PID_ENV, reset_reply_text
from synchro_msgs_py.runs import run_frame_id

from .command_buffer import CommandBuffer
from .command_wait import CommandWait
from .diagnostics import LoopStats, load_compiled as load_stats_compiled
from .event_threads import lower_event_threads
from .pacing import DeadlinePacer, name_native_thread, set_timer_slack
from .params_ros import check_params_files, declare_all, hold_ticks, model_params_from, validate_changes
from .sequence_gaps import SequenceGaps
from .tick_wire import TickBytes, TickWire
from .warm import warm_shift
from synchro_sim import Stepper, tick_period_ns
from rclpy.experimental import EventsExecutor

__all__ = ["SimulationNode", "TopicOwnedError", "main", "DIAGNOSTIC_NAME", "PARENT_PID_ENV"]

NODE_NAME = "simulation_node"
#: The physics' CPU time goes into the statistics for one step in this many.
PHYSICS_SAMPLE = 8
#: Longest a realtime reset call waits for the loop thread, s.
RESET_TIMEOUT = 2.0
#: Paced modes: in a flood the intake thread takes the commands this long before the next deadline.
INTAKE_LEAD_NS = 250_000

#: What rmw reports as the node of an endpoint whose node is not known yet.
_UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"

_OK, _WARN, _ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


_F64 = struct.Struct("<d").pack


def _same_double(a: float, b: float) -> bool:
    """True when ``a`` and ``b`` are the same double bit for bit (unlike ``==``: -0.0 and 0.0
    differ, a NaN equals itself)."""
    return _F64(a) == _F64(b)


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, (bool, str)):
        return str(v)
    if isinstance(v, numbers.Integral):
        return str(int(v))
    if isinstance(v, numbers.Real):  # also numpy scalars: repr of the exact double
        return repr(float(v))
    return str(v)


class TopicOwnedError(RuntimeError):
    """Another node already publishes the states this node would publish."""


class _ResetRequest:
    """One realtime reset call, handed from the service callback to the loop thread."""

    __slots__ = ("done", "success", "message")

    def __init__(self) -> None:
        self.done = threading.Event()
        self.success = False
        self.message = ""

    def finish(self, success: bool, message: str) -> None:
        self.success, self.message = success, message
        self.done.set()


class SimulationNode(Node):
    """See the module docstring. ``node_kwargs`` go to :class:`rclpy.node.Node`.

    ``exit_event``: set when the process is asked to exit (a signal); a reset call
    that waits for the loop thread gives up at once when it is set.
    """

    def __init__(self, *, exit_event: Optional[threading.Event] = None, **node_kwargs) -> None:
        node_kwargs.setdefault("namespace", ct.NAMESPACE)
        super().__init__(NODE_NAME, **node_kwargs)
        declare_all(self)  # ValueError on invalid overrides

        gp = lambda name: self.get_parameter(name).value  # noqa: E731
        self.mode: str = gp("mode")
        self.publish_rate: float = gp("publish_rate")
        self.rtf: float = gp("real_time_factor") if self.mode == "scaled" else 1.0
        self.period_ns: int = tick_period_ns(self.publish_rate)
        self.sim_period_ns: int = (self.period_ns if self.mode != "scaled"
                                   else int(round(self.period_ns * self.rtf)))
        self.max_wall_time: float = gp("max_wall_time")
        self.exit_after_engaged: bool = gp("exit_after_engaged")
        self._spin_ns = int(round(gp("spin_margin") * 1e9))
        self.hold = hold_ticks(self.publish_rate, gp("control_rate"))  # ticks per command
        self.control_rate: float = self.publish_rate / self.hold
        self.wait_for_command: bool = bool(gp("wait_for_command")) and self.mode != "lockstep"
        if gp("owner_check_wait") > 0:
            self._refuse_if_owned(gp("owner_check_wait"))

        self._params = model_params_from(self)
        self._stepper = Stepper(self._params, dt_max=gp("dt_max"))
        # Load the compiled kernels and the messages' fill now, not in the first tick (a first
        # call costs ~0.3 s), and enter every sub-phase once (a first entry costs up to 7 ms).
        warm_shift(self._params, gp("dt_max"), self.sim_period_ns)
        load_stats_compiled()
        self.buffer = CommandBuffer(gp("shift_force_max"), int(round(gp("command_timeout") * 1e9)))
        self.stats = LoopStats(self.period_ns)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        # Publishers/subscription (contract names and QoS). Paced modes: whether internal,
        # internal_named and /clock have a reader matched, kept by the middleware's matched
        # events on the executor thread (one tuple, replaced whole: the loop reads it each tick).
        self._readers = (False, False, False)
        self._pub_js = self.create_publisher(JointState, ct.JOINT_STATES, cqos.qos_profile(ct.JOINT_STATES))
        self._pub_int = self.create_publisher(Float64MultiArray, ct.INTERNAL, cqos.qos_profile(ct.INTERNAL),
                                              event_callbacks=self._reader_events(0))
        self._pub_named = self.create_publisher(JointState, ct.INTERNAL_NAMED, cqos.qos_profile(ct.INTERNAL_NAMED),
                                                event_callbacks=self._reader_events(1))
        self._pub_phase = self.create_publisher(String, ct.PHASE, cqos.PHASE_QOS)
        self._pub_diag = self.create_publisher(DiagnosticArray, ct.DIAGNOSTICS,
                                               cqos.qos_profile(ct.DIAGNOSTICS))
        self._pub_run = self.create_publisher(UInt32, ct.RUN, cqos.qos_profile(ct.RUN))
        self._pub_clock = None
        if self.mode != "realtime":
            self._pub_clock = self.create_publisher(Clock, ct.CLOCK, cqos.qos_profile(ct.CLOCK),
                                                    event_callbacks=self._reader_events(2))
        self._pub_handles = (self._pub_int.handle, self._pub_named.handle, self._pub_js.handle,
                             None if self._pub_clock is None else self._pub_clock.handle)
        # The intake thread (paced modes) or the lockstep thread takes the commands itself, waiting
        # on the subscription (command_wait), with their message info (sequence numbers: lost
        # commands; source timestamps: stale ones). The executor must not take them, and
        # rclpy's EventsExecutor cannot hand message info to a callback on these wheels: keep
        # this subscription off the executors (they find a node's subscriptions in this list),
        # so its callback never runs.
        self._sub_cmd = self.create_subscription(Float64, ct.SHIFT_FORCE, lambda _msg: None,
                                                 cqos.qos_profile(ct.SHIFT_FORCE))
        self._subscriptions.remove(self._sub_cmd)
        self._cmd_wait = CommandWait(self, self._sub_cmd)
        self._srv_reset = self.create_service(Trigger, ct.RESET, self._on_reset)
        self._cmd_topic = self.resolve_topic_name(ct.SHIFT_FORCE)
        self._cmd_type = ct.topic_spec(ct.SHIFT_FORCE).type
        self._js_topic = self.resolve_topic_name(ct.JOINT_STATES)

        # Pre-serialized state messages (stamp and values patched in each tick).
        self._wire = TickWire(run_frame_id(0), clock=self._pub_clock is not None)

        # State shared between the threads. Lockstep: the lockstep thread holds the lock while
        # it steps and publishes, the reset service while it resets. Paced modes: the loop
        # thread holds it while it resets, the intake thread while it takes commands; a tick
        # does not take it (the loop thread is the only one that steps, resets and publishes
        # states). The diagnostics timer takes it to copy a consistent set of values (as of
        # one tick: never half a reset, never half a batch of commands).
        self._lock = threading.RLock()
        self._k = 0
        self._sim_ns = 0
        self._phase = self._stepper.phase
        self._t_sync = None
        self._t_engaged = None
        self._fault: Optional[str] = None
        self._applied = 0.0
        self._physics_ns: Optional[int] = None  # thread CPU time of the last step_to, when sampled
        self._steps = 0
        self._foreign_publishers = 0
        self._ignored = 0
        self._gaps = SequenceGaps(cqos.qos_profile(ct.SHIFT_FORCE).depth,
                                  lambda: self._sub_cmd.get_publisher_count() == 1)
        self._command_publishers = 0
        self._state_publishers = 0
        self._run_wall_ns = 0  # commands published before this (DDS source time) are stale
        self._waiting = self.wait_for_command  # paced: the run's time has not started
        self._resets = 0
        self._reset_failures = 0
        self._last_reset_error = ""
        self._last_publish_wall = time.monotonic_ns()
        self.finished = threading.Event()  # set when the node wants to exit (max_wall_time, engaged)
        self._stop = threading.Event()
        self._exit = exit_event if exit_event is not None else threading.Event()
        # Realtime reset hand-over: the service callback puts a request here, the loop
        # thread takes it (both under _reset_lock, so a request is either taken or
        # withdrawn, never both).
        self._reset_lock = threading.Lock()
        self._reset_request: Optional[_ResetRequest] = None
        self.reset_timeout = RESET_TIMEOUT

        self._armed = False  # lockstep: tick 0 is out, commands drive ticks
        self._diag_timer = self.create_timer(1.0 / gp("diagnostics_rate"), self._publish_diagnostics)
        self._thread: Optional[threading.Thread] = None
        self._intake: Optional[threading.Thread] = None  # paced modes: takes the commands
        self._peer_timer = None
        if self.mode == "lockstep":
            if gp("wait_for_peers"):
                self._peer_timer = self.create_timer(0.01, self._check_peers)
            else:
                self._arm_lockstep()
            self._thread = threading.Thread(target=self._run_lockstep, name="synchro-lockstep", daemon=True)
        else:
            self._pacer = DeadlinePacer(self.period_ns, spin_ns=self._spin_ns)
            self._thread = threading.Thread(target=self._run_paced, name="synchro-loop", daemon=True)
            self._intake = threading.Thread(target=self._run_intake, name="synchro-intake", daemon=True)
        self._thread.start()
        if self._intake is not None:
            self._intake.start()
        if self.max_wall_time > 0:
            self.create_timer(self.max_wall_time, self.finished.set)
        self.get_logger().info(
            f"mode {self.mode}, {self.publish_rate:g} Hz"
            + (f", control rate {self.control_rate:g} Hz" if self.hold > 1 else "")
            + (f", real-time factor {self.rtf:g}" if self.mode == "scaled" else "")
            + f", layout {self._params.layout}")

    def _refuse_if_owned(self, wait_s: float) -> None:
        """``TopicOwnedError`` if another node publishes joint_states here (looked for
        ``wait_s`` s: discovery of a running node takes a moment)."""
        topic = self.resolve_topic_name(ct.JOINT_STATES)
        deadline = time.monotonic() + wait_s
        while True:
            infos = self.get_publishers_info_by_topic(topic)
            if infos:
                # endpoints are discovered before the node names that own them: wait for the name
                named = time.monotonic() + 2.0
                while infos[0].node_name == _UNKNOWN_NODE and time.monotonic() < named:
                    time.sleep(0.02)
                    infos = self.get_publishers_info_by_topic(topic) or infos
                i = infos[0]
                who = f"{i.node_namespace.rstrip('/')}/{i.node_name}"
                raise TopicOwnedError(
                    f"namespace {self.get_namespace()}: node {who} already publishes {topic}; "
                    f"refusing to start a second simulation node there (use --ros-args -r __ns:=/other)")
            if time.monotonic() >= deadline:
                return
            time.sleep(0.02)

    # ------------------------------------------------------------------ parameters
    def _on_set_parameters(self, params):
        result = validate_changes(self, params)
        if result.successful:
            for p in params:
                if p.name == "shift_force_max":
                    self.buffer.set_limits(max_force=float(p.value))
                elif p.name == "command_timeout":
                    self.buffer.set_limits(timeout_ns=int(round(float(p.value) * 1e9)))
                elif p.name == "exit_after_engaged":
                    self.exit_after_engaged = bool(p.value)
                    # paced modes: a finished shift's ticks no longer look at it (_run_paced)
                    if self.exit_after_engaged and self.mode != "lockstep" and self._stepper.done:
                        self.finished.set()
        return result

    def _reader_events(self, i: int) -> PublisherEventCallbacks:
        """The matched events of the volatile topic ``i`` of :attr:`_readers`."""
        def matched(status) -> None:
            readers = list(self._readers)
            readers[i] = status.current_count > 0
            self._readers = tuple(readers)
        return PublisherEventCallbacks(matched=matched)

    # ------------------------------------------------------------------ publishing
    def _publish_tick(self, events) -> None:
        """Publish phase changes, internal, internal_named, /clock and joint_states of the current state."""
        self._send_tick(events, self._capture_tick())

    def _capture_tick(self, command: Optional[float] = None, joint_states_only: bool = False) -> TickBytes:
        """The current state's messages as bytes (and what the node keeps of it); ``command``: the
        newest command taken, as sent (default: the buffer's, read now); ``joint_states_only``: that
        message alone (see TickWire.fill)."""
        st = self._stepper
        tick = self._wire.fill(st, self._sim_ns, self.buffer.last_received if command is None else command,
                               joint_states_only)
        self._phase = tick.phase
        if self._t_sync is None and tick.t_sync is not None:
            self._t_sync = tick.t_sync
        if self._t_engaged is None and st.t_engaged is not None:
            self._t_engaged = st.t_engaged
        self._applied = tick.shift_force
        return tick

    def _send_tick(self, events, tick: TickBytes) -> None:
        """Publish one captured tick: its phase changes, then its messages in the contract's order."""
        for ev in events:
            self._pub_phase.publish(conv.phase_msg(ev.after))
        # What Publisher.publish does with bytes, without its Python-level dispatch (about
        # 3 us a message right after a sleep): hold the handles (none can be destroyed
        # mid-call), then rcl's serialized publish.
        h_int, h_named, h_js, h_clock = self._pub_handles
        with h_int, h_named, h_js:
            h_int.publish_raw(tick.internal)
            h_named.publish_raw(tick.internal_named)
            if h_clock is not None:
                with h_clock:
                    h_clock.publish_raw(tick.clock)
            h_js.publish_raw(tick.joint_states)
        self._last_publish_wall = time.monotonic_ns()
        if self.exit_after_engaged and self._stepper.done:
            self.finished.set()

    def _volatile_readers(self) -> tuple:
        """Lockstep: ``publish_raw`` of ``internal``, ``internal_named`` and ``/clock`` each, or
        None for a topic with no subscriber matched now (asked once per batch)."""
        h_int, h_named, _h_js, h_clock = self._pub_handles
        return (h_int.publish_raw if h_int.get_subscription_count() else None,
                h_named.publish_raw if h_named.get_subscription_count() else None,
                h_clock.publish_raw if h_clock is not None and h_clock.get_subscription_count() else None)

    def _send_batch(self, ticks, readers: Optional[tuple] = None) -> None:
        """Lockstep: publish a command's ticks ``[(events, tick), ...]`` back to back, each as
        :meth:`_send_tick` would.

        ``internal``, ``internal_named`` and ``/clock`` are volatile: a reader that matches
        later never receives what was published before, so a topic with no subscriber matched
        as the batch is computed (``readers``, from :meth:`_volatile_readers`; asked here when
        None) is left out of the whole batch (at control_rate 100 Hz that is 30 of the 40
        messages per command when the controller reads joint_states only), and its bytes are
        not even filled. The latched phase and joint_states always go out.
        """
        if not ticks:
            return
        h_int, h_named, h_js, h_clock = self._pub_handles
        raw_int, raw_named, raw_clock = self._volatile_readers() if readers is None else readers
        if raw_int or raw_named or raw_clock or any(events for events, _tick in ticks):
            with h_int, h_named, h_js, (h_clock if h_clock is not None else contextlib.nullcontext()):
                raw_js = h_js.publish_raw
                for events, tick in ticks:
                    for ev in events:
                        self._pub_phase.publish(conv.phase_msg(ev.after))
                    if raw_int is not None:
                        raw_int(tick.internal)
                    if raw_named is not None:
                        raw_named(tick.internal_named)
                    if raw_clock is not None:
                        raw_clock(tick.clock)
                    raw_js(tick.joint_states)
        else:  # joint_states alone: hold only its handle (entering one costs about 0.6 us)
            with h_js:
                raw_js = h_js.publish_raw
                for _events, tick in ticks:
                    raw_js(tick.joint_states)
        self._last_publish_wall = time.monotonic_ns()
        if self.exit_after_engaged and self._stepper.done:
            self.finished.set()

    def _reset_stepper(self) -> str:
        """Apply current model parameters and go back to the initial state (tick 0).

        ``ValueError``: the parameters are refused and nothing changed. Any other
        exception leaves the stepper in an unknown state: it is recorded as the fault
        (the loop holds until a reset succeeds) and re-raised.
        """
        params = model_params_from(self)
        wall_ns = time.time_ns()  # before any message of this reset goes out
        try:
            self._stepper.reset(params)
        except Exception as exc:
            self._fault = f"reset failed: {type(exc).__name__}: {exc}"
            raise
        self._params = params
        self.buffer.forget()  # the new run starts from the safe force, not the old command
        self._k = 0
        self._sim_ns = 0
        self._t_sync = self._t_engaged = None
        self._fault = None
        self._resets += 1
        self._run_wall_ns = wall_ns
        self._waiting = self.wait_for_command
        self._begin_run()
        return reset_reply_text(self._resets, wall_ns)

    def _begin_run(self) -> None:
        """Announce the current run (latched run topic, phase) before any of its states."""
        self._wire = TickWire(run_frame_id(self._resets), clock=self._pub_clock is not None)
        self._pub_run.publish(UInt32(data=self._resets))
        self._pub_phase.publish(conv.phase_msg(self._stepper.phase))

    def _reset_failed(self, text: str) -> None:
        self._reset_failures += 1
        self._last_reset_error = text
        self.get_logger().error(text)

    def _step(self, sim_ns: int, force: float):
        # The physics' CPU time is sampled every PHYSICS_SAMPLE-th step: its figures are
        # percentiles, and a thread-clock read costs about a microsecond right after a sleep.
        self._steps += 1
        timed = not self._steps % PHYSICS_SAMPLE
        try:
            if timed:
                c0 = time.thread_time_ns()
                events = self._stepper.step_to(sim_ns * 1e-9, force)
                self._physics_ns = time.thread_time_ns() - c0
            else:
                events = self._stepper.step_to(sim_ns * 1e-9, force)
                self._physics_ns = None
        except Exception as exc:  # physics failure: hold the state, report ERROR
            if self._fault is None:
                self.get_logger().error(f"physics step to t={sim_ns * 1e-9:.6f} s failed: {exc}")
            self._fault = f"{type(exc).__name__}: {exc}"
            return None
        self._sim_ns = sim_ns
        return events

    # ------------------------------------------------------------------ paced modes
    def _run_paced(self) -> None:
        prio = int(self.get_parameter("realtime_priority").value)
        if prio > 0:
            try:  # this thread only (Linux: scheduling attributes are per thread)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            except (OSError, AttributeError) as exc:
                self.get_logger().warning(f"realtime_priority {prio}: not applied ({exc})")
        # The pacer sleeps in time.sleep: a plain timed sleep wakes sooner after its deadline than
        # a wait in the middleware (rcl_wait), and the commands come in on the intake thread. A
        # tight timer slack: the kernel's default lets each sleep end up to 50 us late. The
        # middleware's event thread, woken by every publish, no longer preempts this one.
        set_timer_slack()
        lower_event_threads()
        name_native_thread(threading.current_thread().name)  # per-thread CPU in /proc tells it apart
        h_int, h_named, h_js, h_clock = self._pub_handles
        # The publishers' handles are held for the whole loop, so a tick enters none (stop() joins
        # this thread before destroy_node destroys them).
        with h_int, h_named, h_js, (h_clock if h_clock is not None else contextlib.nullcontext()):
            self._paced_loop(h_int.publish_raw, h_named.publish_raw, h_js.publish_raw,
                             None if h_clock is None else h_clock.publish_raw)

    def _paced_loop(self, pub_int, pub_named, pub_js, pub_clock) -> None:
        """The paced ticks, publishing through the held handles' ``publish_raw``.

        Each tick publishes internal, internal_named and /clock only while a reader of theirs is
        matched (:attr:`_readers`), joint_states always. Once the shift is over (engaged or
        clashed) its state no longer changes: while the force (as the stepper takes it: an equal
        value is no change) and the command (bit for bit, as sent) stay what they were at the
        tick that found it finished, a tick restamps that tick's messages in place
        (TickWire.restamp) and publishes them, with no physics call (the stepper is stepped
        again when the force changes, and reset with the run).
        """
        pacer = self._pacer
        # bound once: right after a sleep every attribute lookup costs several times its warm cost
        thread_time = time.thread_time_ns
        buffer, stats, stop, stepper = self.buffer, self.stats, self._stop, self._stepper
        force_at, step, capture, record = buffer.force_at, self._step, self._capture_tick, stats.record
        sim_period_ns = self.sim_period_ns
        pub_phase, phase_msg, finished = self._pub_phase.publish, conv.phase_msg, self.finished
        # a finished shift's last fill: (its TickWire, force, command, the wire's buffers)
        final = None
        try:
            with self._lock:
                self._begin_run()
                t0 = pacer.start()
                stats.start(t0, 0)
                self._publish_tick(())
            while not stop.is_set():
                if self._reset_request is not None:
                    req = self._take_reset_request()
                    if req is not None:
                        final = None
                        self._serve_reset(req, pacer)
                tick = pacer.wait(stop)
                if tick is None:
                    break
                c0 = thread_time()
                index, deadline_ns, wake_ns, lateness_ns, missed = tick
                if self._waiting:
                    with self._lock:
                        if buffer.age_ns(wake_ns) is not None:
                            # a valid command of this run: its time starts here (t = 0)
                            self._waiting = False
                            pacer.start(deadline_ns)
                            stats.start(deadline_ns, 0)
                        self._k = 0
                        self._publish_tick(())
                    record(wake_ns, lateness_ns, missed, thread_time() - c0, 0, None)
                    continue
                sim_ns = index * sim_period_ns
                self._k = index
                force = force_at(wake_ns)
                # the stepper takes a force equal to its own as no change; the command goes out as sent
                if final is not None and force == final[1] and ((command := buffer.last_received) is final[2]
                                                                 or _same_double(command, final[2])):
                    final[0].restamp(sim_ns)
                    js, im, nm, ck = final[3]
                    readers = self._readers
                    if readers[0]:
                        pub_int(im)
                    if readers[1]:
                        pub_named(nm)
                    if ck is not None and readers[2]:
                        pub_clock(ck)
                    pub_js(js)
                    record(wake_ns, lateness_ns, missed, thread_time() - c0, sim_ns, None)
                    continue
                final = None
                if self._fault is None:
                    events = step(sim_ns, force)
                    if events is not None:
                        command = buffer.last_received  # the one these messages carry
                        data = capture(command)
                        for ev in events:
                            pub_phase(phase_msg(ev.after))
                        readers = self._readers
                        if readers[0]:
                            pub_int(data.internal)
                        if readers[1]:
                            pub_named(data.internal_named)
                        if data.clock is not None and readers[2]:
                            pub_clock(data.clock)
                        pub_js(data.joint_states)
                        if stepper.done:
                            wire = self._wire
                            final = (wire, stepper.force, command, wire.buffers)
                            if self.exit_after_engaged:
                                finished.set()
                else:
                    self._sim_ns = sim_ns
                record(wake_ns, lateness_ns, missed, thread_time() - c0, sim_ns, self._physics_ns)
        except Exception as exc:  # publishing after shutdown, or a bug: leave a trace and stop
            if not stop.is_set():
                self._fault = f"loop thread stopped: {type(exc).__name__}: {exc}"
                self.get_logger().error(self._fault)
                self.finished.set()

    def _run_intake(self) -> None:
        """Intake thread (paced modes): sleep in a wait set on ``shift_force`` (the GIL released,
        no executor involved) and take each command when it arrives.

        A command that comes less than a quarter period after the last take (a flood) waits
        until ``INTAKE_LEAD_NS`` before the loop's next deadline (at least that long) before it
        is taken: a flood is taken once a period, just before the tick, so the loop keeps its
        rate and what came in meanwhile is in force at the tick. At a controller's rates (up to
        the publish rate) every command is taken the moment it arrives, and the thread wakes
        only then.
        """
        name_native_thread(threading.current_thread().name)
        wait, pacer, period, stop = self._cmd_wait.wait, self._pacer, self.period_ns, self._stop
        flood_gap = period // 4
        last = None  # monotonic ns of the last take
        try:
            while not stop.is_set():
                if not wait(50_000_000):  # 50 ms: notice stop()
                    continue
                now = time.monotonic_ns()
                if last is not None and now - last < flood_gap:
                    until = now + period - (now - pacer.t0_ns) % period - INTAKE_LEAD_NS
                    if until - now < INTAKE_LEAD_NS:  # that tick is too close: the one after it
                        until += period
                    time.sleep((until - now) * 1e-9)
                    now = time.monotonic_ns()
                self._take_commands(now)
                last = now
        except Exception as exc:  # noqa: BLE001 - handle gone during shutdown, or a bug
            if not stop.is_set():  # without commands the run is not what was asked: exit (code 1)
                self._fault = f"loop thread stopped (command intake): {type(exc).__name__}: {exc}"
                self.get_logger().error(self._fault)
                self.finished.set()

    def _take_commands(self, now_ns: int) -> None:
        """Intake thread: take every waiting command into the buffer.

        Counts sequence-number gaps (commands the transport dropped) and ignores
        commands published before the current run began (stale: older than the reset).
        """
        take = self._cmd_wait.take_force
        with self._lock:  # the counters change together (diagnostics copies them under it)
            while (taken := take()) is not None:
                value, info = taken
                self._gaps.note(info.get("publication_sequence_number"))
                if (info.get("source_timestamp") or 0) < self._run_wall_ns:
                    self._ignored += 1
                    continue
                self.buffer.offer(value, now_ns)
            self._gaps.end_batch()

    def _take_reset_request(self) -> Optional[_ResetRequest]:
        with self._reset_lock:
            req, self._reset_request = self._reset_request, None
        return req

    def _serve_reset(self, req: _ResetRequest, pacer: DeadlinePacer) -> None:
        """Loop thread: carry out one reset; every outcome goes into the response."""
        try:
            with self._lock:
                try:
                    message = self._reset_stepper()
                except ValueError as exc:
                    req.finish(False, f"reset refused: {exc}")
                    return
                # commands published before this still waiting: the intake thread counts and
                # ignores them (stale: their source time is older than the reset)
                t0 = pacer.start()
                self.stats.start(t0, 0)
                self._publish_tick(())
            req.finish(True, message)
        except Exception as exc:  # noqa: BLE001 - reported in the response and diagnostics
            text = f"reset failed: {type(exc).__name__}: {exc}"
            self._reset_failed(text)
            req.finish(False, text)

    # ------------------------------------------------------------------ lockstep
    def _drain_commands(self) -> int:
        """Take every command waiting in the subscription's queue, unprocessed; how many.

        Lockstep: called just before a state goes out, so what is waiting was received
        before it and cannot be its answer.
        """
        take = self._cmd_wait.take_force
        n = 0
        try:
            while (taken := take()) is not None:
                self._gaps.note(taken[1].get("publication_sequence_number"))
                n += 1
        except Exception:  # noqa: BLE001 - handle gone during shutdown: nothing to take
            pass
        self._gaps.end_batch()
        return n

    def _check_peers(self) -> None:
        if self._pub_js.get_subscription_count() >= 1 and self._sub_cmd.get_publisher_count() >= 1:
            self._peer_timer.cancel()
            self.destroy_timer(self._peer_timer)
            self._peer_timer = None
            self._arm_lockstep()

    def _arm_lockstep(self) -> None:
        with self._lock:
            self._ignored += self._drain_commands()  # sent before there was a tick to answer
            self._begin_run()
            now = time.monotonic_ns()
            self.stats.start(now, 0)
            self._armed = True
            self._publish_tick(())

    def _run_lockstep(self) -> None:
        """Lockstep thread: wait on the command subscription; each command steps and publishes
        at once (no executor or timer in between)."""
        wait, take = self._cmd_wait.wait, self._cmd_wait.take_force
        if self.hold > 1:  # their wake-ups would preempt this thread mid-batch (event_threads)
            lower_event_threads()
        # The start-up's objects (modules, kernels, the node) stay as they are: out of the
        # collector's reach, a full collection can no longer stall a run (it took 140 ms here).
        gc.freeze()
        try:
            while not self._stop.is_set():
                if wait(50_000_000):  # 50 ms: notice stop()
                    taken = take()
                    # a command that advanced the run emptied the queue (and ended the batch)
                    # just before its states went out: the next one answers those, so wait for it
                    if taken is not None and self._on_command(*taken):
                        continue
                    while (taken := take()) is not None:
                        self._on_command(*taken)
                    with self._lock:
                        self._gaps.end_batch()
        except Exception as exc:  # publishing after shutdown, or a bug: leave a trace and stop
            if not self._stop.is_set():
                self._fault = f"loop thread stopped: {type(exc).__name__}: {exc}"
                self.get_logger().error(self._fault)
                self.finished.set()

    def _on_command(self, value: float, info: dict) -> bool:
        """Lockstep: one command taken (``value``: its force as sent, N; the answer to the state
        that is out). True when it advanced the run: then the queue was emptied just before the
        new states went out."""
        with self._lock:
            self._gaps.note(info.get("publication_sequence_number"))
            if not self._armed:
                self._ignored += 1
                return False
            c0 = time.thread_time_ns()
            accepted = self.buffer.offer(value)
            force = accepted if accepted is not None else self.buffer.last_valid
            if self._fault is not None:
                return False
            if self.hold == 1:
                return self._answer_tick(force, c0)
            # The command holds over `hold` ticks; the last of them asks for the next command.
            # All are computed first, then published back to back (stepping and publishing each
            # run as one loop; the last state, the one that asks, goes out no later than before).
            readers = self._volatile_readers()
            js_only = not any(readers)
            ticks = []
            for _ in range(self.hold):
                k = self._k + 1
                sim_ns = k * self.period_ns
                events = self._step(sim_ns, force)
                if events is None:
                    break
                self._k = k
                ticks.append((events, self._capture_tick(joint_states_only=js_only)))
            complete = len(ticks) == self.hold
            if complete:  # received while the ticks were computed: not an answer to the last
                self.buffer.count_extra(self._drain_commands())
            self._send_batch(ticks, readers)
            if complete:
                self.stats.record_untimed(time.thread_time_ns() - c0, sim_ns, self._last_publish_wall,
                                          self._physics_ns)
            return complete

    def _answer_tick(self, force: float, c0: int) -> bool:
        """Lockstep, one tick per command (under the lock): what the batch path does for a batch
        of one, in fewer steps (each Python step on this path costs several times its warm
        cost right after the thread wakes). ``c0``: the thread's CPU clock at the take."""
        sim_ns = (self._k + 1) * self.period_ns
        events = self._step(sim_ns, force)
        if events is None:
            return False
        self._k += 1
        readers = self._volatile_readers()
        js_only = not any(readers)
        tick = self._capture_tick(joint_states_only=js_only)
        extra = self._drain_commands()  # received while the tick was computed: not its answer
        if extra:
            self.buffer.count_extra(extra)
        if events or not js_only:
            self._send_batch(((events, tick),), readers)
        else:  # joint_states alone (see _send_batch)
            h_js = self._pub_handles[2]
            with h_js:
                h_js.publish_raw(tick.joint_states)
            self._last_publish_wall = time.monotonic_ns()
            if self.exit_after_engaged and self._stepper.done:
                self.finished.set()
        self.stats.record_untimed(time.thread_time_ns() - c0, sim_ns, self._last_publish_wall,
                                  self._physics_ns)
        return True

    # ------------------------------------------------------------------ reset service
    def _on_reset(self, request, response):
        if self.mode == "lockstep":
            return self._reset_lockstep(response)
        return self._reset_paced(response)

    def _reset_lockstep(self, response):
        with self._lock:  # the lockstep thread steps under it
            return self._reset_lockstep_locked(response)

    def _reset_lockstep_locked(self, response):
        try:
            message = self._reset_stepper()
            if self._armed:
                # whatever waits in the queue answered the old run's state
                self.buffer.count_extra(self._drain_commands())
                self.stats.start(time.monotonic_ns(), 0)
                self._publish_tick(())
        except ValueError as exc:
            response.success, response.message = False, f"reset refused: {exc}"
            return response
        except Exception as exc:  # noqa: BLE001 - reported in the response and diagnostics
            text = f"reset failed: {type(exc).__name__}: {exc}"
            self._reset_failed(text)
            response.success, response.message = False, text
            return response
        response.success, response.message = True, message
        return response

    def _reset_paced(self, response):
        """Hand the reset to the loop thread and wait for it (it takes it at its next tick).

        Waits in short slices: a signal (``exit_event``), a stopped or dead loop thread,
        or ``reset_timeout`` end the wait; a request the loop has not taken by then is
        withdrawn, so it can never be carried out after the caller was told it failed (one
        the loop has taken gets 0.1 s more to finish).
        """
        req = _ResetRequest()
        with self._reset_lock:
            self._reset_request = req
        deadline = time.monotonic() + self.reset_timeout
        why = ""
        while not req.done.wait(0.02):
            if self._exit.is_set() or self._stop.is_set():
                why = "the node is shutting down"
            elif self._thread is None or not self._thread.is_alive():
                why = "the loop thread is not running"
            elif time.monotonic() >= deadline:
                why = f"the loop thread did not answer within {self.reset_timeout:g} s"
            else:
                continue
            with self._reset_lock:
                withdrawn = self._reset_request is req
                if withdrawn:
                    self._reset_request = None
            if withdrawn:
                text = f"reset not done: {why}"
            elif req.done.wait(0.1):  # taken: it was being carried out, and is done now
                break
            else:
                text = (f"reset not confirmed: {why}; the loop thread had taken it and may "
                        f"still carry it out")
            self._reset_failed(text)
            response.success, response.message = False, text
            return response
        response.success, response.message = req.success, req.message
        return response

    # ------------------------------------------------------------------ diagnostics
    def _graph_check(self) -> None:
        try:
            infos = self.get_publishers_info_by_topic(self._cmd_topic)
        except Exception:  # graph query unavailable during shutdown
            return
        self._foreign_publishers = sum(1 for i in infos if i.topic_type != self._cmd_type)
        self._command_publishers = len(infos) - self._foreign_publishers
        try:
            self._state_publishers = len(self.get_publishers_info_by_topic(self._js_topic))
        except Exception:  # noqa: BLE001 - graph query unavailable during shutdown
            pass

    def _publish_diagnostics(self) -> None:
        self._graph_check()
        with self._lock:  # one consistent state (the loop thread resets and ticks under it)
            k, phase, applied = self._k, self._phase, self._applied
            t_sync, t_engaged, resets, fault = self._t_sync, self._t_engaged, self._resets, self._fault
            done = self._stepper.done
            # the command counters as of one moment (the threads that take commands count under it)
            cnt = self.buffer.counters()
            lost, uncounted, ignored = self._gaps.lost, self._gaps.suspended, self._ignored
        now = time.monotonic_ns()
        snap = self.stats.snapshot()
        level, msgs = _OK, []
        watchdog = "n/a (lockstep)"
        state = "running"
        if self.mode != "lockstep":
            if self._waiting:
                state = "waiting for the first command"
                msgs.append("waiting for the first command: the run's time starts with it")
            if self.buffer.timeout_ns <= 0:
                watchdog = "disabled"
            else:
                _f, tripped = self.buffer.peek(now)
                age = self.buffer.age_ns(now)
                if tripped:
                    watchdog = "tripped" if age is not None else "tripped (no command yet)"
                    level = max(level, _WARN)
                    msgs.append("watchdog tripped: shift force 0 N")
                else:
                    watchdog = "ok"
        else:
            waited = (now - self._last_publish_wall) * 1e-9
            threshold = max(self.buffer.timeout_ns * 1e-9, 0.2)
            if not self._armed:
                state = "waiting for peers"
                msgs.append("lockstep: waiting for a joint_states subscriber and a shift_force publisher")
                level = max(level, _WARN)
            elif done:
                state = "done"
            elif waited > threshold:
                state = "stalled"
                level = max(level, _WARN)
                msgs.append(f"lockstep stalled: waiting {waited:.1f} s for the command of tick {k}")
        if self._command_publishers > 1:
            level = max(level, _WARN)
            msgs.append(f"{self._command_publishers} publishers on {self._cmd_topic}: the commands of "
                        f"all are applied (the node cannot tell them apart)")
        if self._state_publishers > 1:
            level = max(level, _WARN)
            msgs.append(f"{self._state_publishers} publishers on {self._js_topic}: another node "
                        f"publishes this node's states")
        if self._foreign_publishers:
            level = max(level, _WARN)
            msgs.append(f"{self._foreign_publishers} publisher(s) of another type on {self._cmd_topic}")
        if fault:
            level = _ERROR
            msgs.append(fault)
        if not msgs:
            msgs.append("engaged" if done else "running")
        lat, per, cpu = snap.lateness, snap.period, snap.cpu
        age = self.buffer.age_ns(now)
        values = [
            ("mode", self.mode), ("state", state), ("publish_rate", self.publish_rate),
            ("control_rate", self.control_rate), ("ticks_per_command", self.hold),
            ("run", resets),
            ("real_time_factor_setting", self.rtf),
            ("real_time_factor", snap.real_time_factor),
            ("real_time_factor_window", snap.window_real_time_factor),
            ("sim_time", snap.sim_time), ("wall_time", snap.wall_time), ("tick", k),
            ("ticks", snap.ticks), ("missed_ticks", snap.missed), ("late_ticks", snap.late),
            ("tick_lateness_p50", lat.p50), ("tick_lateness_p99", lat.p99),
            ("tick_lateness_max", lat.max),
            ("loop_period_p50", per.p50), ("loop_period_p99", per.p99), ("loop_period_max", per.max),
            ("cpu_per_tick_p50", cpu.p50), ("cpu_per_tick_p99", cpu.p99), ("cpu_per_tick_max", cpu.max),
            ("cpu_physics_per_tick_p50", snap.cpu_physics.p50),
            ("cpu_physics_per_tick_p99", snap.cpu_physics.p99),
            ("stats_window_ticks", lat.n if self.mode != "lockstep" else cpu.n),
            ("commands_received", cnt.received), ("commands_accepted", cnt.accepted),
            ("commands_refused", cnt.refused_nonfinite),
            ("commands_clamped_negative", cnt.clamped_negative),
            ("commands_clamped_high", cnt.clamped_high),
            ("commands_ignored_before_start", ignored),
            ("commands_extra_in_lockstep", cnt.extra),
            ("commands_lost", lost),
            ("commands_lost_uncounted_gaps", uncounted),
            ("command_publishers", self._command_publishers),
            ("state_publishers", self._state_publishers),
            ("foreign_type_publishers", self._foreign_publishers),
            ("watchdog", watchdog), ("watchdog_trips", cnt.watchdog_trips),
            ("command_timeout", self.buffer.timeout_ns * 1e-9),
            ("last_command_age", None if age is None else age * 1e-9),
            ("shift_force_max", self.buffer.max_force), ("shift_force_applied", applied),
            ("phase", phase), ("t_sync", t_sync), ("t_engaged", t_engaged),
            ("resets", resets), ("reset_failures", self._reset_failures),
            ("last_reset_error", self._last_reset_error),
        ]
        status = DiagnosticStatus(level=level, name=DIAGNOSTIC_NAME, message="; ".join(msgs),
                                  hardware_id=self.get_fully_qualified_name())
        status.values = [KeyValue(key=k, value=_fmt(v)) for k, v in values]
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(arr)

    # ------------------------------------------------------------------ lifecycle
    def stop(self) -> None:
        """Stop the loop thread (idempotent); call before destroy_node."""
        self._stop.set()
        for thread in (self._thread, self._intake):
            if thread is not None:
                thread.join(timeout=1.0)
        if self._sub_cmd not in self._subscriptions:
            self._subscriptions.append(self._sub_cmd)  # destroy_node destroys it with the rest


def make_executor():
    """rclpy's EventsExecutor where available (a lockstep tick's round trip costs a third of
    the SingleThreadedExecutor's), else the SingleThreadedExecutor.

    ``SYNCHRO_EXECUTOR=single`` forces the latter.
    """
    if os.environ.get("SYNCHRO_EXECUTOR", "events") != "single":
        try:
            return EventsExecutor()
        except ImportError:
            pass
    return SingleThreadedExecutor()


def _parent_to_watch() -> Optional[int]:
    """The pid in ``SYNCHRO_PARENT_PID`` (``None`` when unset or not a number)."""
    text = os.environ.get(PARENT_PID_ENV, "").strip()
    try:
        pid = int(text)
    except ValueError:
        return None
    return pid if pid > 0 else None


def main(args=None) -> int:
    """Console entry point (``synchro-node``, ``ros2 run synchro_sim_node simulation_node``)."""
    argv = sys.argv if args is None else args
    if any(a in ("-h", "--help") for a in argv[1:]) and "--ros-args" not in argv:
        print(__doc__)
        print("usage: synchro-node [--ros-args -p NAME:=VALUE ... --params-file FILE]\n"
              "parameters: python -m synchro_sim_node.params_ros prints them with their defaults")
        return 0
    # The loop thread must get the GIL soon after its deadline even while the
    # executor thread is busy (a command flood): the default 5 ms hand-over
    # interval would make every such tick 5 ms late.
    sys.setswitchinterval(1e-4)
    # Discovery stays on this host unless the environment says otherwise
    # (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET opens it to the local network).
    default_to_localhost()
    try:
        check_params_files(argv)
    except ValueError as exc:
        print(f"synchro-node: {exc}", file=sys.stderr)
        return 2
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()

    def _on_signal(signum, _frame):
        stop.set()

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    parent = _parent_to_watch()
    node = None
    rc = 0
    try:
        try:
            node = SimulationNode(exit_event=stop)
        except ValueError as exc:
            print(f"synchro-node: invalid parameters: {exc}", file=sys.stderr)
            return 2
        except TopicOwnedError as exc:
            print(f"synchro-node: {exc}", file=sys.stderr)
            return 2
        executor = make_executor()
        executor.add_node(node)
        while not stop.is_set() and not node.finished.is_set():
            executor.spin_once(timeout_sec=0.05)
            if parent is not None and os.getppid() != parent:
                node.get_logger().warning(f"parent process {parent} is gone: exiting")
                break
        if node._fault and node._fault.startswith("loop thread"):
            rc = 1
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.stop()
            node.destroy_node()
        rclpy.try_shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
