"""Records every contract topic into rosbag2 bags: raw subscriptions, a writer thread.

Each topic has one ``raw=True`` subscription, so what goes into the bag is exactly the
CDR bytes that came over the wire. The subscription callback (executor thread) stamps
the receive time (``log_time``, wall clock, as ``ros2 bag record``), takes the DDS
source timestamp as ``publish_time`` and the publisher's sequence number, hands the
tuple to a bounded queue and returns; a writer thread owns the
:class:`~synchro_msgs_py.rosbag2.BagWriter` and drains the queue. When the queue is
full the callback waits for room (back-pressure) instead of dropping: every wait is
counted (``blocked``), and ``dropped`` stays 0 by construction. Gaps in a publisher's
sequence numbers (messages DDS itself lost before they reached us) are counted per
topic (``gaps``).

Other parts of the process can listen to the same subscriptions
(:meth:`Recorder.add_listener`): the controller deserializes ``joint_states`` and
``internal`` from these bytes, so each message is taken from DDS once.

Memory is bounded: the queue holds at most ``queue_size`` messages and the writer one
chunk (768 KiB by default); a chunk also goes to disk at least every
``flush_interval`` seconds, which bounds what a SIGKILL can lose.
"""
from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from synchro_msgs_py import qos as cqos
from synchro_msgs_py import rosbag2 as rb
from synchro_msgs_py import topics as ct

__all__ = ["Recorder", "TopicStats", "contract_topics"]


def contract_topics(namespace: str = ct.NAMESPACE) -> list[tuple[str, str, str]]:
    """``(resolved name, type, contract name)`` of every topic of the contract."""
    return [(ct.resolve(t.name, namespace), t.type, t.name) for t in ct.TOPICS]


@dataclass
class TopicStats:
    received: int = 0          # callbacks since the process started
    recorded: int = 0          # handed to the current bag
    gaps: int = 0              # missing publisher sequence numbers (current bag)
    last_seq: dict = field(default_factory=dict)


