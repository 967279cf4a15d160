"""``synchro-bag live``: the running simulation in Foxglove, over its WebSocket protocol.

A bridge between the ROS 2 graph of one simulation node and a
``foxglove-sdk`` WebSocket server (subprotocol ``foxglove.sdk.v1``: the
messages of ``foxglove.websocket.v1``; foxglove-sdk 0.30 refuses a client
that offers only the older name):

* Every topic of the contract (``synchro_msgs_py.topics.TOPICS``, which
  includes ``/clock`` and ``/diagnostics``) becomes a channel with message
  encoding ``cdr`` and the contract's ``ros2msg`` schema, named as the node
  resolves it (``/synchro/joint_states``), so a layout made for a bag works on
  the live connection. The bridge subscribes with ``raw=True`` and the
  contract's QoS and forwards the exact CDR bytes, undecoded; the log time of
  each message is its DDS receive time (``received_timestamp``, ns). A latched
  (transient_local) topic, the phase, keeps its history as the contract's
  depth does, and a client that subscribes gets it, so it sees the current
  phase at once.
* Client publish (Foxglove's Publish panel) is accepted on ``shift_force``
  only, as ``std_msgs/msg/Float64`` in ``cdr`` or ``json``; the value is
  re-encoded as exact CDR before it goes on the graph, so a malformed payload
  never reaches the node. A client channel on any other topic, or of another
  type, is refused: one line on stderr and a warning status to the clients.
  The ROS publisher exists only while a client advertises ``shift_force``, so
  an idle bridge is not mistaken for a controller by a lockstep node.
* ``reset`` is a Foxglove service (``std_srvs/srv/Trigger``, ``cdr`` or
  ``json``) that calls the node's service and returns its answer.
* The parameters capability reads and sets the node's parameters through
  its ``get/set/list_parameters`` services. Names are
  ``<node>.<parameter>`` (``/synchro/simulation_node.shift_force_max``); a
  bare parameter name is accepted too. A refused value keeps the node's
  value, and the node's own reason is sent as a warning status (and printed).
* Slow clients: each client has a backlog of ``--backlog`` outgoing messages
  in the server (the SDK's outbox); when it is full the oldest message is
  dropped, so memory stays bounded. The SDK does not say how many it drops;
  the bridge counts the overflow notices it logs (``slow-client overflows``;
  the SDK gives at most one every 30 s).
* On exit (SIGINT/SIGTERM, within 1 s) the counts are printed: per topic the
  messages received from ROS and forwarded to at least one subscribed client,
  and client publishes accepted and refused.

Bad input -- a port in use, an invalid host, a bad namespace, a topic not in
the contract, no simulation node within ``--wait`` seconds -- gives one line
on stderr and exit code 2 (:class:`LiveError`).

Only the contract's public names are used here (``synchro_msgs_py.topics``,
``schemas``, ``qos``, ``discovery``); the CDR of ``Float64`` and of the
``Trigger`` service is written by the few functions below.
"""
from __future__ import annotations

import collections
import contextlib
import json
import logging
import math
import os
import signal
import struct
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from synchro_msgs_py import topics as ct
from synchro_msgs_py.discovery import default_to_localhost
from synchro_msgs_py.qos import qos_profile, qos_spec
from synchro_msgs_py.schemas import (
    SCHEMA_ENCODING,
    full_type_name,
    package_share_directory,
    ros2msg_schema_bytes,
    split_type_name,
)
from rclpy.exceptions import InvalidNamespaceException
from rclpy.validate_namespace import validate_namespace
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor, ExternalShutdownException
import foxglove
from foxglove import Channel, Schema
from foxglove.websocket import Capability, MessageSchema, Service, ServiceSchema, StatusLevel, Parameter
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from std_srvs.srv import Trigger
from rcl_interfaces.srv import DescribeParameters, ListParameters, GetParameters, SetParameters
from rclpy.parameter import parameter_value_to_python
from rcl_interfaces.msg import Parameter as ParamMsg, ParameterType, ParameterValue

