"""Republishing a bag's topics with their original timing (the stand-in for ``ros2 bag play``).

The stored CDR bytes are published as they are (``Publisher.publish(bytes)``
publishes serialized data in Jazzy's rclpy) on publishers created for the
recorded types, with the QoS the recording says was offered
(``offered_qos_profiles``): its reliability and durability, keep-last with
the recorded depth (1000 when the offer does not say, as discovery reports
it). A bag that records no offer (the ``rosbags`` writer stores none) gets
the contract's QoS (``synchro_msgs_py.qos``) on the contract's topics -- so
the phase topic is latched (transient_local) as the node offers it -- and
reliable, volatile, keep-last 1000 on any other topic. Message ``i`` goes out
at ``(log_time_i - log_time_0) / rate`` after the start (with a start offset
S, ``log_time_0`` is the bag's first log time plus S); lateness is measured
and reported.

As in ``ros2 bag play``: ``start_offset`` starts that many seconds into the
bag; ``remap`` publishes a recorded topic under another name; ``clock_hz``
publishes ``/clock`` (rosgraph_msgs/Clock) at that rate of wall time, carrying
the bag time (the recorded log time) of the playback position, for bags that
hold no ``/clock`` of their own.
"""
from __future__ import annotations

import importlib
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from synchro_msgs_py.bag.qos import parse_qos_profiles
from synchro_msgs_py.bag.reader import BagError, open_bag
from synchro_msgs_py.schemas import split_type_name
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from synchro_msgs_py.qos import qos_spec
from .contract import role_of
import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from synchro_msgs_py.discovery import default_to_localhost
from rosgraph_msgs.msg import Clock

DEFAULT_DEPTH = 1000
#: ``--clock`` without a rate: rosbag2's default, Hz.
DEFAULT_CLOCK_HZ = 40.0
CLOCK_TOPIC = "/clock"


class PlayError(Exception):
    """The bag cannot be played as asked (unknown topic, type not installed, bad option)."""


@dataclass
class PlayStats:
    bag: str
    counts: dict[str, int] = field(default_factory=dict)
    loops: int = 0
    wall_s: float = 0.0
    late_ms_p50: float = 0.0
    late_ms_p99: float = 0.0
    late_ms_max: float = 0.0
    clock_published: int = 0
    remapped: dict[str, str] = field(default_factory=dict)

    def text(self) -> str:
        total = sum(self.counts.values())
        lines = [f"played {self.bag}: {total} messages in {self.wall_s:.3f} s ({self.loops} pass(es)); "
                 f"lateness p50 {self.late_ms_p50:.2f} ms, p99 {self.late_ms_p99:.2f} ms, max {self.late_ms_max:.2f} ms"]
        for t, n in sorted(self.counts.items()):
            to = self.remapped.get(t)
            lines.append(f"  {t}: {n}" + (f" (published as {to})" if to else ""))
        if self.clock_published:
            lines.append(f"  {CLOCK_TOPIC}: {self.clock_published} (generated from the bag time)")
        return "\n".join(lines)


def parse_remaps(items: Iterable[str] | None) -> dict[str, str]:
    """``["FROM:=TO", ...]`` -> ``{FROM: TO}``; both must be absolute topic names."""
    out: dict[str, str] = {}
    for item in items or ():
        src, sep, dst = str(item).partition(":=")
        if not sep or not src or not dst:
            raise PlayError(f"remap must be FROM:=TO, got {item!r}")
        for name in (src, dst):
            if not name.startswith("/") or name.endswith("/") or "//" in name or " " in name:
                raise PlayError(f"remap {item!r}: {name!r} is not an absolute topic name (like /synchro/phase)")
        if src in out and out[src] != dst:
            raise PlayError(f"remap {item!r}: {src} is already remapped to {out[src]}")
        out[src] = dst
    return out


def msg_class(msgtype: str):
    """``pkg/msg/Type`` (or ``pkg/Type``) -> the rclpy message class."""

    try:
        pkg, kind, name = split_type_name(msgtype)
    except ValueError as exc:
        raise PlayError(str(exc)) from None
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError):
        raise PlayError(f"message type {msgtype} is not installed; cannot publish it") from None