_MSG, _OPEN, _CLOSE, _FLUSH, _STOP = range(5)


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
                 depth: int = 1000):
        self.node = node
        self.chunk_size = int(chunk_size)
        self.flush_interval = float(flush_interval)
        self.topics = contract_topics(namespace)
        self.stats: dict[str, TopicStats] = {name: TopicStats() for name, _t, _c in self.topics}
        self._listeners: dict[str, list[Callable[[bytes, dict], None]]] = {
            name: [] for name, _t, _c in self.topics}
        self._queue: queue.Queue = queue.Queue(maxsize=int(queue_size))
        self.queue_size = int(queue_size)
        self.blocked = 0           # callbacks that had to wait for queue room
        self.max_queue = 0         # deepest the queue has been
        self.dropped = 0           # always 0: the queue blocks rather than drops
        self.errors: list[str] = []
        self._bag: rb.BagWriter | None = None
        self._recording = False
        self._thread = threading.Thread(target=self._writer_loop, name="synchro-bag-writer",
                                        daemon=True)
        self._thread.start()
        self._subs = []
        from rclpy.event_handler import SubscriptionEventCallbacks
        from rclpy.qos import QoSProfile

        for name, type_name, contract_name in self.topics:
            spec = cqos.qos_spec(contract_name)
            profile: QoSProfile = spec.to_profile()
            profile.depth = max(spec.depth, depth)  # a deep reader queue absorbs stalls
            msg_cls = ct.topic_spec(contract_name).msg_class
            # no default QoS-event handlers: each would be one more entity in every wait
            self._subs.append(node.create_subscription(
                msg_cls, name, self._make_callback(name), profile, raw=True,
                event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False)))

    # ------------------------------------------------------------------ listeners
    def add_listener(self, topic: str, fn: Callable[[bytes, dict], None]) -> None:
        """Call ``fn(raw_bytes, message_info)`` for every message on ``topic`` (resolved)."""
        self._listeners[topic].append(fn)

    def _make_callback(self, topic: str):
        stats = self.stats[topic]
        listeners = self._listeners[topic]
        q = self._queue
        now = time.time_ns

        def _cb(raw: bytes, info: dict) -> None:
            t = now()
            stats.received += 1
            if self._recording:
                seq = int(info.get("publication_sequence_number", 0) or 0)
                src = int(info.get("source_timestamp", 0) or 0) or t
                pub_id = bytes(info.get("publisher_gid", b"") or b"") if "publisher_gid" in info else b""
                last = stats.last_seq.get(pub_id)
                if last is not None and seq > last + 1:
                    stats.gaps += seq - last - 1
                stats.last_seq[pub_id] = seq
                item = (_MSG, topic, raw, t, src, seq)
                try:
                    q.put_nowait(item)
                except queue.Full:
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
    def offered_qos(self, topic: str, contract_name: str) -> tuple[rb.QosProfile, ...]:
        """QoS the publishers of ``topic`` offer (from the graph, as rosbag2 records it)."""
        try:
            infos = self.node.get_publishers_info_by_topic(topic)
        except Exception:  # graph unavailable: fall back to the contract's declaration
            infos = []
        out = tuple(rb.QosProfile.from_rclpy(i.qos_profile) for i in infos)
        if out:
            return out
        d = cqos.qos_profile_dict(contract_name, as_discovered=True)
        return (rb.QosProfile(**{k: (v["sec"], v["nsec"]) if isinstance(v, dict) else v
                                 for k, v in d.items()}),)

    @property
    def recording(self) -> bool:
        return self._recording

    def start_bag(self, bag_dir: str | Path, *, manifest: Mapping[str, Any] | None = None,
                  custom_data: Mapping[str, str] | None = None) -> rb.BagWriter:
        """Open a new bag (refused if it exists) and start recording into it."""
        if self._recording:
            raise RuntimeError("a bag is already being recorded")
        specs = [rb.TopicSpec(name, type_name, self.offered_qos(name, cname))
                 for name, type_name, cname in self.topics]
        bag = rb.BagWriter(bag_dir, topics=specs, manifest=manifest, custom_data=custom_data,
                           chunk_size=self.chunk_size)
        for st in self.stats.values():
            st.recorded = 0
            st.gaps = 0
            st.last_seq.clear()
        self._queue.put((_OPEN, bag))
        self._bag = bag
        self._recording = True
        return bag

    def recorded(self, topic: str) -> int:
        """Messages of ``topic`` handed to the current (or last) bag."""
        return self.stats[topic].recorded

    def stop_bag(self, *, interrupted: bool = False, reason: str = "",
                 status: Mapping[str, Any] | None = None, timeout: float = 60.0) -> rb.BagSummary:
        """Stop recording, let the writer drain the queue, close the bag; its summary."""
        if not self._recording:
            raise RuntimeError("no bag is being recorded")
        self._recording = False
        done = threading.Event()
        result: list = []
        self._queue.put((_CLOSE, dict(interrupted=interrupted, reason=reason, status=status),
                         done, result))
        if not done.wait(timeout):
            raise TimeoutError(f"bag writer did not finish within {timeout:g} s")
        self._bag = None
        if isinstance(result[0], BaseException):
            raise result[0]
        return result[0]

    def counts(self) -> dict[str, dict[str, int]]:
        """Per-topic ``recorded`` and ``gaps`` of the current/last bag."""
        return {t: {"recorded": s.recorded, "gaps": s.gaps} for t, s in self.stats.items()}

    def close(self) -> None:
        """Close an open bag as interrupted and stop the writer thread."""
        if self._recording:
            try:
                self.stop_bag(interrupted=True, reason="recorder closed")
            except Exception as exc:  # keep shutting down
                self.errors.append(str(exc))
        self._queue.put((_STOP,))
        self._thread.join(timeout=10)

    # ------------------------------------------------------------------ writer thread
    def _writer_loop(self) -> None:
        bag: rb.BagWriter | None = None
        last_flush = time.monotonic()
        dirty = False
        get = self._queue.get
        while True:
            try:
                item = get(timeout=0.2)
            except queue.Empty:
                item = None
            now = time.monotonic()
            if item is not None:
                kind = item[0]
                if kind == _MSG:
                    if bag is not None:
                        try:
                            bag.write(item[1], item[2], item[3], item[4], item[5])
                            dirty = True
                        except Exception as exc:  # keep going; reported at close
                            self.errors.append(f"write {item[1]}: {exc}")
                elif kind == _OPEN:
                    bag = item[1]
                    last_flush, dirty = now, False
                elif kind == _CLOSE:
                    _, kw, done, result = item
                    try:
                        if bag is None:
                            raise RuntimeError("no bag open")
                        result.append(bag.close(**kw))
                    except BaseException as exc:  # hand it to the caller
                        result.append(exc)
                    bag = None
                    done.set()
                elif kind == _STOP:
                    return
            if bag is not None and dirty and now - last_flush >= self.flush_interval:
                try:
                    bag.flush()
                except Exception as exc:
                    self.errors.append(f"flush: {exc}")
                last_flush, dirty = now, False