__all__ = [
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "LiveBridge",
    "LiveError",
    "LiveOptions",
    "LiveStats",
    "float64_cdr",
    "float64_from_cdr",
    "run",
    "trigger_response_cdr",
]

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
#: Seconds to wait for a node publishing joint_states, by default.
DEFAULT_WAIT_S = 10.0
#: Messages buffered per client in the server before the oldest is dropped.
DEFAULT_BACKLOG = 1024
#: Longest a Foxglove request (service call, parameters) waits for the node, s.
REQUEST_TIMEOUT_S = 5.0
#: Longest a new shift_force publisher waits for the node's subscription to match, s.
MATCH_TIMEOUT_S = 2.0
#: Message and service encodings the bridge accepts from clients.
CLIENT_ENCODINGS = ("cdr", "json")
#: The one topic clients may publish on (relative, as in the contract).
PUBLISHABLE = ct.SHIFT_FORCE

# CDR encapsulation header, little endian (what rmw_fastrtps writes): 00 01 00 00.
_CDR_LE = b"\x00\x01\x00\x00"
_CDR_BE = b"\x00\x00\x00\x00"


class LiveError(Exception):
    """Bad input or a missing peer: one line for the user, exit code 2."""


# ---------------------------------------------------------------------- CDR
def float64_cdr(value: float) -> bytes:
    """Exact CDR of ``std_msgs/msg/Float64`` (12 bytes, little endian)."""
    return _CDR_LE + struct.pack("<d", value)


def float64_from_cdr(payload: bytes) -> float:
    """The ``data`` of a CDR ``std_msgs/msg/Float64``; ``ValueError`` when it is not one.

    Up to 3 bytes of padding after the value are accepted, as rosbags does.
    """
    if len(payload) < 12 or len(payload) > 15:
        raise ValueError(f"a CDR Float64 has 12 bytes, got {len(payload)}")
    head = bytes(payload[:4])
    if head == _CDR_LE:
        return struct.unpack_from("<d", payload, 4)[0]
    if head == _CDR_BE:
        return struct.unpack_from(">d", payload, 4)[0]
    raise ValueError(f"not a plain CDR encapsulation header: {head.hex()}")


def trigger_response_cdr(success: bool, message: str) -> bytes:
    """Exact CDR of ``std_srvs/srv/Trigger_Response`` (bool, then a string at offset 4)."""
    text = message.encode("utf-8") + b"\x00"
    return _CDR_LE + bytes([1 if success else 0]) + b"\x00" * 3 + struct.pack("<I", len(text)) + text


def _srv_parts(type_name: str) -> tuple[str, str]:
    """(request, response) ``.msg`` texts of an installed ``.srv`` file."""
    pkg, kind, name = split_type_name(type_name)
    text = (package_share_directory(pkg) / kind / f"{name}.srv").read_text(encoding="utf-8")
    request, _sep, response = text.partition("\n---")
    if text.startswith("---"):
        request, response = "", text[3:]
    return request.strip("\n"), response.lstrip("\n")


