"""``synchro-bag live`` under load: the node in realtime at 1 kHz, every contract topic bridged.

On a private ROS domain: the simulation node (``realtime``, 1 kHz), the bridge
(``synchro-bag live``) and, in this process,

* the baseline: a plain rclpy ``raw=True`` subscriber counting what the node
  publishes on each topic (what a direct ROS client gets in the same run);
* a fast WebSocket client (``websockets``, ``foxglove.sdk.v1``) subscribed to
  every channel, reading everything;
* halfway through, a slow client that subscribes to every channel and never
  reads (its socket fills, then its backlog in the server).

Printed: per topic the fast client's messages as a ratio of the direct
subscriber's (1.0 = the bridge keeps up), the bridge's resident memory before
and while the slow client is connected (bounded = it stops growing), the
bridge's CPU per forwarded message, and the bridge's own counts on exit.

Usage::

    python benchmarks/bench_live.py                 # 10 s + 10 s
    python benchmarks/bench_live.py --duration 30 --json out/bench_live.json
"""
from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import signal
import struct
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # rosutil: domains, node processes, client

import websockets  # noqa: E402
from rosutil import Domain, NodeProcess, RosClient, start_sim_node, wait_until  # noqa: E402

from synchro_msgs_py import topics as ct  # noqa: E402
from synchro_msgs_py.qos import qos_profile  # noqa: E402

SUBPROTOCOL = "foxglove.sdk.v1"


def _rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _stamp_ns(cdr: bytes) -> int:
    """header.stamp of a CDR JointState: int32 sec, uint32 nanosec right after the encapsulation."""
    sec, nsec = struct.unpack_from("<iI", cdr, 4)
    return sec * 1_000_000_000 + nsec


class DirectCounts:
    """Baseline: raw subscriptions in this process, one count per topic, joint_states stamps kept."""

    def __init__(self, domain) -> None:
        self.ros = RosClient(domain, "bench_direct")
        self.counts = {s.resolved(): 0 for s in ct.TOPICS}
        self.stamps: list[int] = []
        self.counting = False
        for spec in ct.TOPICS:
            topic = spec.resolved()
            self.ros.node.create_subscription(spec.msg_class, topic, self._counter(topic),
                                              qos_profile(spec.name), raw=True)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _counter(self, topic):
        js = ct.resolve(ct.JOINT_STATES)

        def count(raw):
            if self.counting:
                self.counts[topic] += 1
                if topic == js:
                    self.stamps.append(_stamp_ns(raw))
        return count

    def _spin(self):
        while not self._stop.is_set():
            self.ros.spin_once(0.02)

    def close(self):
        self._stop.set()
        self._thread.join(2)
        self.ros.close()


async def _hello(ws):
    chans = None
    while chans is None:
        m = await ws.recv()
        if isinstance(m, str) and json.loads(m)["op"] == "advertise":
            chans = json.loads(m)["channels"]
    return chans


async def _subscribe_all(ws, chans):
    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
        {"id": i, "channelId": c["id"]} for i, c in enumerate(chans)]}))


