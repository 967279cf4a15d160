"""Decoding and analysing a long 1 kHz bag with synchro_bag, against rosbags' AnyReader.

A bag of DURATION seconds at RATE Hz is written with the project's recorder
writer (joint_states, internal, shift_force and /clock at every tick, phase
on change, diagnostics at 1 Hz; 10 minutes = 600k JointState and about 2.4M
messages), then, in the same process:

* synchro_bag: ``load_run`` (every contract topic decoded into arrays) and
  ``metrics.compute`` -- the whole of ``synchro-bag analyze`` but the printing;
* baseline: ``rosbags.highlevel.AnyReader`` reading the same bag and
  deserializing every message of the same topics;
* for reference, AnyReader iterating the raw messages without deserializing.

Each figure is the best of ``--repeat`` runs (the machine is shared). Usage::

    python benchmarks/bench_bag.py                 # 600 s at 1 kHz
    python benchmarks/bench_bag.py --duration 60   # quicker
    python benchmarks/bench_bag.py --check         # exit 1 if a target is missed

Targets: synchro_bag under 5 s for the 10-minute bag, and not slower than the baseline.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path
from synchro_bag import metrics, write
from synchro_msgs_py.bag.reader import open_bag
from synchro_bag.run import load_run


def _best(fn, repeat: int) -> tuple[float, float, object]:
    """(best, first, result) over ``repeat`` calls; the first includes imports and cold caches."""
    times, out = [], None
    for _ in range(max(1, repeat)):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), times[0], out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=600.0, help="bag length in s (default 600)")
    ap.add_argument("--rate", type=float, default=1000.0, help="tick rate in Hz (default 1000)")
    ap.add_argument("--repeat", type=int, default=2, help="runs per measurement; the best counts (default 2)")
    ap.add_argument("--bag", help="use (or create) the bag here instead of a temporary directory")
    ap.add_argument("--check", action="store_true", help="exit 1 if a target is missed")
    a = ap.parse_args(argv)


    tmp = None
    if a.bag:
        path = Path(a.bag)
    else:
        tmp = Path(tempfile.mkdtemp(prefix="bench_bag_"))
        path = tmp / "bench"
    try:
        if not path.exists():
            t = time.perf_counter()
            streams = write.synthetic_streams(a.duration, a.rate)
            write.write_bag(path, streams, {"campaign": "bench", "run": "bench", "mode": "synthetic"})
            print(f"wrote {path} in {time.perf_counter() - t:.1f} s", file=sys.stderr)
        with open_bag(path) as bag:
            n_msgs = bag.message_count
            # the topics synchro_bag decodes for an analysis; the baseline reads the same ones
            topics = sorted(["/synchro/joint_states", "/synchro/shift_force", "/synchro/internal", "/synchro/phase"])
            n_read = sum(bag.topics[t].count for t in topics)
            n_js = bag.topics["/synchro/joint_states"].count
            size = sum(f.stat().st_size for f in bag.files)
        print(f"bag: {a.duration:g} s at {a.rate:g} Hz, {n_js} JointState, {n_msgs} messages, "
              f"{size / 2**20:.0f} MiB; {n_read} messages on the {len(topics)} topics an analysis reads")

        def ours():
            run = load_run(path)
            return metrics.compute(run)

        def rosbags_deserialize():
            from rosbags.highlevel import AnyReader  # noqa: PLC0415 - inside the timed call: its 'first' figure includes the import
            from rosbags.typesys import Stores, get_typestore  # noqa: PLC0415 - inside the timed call: its 'first' figure includes the import

            n = 0
            with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
                conns = [c for c in r.connections if c.topic in topics]
                for conn, _ts, raw in r.messages(connections=conns):
                    r.deserialize(raw, conn.msgtype)
                    n += 1
            return n

        def rosbags_raw():
            from rosbags.highlevel import AnyReader  # noqa: PLC0415 - inside the timed call: its 'first' figure includes the import
            from rosbags.typesys import Stores, get_typestore  # noqa: PLC0415 - inside the timed call: its 'first' figure includes the import

            n = 0
            with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
                for _conn, _ts, _raw in r.messages():
                    n += 1
            return n

        t_ours, t_ours_cold, m = _best(ours, a.repeat)
        t_base, _t_base_cold, n_base = _best(rosbags_deserialize, a.repeat)
        t_raw, _, n_raw = _best(rosbags_raw, 1)
        if n_base != n_read:
            print(f"warning: baseline read {n_base} messages, expected {n_read}", file=sys.stderr)
        rows = [("synchro_bag load_run + metrics", t_ours, n_read),
                ("  same, first call (imports, cold)", t_ours_cold, n_read),
                ("rosbags AnyReader + deserialize (baseline)", t_base, n_read),
                ("rosbags AnyReader, raw bytes of all topics", t_raw, n_raw)]
        w = max(len(r[0]) for r in rows)
        print(f"{'':{w}}  {'time s':>8}  {'msgs/s':>10}  {'baseline/this':>13}")
        for name, t, n in rows:
            print(f"{name:{w}}  {t:8.2f}  {n / t:10.3g}  {t_base / t:12.1f}x")
        print(f"synchro_bag: {t_base / t_ours:.1f}x faster than the baseline "
              f"({t_base / t_ours_cold:.1f}x counting its first call); t_engaged of the synthetic run "
              f"{m['t_engaged']:.3f} s")
        ok = t_ours_cold <= t_base and (a.duration < 600 or t_ours_cold < 5.0)
        print(f"targets (under 5 s for 600 s at 1 kHz; not slower than the baseline): {'met' if ok else 'MISSED'}")
        return 0 if ok or not a.check else 1
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
