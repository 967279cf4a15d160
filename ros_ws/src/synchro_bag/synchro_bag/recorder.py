"""Records topics into rosbag2 bags: raw subscriptions, a writer thread.

The one recorder of the project: ``synchro-bag record`` (:mod:`synchro_bag.record`)
and ``synchro-controller`` both record through it. By default it subscribes to every
topic of the contract's table (:data:`synchro_msgs_py.topics.TOPICS`, resolved under the
namespace, ``/clock`` and ``/diagnostics`` included); :meth:`Recorder.subscribe` adds any
other topic of an installed type, also while recording (a topic that appears later).

Each topic has one ``raw=True`` subscription, so what goes into the bag is exactly the
CDR bytes that came over the wire. The subscription callback (executor thread) stamps
the receive time (``log_time``, wall clock, as ``ros2 bag record``), takes the DDS
source timestamp as ``publish_time`` and the publisher's sequence number, hands the
tuple to a bounded queue without waking the writer thread and returns; the writer
thread owns the :class:`~synchro_msgs_py.bag.BagWriter` and drains the queue at least
every :data:`WRITER_PERIOD` s. When the queue is
full the callback waits for room (back-pressure) instead of dropping: every wait is
counted (``blocked``).

A topic's channel is created when its first message of the bag arrives, with the QoS
profiles its publishers offer at that moment (from the ROS graph, as ``ros2 bag record``
records them); a topic without a message gets its channel at the end of the bag, with
what is offered then: nothing (``[]``) when it has no publisher.

What cannot be written (a failed write, a channel that could not be created, a failed
flush) is counted per bag: ``dropped`` messages that are not in the bag, ``errors``
failed operations, the first ``error_messages``. A bag with errors is closed with
status ``failed`` and these counts in its ``synchro_run_status`` record.

Gaps in a publisher's sequence numbers (messages DDS lost before they reached us) are
counted per topic (``gaps``) only where they mean something: rclpy 7.1 does not say
which publisher sent a message, so a topic that had more than one matched publisher
(at the start of the bag, at its first message or at the end) or whose sequence
numbers went backwards reports ``gaps`` as ``None`` (unknown).

Other parts of the process can listen to the same subscriptions
(:meth:`Recorder.add_listener`): the controller deserializes ``joint_states`` and
``internal`` from these bytes, so each message is taken from DDS once.

Memory is bounded: the queue holds at most ``queue_size`` messages and the writer one
chunk (768 KiB by default); a chunk also goes to disk at least every
``flush_interval`` seconds, which bounds what a SIGKILL can lose.

:meth:`Recorder.start_bag` and :meth:`Recorder.stop_bag` are called from the thread that
spins the node's executor.
"""
from __future__ import annotations

import collections
import math
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

from synchro_msgs_py import qos as cqos
from synchro_msgs_py import bag as rb
from synchro_msgs_py import topics as ct
from synchro_msgs_py.provenance import package_versions
from synchro_sim.phases import PHASE_TABLE_VERSION
from .run import recorded_layout
from synchro_msgs_py.schemas import schema_and_hash
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

__all__ = ["Recorder", "TopicStats", "contract_topics", "process_versions"]


_VERSIONS: dict[str, str] = {}


def process_versions() -> dict[str, str]:
    """:func:`~synchro_msgs_py.provenance.package_versions` of this process, looked up once:
    the installed distributions and two ``git`` commands took 40-100 ms, which every bag
    paid; the code that runs was loaded when the process started, so its first look is
    the one that describes it. (A process forked after a look inherits it.)"""
    if not _VERSIONS:
        _VERSIONS.update(package_versions())
    return dict(_VERSIONS)


def contract_topics(namespace: str = ct.NAMESPACE) -> list[tuple[str, str, str]]:
    """``(resolved name, type, contract name)`` of every topic of the contract."""
    return [(ct.resolve(t.name, namespace), t.type, t.name) for t in ct.TOPICS]


