"""``synchro-bag record --all`` at 1 kHz: the simulation node's full topic set plus three
unrelated 1 kHz topics. Prints drops (target 0) and peak memory, and checks that memory
stays bounded (a recording three times as long must not need materially more).

    .venv/bin/python benchmarks/bench_record.py [--seconds S]

* The node runs in realtime at 1 kHz with ``wait_for_command:=false`` (states at the full
  rate, no controller needed); a second process publishes ``/bench/a`` (std_msgs/Float64),
  ``/bench/b`` (geometry_msgs/Twist) and ``/bench/c`` (sensor_msgs/Imu) from a 1 ms timer.
* Drops: per topic, the gaps in the publisher sequence numbers the recorder stored in each
  MCAP message (``sequence``), so a message DDS or the recorder lost is counted, and a
  publisher that was merely slower is not.
* Memory: the recorder's peak resident set (``VmHWM``), for a short and a three times longer
  recording, beside the baseline of the same recorder with the contract topics only.
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from rosutil import Domain, NodeProcess, start_sim_node, wait_until  # noqa: E402

PUBLISHER = r'''
import rclpy
from geometry_msgs.msg import Twist
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64
rclpy.init()
n = rclpy.create_node("bench_unrelated")
pubs = [n.create_publisher(Float64, "/bench/a", 100), n.create_publisher(Twist, "/bench/b", 100),
        n.create_publisher(Imu, "/bench/c", 100)]
msgs = [Float64(data=1.0), Twist(), Imu()]
def tick():
    for p, m in zip(pubs, msgs):
        p.publish(m)
n.create_timer(0.001, tick)
rclpy.spin(n)
'''


def peak_rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def drops(bag: Path) -> tuple[dict[str, int], dict[str, int]]:
    """Per topic: (messages, missing publisher sequence numbers)."""
    last: dict[str, int] = {}
    count: dict[str, int] = {}
    gaps: dict[str, int] = {}
    for f in sorted(bag.glob("*.mcap")):
        with open(f, "rb") as fh:
            for _schema, channel, msg in make_reader(fh).iter_messages():
                t = channel.topic
                count[t] = count.get(t, 0) + 1
                if t in last and msg.sequence > last[t] + 1:
                    gaps[t] = gaps.get(t, 0) + msg.sequence - last[t] - 1
                gaps.setdefault(t, 0)
                last[t] = msg.sequence
    return count, gaps


def record(dom: Domain, out: Path, seconds: float, *args: str) -> tuple[float, dict, dict]:
    rec = NodeProcess([sys.executable, "-m", "synchro_bag", "record", "-q", "-o", str(out),
                       "--max-duration", str(seconds), *args], dom.env())
    peak = 0.0
    while rec.alive():
        try:
            peak = max(peak, peak_rss_mib(rec.pid))
        except OSError:
            break
        time.sleep(0.2)
    rc = rec.wait(30)
    if rc != 0:
        raise SystemExit(f"recorder exited {rc}: {rec.output()[-2000:]}")
    count, gaps = drops(out)
    return peak, count, gaps


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="the short recording (the long one is 3x)")
    a = ap.parse_args()
    with Domain() as dom, tempfile.TemporaryDirectory() as tmp:
        node = start_sim_node(dom, mode="realtime", publish_rate=1000.0, wait_for_command=False)
        pub = subprocess.Popen([sys.executable, "-c", PUBLISHER], env=dom.env(),
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            wait_until(lambda: "mode realtime" in node.output(), 120, "the simulation node")
            rows = []
            for label, secs, args in (("contract topics only (baseline)", a.seconds, ()),
                                      ("--all", a.seconds, ("--all",)),
                                      ("--all, 3x as long", 3 * a.seconds, ("--all",))):
                peak, count, gaps = record(dom, Path(tmp) / f"bag{len(rows)}", secs, *args)
                rows.append((label, secs, peak, count, gaps))
        finally:
            pub.send_signal(signal.SIGINT)
            pub.wait(10)
            node.close()
    print(f"synchro-bag record at 1 kHz (pid {os.getpid()}): node topics + /bench/a,b,c at 1 kHz")
    print(f"{'recording':34s} {'s':>5s} {'messages':>9s} {'drops':>6s} {'peak RSS MiB':>13s}")
    for label, secs, peak, count, gaps in rows:
        print(f"{label:34s} {secs:5.1f} {sum(count.values()):9d} {sum(gaps.values()):6d} {peak:13.1f}")
    _l, _s, _p, count, gaps = rows[1]
    print("per topic (--all):", ", ".join(f"{t} {count[t]} msgs/{gaps[t]} drops" for t in sorted(count)))
    base, short, long_ = rows[0][2], rows[1][2], rows[2][2]
    print(f"peak memory: --all / baseline = {short / base:.2f}; 3x as long / short = {long_ / short:.2f}")
    bounded = long_ <= short * 1.15 + 10
    total_drops = sum(sum(r[4].values()) for r in rows)
    print(f"memory bounded: {'yes' if bounded else 'NO'}; drops: {total_drops} (target 0)")
    return 0 if bounded else 1


if __name__ == "__main__":
    sys.exit(main())
