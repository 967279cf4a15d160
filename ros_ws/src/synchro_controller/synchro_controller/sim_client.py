"""The client side of the simulation node: every remote entity of it, behind verbs.

Like nav2_simple_commander's navigator, :class:`SimClient` owns what a client of the
simulation node needs -- the ``shift_force`` publisher, the ``reset`` service and the
node's parameter services, and the pairing of ``joint_states`` k with ``internal`` k --
and offers verbs: :meth:`~SimClient.reset`, :meth:`~SimClient.wait_for_state`,
:meth:`~SimClient.send_force`, :meth:`~SimClient.run_profile`, :meth:`~SimClient.get_parameters`,
:meth:`~SimClient.set_parameters`. The campaign runner, the tests and the benchmarks use it.

States come in either of two ways: :meth:`~SimClient.subscribe_states` makes the client's
own raw subscriptions, or a recorder that already takes every message hands its bytes to
:meth:`~SimClient.feed_joint_states` / :meth:`~SimClient.feed_internal` (each message is
taken from DDS once). Either way the node publishes ``internal`` k and ``joint_states`` k
together, once per tick, so their publishers' sequence numbers are equal for the same
tick: they are paired on that, whatever order DDS and the executor deliver them in, and
never with a message left over from before (older unpaired ones are dropped).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.parameter import Parameter, parameter_value_to_python
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger

from synchro_msgs_py import conversions as conv
from synchro_msgs_py.bag.cdr import encode_float64
from synchro_msgs_py import qos as cqos
from synchro_msgs_py import topics as ct
from synchro_msgs_py.internal import INTERNAL_INDEX
from synchro_msgs_py.phases import PHASE_LABELS, TERMINAL
from synchro_msgs_py.runs import run_of_frame_id
from synchro_msgs_py.side_channels import ResetReply, parse_reset_reply

from .state_decode import StateDecoder

__all__ = ["SimClient", "SimClientError", "SimTimeout", "Tick", "DEFAULT_SIM_NODE"]

DEFAULT_SIM_NODE = "simulation_node"


class SimClientError(RuntimeError):
    """The simulation node refused or could not do what was asked."""


class SimTimeout(SimClientError, TimeoutError):
    """A wait on the simulation node ran out of time."""


@dataclass(frozen=True)
class Tick:
    """One tick as the node published it: ``joint_states`` k with ``internal`` k."""

    joint_states: Any          # sensor_msgs/JointState (its fields; .state_decode's view)
    internal: Any              # std_msgs/Float64MultiArray (likewise)
    source_ns: int             # DDS source timestamp of joint_states (node wall clock), 0 if unknown

    @property
    def t_ns(self) -> int:
        """Simulation time of the tick, ns (the stamp of joint_states)."""
        return conv.time_to_ns(self.joint_states.header.stamp)

    def value(self, field: str) -> float:
        """An internal-vector field by name (``synchro_msgs_py.internal.INTERNAL_FIELDS``)."""
        return float(self.internal.data[INTERNAL_INDEX[field]])

    @property
    def phase(self) -> str:
        return PHASE_LABELS[int(self.value("phase_code"))]

    @property
    def synchronized(self) -> bool:
        return self.value("synchronized") > 0.5


class SimClient:
    """Topics and services of one simulation node, seen from a client node.

    Parameters
    ----------
    node : rclpy.node.Node
        Publishes ``shift_force`` (and subscribes, with :meth:`subscribe_states`).
    namespace : str
        Namespace of the simulation node's topics and services.
    sim_node : str
        Name of the simulation node (relative to ``namespace``, or absolute).
    executor : rclpy executor
        Spun while waiting for states.
    service_node, service_executor : optional
        Node and executor for the service clients (default: ``node`` and ``executor``).
        A separate pair keeps the tick loop's wait set small: rclpy rebuilds the wait set
        of every entity on every wait.
    stop : callable, optional
        ``stop()`` true ends waits early (e.g. a SIGINT flag); such a wait returns None.
    command_publisher : bool
        Create the ``shift_force`` publisher now (default) or on the first
        :meth:`send_force`. A lockstep node starts ticking once it sees a ``shift_force``
        publisher and a ``joint_states`` subscriber, so a client that only sets
        parameters must not create one.
    """

    def __init__(self, node, *, namespace: str = ct.NAMESPACE, sim_node: str = DEFAULT_SIM_NODE,
                 executor=None, service_node=None, service_executor=None,
                 stop: Callable[[], bool] | None = None, command_publisher: bool = True):
        self.node = node
        self.namespace = namespace.strip("/")
        self.sim_node = sim_node if sim_node.startswith("/") else f"/{self.namespace}/{sim_node}"
        self.executor = executor
        self.service_node = service_node or node
        self.service_executor = service_executor or executor
        self._stop = stop or (lambda: False)
        #: contract name -> resolved topic name
        self.topics = {t.name: ct.resolve(t.name, self.namespace) for t in ct.TOPICS}
        self.force_pub = None
        if command_publisher:
            self._make_publisher()
        self.reset_client = self.service_node.create_client(Trigger, ct.resolve(ct.RESET, self.namespace))
        self.set_client = self.service_node.create_client(SetParameters, f"{self.sim_node}/set_parameters")
        self.get_client = self.service_node.create_client(GetParameters, f"{self.sim_node}/get_parameters")
        # publication sequence number -> (raw joint_states, its source timestamp) / raw internal
        self._js_q: dict[int, tuple[bytes, int]] = {}
        self._int_q: dict[int, bytes] = {}
        self._on_tick: Callable[[Tick], None] | None = None
        self._decoder = StateDecoder()
        self._latest: Tick | None = None
        #: the newest run handed on: its joint_states frame_id, run number and send time
        self._newest_run: tuple[str, int | None, int] = ("", None, 0)
        self._subs: list = []

    def _make_publisher(self):
        # no default QoS-event handlers: they would join every wait set of the tick loop
        self.force_pub = self.node.create_publisher(
            Float64, self.topics[ct.SHIFT_FORCE], cqos.qos_profile(ct.SHIFT_FORCE),
            event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))
        return self.force_pub

    # ------------------------------------------------------------------ waiting
    def spin_until(self, pred: Callable[[], Any], timeout: float, what: str, *,
                   allow_stop: bool = True, executor=None):
        """Spin until ``pred()`` is truthy and return it; :class:`SimTimeout` after ``timeout`` s.

        Returns None at once when the stop condition is set (unless ``allow_stop`` is false).
        """
        executor = executor or self.executor
        deadline = time.monotonic() + timeout
        while True:
            v = pred()
            if v:
                return v
            if allow_stop and self._stop():
                return None
            left = deadline - time.monotonic()
            if left <= 0:
                raise SimTimeout(f"timed out after {timeout:g} s waiting for {what}")
            executor.spin_once(timeout_sec=min(0.05, left))

    def call(self, client, request, timeout: float, what: str):
        """Call one of the node's services; its response (None when stopped while waiting)."""
        ex = self.service_executor
        self.spin_until(client.service_is_ready, timeout, f"service {client.srv_name}", executor=ex)
        if self._stop():
            return None
        fut = client.call_async(request)
        self.spin_until(fut.done, timeout, what, allow_stop=False, executor=ex)
        return fut.result()

    def wait_for_node(self, timeout: float) -> bool:
        """Wait until the node's parameter services answer; False when stopped first."""
        return bool(self.spin_until(self.get_client.service_is_ready, timeout,
                                    f"the simulation node {self.sim_node}", executor=self.service_executor))

    # ------------------------------------------------------------------ parameters
    def get_parameters(self, names: Sequence[str], timeout: float = 10.0) -> dict[str, Any]:
        """``{name: value}`` of the node's parameters ({} when stopped)."""
        req = GetParameters.Request()
        req.names = list(names)
        res = self.call(self.get_client, req, timeout, "get_parameters")
        if res is None:
            return {}
        if len(res.values) != len(names):
            raise SimClientError(f"{self.sim_node} did not return parameters {list(names)}")
        return {n: parameter_value_to_python(v) for n, v in zip(names, res.values)}

    def set_parameters(self, values: Mapping[str, Any], timeout: float = 10.0) -> list:
        """Set parameters on the node; the ``SetParametersResult`` of each, in order ([] when stopped)."""
        if not values:
            return []
        req = SetParameters.Request()
        req.parameters = [Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        res = self.call(self.set_client, req, timeout, "set_parameters")
        return [] if res is None else list(res.results)

    # ------------------------------------------------------------------ reset
    def call_reset(self, timeout: float = 10.0):
        """The raw ``std_srvs/Trigger`` response of a reset (None when stopped)."""
        return self.call(self.reset_client, Trigger.Request(), timeout, "reset")

    def reset(self, timeout: float = 10.0) -> ResetReply | None:
        """Reset the node; its :class:`ResetReply` (None when stopped or the reply says no count).

        Raises :class:`SimClientError` when the node refuses.
        """
        res = self.call_reset(timeout)
        if res is None:
            return None
        if not res.success:
            raise SimClientError(f"reset refused: {res.message}")
        return parse_reset_reply(res.message)

    # ------------------------------------------------------------------ commands
    def send_force(self, force: float) -> float:
        """Publish one shift-force command (N); a non-finite force is sent as 0 N."""
        force = float(force)
        if not math.isfinite(force):
            force = 0.0  # the node would refuse it anyway
        # as exact CDR bytes: a third of the cost of publishing a message object
        (self.force_pub or self._make_publisher()).publish(encode_float64(force))
        return force

    # ------------------------------------------------------------------ states
    def subscribe_states(self) -> None:
        """Own raw subscriptions to ``joint_states`` and ``internal`` (the contract's QoS)."""
        for name, feed, typ in ((ct.JOINT_STATES, self.feed_joint_states, JointState),
                                (ct.INTERNAL, self.feed_internal, Float64MultiArray)):
            self._subs.append(self.node.create_subscription(
                typ, self.topics[name], feed, cqos.qos_profile(name), raw=True))

    def on_tick(self, handler: Callable[[Tick], None] | None) -> None:
        """Call ``handler(tick)`` for every paired tick from now on (None: stop, drop pending)."""
        self._on_tick = handler
        if handler is None:
            self.clear_states()

    def clear_states(self) -> None:
        """Forget unpaired messages (before a reset: none of them is the next run's)."""
        self._js_q.clear()
        self._int_q.clear()
        self._latest = None

    def feed_joint_states(self, raw: bytes, info) -> None:
        """A raw ``joint_states`` message with its message info (from a recorder or our subscription)."""
        self._js_q[int(_info(info, "publication_sequence_number"))] = (
            raw, int(_info(info, "source_timestamp")))
        self._pair()

    def feed_internal(self, raw: bytes, info) -> None:
        """A raw ``internal`` message with its message info."""
        self._int_q[int(_info(info, "publication_sequence_number"))] = raw
        self._pair()

    def _pair(self) -> None:
        jq, iq = self._js_q, self._int_q
        while jq and iq:
            both = sorted(set(jq) & set(iq))
            if not both:
                return
            seq = both[0]
            for q in (jq, iq):
                for old in [k for k in q if k < seq]:
                    del q[old]
            raw_js, src_ns = jq.pop(seq)
            dec = self._decoder
            tick = Tick(dec.joint_state(raw_js), dec.internal(iq.pop(seq)), src_ns)
            if self._older_run(tick):
                continue
            self._latest = tick
            if self._on_tick is not None:
                self._on_tick(tick)

    def _older_run(self, tick: Tick) -> bool:
        """A state of an earlier run than one handed on already, sent before it: DDS delivered
        it late (a reliable repair after a late match can take seconds), after the node was
        reset. It is never handed on: an answer to it would reach the node after the reset
        and be taken as the answer to the new run's state. (A node started again numbers
        its runs from 0, but sends later: its states are handed on.)"""
        fid = tick.joint_states.header.frame_id
        last_fid, last_run, last_src = self._newest_run
        if fid == last_fid:
            return False
        run = run_of_frame_id(fid)
        if run is not None and last_run is not None and run < last_run and tick.source_ns < last_src:
            return True
        self._newest_run = (fid, run, tick.source_ns)
        return False

    def wait_for_state(self, pred: Callable[[Tick], bool] | None = None, timeout: float = 10.0,
                       what: str = "a state of the simulation node") -> Tick | None:
        """The newest paired tick once it satisfies ``pred`` (any, without one); None when stopped.

        The newest tick received so far counts too (a tick that came in while a service
        call was spinning is not lost); :meth:`clear_states` forgets it.
        """
        def got():
            t = self._latest
            return t if t is not None and (pred is None or pred(t)) else None

        return self.spin_until(got, timeout, what)

    def run_profile(self, profile: Callable, *, t_end: float, period_ns: int,
                    stop_on: Sequence[str] = TERMINAL, reset: bool = True,
                    timeout: float = 60.0) -> list[tuple[Tick, float]]:
        """Drive one run of a lockstep node with ``profile`` (an Observation -> N callable).

        Resets the node (unless ``reset`` is false), then answers every tick with the
        profile's force until the phase is one of ``stop_on`` or the tick at ``t_end`` s
        (no command for that last tick). Returns ``(tick, force sent)`` per tick (force NaN
        for the last). Needs :meth:`subscribe_states` (or a feeding recorder).
        """
        n_max = int(math.ceil(t_end * 1e9 / period_ns))
        ticks: list[tuple[Tick, float]] = []
        done = False
        reply_wall = [0]

        def handle(tick: Tick) -> None:
            nonlocal done
            if done or (not ticks and (tick.t_ns != 0 or tick.source_ns < reply_wall[0])):
                return  # a state of before the reset
            k = tick.t_ns // period_ns
            if tick.phase in stop_on or k >= n_max:
                ticks.append((tick, float("nan")))
                done = True
                return
            obs = conv.observation_from_messages(int(k), tick.joint_states, tick.phase,
                                                 internal=tick.internal)
            ticks.append((tick, self.send_force(profile(obs))))

        self.clear_states()
        self.on_tick(handle)
        try:
            if reset:
                reply = self.reset()
                if reply is not None:
                    reply_wall[0] = reply.wall_time_ns
            self.spin_until(lambda: done, timeout, "the end of the run")
        finally:
            self.on_tick(None)
        return ticks

    def close(self) -> None:
        """Destroy the entities made here (the nodes stay the caller's)."""
        for s in self._subs:
            self.node.destroy_subscription(s)
        self._subs.clear()
        if self.force_pub is not None:
            self.node.destroy_publisher(self.force_pub)
            self.force_pub = None
        for c in (self.reset_client, self.set_client, self.get_client):
            self.service_node.destroy_client(c)


def _info(info, key: str) -> int:
    """A field of rclpy's message info (a dict in Jazzy), 0 when absent."""
    v = info.get(key, 0) if isinstance(info, Mapping) else getattr(info, key, 0)
    return int(v or 0)