def qos_from_offers(text: str):
    """An ``rclpy`` QoS profile adapted from a rosbag2 ``offered_qos_profiles`` string."""

    offers = parse_qos_profiles(text)
    # like rosbag2: reliable/transient_local only if every recorded publisher offered it
    rel = ReliabilityPolicy.RELIABLE
    dur = DurabilityPolicy.VOLATILE
    depth = DEFAULT_DEPTH
    if offers:
        if all(o.reliability == "best_effort" for o in offers):
            rel = ReliabilityPolicy.BEST_EFFORT
        if all(o.durability == "transient_local" for o in offers):
            dur = DurabilityPolicy.TRANSIENT_LOCAL
        if max(o.depth for o in offers) > 0:  # discovery reports 0: keep the default
            depth = max(o.depth for o in offers)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=rel, durability=dur)


def topic_qos(topic: str, msgtype: str, offered_qos_profiles: str) -> tuple[object, str]:
    """(rclpy QoS profile, where it comes from) for republishing one recorded topic.

    The recorded offer when there is one (``"recorded offer"``); else, for a
    topic of the contract, the contract's profile (``"contract"``); else the
    default of :func:`qos_from_offers` (``"default"``).
    """
    if parse_qos_profiles(offered_qos_profiles):
        return qos_from_offers(offered_qos_profiles), "recorded offer"


    spec = role_of(topic, msgtype)
    if spec is not None:
        return qos_spec(spec.name).to_profile(), "contract"
    return qos_from_offers(""), "default"