@dataclass
class TopicStats:
    received: int = 0          # callbacks since the process started
    recorded: int = 0          # handed to the current bag
    gaps: int = 0              # missing publisher sequence numbers (current bag)
    last_seq: int | None = None
    max_publishers: int = 0    # most matched publishers seen (bag start, first message, end)
    reordered: bool = False    # a sequence number did not increase: not one publisher

    def reset(self) -> None:
        self.recorded = self.gaps = self.max_publishers = 0
        self.last_seq = None
        self.reordered = False

    @property
    def gaps_or_unknown(self) -> int | None:
        """``gaps``, or ``None`` when the sequence numbers are not one publisher's."""
        if self.recorded and (self.max_publishers > 1 or self.reordered):
            return None
        return self.gaps


_MSG, _TOPIC, _OPEN, _CLOSE, _STOP, _META, _ROTATE, _CLOSE_PREV, _REBOUND = range(9)
#: Longest the writer sleeps (s): messages are handed over without waking it (see _HandOff)
WRITER_PERIOD = 0.02


class _HandOff(queue.Queue):
    """The hand-over queue. Waking the writer thread for every message (five a lockstep
    tick) cost more than writing them: messages are put quietly and the writer takes
    them all when it next looks, at most :data:`WRITER_PERIOD` later; anything else (bag
    opens and closes, metadata) and a put that has to wait for room wake it at once."""

    def put_quiet(self, item) -> bool:
        """Put ``item`` without waking the writer; False (nothing put) when the queue is full."""
        with self.mutex:
            if 0 < self.maxsize <= self._qsize():
                return False
            self._put(item)  # (nobody joins this queue: no unfinished-task count)
            return True


#: error messages kept per bag (the counts are complete)
MAX_ERROR_MESSAGES = 10