async def measure(port: int, direct: DirectCounts, bridge_pid: int, seconds: float) -> dict:
    url = f"ws://127.0.0.1:{port}"
    fast = await websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None)
    chans = await _hello(fast)
    topic_of = dict(enumerate(c["topic"] for c in chans))
    await _subscribe_all(fast, chans)
    got = {t: 0 for t in topic_of.values()}
    js = ct.resolve(ct.JOINT_STATES)
    ws_stamps: list[int] = []
    rss = {"start_kib": _rss_kib(bridge_pid)}
    counting = threading.Event()

    async def reader():
        while True:
            m = await fast.recv()
            if isinstance(m, bytes) and m[0] == 1 and counting.is_set():
                topic = topic_of[int.from_bytes(m[1:5], "little")]
                got[topic] += 1
                if topic == js:
                    ws_stamps.append(_stamp_ns(m[13:]))

    task = asyncio.create_task(reader())
    await asyncio.sleep(1.0)  # let subscriptions settle before both sides count
    counting.set()
    direct.counting = True
    cpu0 = _cpu_s(bridge_pid)
    await asyncio.sleep(seconds)
    rss["fast_only_kib"] = _rss_kib(bridge_pid)
    # the slow client: reads its hello, subscribes to everything, then never reads again
    slow = await websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None, max_queue=1)
    await _subscribe_all(slow, await _hello(slow))
    samples = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        await asyncio.sleep(0.5)
        samples.append(_rss_kib(bridge_pid))
    cpu1 = _cpu_s(bridge_pid)
    counting.clear()
    direct.counting = False
    rss.update(with_slow_max_kib=max(samples), with_slow_last_kib=samples[-1],
               with_slow_first_kib=samples[0])
    task.cancel()
    await fast.close()
    slow.transport.abort()
    # the node's own tick grid over the window: every stamp either client saw, first to last
    seen = sorted(set(ws_stamps) | set(direct.stamps))
    ticks = (seen[-1] - seen[0]) // 1_000_000 + 1 if seen else 0
    return {"fast": got, "direct": dict(direct.counts), "rss": rss, "bridge_cpu_s": cpu1 - cpu0,
            "node_ticks": ticks, "ws_states": len(set(ws_stamps)), "direct_states": len(set(direct.stamps)),
            "direct_not_ws": len(set(direct.stamps) - set(ws_stamps)),
            "ws_not_direct": len(set(ws_stamps) - set(direct.stamps))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=10.0, help="seconds of each half (default 10)")
    ap.add_argument("--backlog", type=int, default=1024, help="the bridge's per-client backlog")
    ap.add_argument("--json", help="write the figures here")
    a = ap.parse_args(argv)
    with Domain() as dom:
        node = start_sim_node(dom, mode="realtime", publish_rate=1000.0, command_timeout=0.0)
        bridge = NodeProcess([sys.executable, "-m", "synchro_bag", "live", "--port", "0", "--wait", "60",
                              "--backlog", str(a.backlog)], dom.env())
        direct = None
        try:
            m = wait_until(lambda: re.search(r"ws://127\.0\.0\.1:(\d+)", bridge.output()) or not bridge.alive(),
                           90, "the bridge")
            if not bridge.alive():
                print(bridge.output(), file=sys.stderr)
                return 1
            direct = DirectCounts(dom)
            res = asyncio.run(measure(int(m.group(1)), direct, bridge.pid, a.duration))
            rc, stop_s = bridge.stop(signal.SIGINT)
            res.update(bridge_exit=rc, bridge_stop_s=stop_s, bridge_output=bridge.output())
        finally:
            if direct is not None:
                direct.close()
            bridge.close()
            node.close()
    forwarded = sum(res["fast"].values())
    print(f"bridge at 1 kHz, every contract topic, {2 * a.duration:g} s (slow client for the second half)")
    t = res["node_ticks"]
    print(f"joint_states over the window: the node's tick grid {t} states; a direct rclpy subscriber "
          f"(same process) got {res['direct_states']} ({res['direct_states'] / max(t, 1):.3f}), "
          f"the fast WebSocket client {res['ws_states']} ({res['ws_states'] / max(t, 1):.3f})")
    print(f"  states the direct subscriber got and the WebSocket client did not: {res['direct_not_ws']}; "
          f"the other way round: {res['ws_not_direct']} (the grid also counts ticks the node itself missed)")
    print(f"{'topic':28s} {'direct':>8s} {'via ws':>8s} {'ws/direct':>9s}")
    for topic, n in res["direct"].items():
        w = res["fast"].get(topic, 0)
        print(f"{topic:28s} {n:8d} {w:8d} {w / n if n else float('nan'):9.3f}")
    r = res["rss"]
    print(f"bridge RSS: start {r['start_kib'] / 1024:.1f} MiB, fast client only {r['fast_only_kib'] / 1024:.1f} MiB, "
          f"with the slow client first/last/max {r['with_slow_first_kib'] / 1024:.1f}/"
          f"{r['with_slow_last_kib'] / 1024:.1f}/{r['with_slow_max_kib'] / 1024:.1f} MiB")
    print(f"bridge CPU: {res['bridge_cpu_s']:.2f} s over {2 * a.duration:g} s, "
          f"{1e6 * res['bridge_cpu_s'] / max(1, forwarded):.1f} us per message to the fast client")
    print(f"bridge exit {res['bridge_exit']} after SIGINT in {res['bridge_stop_s']:.2f} s; its report:")
    for line in res["bridge_output"].splitlines():
        if line.startswith(("forwarded", "  /")) or "slow client" in line:
            print("  | " + line)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