# ---------------------------------------------------------------------- options and counts
@dataclass(frozen=True)
class LiveOptions:
    """What ``synchro-bag live`` was asked to do (validated by :meth:`validate`).

    Attributes
    ----------
    namespace : str
        Namespace of the simulation node (``synchro`` by default).
    host, port :
        Where the WebSocket server listens; 127.0.0.1 unless told otherwise.
        Port 0 picks a free port (printed).
    topics : tuple of str
        Contract topics to bridge (relative, absolute or resolved names);
        empty: all of them.
    wait_s : float
        Seconds to wait for a node publishing ``joint_states``.
    backlog : int
        Outgoing messages buffered per client before the oldest is dropped.
    """

    namespace: str = ct.NAMESPACE
    host: str = DEFAULT_HOST
    port: int = DEFAULT_PORT
    topics: tuple[str, ...] = ()
    wait_s: float = DEFAULT_WAIT_S
    backlog: int = DEFAULT_BACKLOG

    def validate(self) -> LiveOptions:
        """Return self, or raise :class:`LiveError` naming the bad field."""

        ns = "/" + self.namespace.strip("/") if self.namespace.strip("/") else "/"
        try:
            validate_namespace(ns)
        except InvalidNamespaceException as exc:
            reason = str(exc).splitlines()[0]
            raise LiveError(f"bad namespace {self.namespace!r}: {reason}") from None
        if not (0 <= self.port <= 65535):
            raise LiveError(f"port {self.port} is out of range [0, 65535]")
        if not (math.isfinite(self.wait_s) and self.wait_s >= 0):
            raise LiveError(f"--wait {self.wait_s!r} s: expected a number >= 0")
        if not (1 <= self.backlog <= 1_000_000):
            raise LiveError(f"--backlog {self.backlog}: expected 1 .. 1000000 messages")
        for t in self.topics:
            try:
                ct.topic_spec(t)
            except KeyError:
                raise LiveError(f"topic {t!r} is not in the contract (known: "
                                f"{', '.join(s.name for s in ct.TOPICS)})") from None
        return self

    def specs(self) -> tuple[ct.TopicSpec, ...]:
        """The contract rows to bridge, in contract order."""
        if not self.topics:
            return ct.TOPICS
        wanted = {ct.topic_spec(t).name for t in self.topics}
        return tuple(s for s in ct.TOPICS if s.name in wanted)


@dataclass
class LiveStats:
    """Counts kept while the bridge runs (see :meth:`text`)."""

    received: dict[str, int] = field(default_factory=dict)
    forwarded: dict[str, int] = field(default_factory=dict)
    replayed: int = 0
    published: int = 0
    refused: int = 0
    slow_client_overflows: int = 0

    def text(self) -> str:
        lines = [(f"forwarded {sum(self.forwarded.values())} of {sum(self.received.values())} messages "
                  f"received (the others had no subscribed client), {self.replayed} latched ones replayed to "
                  f"new subscribers; client publishes: {self.published} "
                  f"accepted, {self.refused} refused; slow-client overflows (oldest messages dropped "
                  f"by the server): {self.slow_client_overflows}")]
        for topic in sorted(self.received):
            lines.append(f"  {topic}: received {self.received[topic]}, forwarded {self.forwarded[topic]}")
        return "\n".join(lines)


class _ServerLog(logging.Handler):
    """Counts the SDK's "outbox for client ... full" notices (it drops the oldest messages).

    The SDK's own warnings are passed on; its other messages are left out.
    """

    def __init__(self, stats: LiveStats, say: Callable[[str], None]) -> None:
        super().__init__(logging.INFO)
        self.stats, self.say = stats, say

    def emit(self, record: logging.LogRecord) -> None:
        msg = record.getMessage()
        if "outbox for client" in msg and "full" in msg:
            self.stats.slow_client_overflows += 1
            self.say(f"slow client: {msg}; its oldest messages are dropped")
        elif record.levelno >= logging.WARNING and record.name.startswith("foxglove"):
            self.say(f"server: {msg}")  # e.g. a client refused at the handshake