class Recorder:
    """Raw subscriptions on ``node`` to every contract topic, recorded on demand.

    Parameters
    ----------
    node : rclpy.node.Node
        Node to create the subscriptions on (spun by the caller's executor).
    namespace : str
        Namespace of the simulation node's topics.
    queue_size : int
        Bound of the hand-over queue (messages).
    flush_interval : float
        Seconds after which a partly filled chunk is written out anyway.
    chunk_size : int
        MCAP chunk size in bytes.
    """

    def __init__(self, node, *, namespace: str = ct.NAMESPACE, queue_size: int = 20000,
                 flush_interval: float = 1.0, chunk_size: int = rb.DEFAULT_CHUNK_SIZE,
                 depth: int = 1000, contract: bool = True, hold_s: float = 0.0):
        self.node = node
        #: how long the writer holds each message before it writes it (``--per-run``): a
        #: message of the next run that DDS delivers before the run boundary is known still
        #: goes into the next run's bag
        self.hold_s = float(hold_s)
        self.chunk_size = int(chunk_size)
        self.flush_interval = float(flush_interval)
        self.depth = int(depth)
        self.topics: list[tuple[str, str, str]] = []
        self.stats: dict[str, TopicStats] = {}
        self._listeners: dict[str, list[Callable[[bytes, dict], None]]] = {}
        self._gates: dict[str, list[Callable[[bytes, dict], None]]] = {}
        self._queue = _HandOff(maxsize=int(queue_size))
        self.queue_size = int(queue_size)
        self.blocked = 0           # callbacks that had to wait for queue room
        self.max_queue = 0         # deepest the queue has been
        # per bag, updated by the writer thread (read them after stop_bag)
        self.dropped = 0           # messages handed to the writer that are not in the bag
        self.errors = 0            # failed bag operations (writes, channels, flushes)
        self.error_messages: list[str] = []
        #: the first OS error (a full disk) of the current/last bag: its bag is given up
        self.write_error: OSError | None = None
        #: when set (ns, source time): messages sent after it are not recorded any more (a
        #: stopping recorder takes what DDS still holds from before, not the new ones)
        self.cutoff_ns: int | None = None
        self._bag: rb.BagWriter | None = None
        self._recording = False
        self._channel_made: set[str] = set()   # topics of the current bag with a channel
        self._type_of: dict[str, str] = {}
        self._thread = threading.Thread(target=self._writer_loop, name="synchro-bag-writer",
                                        daemon=True)
        self._thread.start()
        self._subs: dict = {}
        if contract:
            for name, type_name, contract_name in contract_topics(namespace):
                self.subscribe(name, type_name, contract_name=contract_name)

    def subscribe(self, name: str, type_name: str, *, contract_name: str | None = None,
                  qos=None) -> None:
        """Record topic ``name`` (resolved) of type ``type_name`` from now on.

        A contract topic gets its contract QoS; any other the QoS its publishers offer
        now (reliable unless one offers best effort, transient local when all do), as
        ``ros2 bag record`` adapts it. Call it from the thread that spins the executor.
        """

        if name in self._subs:
            return
        if contract_name is not None:
            spec = cqos.qos_spec(contract_name)
            profile = spec.to_profile()
            profile.depth = max(spec.depth, self.depth)  # a deep reader queue absorbs stalls
            msg_cls = ct.topic_spec(contract_name).msg_class
        else:
            profile = qos if qos is not None else self._adapted_qos(name)
            msg_cls = ct._import_interface(type_name)
        self.topics.append((name, type_name, contract_name or ""))
        self.stats[name] = TopicStats()
        self._listeners[name] = []
        self._gates[name] = []
        self._type_of[name] = type_name
        # no default QoS-event handlers: each would be one more entity in every wait
        self._subs[name] = self.node.create_subscription(
            msg_cls, name, self._make_callback(name), profile, raw=True,
            event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))
        if self._recording:
            self._note_publishers(name)

    def _adapted_qos(self, name: str):

        infos = self.node.get_publishers_info_by_topic(name)
        best_effort = any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos)
        latched = bool(infos) and all(
            i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
        return QoSProfile(
            depth=self.depth,
            reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)

    # ------------------------------------------------------------------ listeners
    def add_listener(self, topic: str, fn: Callable[[bytes, dict], None]) -> None:
        """Call ``fn(raw_bytes, message_info)`` for every message on ``topic`` (resolved)."""
        self._listeners[topic].append(fn)

    def add_gate(self, topic: str, fn: Callable[[bytes, dict], None]) -> None:
        """Call ``fn(raw_bytes, message_info)`` for every message on ``topic`` *before* it is
        recorded: ``fn`` may start the next bag (``--per-run``) so the message goes into it."""
        self._gates[topic].append(fn)

    def _make_callback(self, topic: str):
        stats = self.stats[topic]
        listeners = self._listeners[topic]
        gates = self._gates[topic]
        q = self._queue
        now = time.time_ns

        def _cb(raw: bytes, info: dict) -> None:
            t = now()
            stats.received += 1
            for fn in gates:
                fn(raw, info)
            src = int(info.get("source_timestamp", 0) or 0) or t
            if self._recording and (self.cutoff_ns is None or src <= self.cutoff_ns):
                if topic not in self._channel_made:
                    self._make_channel(topic)
                seq = int(info.get("publication_sequence_number", 0) or 0)
                last = stats.last_seq
                if last is not None:
                    if seq > last + 1:
                        stats.gaps += seq - last - 1
                    elif seq <= last:
                        stats.reordered = True
                stats.last_seq = seq
                item = (_MSG, topic, raw, t, src, seq)
                if not q.put_quiet(item):
                    self.blocked += 1
                    q.put(item)
                stats.recorded += 1
                n = q.qsize()
                if n > self.max_queue:
                    self.max_queue = n
            for fn in listeners:
                fn(raw, info)

        return _cb

    # ------------------------------------------------------------------ bags
    def offered_qos(self, topic: str) -> tuple[rb.QosProfile, ...]:
        """QoS the publishers of ``topic`` offer now (from the graph; empty when none)."""
        try:
            infos = self.node.get_publishers_info_by_topic(topic)
        except Exception:  # noqa: BLE001 - graph unavailable (shutdown): nothing known
            infos = []
        return tuple(rb.QosProfile.from_rclpy(i.qos_profile) for i in infos)

    def subscriptions(self) -> list:
        """The recorder's subscriptions (for a :class:`~synchro_bag.raw_wait.RawWait` that
        takes their messages instead of an executor)."""
        return list(self._subs.values())

    def publisher_count(self, topic: str) -> int:
        """Publishers matched with our subscription to ``topic`` (resolved name)."""
        return self._subs[topic].get_publisher_count()

    def _note_publishers(self, topic: str) -> None:
        st = self.stats[topic]
        st.max_publishers = max(st.max_publishers, self.publisher_count(topic))

    def _spec_now(self, topic: str) -> rb.TopicMetadata:
        return rb.TopicMetadata(topic, self._type_of[topic], self.offered_qos(topic))

    def _make_channel(self, topic: str) -> None:
        """First message of ``topic`` in this bag: its channel, with what is offered now."""
        self._channel_made.add(topic)
        self._note_publishers(topic)
        self._queue.put((_TOPIC, self._spec_now(topic)))

    def start_bag(self, bag_dir: str | Path, *, manifest: Mapping[str, Any] | None = None,
                  custom_data: Mapping[str, str] | None = None,
                  max_file_size: int | None = None) -> rb.BagWriter:
        """Open a new bag (refused if it exists) and start recording into it.

        ``max_file_size`` (bytes): split the bag into numbered files of about that size.
        An OS error (a full disk) while opening it is raised here, naming the path.
        """
        if self._recording:
            raise RuntimeError("a bag is already being recorded")
        man = dict(manifest or {})
        if "package_versions" not in man:  # provenance: the writer takes it as given
            man["package_versions"] = process_versions()
        man.setdefault("phase_table_version", PHASE_TABLE_VERSION)  # what the phase labels mean
        man.setdefault("layout", recorded_layout(man))  # which synchronizer the run simulated
        bag = rb.BagWriter(bag_dir, manifest=man, custom_data=custom_data,
                           chunk_size=self.chunk_size, schemas=schema_and_hash,
                           max_file_size=max_file_size)
        for name, st in self.stats.items():
            st.reset()
            self._note_publishers(name)
        self._channel_made = set()
        self._queue.put((_OPEN, bag))
        self._bag = bag
        self._recording = True
        return bag

    def add_metadata(self, name: str, values: Mapping[str, Any], *, sent_ns: int | None = None) -> None:
        """Write a Metadata record into the current bag, in order with its messages (into the
        bag :meth:`rotate_bag` kept open when ``sent_ns`` lies before the boundary)."""
        if self._recording:
            self._queue.put((_META, name, dict(values), time.time_ns() if sent_ns is None else int(sent_ns)))

    @property
    def recording(self) -> bool:
        return self._recording

    def recorded(self, topic: str) -> int:
        """Messages of ``topic`` handed to the current (or last) bag."""
        return self.stats[topic].recorded

    def stop_bag(self, *, interrupted: bool = False, reason: str = "",
                 status: Mapping[str, Any] | None = None, timeout: float = 60.0) -> rb.BagSummary:
        """Stop recording, let the writer drain the queue, close the bag; its summary."""
        if not self._recording:
            raise RuntimeError("no bag is being recorded")
        self._recording = False
        for name in self.stats:
            self._note_publishers(name)
        # every topic of the contract is in the bag; one without messages with what is
        # offered at the end (nothing, when it has no publisher)
        late = [self._spec_now(t) for t, _type, _c in self.topics if t not in self._channel_made]
        done = threading.Event()
        result: list = []
        self._queue.put((_CLOSE, dict(interrupted=interrupted, reason=reason, status=status),
                         late, done, result))
        if not done.wait(timeout):
            raise TimeoutError(f"bag writer did not finish within {timeout:g} s")
        self._bag = None
        if isinstance(result[0], BaseException):
            raise result[0]
        return result[0]

    def counts(self) -> dict[str, dict[str, int | None]]:
        """Per-topic ``recorded`` and ``gaps`` (``None``: unknown) of the current/last bag."""
        return {t: {"recorded": s.recorded, "gaps": s.gaps_or_unknown}
                for t, s in self.stats.items()}

    def close(self) -> None:
        """Close an open bag as interrupted and stop the writer thread."""
        if self._recording:
            try:
                self.stop_bag(interrupted=True, reason="recorder closed")
            except Exception as exc:  # noqa: BLE001 - keep shutting down
                self.note_error(f"close: {exc}")
        self._queue.put((_STOP,))
        self._thread.join(timeout=10)

    def note_error(self, text: str) -> None:
        """Count a failed bag operation (kept with the first messages)."""
        self.errors += 1
        if len(self.error_messages) < MAX_ERROR_MESSAGES:
            self.error_messages.append(text)

    # ------------------------------------------------------------------ writer thread
    def rotate_bag(self, bag_dir: str | Path, *, boundary_ns: int,
                   manifest: Mapping[str, Any] | None = None,
                   custom_data: Mapping[str, str] | None = None,
                   max_file_size: int | None = None) -> rb.BagWriter:
        """Go on in a new bag from the source time ``boundary_ns`` on (``--per-run``).

        DDS readers of different topics can be ahead or behind each other, so the current
        bag stays open: a message sent before ``boundary_ns`` that is still to come goes
        there, everything else into the new bag, until :meth:`close_previous`. Bags kept
        open this way stay open together (runs can be shorter than a lagging reader's
        backlog): a message goes into the one whose span of send times holds it.
        """
        if not self._recording:
            raise RuntimeError("no bag is being recorded")
        man = dict(manifest or {})
        if "package_versions" not in man:
            man["package_versions"] = process_versions()
        bag = rb.BagWriter(bag_dir, manifest=man, custom_data=custom_data,
                           chunk_size=self.chunk_size, schemas=schema_and_hash,
                           max_file_size=max_file_size)
        for st in self.stats.values():
            st.last_seq = None
        self._channel_made = set()
        self._queue.put((_ROTATE, bag, int(boundary_ns)))
        self._bag = bag
        return bag

    def move_boundary(self, boundary_ns: int) -> None:
        """An earlier source time for the boundary of the last :meth:`rotate_bag`: the run's own
        announcement came after one of its states. Held messages (``hold_s``) sent from
        there on go into the new bag."""
        self._queue.put((_REBOUND, int(boundary_ns)))

    def close_previous(self, *, reason: str = "", timeout: float = 60.0) -> rb.BagSummary | None:
        """Close the oldest bag :meth:`rotate_bag` kept open (None when there is none)."""
        done = threading.Event()
        result: list = []
        self._queue.put((_CLOSE_PREV, reason, done, result))
        if not done.wait(timeout):
            raise TimeoutError(f"bag writer did not finish within {timeout:g} s")
        if result and isinstance(result[0], BaseException):
            raise result[0]
        return result[0] if result else None

    def _writer_loop(self) -> None:
        bag: rb.BagWriter | None = None
        start = -math.inf   # the send time the current bag begins at (rotate_bag's boundary)
        # after rotate_bag: the bags before, still open for what was sent in their span,
        # [begin send time, bag], oldest first; each ends where the next one begins
        kept: list[list] = []
        specs: dict[str, rb.TopicMetadata] = {}   # channel of each topic, for the other bag
        last_flush = time.monotonic()
        dirty = False
        get = self._queue.get
        hold = self.hold_s
        held: collections.deque = collections.deque()   # (arrival, message item), oldest first

        def target_of(sent_ns: int) -> rb.BagWriter | None:
            if not kept or sent_ns >= start:
                return bag
            for i in range(len(kept) - 1, 0, -1):
                if sent_ns >= kept[i][0]:
                    return kept[i][1]
            return kept[0][1]   # sent before every boundary still known: the oldest open

        def write(item) -> None:
            nonlocal dirty
            target = target_of(item[4])
            try:
                if target is None:
                    raise RuntimeError("no bag open")
                if item[1] not in target.topics and item[1] in specs and target.failed is None:
                    target.add_topic(specs[item[1]])
                target.write(item[1], item[2], item[3], item[4], item[5])
                dirty = True
            except Exception as exc:  # noqa: BLE001 - counted, the run is failed
                self.dropped += 1
                if target is None or target.failed is None:
                    self._failed(target, f"write {item[1]}", exc)

        def release(until: float) -> None:
            while held and held[0][0] <= until:
                write(held.popleft()[1])

        while True:
            try:
                item = get(timeout=min(WRITER_PERIOD, max(1e-3, held[0][0] + hold - time.monotonic()))
                           if held else WRITER_PERIOD)
            except queue.Empty:
                item = None
            now = time.monotonic()
            release(now - hold)
            if item is not None:
                kind = item[0]
                if kind not in (_MSG, _ROTATE, _REBOUND, _CLOSE_PREV):
                    release(math.inf)   # everything else keeps its place among the messages
                if kind == _MSG:
                    if hold > 0:
                        held.append((now, item))
                    else:
                        write(item)
                elif kind == _TOPIC:
                    specs[item[1].name] = item[1]
                    if bag is not None and item[1].name not in bag.topics:
                        self._add_topic(bag, item[1])
                elif kind == _ROTATE:
                    kept.append([start, bag])
                    bag, start = item[1], item[2]
                elif kind == _REBOUND:
                    start = min(start, item[1])
                elif kind == _CLOSE_PREV:
                    _, reason, done, result = item
                    if kept:
                        oldest = kept[0][1]
                        # what the oldest takes; a held message sent later may belong to a
                        # later run, whose boundary may still be to come
                        later = collections.deque()
                        for entry in held:
                            if target_of(entry[1][4]) is oldest:
                                write(entry[1])
                            else:
                                later.append(entry)
                        held = later
                        try:
                            result.append(oldest.close(reason=reason, status=self._status_with_errors(None)))
                        except BaseException as exc:  # noqa: BLE001 - hand it to the caller
                            result.append(exc)
                        del kept[0]
                    done.set()
                elif kind == _META:
                    target = target_of(item[3])
                    try:
                        if target is None:
                            raise RuntimeError("no bag open")
                        target.add_metadata(item[1], item[2])
                    except Exception as exc:  # noqa: BLE001 - counted, the run is failed
                        if target is None or target.failed is None:
                            self._failed(target, f"metadata {item[1]}", exc)
                elif kind == _OPEN:
                    bag, start = item[1], -math.inf
                    last_flush, dirty = now, False
                    self.dropped, self.errors, self.error_messages = 0, 0, []
                    self.write_error = None
                elif kind == _CLOSE:
                    _, kw, late, done, result = item
                    for _start, older in kept:
                        self._close_quietly(older, kw.get("reason", ""))
                    kept.clear()
                    try:
                        if bag is None:
                            raise RuntimeError("no bag open")
                        for spec in late:
                            self._add_topic(bag, spec)
                        kw["status"] = self._status_with_errors(kw.get("status"))
                        result.append(bag.close(**kw))
                    except BaseException as exc:  # noqa: BLE001 - hand it to the caller
                        if isinstance(exc, OSError) and exc.filename and self.write_error is None:
                            self.write_error = exc
                            self.note_error(f"close: {type(exc).__name__}: {exc}")
                        result.append(exc)
                    bag = None
                    done.set()
                elif kind == _STOP:
                    return
            if bag is not None and dirty and now - last_flush >= self.flush_interval:
                try:
                    bag.flush()
                except Exception as exc:  # noqa: BLE001 - counted, the run is failed
                    if bag.failed is None:
                        self._failed(bag, "flush", exc)
                last_flush, dirty = now, False

    def _failed(self, bag: rb.BagWriter | None, what: str, exc: BaseException) -> None:
        """A bag operation failed. An OS error writing the bag's file (a full disk) gives the
        bag up: it keeps its complete chunks (recoverable), later messages are dropped and
        counted."""
        self.note_error(f"{what}: {type(exc).__name__}: {exc}")
        # an OS error of the bag's own file (DirectFile names it): the file ends with its last
        # complete write and the MCAP writer's state is past it, so the bag cannot be finished
        if isinstance(exc, OSError) and exc.filename:
            if self.write_error is None:
                self.write_error = exc
            if bag is not None:
                bag.fail(exc)

    def _close_quietly(self, bag: rb.BagWriter, reason: str) -> None:
        try:
            bag.close(reason=reason, status=self._status_with_errors(None))
        except Exception as exc:  # noqa: BLE001 - counted, the run is failed
            self._failed(bag, "close", exc)

    def _add_topic(self, bag: rb.BagWriter | None, spec: rb.TopicMetadata) -> None:
        try:
            if bag is None:
                raise RuntimeError("no bag open")
            if bag.failed is not None or spec.name in bag.topics:
                return
            bag.add_topic(spec)
        except Exception as exc:  # noqa: BLE001 - its messages then count as dropped
            self._failed(bag, f"channel {spec.name}", exc)

    def _status_with_errors(self, status: Mapping[str, Any] | None) -> dict[str, Any]:
        out = dict(status or {})
        out.update(recorder_dropped=self.dropped, recorder_errors=self.errors,
                   recorder_error_messages=list(self.error_messages))
        if self.errors:
            out["status"] = "failed"
        return out
