"""``synchro-bag record``: record the simulation node's topics, whoever drives it.

Used the way ``ros2 bag record`` is (there is no rosbag2 on PyPI)::

    synchro-bag record [-o DIR] [--namespace NS] [TOPIC ...] [--all] [--regex RE]
                       [--exclude RE] [--per-run] [--max-duration S] [--max-bag-size MiB]

* Topics: by default every topic of the contract's table
  (:data:`synchro_msgs_py.topics.TOPICS`) under the namespace, ``/clock`` and
  ``/diagnostics`` included, each with its contract QoS; the named ``TOPIC`` s too
  (relative names are put under the root, as ``ros2 bag record`` does); ``--all`` every
  topic on the graph whose type is installed (its ``ros2msg`` schema is built from the
  installed ``.msg`` files); ``--regex`` the topics whose name matches; ``--exclude``
  leaves out the matching ones (except the contract's). The graph is looked at every
  half second, so topics that appear later are picked up.
* The bag: the recorder of :mod:`synchro_bag.recorder` (exact raw bytes, rosbag2 Jazzy
  MCAP layout, statistics, crash-safe chunks). SIGINT/SIGTERM finish it; after a SIGKILL
  ``synchro-bag recover DIR`` rebuilds it. An existing ``DIR`` is never overwritten.
  ``--max-bag-size`` splits the bag into ``DIR_0.mcap``, ``DIR_1.mcap``, ... which
  ``metadata.yaml`` lists, as rosbag2 does.
* Parameters: the simulation node's ROS parameters are read over its parameter services
  when recording starts (into the manifest: ``parameters`` (the model's), ``mode``,
  ``publish_rate``, ``period_ns``, ``dt_max``, ``control_rate``, ``node_parameters``)
  and at every run boundary (the latched ``run`` topic), as a Metadata record
  ``synchro_parameters_run_NNNNNN`` per run, so ``replay`` and ``analyze`` work on bags
  of any controller.
* ``--per-run``: one bag per run, ``DIR/run_000/``, ``DIR/run_001/``, ... Run N's bag
  begins at the send time (DDS source timestamp) of the ``run`` message N, which the node
  sends before any state of the run (or of its first state, if that comes first). Each
  topic has its own DDS reader, and readers run ahead or behind each other, so messages
  are placed by send time: the bag of a run before stays open for
  :data:`PREVIOUS_OPEN_S` s after the next run began and takes whatever was sent in its
  run's span (several stay open at once when runs are shorter than that); the other
  way round, every message waits :data:`PER_RUN_HOLD_S` s in the writer, so that one sent
  after the boundary that arrives before the boundary is known still goes into the new
  run's bag. Each bag's manifest holds the node's run number (``run_number``).
* On SIGINT/SIGTERM (or ``--max-duration``) the messages sent before that moment that DDS
  still holds for the recorder are taken (until none came for 0.3 s, at most 5 s), later
  ones are not, and the bag is closed.

Exit codes: 0 recorded (stopped by SIGINT/SIGTERM or ``--max-duration``); 2 bad option
or an existing output; 3 a write error (a full disk): one line naming the path and
the OS error, the bag in progress is given up with its complete chunks
(``synchro-bag recover`` once there is room) and recording stops.
"""
from __future__ import annotations

import collections
import re
import signal
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from synchro_msgs_py import topics as ct
from synchro_msgs_py.runs import run_of_frame_id
from synchro_msgs_py.schemas import schema_and_hash
from synchro_sim.params import PARAM_SPECS

from .recorder import Recorder, contract_topics
from .run import PARAMETERS_RECORD_PREFIX, run_of_run_message
from rcl_interfaces.srv import GetParameters, ListParameters
from rclpy.parameter import parameter_value_to_python
from synchro_msgs_py.bag.format import BagExistsError
from synchro_msgs_py.runs import run_frame_id
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from synchro_msgs_py.discovery import default_to_localhost

__all__ = ["RecordOptions", "RecordResult", "record", "EXIT_WRITE_ERROR"]

#: Exit code of a write error (a full disk), for ``synchro-bag record`` and ``synchro-controller``.
EXIT_WRITE_ERROR = 3
_MIB = 1 << 20
#: --per-run: seconds the bag of the run before stays open for its late messages
PREVIOUS_OPEN_S = 2.0
#: --per-run: each message waits this long (s) in the writer, so that one of a next run that
#: arrives before the run boundary is known (another topic's reader was behind) still
#: goes into that run's bag
PER_RUN_HOLD_S = 0.25
#: seconds to look for a simulation node at the start (and for our subscriptions to match it)
NODE_WAIT_S = 10.0
#: on stop: take what DDS holds until nothing came for DRAIN_QUIET_S, at most DRAIN_MAX_S
DRAIN_QUIET_S, DRAIN_MAX_S = 0.3, 5.0