# ---------------------------------------------------------------------- the bridge
class LiveBridge:
    """ROS subscriptions, a Foxglove server and the glue between them.

    Use :meth:`start` (binds the port, waits for the node), then :meth:`close`.
    Three kinds of thread: the server's (its callbacks: client publish, service
    calls, parameters), the data thread (:meth:`_pump`: raw messages to the
    channels) and the executor thread (completes the ROS service calls the
    server's callbacks wait for).
    """

    def __init__(self, options: LiveOptions, *, say: Callable[[str], None] | None = None) -> None:
        self.opts = options
        self.say = say or (lambda text: print(f"synchro-bag live: {text}", file=sys.stderr, flush=True))
        self.stats = LiveStats()
        self.ns = options.namespace
        self.server = None
        self.node_fqn: str | None = None
        self._channels: dict[str, object] = {}
        self._latched: dict[str, collections.deque] = {}  # topic -> last (CDR, log time) pairs
        self._latched_lock = threading.Lock()
        self._param_types: dict[str, int] = {}
        self._accepted: dict[tuple[int, int], str] = {}   # (client, channel) -> encoding
        self._refused_data: set[tuple[int, int]] = set()  # channels whose data was refused (logged once)
        self._pub = None
        self._pub_lock = threading.Lock()
        self._stop = threading.Event()
        self._spin_thread: threading.Thread | None = None
        self._pump_thread: threading.Thread | None = None
        self._data_node = None
        self._data_subs: list = []
        self._wake = None
        self._ctx = None
        self._fg_ctx = None
        self._node = None
        self._executor = None
        self._log_handler: _ServerLog | None = None

    # ----------------------------------------------------------------- start-up
    def start(self) -> None:
        """Bind the server, subscribe, and wait for the simulation node (``LiveError`` otherwise)."""

        default_to_localhost()
        self._ctx = Context()
        rclpy.init(context=self._ctx, args=[])
        # no parameter services or rosout: fewer entities in every wait of the executor
        self._node = rclpy.create_node(f"synchro_bag_live_{os.getpid()}", context=self._ctx,
                                       start_parameter_services=False, enable_rosout=False)
        self._data_node = rclpy.create_node(f"synchro_bag_live_{os.getpid()}_data", context=self._ctx,
                                            start_parameter_services=False, enable_rosout=False)
        self._wake = self._data_node.create_guard_condition(lambda: None)
        self._executor = SingleThreadedExecutor(context=self._ctx)
        self._executor.add_node(self._node)
        self._start_server()
        self._subscribe()
        self._spin_thread = threading.Thread(target=self._spin, name="synchro-live-ros", daemon=True)
        self._spin_thread.start()
        self._pump_thread = threading.Thread(target=self._pump_guarded, name="synchro-live-data", daemon=True)
        self._pump_thread.start()
        self.node_fqn = self._wait_for_node(self.opts.wait_s)
        try:
            self._load_parameter_types()
        except RuntimeError as exc:
            raise LiveError(f"{self.node_fqn} does not answer: {exc}") from None

    def _start_server(self) -> None:

        self._fg_ctx = foxglove.Context()
        for spec in self.opts.specs():
            topic = spec.resolved(self.ns)
            type_name = full_type_name(spec.type)
            self._channels[topic] = Channel(
                topic, message_encoding="cdr", context=self._fg_ctx,
                schema=Schema(name=type_name, encoding=SCHEMA_ENCODING, data=ros2msg_schema_bytes(spec.type)))
            self.stats.received[topic] = 0
            self.stats.forwarded[topic] = 0
        self._log_handler = _ServerLog(self.stats, self.say)
        root = logging.getLogger()
        root.addHandler(self._log_handler)  # before set_log_level, so it adds no handler of its own
        root.setLevel(min(root.level or logging.WARNING, logging.INFO))
        foxglove.set_log_level(logging.INFO)
        try:
            self.server = foxglove.start_server(
                name="synchro-bag live", host=self.opts.host, port=self.opts.port,
                capabilities=[Capability.ClientPublish, Capability.Services, Capability.Parameters],
                server_listener=_Listener(self), supported_encodings=list(CLIENT_ENCODINGS),
                services=[self._reset_service()], context=self._fg_ctx,
                message_backlog_size=self.opts.backlog)
        except RuntimeError as exc:  # FoxgloveError: bind failures and bad hosts
            text = str(exc).replace("FoxgloveError: ", "")
            raise LiveError(f"cannot listen on {self.opts.host}:{self.opts.port}: {text}") from None

    def _subscribe(self) -> None:
        for spec in self.opts.specs():
            topic = spec.resolved(self.ns)
            q = qos_spec(spec.name)
            if q.durability == "transient_local":
                self._latched[topic] = collections.deque(maxlen=q.depth)
            forward = self._forwarder(topic)
            sub = self._data_node.create_subscription(spec.msg_class, topic, forward,
                                                      qos_profile(spec.name), raw=True)
            self._data_subs.append((sub, forward))

    def _pump(self) -> None:
        """Take every raw message as soon as it is there and forward it (the data node's only loop).

        The subscriptions live on a node no executor spins: one wait set over them,
        reused, and every ready subscription drained. rclpy's executor costs about
        240 us of CPU per message here (a 1 kHz node: half a core); this a fraction.
        """

        subs = self._data_subs
        with contextlib.ExitStack() as stack:
            for sub, _fwd in subs:
                stack.enter_context(sub.handle)
            stack.enter_context(self._wake.handle)
            stack.enter_context(self._ctx.handle)
            wait_set = _rclpy.WaitSet(len(subs), 1, 0, 0, 0, 0, self._ctx.handle)
            while not self._stop.is_set():
                wait_set.clear_entities()
                for sub, _fwd in subs:
                    wait_set.add_subscription(sub.handle)
                wait_set.add_guard_condition(self._wake.handle)
                wait_set.wait(100_000_000)  # ns; a stop also wakes it (the guard condition)
                ready = wait_set.get_ready_entities("subscription")
                for sub, forward in subs:
                    if sub.handle.pointer in ready:
                        while (taken := sub.handle.take_message(sub.msg_type, True)) is not None:
                            forward(*taken)

    def _forwarder(self, topic: str):
        channel = self._channels[topic]
        received, forwarded = self.stats.received, self.stats.forwarded
        history = self._latched.get(topic)
        lock = self._latched_lock

        def forward(data: bytes, info) -> None:
            received[topic] += 1
            if channel.has_sinks():
                channel.log(data, log_time=info["received_timestamp"])
                forwarded[topic] += 1

        def forward_latched(data: bytes, info) -> None:
            with lock:
                history.append((bytes(data), info["received_timestamp"]))
            forward(data, info)  # outside the lock: the server's callbacks take it too
        return forward if history is None else forward_latched

    def on_subscribe(self, client_id: int, topic: str) -> None:
        """A latched topic (transient_local, e.g. the phase): the kept history, to this client only."""
        history = self._latched.get(topic)
        if history is None:
            return
        channel = self._channels[topic]
        with self._latched_lock:
            kept = list(history)
        for data, log_time in kept:
            channel.log(data, log_time=log_time, sink_id=client_id)
        self.stats.replayed += len(kept)

    def _pump_guarded(self) -> None:
        try:
            self._pump()
        except Exception as exc:  # noqa: BLE001 - shutting down under a wait; not while running
            if not self._stop.is_set():
                self.say(f"forwarding stopped: {type(exc).__name__}: {exc}")
                self._stop.set()

    def _spin(self) -> None:

        while not self._stop.is_set():
            try:
                self._executor.spin_once(timeout_sec=0.05)
            except (ExternalShutdownException, KeyboardInterrupt):
                return
            except Exception as exc:  # noqa: BLE001 - shutting down under a callback; not while running
                if self._stop.is_set():
                    return
                self.say(f"ROS executor: {type(exc).__name__}: {exc}")

    def _wait_for_node(self, wait_s: float) -> str:
        """Fully qualified name of the node publishing the contract's joint_states."""
        topic = ct.resolve(ct.JOINT_STATES, self.ns)
        want = ct.topic_spec(ct.JOINT_STATES).type
        deadline = time.monotonic() + wait_s
        while True:
            for info in self._node.get_publishers_info_by_topic(topic):
                # the endpoint can be discovered before its node's name ("_NODE_NAME_UNKNOWN_")
                if info.topic_type == want and not info.node_name.startswith("_NODE_"):
                    ns = info.node_namespace.rstrip("/")
                    return f"{ns}/{info.node_name}"
            if time.monotonic() >= deadline or self._stop.is_set():
                raise LiveError(f"no simulation node publishing {topic} within {wait_s:g} s "
                                f"(ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')})")
            self._stop.wait(0.05)

    # ----------------------------------------------------------------- ROS calls
    def _call(self, srv_type, name: str, request, what: str):
        """Call a ROS service from a server thread (the executor thread completes it)."""
        client = self._node.create_client(srv_type, name)
        try:
            deadline = time.monotonic() + REQUEST_TIMEOUT_S
            while not client.service_is_ready():
                if time.monotonic() >= deadline or self._stop.is_set():
                    raise RuntimeError(f"{what}: service {name} is not available")
                self._stop.wait(0.02)
            done = threading.Event()
            future = client.call_async(request)
            future.add_done_callback(lambda _f: done.set())
            if not done.wait(max(0.0, deadline - time.monotonic())):
                future.cancel()
                raise RuntimeError(f"{what}: no answer from {name} within {REQUEST_TIMEOUT_S:g} s")
            return future.result()
        finally:
            self._node.destroy_client(client)

    # ----------------------------------------------------------------- reset service
    def _reset_service(self):

        spec = ct.SERVICES[[s.name for s in ct.SERVICES].index(ct.RESET)]
        request_text, response_text = _srv_parts(spec.type)
        type_name = full_type_name(spec.type)

        def part(suffix: str, text: str):
            return MessageSchema(encoding="cdr", schema=Schema(name=f"{type_name}_{suffix}",
                                                               encoding=SCHEMA_ENCODING,
                                                               data=text.encode("utf-8")))
        return Service(spec.resolved(self.ns),
                       schema=ServiceSchema(type_name, request=part("Request", request_text),
                                            response=part("Response", response_text)),
                       handler=self._on_reset)

    def _on_reset(self, request) -> bytes:
        """Foxglove service call -> the node's ``reset``; an exception becomes a call failure."""

        if request.encoding not in CLIENT_ENCODINGS:
            raise ValueError(f"encoding {request.encoding!r} is not supported (use cdr or json)")
        res = self._call(Trigger, ct.resolve(ct.RESET, self.ns), Trigger.Request(), "reset")
        self.say(f"reset (client {request.client_id}): success={res.success}, {res.message}")
        if request.encoding == "json":
            return json.dumps({"success": bool(res.success), "message": res.message}).encode("utf-8")
        return trigger_response_cdr(bool(res.success), res.message)

    # ----------------------------------------------------------------- client publish
    def on_client_advertise(self, client_id: int, channel) -> None:
        key = (client_id, channel.id)
        topic = channel.topic
        target = ct.resolve(PUBLISHABLE, self.ns)
        want = ct.topic_spec(PUBLISHABLE).type
        why = None
        if topic != target:
            why = f"only {target} accepts client messages"
        elif channel.schema_name not in (want, ct.topic_spec(PUBLISHABLE).short_type):
            why = f"{target} takes {want}, not {channel.schema_name or '(no schema)'}"
        elif channel.encoding not in CLIENT_ENCODINGS:
            why = f"encoding {channel.encoding!r} is not supported (use cdr or json)"
        if why is not None:
            self.on_client_unadvertise(client_id, channel.id)  # an id re-advertised elsewhere
            self._refuse(f"refused client {client_id}'s channel on {topic}: {why}")
            return
        with self._pub_lock:
            self._accepted[key] = channel.encoding
            if self._pub is None:
                msg_class = ct.topic_spec(PUBLISHABLE).msg_class
                self._pub = self._node.create_publisher(msg_class, target, qos_profile(PUBLISHABLE))
                # A volatile publisher loses what it sends before the node's subscription is
                # matched: give discovery a moment, here rather than on the first message.
                deadline = time.monotonic() + MATCH_TIMEOUT_S
                while self._pub.get_subscription_count() < 1 and time.monotonic() < deadline:
                    if self._stop.wait(0.01):
                        break
        self.say(f"client {client_id} publishes on {topic} ({channel.encoding})")

    def on_client_unadvertise(self, client_id: int, channel_id: int) -> None:
        key = (client_id, channel_id)
        self._refused_data.discard(key)
        with self._pub_lock:
            if self._accepted.pop(key, None) is not None and not self._accepted and self._pub is not None:
                self._node.destroy_publisher(self._pub)
                self._pub = None

    def on_message_data(self, client_id: int, channel_id: int, data: bytes) -> None:
        key = (client_id, channel_id)
        encoding = self._accepted.get(key)
        if encoding is None:
            self.stats.refused += 1
            if key not in self._refused_data:  # one line per channel, not per message
                self._refused_data.add(key)
                self._refuse(f"refused a message from client {client_id} on channel {channel_id} "
                             f"(and any more on it): not an accepted {ct.resolve(PUBLISHABLE, self.ns)} "
                             f"channel")
            return
        try:
            if encoding == "json":
                obj = json.loads(bytes(data).decode("utf-8"))
                value = obj["data"] if isinstance(obj, dict) else None
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ValueError('expected {"data": <number>}')
                value = float(value)
            else:
                value = float64_from_cdr(bytes(data))
        except (ValueError, KeyError, UnicodeDecodeError) as exc:
            self.stats.refused += 1
            self._refuse(f"refused a {encoding} message from client {client_id}: {exc}")
            return
        with self._pub_lock:
            if self._pub is None:
                return
            self._pub.publish(float64_cdr(value))  # exact CDR; the node refuses non-finite values itself
        self.stats.published += 1

    def _refuse(self, text: str) -> None:

        self.say(text)
        if self.server is not None:
            self.server.publish_status(text, StatusLevel.Warning)

    # ----------------------------------------------------------------- parameters
    def _param_name(self, ros_name: str) -> str:
        return f"{self.node_fqn}.{ros_name}"

    def _ros_name(self, name: str) -> str | None:
        prefix = f"{self.node_fqn}."
        if name.startswith(prefix):
            return name[len(prefix):]
        return None if name.startswith("/") else name

    def _load_parameter_types(self) -> None:

        names = self._call(ListParameters, f"{self.node_fqn}/list_parameters", ListParameters.Request(),
                           "parameters").result.names
        req = DescribeParameters.Request()
        req.names = list(names)
        descs = self._call(DescribeParameters, f"{self.node_fqn}/describe_parameters", req,
                           "parameters").descriptors
        self._param_types = {n: d.type for n, d in zip(names, descs)}

    def get_parameters(self, names: Sequence[str]) -> list:

        if names:
            ros = [r for r in (self._ros_name(n) for n in names) if r in self._param_types]
        else:
            ros = sorted(self._param_types)
        if not ros:
            return []
        req = GetParameters.Request()
        req.names = ros
        values = self._call(GetParameters, f"{self.node_fqn}/get_parameters", req, "parameters").values
        return [_to_foxglove(self._param_name(n), v) for n, v in zip(ros, values)]

    def set_parameters(self, params: Sequence) -> list:

        names, msgs = [], []
        for p in params:
            ros = self._ros_name(p.name)
            if ros not in self._param_types:
                self._refuse(f"parameter {p.name!r}: the node has no such parameter")
                continue
            try:
                msgs.append(_to_ros(ros, p.get_value(), self._param_types[ros]))
            except ValueError as exc:
                self._refuse(f"parameter {p.name!r}: {exc}")
                continue
            names.append(ros)
        if msgs:
            req = SetParameters.Request()
            req.parameters = msgs
            results = self._call(SetParameters, f"{self.node_fqn}/set_parameters", req, "parameters").results
            for n, r in zip(names, results):
                if r.successful:
                    self.say(f"parameter {n} set")
                else:
                    self._refuse(f"parameter {n} refused by the node: {r.reason}")
        # the node's values after the call, changed or not
        asked = [self._param_name(r) for r in (self._ros_name(p.name) for p in params) if r in self._param_types]
        return self.get_parameters(asked) if asked else []

    # ----------------------------------------------------------------- shutdown
    def close(self) -> None:
        """Stop the server and the ROS side (idempotent)."""

        self._stop.set()
        if self.server is not None:
            self.server.stop()
        if self._wake is not None:
            self._wake.trigger()
        for thread in (self._pump_thread, self._spin_thread):
            if thread is not None:
                thread.join(timeout=0.5)
        if self._log_handler is not None:
            logging.getLogger().removeHandler(self._log_handler)
            self._log_handler = None
        if self._executor is not None:
            self._executor.shutdown(timeout_sec=0.2)
        for node in (self._data_node, self._node):
            if node is not None:
                node.destroy_node()
        self._data_node = self._node = None
        if self._ctx is not None:
            rclpy.try_shutdown(context=self._ctx)


