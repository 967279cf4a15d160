"""Campaign throughput: the fig. 5 sweep (12 lockstep runs) serial, on 2 local lanes, on Dask.

Runs ``synchro-controller --campaign ros_ws/src/synchro_controller/config/fig5_sweep.yaml``

* ``--jobs 1``: the baseline, one node, the runs one after another;
* ``--jobs 2``: two lanes, each with its own node on its own ROS domain;
* ``--scheduler``: a local ``dask scheduler`` with 2 ``dask worker`` processes (one thread
  each), started here, the runs as Dask tasks;

and prints each wall time (process start to exit, node start-up included), the speed-up
against ``--jobs 1`` measured in the same run (target: >= 1.7x with 2 jobs on 2 cores), the
CPU time of every process each local campaign started (CPU / wall: how many cores it kept
busy; on a machine shared with other work the speed-up is bounded by the cores it gets), and
whether every summary row (but its wall-clock fields and the bag's folder) and every bag's
states equal the serial run's.

Every campaign pays the start of its processes (Python, rclpy, the simulation node,
discovery) once per lane; with runs of a few tenths of a second, as in fig. 5, that
start-up is a large part of the wall time (Amdahl). ``--repetitions N`` runs the sweep N
times over (12 N runs), to show how the speed-up grows when the runs dominate.

Usage::

    python benchmarks/bench_campaign.py [--repetitions N] [--json out/bench_campaign.json]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from synchro_controller.dask_cluster import LocalDaskCluster

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGN = ROOT / "ros_ws" / "src" / "synchro_controller" / "config" / "fig5_sweep.yaml"
NAME = "fig5_sweep"
#: Fields that depend on the wall clock or the node's history (see tests/campaignutil.py).
VOLATILE = {"wall_time", "sim_per_wall", "resets", "recorder_max_queue", "recorder_blocked",
            "bag_messages", "recorded_messages", "recorder_counts", "recorder_gaps", "bag"}
TS = get_typestore(Stores.ROS2_JAZZY)


CPU: dict[str, float] = {}


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def run(campaign: Path, out: Path, *extra: str) -> float:
    """Wall time of one campaign; its CPU time (every process it started) goes to CPU[out.name]."""
    cpu0 = _children_cpu()
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "synchro_controller", "--campaign", str(campaign),
                        "--output", str(out), "--no-progress", *extra],
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=1800)
    wall = time.perf_counter() - t0
    CPU[out.name] = _children_cpu() - cpu0
    if p.returncode != 0:
        sys.exit(f"bench_campaign: {' '.join(extra) or '--jobs 1'} failed (code {p.returncode}):\n{p.stdout}")
    return wall


def rows(out: Path) -> list[dict]:
    runs = json.loads((out / NAME / "summary.json").read_text())["runs"]
    return [{k: v for k, v in r.items() if k not in VOLATILE} for r in runs]


def states(out: Path) -> dict[str, list]:
    got = {}
    for bag in sorted((out / NAME).iterdir()):
        if not bag.is_dir() or bag.name.startswith("."):  # the node's hidden log folder
            continue
        with AnyReader([bag], default_typestore=TS) as r:
            conns = [c for c in r.connections if c.topic == "/synchro/joint_states"]
            js = [r.deserialize(raw, c.msgtype) for c, _t, raw in r.messages(connections=conns)]
        last = js[-1].header.frame_id
        got[bag.name] = [tuple(m.position) for m in js if m.header.frame_id == last]
    return got


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="OUT", help="also write the figures as JSON")
    ap.add_argument("--repetitions", type=int, default=1, help="run the sweep this many times over (default 1)")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench-campaign-"))
    campaign = CAMPAIGN
    if args.repetitions > 1:
        doc = yaml.safe_load(CAMPAIGN.read_text())
        doc.setdefault("defaults", {})["repetitions"] = args.repetitions
        campaign = tmp / CAMPAIGN.name
        campaign.write_text(yaml.safe_dump(doc))
    env_note = f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at start"
    walls = {"jobs1": run(campaign, tmp / "jobs1", "--jobs", "1"),
             "jobs2": run(campaign, tmp / "jobs2", "--jobs", "2")}
    t0 = time.perf_counter()
    with LocalDaskCluster(2) as cluster:
        cluster_start = time.perf_counter() - t0
        walls["dask2"] = run(campaign, tmp / "dask2", "--scheduler", cluster.address)
    ref_rows, ref_states = rows(tmp / "jobs1"), states(tmp / "jobs1")
    same = {k: rows(tmp / k) == ref_rows and states(tmp / k) == ref_states for k in ("jobs2", "dask2")}
    n = len(ref_rows)
    print(f"fig. 5 sweep, {n} lockstep runs, {env_note}, each run {sum(r['ticks'] for r in ref_rows) / n:.0f} "
          f"ticks on average:")
    for k, label in (("jobs1", "--jobs 1 (baseline)"), ("jobs2", "--jobs 2"),
                     ("dask2", "dask, 2 workers")):
        speed = walls["jobs1"] / walls[k]
        eq = "" if k == "jobs1" else f", summary and states identical: {same[k]}"
        cpu = (f", CPU {CPU[k]:6.2f} s = {CPU[k] / walls[k]:.2f} cores busy" if k != "dask2"
               else ", CPU on the workers")
        print(f"  {label:22s} {walls[k]:7.2f} s wall  speed-up {speed:4.2f}x{cpu}{eq}")
    print(f"  (local dask cluster start-up, not in the figure: {cluster_start:.2f} s)")
    target = walls["jobs1"] / walls["jobs2"] >= 1.7
    print(f"  target >= 1.7x with 2 jobs: {'met' if target else 'NOT met'}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"runs": n, "wall_s": walls, "cluster_start_s": cluster_start, "cpu_s": CPU,
                                               "speedup": {k: walls["jobs1"] / v for k, v in walls.items()},
                                               "identical": same}, indent=2))
    return 0 if all(same.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