def play(bag_path: str | Path, *, rate: float = 1.0, topics: Iterable[str] | None = None, loop: bool = False,
         max_loops: int | None = None, start_delay: float = 0.0, wait_for_subscribers: float = 0.0,
         progress: bool = False, stop: threading.Event | None = None, start_offset: float = 0.0,
         remap: dict[str, str] | None = None, clock_hz: float | None = None,
         notice=None) -> PlayStats:
    """Publish the bag's messages with their recorded timing; returns what was published.

    Parameters
    ----------
    rate : float
        Speed factor (2 plays twice as fast).
    topics : iterable of str, optional
        Only these topics (each must be in the bag).
    loop, max_loops :
        Start again at the end, forever or ``max_loops`` passes in all.
    start_delay : float
        Seconds to wait after creating the publishers (lets discovery settle).
    wait_for_subscribers : float
        Wait up to this many seconds until every publisher has a subscriber.
    stop : threading.Event, optional
        Set it to stop early (SIGINT/SIGTERM stop the player too).
    start_offset : float
        Start this many seconds (bag time) after the bag's first message.
    remap : dict, optional
        ``{recorded topic: topic to publish on}``.
    clock_hz : float, optional
        Publish ``/clock`` at this rate (wall time) from the bag time; ignored,
        with a ``notice``, when the bag records ``/clock`` itself.
    notice : callable, optional
        Called with one line of text for what the player decided on its own.
    """
    if not (rate > 0 and np.isfinite(rate)):
        raise PlayError(f"rate must be a positive number, got {rate!r}")
    if not (np.isfinite(start_offset) and start_offset >= 0):
        raise PlayError(f"start offset must be a number of seconds >= 0, got {start_offset!r}")
    if clock_hz is not None and not (np.isfinite(clock_hz) and 0 < clock_hz <= 10_000):
        raise PlayError(f"clock rate must be in (0, 10000] Hz, got {clock_hz!r}")
    remap = dict(remap or {})
    bag = open_bag(bag_path)
    names = list(topics) if topics else sorted(bag.topics)
    missing = [t for t in names if t not in bag.topics]
    if missing:
        bag.close()
        raise BagError(bag.path, f"no topic {', '.join(missing)} (has {', '.join(sorted(bag.topics))})")
    unknown = [t for t in remap if t not in names]
    if unknown:
        bag.close()
        raise BagError(bag.path, f"cannot remap {', '.join(unknown)}: not a topic being played "
                                 f"(has {', '.join(names)})")
    out_names = {t: remap.get(t, t) for t in names}
    clash = sorted({o for o in out_names.values() if list(out_names.values()).count(o) > 1})
    if clash:
        bag.close()
        raise PlayError(f"remap would publish two recorded topics on {', '.join(clash)}")
    if clock_hz is not None and CLOCK_TOPIC in bag.topics:
        if notice:
            notice(f"{bag.path}: the bag records {CLOCK_TOPIC}; playing it instead of generating one")
        clock_hz = None
    if clock_hz is not None and CLOCK_TOPIC in out_names.values():
        bag.close()
        raise PlayError(f"--clock publishes {CLOCK_TOPIC}; a remapped topic cannot take that name")
    msgs = bag.iter_raw(names)
    origin = msgs[0].log_time if msgs else 0
    if msgs and start_offset > 0:
        # bag time where playback starts: the offset counts from the bag's first message
        origin = int(bag.start_ns) + int(round(start_offset * 1e9))
        msgs = [m for m in msgs if m.log_time >= origin]
        if not msgs:
            bag.close()
            raise PlayError(f"start offset {start_offset:g} s is past the end of the bag "
                            f"({(bag.end_ns - bag.start_ns) * 1e-9:.3f} s)")
    classes = {t: msg_class(bag.topics[t].msgtype) for t in names}



    default_to_localhost()
    ctx = Context()
    rclpy.init(context=ctx, args=[])
    stop = stop or threading.Event()
    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, lambda *_: stop.set())
    try:
        node = rclpy.create_node(f"synchro_bag_player_{os.getpid()}", context=ctx)
        try:
            pubs = {t: node.create_publisher(classes[t], out_names[t],
                                             topic_qos(t, bag.topics[t].msgtype, bag.topics[t].offered_qos_profiles)[0])
                    for t in names}
        except Exception as exc:  # rclpy refuses an invalid (remapped) topic name
            raise PlayError(f"cannot publish: {exc}") from None
        clock_pub = None
        if clock_hz is not None:
            # message classes load rclpy's bindings: only once we publish, like rclpy above

            clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, qos_spec(CLOCK_TOPIC).to_profile())
            clock_msg = Clock()
        if wait_for_subscribers > 0:
            deadline = time.monotonic() + wait_for_subscribers
            while time.monotonic() < deadline and not stop.is_set():
                if all(p.get_subscription_count() > 0 for p in pubs.values()) and (
                        clock_pub is None or clock_pub.get_subscription_count() > 0):
                    break
                time.sleep(0.01)
        if start_delay > 0:
            stop.wait(start_delay)
        stats = PlayStats(str(bag.path), {t: 0 for t in names},
                          remapped={t: o for t, o in out_names.items() if o != t})
        if not msgs:
            return stats
        log = np.array([m.log_time for m in msgs], dtype=np.int64)
        offs = (log - origin) / (1e9 * rate)
        data = [m.data for m in msgs]
        which = [pubs[m.topic] for m in msgs]
        tnames = [m.topic for m in msgs]
        if clock_pub is not None:
            # clock ticks every 1/clock_hz s of wall time, merged into the schedule; the clock
            # tick of the same instant goes out before the message
            ticks = np.arange(0.0, offs[-1] + 0.5 / clock_hz, 1.0 / clock_hz)
            tick_ns = origin + np.round(ticks * rate * 1e9).astype(np.int64)
            order = np.argsort(np.concatenate([ticks, offs]), kind="stable")
            n_t = len(ticks)
            offs = np.concatenate([ticks, offs])[order]
            data = [None if i < n_t else data[i - n_t] for i in order.tolist()]
            which = [clock_pub if i < n_t else which[i - n_t] for i in order.tolist()]
            tnames = [int(tick_ns[i]) if i < n_t else tnames[i - n_t] for i in order.tolist()]
        lateness = []
        t_begin = time.monotonic()
        passes = 0
        while not stop.is_set():
            start = time.monotonic()
            for off, pub, raw, tn in zip(offs.tolist(), which, data, tnames):
                target = start + off
                now = time.monotonic()
                if target > now:
                    if stop.wait(target - now):
                        break
                    now = time.monotonic()
                if raw is None:  # a generated clock tick: tn is its bag time, ns
                    clock_msg.clock.sec, clock_msg.clock.nanosec = divmod(tn, 1_000_000_000)
                    pub.publish(clock_msg)
                    stats.clock_published += 1
                    continue
                pub.publish(raw)
                stats.counts[tn] += 1
                lateness.append(now - target)
            else:
                passes += 1
                if progress and loop:
                    print(f"pass {passes} done", flush=True)
                if not loop or (max_loops is not None and passes >= max_loops):
                    break
                continue
            break
        stats.loops = passes
        stats.wall_s = time.monotonic() - t_begin
        if lateness:
            la = np.array(lateness) * 1e3
            stats.late_ms_p50 = float(np.percentile(la, 50))
            stats.late_ms_p99 = float(np.percentile(la, 99))
            stats.late_ms_max = float(la.max())
        # reliable publishers: give late subscribers the tail before the node goes away
        deadline = time.monotonic() + 2.0
        for p in list(pubs.values()) + ([clock_pub] if clock_pub is not None else []):
            remaining = max(0.0, deadline - time.monotonic())
            try:
                p.wait_for_all_acked(Duration(seconds=remaining))
            except Exception:  # best-effort publishers and older rmw: nothing to wait for
                pass
        return stats
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        try:
            node.destroy_node()
        except Exception:
            pass
        rclpy.shutdown(context=ctx)
        bag.close()