def _to_foxglove(name: str, value):
    """rcl_interfaces ParameterValue -> foxglove Parameter."""

    v = parameter_value_to_python(value)
    if isinstance(v, (bytes, bytearray)) or (isinstance(v, list) and v and isinstance(v[0], bytes)):
        v = bytes(b"".join(v) if isinstance(v, list) else v)
    return Parameter(name, value=v)


def _to_ros(name: str, value, ros_type: int):
    """A client's value -> rcl_interfaces Parameter of the node's declared type (``ValueError``)."""

    pv = ParameterValue(type=ros_type)
    if ros_type == ParameterType.PARAMETER_DOUBLE:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"expected a number, got {value!r}")
        pv.double_value = float(value)
    elif ros_type == ParameterType.PARAMETER_INTEGER:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"expected an integer, got {value!r}")
        pv.integer_value = value
    elif ros_type == ParameterType.PARAMETER_BOOL:
        if not isinstance(value, bool):
            raise ValueError(f"expected true or false, got {value!r}")
        pv.bool_value = value
    elif ros_type == ParameterType.PARAMETER_STRING:
        if not isinstance(value, str):
            raise ValueError(f"expected a string, got {value!r}")
        pv.string_value = value
    else:
        raise ValueError("only number, bool and string parameters can be set from Foxglove")
    return ParamMsg(name=name, value=pv)