@dataclass(frozen=True)
class RecordOptions:
    """What ``synchro-bag record`` records (see the module docstring)."""

    output: Path | None = None
    namespace: str = ct.NAMESPACE
    topics: tuple[str, ...] = ()
    all_topics: bool = False
    regex: str | None = None
    exclude: str | None = None
    per_run: bool = False
    max_duration_s: float | None = None
    max_bag_size_mib: float | None = None
    sim_node: str = "simulation_node"
    discovery_period_s: float = 0.5

    def __post_init__(self) -> None:
        for name in ("regex", "exclude"):
            val = getattr(self, name)
            if val is not None:
                try:
                    re.compile(val)
                except re.error as exc:
                    raise ValueError(f"--{name} {val[:80]!r} is not a regular expression: {exc}") from None
        if self.max_duration_s is not None and not (self.max_duration_s > 0):
            raise ValueError(f"--max-duration must be > 0 s, got {self.max_duration_s!r}")
        if self.max_bag_size_mib is not None and not (self.max_bag_size_mib > 0):
            raise ValueError(f"--max-bag-size must be > 0 MiB, got {self.max_bag_size_mib!r}")
        for t in self.topics:
            if not t or any(c.isspace() for c in t):
                raise ValueError(f"topic {t[:80]!r} is not a topic name")

    @property
    def max_file_size(self) -> int | None:
        return None if self.max_bag_size_mib is None else max(1, int(self.max_bag_size_mib * _MIB))

    @property
    def named(self) -> set[str]:
        return {t if t.startswith("/") else f"/{t}" for t in self.topics}

    def wants(self, name: str) -> bool:
        """Whether a topic found on the graph (not of the contract) is to be recorded."""
        if self.exclude is not None and re.search(self.exclude, name):
            return False
        if name in self.named or self.all_topics:
            return True
        return self.regex is not None and re.search(self.regex, name) is not None


@dataclass
class RecordResult:
    """What was recorded: the bags, why it stopped, a write error if one ended it."""

    bags: list[Path] = field(default_factory=list)
    messages: int = 0
    reason: str = ""
    write_error: OSError | None = None
    skipped_types: dict[str, str] = field(default_factory=dict)  # topic -> type not installed

    def text(self) -> str:
        lines = [f"recorded {self.messages} messages into {len(self.bags)} bag(s) ({self.reason})"]
        lines += [f"  {b}" for b in self.bags]
        lines += [f"  not recorded: {t} ({ty}: type not installed)" for t, ty in sorted(self.skipped_types.items())]
        return "\n".join(lines)


def default_output() -> Path:
    """``rosbag2_YYYY_MM_DD-HH_MM_SS`` in the current folder, as ``ros2 bag record`` names it."""
    return Path(time.strftime("rosbag2_%Y_%m_%d-%H_%M_%S"))


def run_of_joint_states(raw: bytes) -> int | None:
    """The run number in a raw ``sensor_msgs/JointState``'s ``header.frame_id`` (None: none).

    CDR: 4-byte encapsulation, stamp (int32 sec, uint32 nanosec), then the frame id as
    a uint32 length (with its NUL) and the characters.
    """
    if len(raw) < 16:
        return None
    endian = "<" if raw[1] & 1 else ">"
    (n,) = struct.unpack_from(endian + "I", raw, 12)
    if n < 1 or 16 + n > len(raw):
        return None
    return run_of_frame_id(bytes(raw[16:16 + n - 1]).decode("ascii", "replace"))


class _NodeParameters:
    """The simulation node's parameters, over its list/get parameter services (asynchronous)."""

    def __init__(self, node, fqn: str):

        self.fqn = fqn
        self._list = node.create_client(ListParameters, f"{fqn}/list_parameters")
        self._get = node.create_client(GetParameters, f"{fqn}/get_parameters")

    def ready(self) -> bool:
        return self._list.service_is_ready() and self._get.service_is_ready()

    def read(self, done: Callable[[dict[str, Any]], None]) -> bool:
        """Read every parameter; ``done({name: value})`` from the executor when known.
        False when the services are not there (nothing is asked)."""

        if not self.ready():
            return False

        def got_names(fut) -> None:
            res = fut.result()
            if res is None:
                return
            names = list(res.result.names)
            req = GetParameters.Request()
            req.names = names

            def got_values(fut2) -> None:
                r = fut2.result()
                if r is not None and len(r.values) == len(names):
                    done({n: parameter_value_to_python(v) for n, v in zip(names, r.values)})

            self._get.call_async(req).add_done_callback(got_values)

        self._list.call_async(ListParameters.Request()).add_done_callback(got_names)
        return True