class _Listener:
    """The server's callbacks (``foxglove.websocket.ServerListener``), handed to the bridge."""

    def __init__(self, bridge: LiveBridge) -> None:
        self.bridge = bridge

    def on_subscribe(self, client, channel) -> None:
        self.bridge.on_subscribe(client.id, channel.topic)

    def on_unsubscribe(self, client, channel) -> None:
        return None

    def on_client_advertise(self, client, channel) -> None:
        self.bridge.on_client_advertise(client.id, channel)

    def on_client_unadvertise(self, client, client_channel_id: int) -> None:
        self.bridge.on_client_unadvertise(client.id, client_channel_id)

    def on_message_data(self, client, client_channel_id: int, data: bytes) -> None:
        self.bridge.on_message_data(client.id, client_channel_id, data)

    def on_get_parameters(self, client, param_names, request_id=None):
        try:
            return self.bridge.get_parameters(param_names)
        except RuntimeError as exc:
            self.bridge._refuse(str(exc))
            return []

    def on_set_parameters(self, client, parameters, request_id=None):
        try:
            return self.bridge.set_parameters(parameters)
        except RuntimeError as exc:
            self.bridge._refuse(str(exc))
            return []

    def on_parameters_subscribe(self, param_names) -> None:
        return None

    def on_parameters_unsubscribe(self, param_names) -> None:
        return None

    def on_connection_graph_subscribe(self) -> None:
        return None

    def on_connection_graph_unsubscribe(self) -> None:
        return None


# ---------------------------------------------------------------------- entry point
def run(options: LiveOptions, *, stop: threading.Event | None = None) -> LiveStats:
    """Run the bridge until ``stop`` is set (SIGINT/SIGTERM set it); return the counts.

    Raises :class:`LiveError` on bad input (nothing is left running then).
    """
    options.validate()
    stop = stop or threading.Event()
    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, lambda *_: stop.set())
    bridge = LiveBridge(options)
    try:
        watcher = threading.Thread(target=lambda: (stop.wait(), bridge._stop.set()), daemon=True)
        watcher.start()
        bridge.start()
        print(f"synchro-bag live: ws://{options.host}:{bridge.server.port} -> {bridge.node_fqn} "
              f"({len(bridge._channels)} topics; in Foxglove: Open connection -> Foxglove WebSocket)",
              flush=True)
        while not stop.wait(0.2):
            if bridge._stop.is_set():  # the forwarding loop failed (it said why)
                raise LiveError("the bridge stopped")
        return bridge.stats
    except LiveError:
        if stop.is_set():  # a signal during the wait for the node is a normal exit
            return bridge.stats
        raise
    finally:
        bridge.close()
        for sig, handler in old.items():
            signal.signal(sig, handler)