def manifest_from_parameters(values: dict[str, Any]) -> dict[str, Any]:
    """Manifest fields the bag tools use, from the node's parameter values."""
    names = [s.name for s in PARAM_SPECS]
    out: dict[str, Any] = {"node_parameters": dict(values)}
    model = {n: float(values[n]) for n in names if isinstance(values.get(n), (int, float))}
    # the string parameters (layout) as they are
    model.update({s.name: values[s.name] for s in PARAM_SPECS if s.is_choice and isinstance(values.get(s.name), str)})
    if model:
        out["parameters"] = model
    for key in ("mode", "publish_rate", "dt_max", "control_rate"):
        if key in values:
            out[key] = values[key]
    rate = values.get("publish_rate")
    if isinstance(rate, (int, float)) and rate > 0:
        out["period_ns"] = int(round(1e9 / float(rate)))
    return out


class BagRecorder:
    """``synchro-bag record`` on an rclpy node: topic selection, discovery, per-run bags."""

    def __init__(self, options: RecordOptions, node, *, say: Callable[[str], None] = print):
        self.o = options
        self.node = node
        self.say = say
        self.out = Path(options.output) if options.output is not None else default_output()
        ns = options.namespace.strip("/")
        self.run_topic = ct.resolve(ct.RUN, ns)
        self.js_topic = ct.resolve(ct.JOINT_STATES, ns)
        fqn = options.sim_node if options.sim_node.startswith("/") else (
            f"/{ns}/{options.sim_node}" if ns else f"/{options.sim_node}")
        self.params = _NodeParameters(node, fqn)
        self.node_values: dict[str, Any] = {}
        max_file = options.max_file_size
        chunk = None if max_file is None else max(64 * 1024, min(768 * 1024, max_file // 4))
        kw = {} if chunk is None else {"chunk_size": chunk}
        # subscriptions come in start(), with the bag: a latched message (run, phase) comes
        # as soon as one matches, and must find the bag open
        if options.per_run:  # a next run's message that DDS delivers before its run boundary
            kw["hold_s"] = PER_RUN_HOLD_S
        self.rec = Recorder(node, namespace=ns, contract=False, **kw)
        self.ns = ns
        self.result = RecordResult()
        self.run_number: int | None = None
        self.index = 0
        self.pending_reads = 0     # parameter reads asked for and not answered yet
        #: --per-run: since when each bag of a run before is kept open (oldest first)
        self.previous_open_since: collections.deque[float] = collections.deque()
        self.asked: set[int] = set()                  # runs whose parameters were asked for
        self.written: set[int] = set()                # runs whose parameters are in a bag
        self.sent_of: dict[int, int] = {}             # send time of each run's begin
        self.by_run: dict[int, dict[str, Any]] = {}   # their parameters, once read

    # ------------------------------------------------------------------ bags
    def bag_dir(self) -> Path:
        return self.out / f"run_{self.index:03d}" if self.o.per_run else self.out

    def manifest(self) -> dict[str, Any]:
        man: dict[str, Any] = {"recorder": "synchro-bag record", "command_line": " ".join(sys.argv),
                               "namespace": self.o.namespace, "simulation_node": self.params.fqn}
        if self.node_values and not (self.o.per_run and self.index):
            man.update(manifest_from_parameters(self.node_values))
        # a later per-run bag gets its run's parameters in its synchro_parameters_run_N
        # record (read when the run began), not those of the run before
        if self.run_number is not None:
            man["run_number"] = self.run_number
        if self.o.per_run:
            man["run"] = f"run_{self.index:03d}"
        return man

    def start(self) -> None:
        """Open the first bag (refused when the output exists), then subscribe to the contract."""
        if self.o.per_run:
            if self.out.exists():

                raise BagExistsError(f"refusing to overwrite: {str(self.out)!r} already exists")
            self.out.mkdir(parents=True)
        self._open()
        for name, type_name, contract_name in contract_topics(self.ns):
            self.rec.subscribe(name, type_name, contract_name=contract_name)
        self.rec.add_gate(self.run_topic, self._on_run_message)
        if self.o.per_run:
            self.rec.add_gate(self.js_topic, self._on_joint_states)

    def _open(self) -> None:
        path = self.bag_dir()
        self.rec.start_bag(path, manifest=self.manifest(), max_file_size=self.o.max_file_size,
                           custom_data={"synchro.recorder": "synchro-bag record"})
        self.result.bags.append(path)

    def stop(self, *, interrupted: bool, reason: str) -> None:
        """Close the bag in progress (a write error is kept in ``result.write_error``)."""
        if not self.rec.recording:
            return
        while self.previous_open_since:
            self.close_previous()
        try:
            summary = self.rec.stop_bag(interrupted=interrupted, reason=reason)
            self.result.messages += summary.message_count
        except OSError as exc:
            self.result.write_error = self.result.write_error or exc
        if self.rec.write_error is not None and self.result.write_error is None:
            self.result.write_error = self.rec.write_error

    def _on_run_message(self, raw: bytes, info) -> None:
        """The latched run topic: a run began; read the node's parameters for it. With
        --per-run, the next bag begins at this message's send time."""
        n = run_of_run_message(raw)
        if n is None or n in self.asked:
            return
        self.asked.add(n)
        self.pending_reads += 1
        if not self.params.read(lambda values, n=n: self._got_parameters(n, values)):
            self.pending_reads -= 1
        sent = int(info.get("source_timestamp", 0) or 0) or time.time_ns()
        if self.o.per_run and n == self.run_number and sent < self.sent_of.get(n, sent) and self.index:
            # one of the run's states came first and began its bag: the run began earlier
            self.rec.move_boundary(sent)
            self.sent_of[n] = sent
        self.sent_of.setdefault(n, sent)
        if self.o.per_run:
            self._boundary(n, sent)
        else:
            self.run_number = n

    def _on_joint_states(self, raw: bytes, info) -> None:
        """--per-run: a state of a later run also begins its bag (if its run message is late)."""
        n = run_of_joint_states(raw)
        if n is not None and n != self.run_number:
            sent = int(info.get("source_timestamp", 0) or 0) or time.time_ns()
            self.sent_of.setdefault(n, sent)
            self._boundary(n, sent)

    def _boundary(self, n: int, sent_ns: int) -> None:
        """--per-run: run ``n`` began at send time ``sent_ns``: its own bag from there on."""
        if self.run_number is None:  # the first run seen: the bag already open is its
            self.run_number = n
            self._write_parameters(n)
            return
        if n <= self.run_number or self.result.write_error is not None:
            return
        # the bags before stay open (each for PREVIOUS_OPEN_S): a lagging reader may still
        # hold messages of a run two or more boundaries back when runs are short
        self.index += 1
        self.run_number = n
        path = self.bag_dir()
        try:
            self.rec.rotate_bag(path, boundary_ns=sent_ns or time.time_ns(), manifest=self.manifest(),
                                max_file_size=self.o.max_file_size,
                                custom_data={"synchro.recorder": "synchro-bag record"})
        except OSError as exc:
            self.result.write_error = exc
            return
        self.result.bags.append(path)
        self.previous_open_since.append(time.monotonic())
        self._write_parameters(n)

    def close_previous(self) -> None:
        """Close the oldest bag of a run before (it took the late messages sent in its span)."""
        if not self.previous_open_since:
            return
        self.previous_open_since.popleft()
        try:
            summary = self.rec.close_previous(reason="the next run began")
            if summary is not None:
                self.result.messages += summary.message_count
        except OSError as exc:
            self.result.write_error = self.result.write_error or exc

    def _got_parameters(self, number: int, values: dict[str, Any]) -> None:
        self.pending_reads -= 1
        self.node_values = values
        self.by_run[number] = {"run_number": number, **manifest_from_parameters(values)}
        if not self.o.per_run or number <= (self.run_number if self.run_number is not None else -1):
            self._write_parameters(number)

    def _write_parameters(self, number: int) -> None:

        rec = self.by_run.get(number)
        if rec is not None and number not in self.written:
            self.written.add(number)
            # into the bag of that run, also when it is the one kept open for late messages
            self.rec.add_metadata(PARAMETERS_RECORD_PREFIX + run_frame_id(number), rec,
                                  sent_ns=self.sent_of.get(number) if self.o.per_run else None)

    # ------------------------------------------------------------------ discovery
    def node_matched(self) -> bool:
        """Our subscriptions to the node's states and run topic have matched its publishers."""
        return self.rec.publisher_count(self.js_topic) >= 1 and self.rec.publisher_count(self.run_topic) >= 1

    def discover(self) -> None:
        """Subscribe to the wanted topics now on the graph (types not installed are noted)."""
        known = {name for name, _t, _c in self.rec.topics}
        for name, types in self.node.get_topic_names_and_types():
            if name in known or name in self.result.skipped_types or not types:
                continue
            if not self.o.wants(name):
                continue
            type_name = types[0]
            try:
                schema_and_hash(type_name)
                self.rec.subscribe(name, type_name)
            except Exception:  # noqa: BLE001 - no .msg or no Python class: cannot be recorded
                self.result.skipped_types[name] = type_name
                self.say(f"synchro-bag: not recording {name}: type {type_name} is not installed")


def record(options: RecordOptions, *, stop: threading.Event | None = None,
           say: Callable[[str], None] = print) -> RecordResult:
    """Record until ``stop`` is set, SIGINT/SIGTERM, or ``--max-duration``."""


    stop = stop if stop is not None else threading.Event()
    reason = {"why": "stopped"}
    installed = {}
    if threading.current_thread() is threading.main_thread():
        def handler(signum, _frame) -> None:
            reason["why"] = signal.Signals(signum).name
            stop.set()

        for s in (signal.SIGINT, signal.SIGTERM):
            installed[s] = signal.signal(s, handler)
    owns = not rclpy.ok()
    if owns:
        default_to_localhost()
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("synchro_bag_record", start_parameter_services=False)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    br = None
    try:
        br = BagRecorder(options, node, say=say)
        # the node's parameters for the first manifest, if it is there already (discovery of a
        # running node can take one announcement period, 3 s, when the first ones were missed)
        deadline = time.monotonic() + NODE_WAIT_S
        while not br.params.ready() and time.monotonic() < deadline and not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
        if br.params.ready():
            got: list = []
            br.params.read(got.append)
            deadline = time.monotonic() + 2.0
            while not got and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
            if got:
                br.node_values = got[0]
        br.start()  # before our subscriptions match: the latched topics come at the match
        if br.params.ready():  # the node is there: let our subscriptions match its publishers
            deadline = time.monotonic() + NODE_WAIT_S
            while not br.node_matched() and time.monotonic() < deadline and not stop.is_set():
                executor.spin_once(timeout_sec=0.05)
        say(f"synchro-bag: recording into {br.out} (Ctrl-C to stop)")
        matched = False
        t0 = time.monotonic()
        next_look = 0.0
        while not stop.is_set():
            now = time.monotonic()
            if not matched and br.node_matched():
                matched = True
                say(f"synchro-bag: matched {br.js_topic} and {br.run_topic} of the simulation node")
            if now >= next_look:
                br.discover()
                next_look = now + options.discovery_period_s
            if options.max_duration_s is not None and now - t0 >= options.max_duration_s:
                reason["why"] = f"--max-duration {options.max_duration_s:g} s"
                break
            while br.previous_open_since and now - br.previous_open_since[0] > PREVIOUS_OPEN_S:
                br.close_previous()
            if br.rec.write_error is not None or br.result.write_error is not None:
                reason["why"] = "write error"
                break
            executor.spin_once(timeout_sec=0.05)
        # what DDS still holds from before the stop (readers can lag behind each other), and
        # the parameters of the last run boundary: until none came for DRAIN_QUIET_S (bounded)
        br.rec.cutoff_ns = time.time_ns()
        deadline = time.monotonic() + DRAIN_MAX_S
        quiet_since, seen = time.monotonic(), -1
        while time.monotonic() < deadline and br.result.write_error is None:
            executor.spin_once(timeout_sec=0.02)
            now = time.monotonic()
            total = sum(s.recorded for s in br.rec.stats.values())
            if total != seen:
                seen, quiet_since = total, now
            elif now - quiet_since >= DRAIN_QUIET_S and br.pending_reads <= 0:
                break
        # Ctrl-C is how a recording ends (as with ros2 bag record): a complete bag
        br.stop(interrupted=False, reason=reason["why"])
        br.result.reason = reason["why"]
        return br.result
    finally:
        if br is not None:
            br.rec.close()
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        if owns:
            rclpy.try_shutdown()
        for s, h in installed.items():
            signal.signal(s, h)
