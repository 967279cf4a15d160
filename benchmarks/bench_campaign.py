"""Campaign throughput: the fig. 5 sweep (12 lockstep runs) serial, on 2 local lanes, on Dask.

Runs ``synchro-controller --campaign ros_ws/src/synchro_controller/config/fig5_sweep.yaml``

* ``--jobs 1``: the baseline, one node, the runs one after another;
* ``--jobs 2``: two lanes, each with its own node on its own ROS domain (and once more
  with ``SYNCHRO_NO_FORK=1``: lanes and nodes started as fresh interpreters, to show what
  forking them saves);
* ``--scheduler``: a local ``dask scheduler`` with 2 ``dask worker`` processes (one thread
  each), started here, the runs as Dask tasks;

and prints each wall time (process start to exit, node start-up included), the speed-up
against ``--jobs 1`` measured in the same run (target: >= 1.7x with 2 jobs on 2 cores), the
CPU time of every process each local campaign started (CPU / wall: how many cores it kept
busy; on a machine shared with other work the speed-up is bounded by the cores it gets), and
whether every summary row (but its wall-clock fields and the bag's folder) and every bag's
states equal the serial run's.

Every campaign pays the start of its processes once per lane (nodes, and with ``--jobs N``
lanes, forked from a process that has loaded the kernels, then rclpy and discovery; the
serial node also waits out its 1 s owner check on the caller's domain); with runs of
a few tenths of a second, as in fig. 5, that start-up is a large part of the wall time
(Amdahl). For the warm pools the CPU per run is split into the lanes' (runner and
recorder), the simulation nodes' and the caller's, from ``/proc/<pid>/stat``. ``--repetitions N`` runs the sweep N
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
from synchro_controller.pool import LanePool
from synchro_controller.sim_process import SIDE_DIR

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


def run(campaign: Path, out: Path, *extra: str, env: dict | None = None) -> float:
    """Wall time of one campaign; its CPU time (every process it started) goes to CPU[out.name]."""
    cpu0 = _children_cpu()
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "synchro_controller", "--campaign", str(campaign),
                        "--output", str(out), "--no-progress", *extra],
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=1800,
                       env=None if env is None else dict(os.environ, **env))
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


def proc_cpu(pids) -> float:
    """CPU time (user + system, s) the live processes ``pids`` have used so far."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += (int(fields[11]) + int(fields[12])) / tick
    return total


def pool_pids(pool: LanePool) -> list[int]:
    """The pool's lane processes and their simulation nodes."""
    out = [p for p in pool.lane_pids() if p]
    for lane in pool.lanes:
        pid_file = None if lane is None else lane.log_dir / SIDE_DIR / "simulation_node.pid"
        if pid_file is not None and pid_file.exists():
            out.append(int(pid_file.read_text().split()[1]))
    return out


#: CPU of each kind of process of a warm campaign, s: {out.name: {"lanes", "nodes", "caller"}}
PARTS: dict[str, dict[str, float]] = {}


def run_warm(pool: LanePool, campaign: Path, out: Path) -> float:
    """Wall time of one campaign on a pool that is up; its CPU (lanes, nodes, this process) to
    CPU, and split by kind of process to PARTS."""
    pids = pool_pids(pool)
    lanes = [p for p in pool.lane_pids() if p]
    nodes = [p for p in pids if p not in lanes]
    l0, n0, s0 = proc_cpu(lanes), proc_cpu(nodes), resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.perf_counter()
    rc = pool.run_campaign(campaign, out, log=lambda _s: None)
    wall = time.perf_counter() - t0
    s1 = resource.getrusage(resource.RUSAGE_SELF)
    PARTS[out.name] = {"lanes": proc_cpu(lanes) - l0, "nodes": proc_cpu(nodes) - n0,
                       "caller": (s1.ru_utime + s1.ru_stime) - (s0.ru_utime + s0.ru_stime)}
    CPU[out.name] = sum(PARTS[out.name].values())
    if rc != 0 or pool_pids(pool) != pids:
        sys.exit(f"bench_campaign: the warm campaign on {len(pool.lanes)} lane(s) failed (code {rc}) "
                 f"or started a lane")
    return wall


LABELS = {"jobs1": "--jobs 1 (baseline)", "jobs2": "--jobs 2", "jobs2i": "--jobs 2 (no fork)",
          "dask2": "dask, 2 workers",
          "warm1": "pool of 1 lane (warm)", "warm2": "pool of 2 lanes (warm)",
          "daskw": "dask, 2 workers (warm)"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="OUT", help="also write the figures as JSON")
    ap.add_argument("--repetitions", type=int, default=1, help="run the sweep this many times over (default 1)")
    ap.add_argument("--rounds", type=int, default=1,
                    help="measure every case this many times, interleaved, and keep each one's "
                         "fastest (default 1; on a shared machine 3 shows less of the others' load)")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench-campaign-"))
    campaign = CAMPAIGN
    if args.repetitions > 1:
        doc = yaml.safe_load(CAMPAIGN.read_text())
        doc.setdefault("defaults", {})["repetitions"] = args.repetitions
        campaign = tmp / CAMPAIGN.name
        campaign.write_text(yaml.safe_dump(doc))
    load0 = os.getloadavg()
    walls: dict[str, float] = {}
    cpu_best: dict[str, float] = {}

    parts_best: dict[str, dict[str, float]] = {}

    def keep(key: str, out: Path, wall: float) -> None:
        if key not in walls or wall < walls[key]:
            walls[key], cpu_best[key] = wall, CPU[out.name]
            if out.name in PARTS:
                parts_best[key] = PARTS[out.name]
        outs.setdefault(key, []).append(out)

    outs: dict[str, list[Path]] = {}
    starts: dict[str, float] = {}
    with LanePool(1, log_root=tmp / "lanes1") as pool1, LanePool(2, log_root=tmp / "lanes2") as pool2:
        for key, pool in (("warm1", pool1), ("warm2", pool2)):
            t0 = time.perf_counter()
            pool.up(campaign)  # the lane start a warm campaign does not pay
            starts[key] = time.perf_counter() - t0
        for i in range(args.rounds):
            for key, extra, env in (("jobs1", ("--jobs", "1"), None), ("jobs2", ("--jobs", "2"), None),
                                    ("jobs2i", ("--jobs", "2"), {"SYNCHRO_NO_FORK": "1"})):
                out = tmp / f"{key}-{i}"
                keep(key, out, run(campaign, out, *extra, env=env))
            for key, pool in (("warm1", pool1), ("warm2", pool2)):
                out = tmp / f"{key}-{i}"
                keep(key, out, run_warm(pool, campaign, out))
    t0 = time.perf_counter()
    with LocalDaskCluster(2) as cluster:
        cluster_start = time.perf_counter() - t0
        for i in range(args.rounds):
            out = tmp / f"dask2-{i}"
            keep("dask2" if i == 0 else "daskw", out, run(campaign, out, "--scheduler", cluster.address))
        out = tmp / "daskw-last"  # the workers' lanes are up now
        keep("daskw", out, run(campaign, out, "--scheduler", cluster.address))
    load1 = os.getloadavg()
    ref_rows, ref_states = rows(outs["jobs1"][0]), states(outs["jobs1"][0])
    # every campaign of every round, the serial ones of later rounds too
    same = {k: all(rows(o) == ref_rows and states(o) == ref_states for o in outs[k]) for k in walls}
    n = len(ref_rows)
    print(f"fig. 5 sweep, {n} lockstep runs, each {sum(r['ticks'] for r in ref_rows) / n:.0f} ticks on average; "
          f"{os.cpu_count()} cores, load average (1/5/15 min) {load0[0]:.1f}/{load0[1]:.1f}/{load0[2]:.1f} "
          f"at start, {load1[0]:.1f}/{load1[1]:.1f}/{load1[2]:.1f} at end; fastest of {args.rounds} round(s):")
    for k in ("jobs1", "jobs2", "jobs2i", "dask2", "warm1", "warm2", "daskw"):
        base = "warm1" if k == "warm2" else "jobs1"
        speed = walls[base] / walls[k]
        eq = f", summary and states identical: {same[k]}"
        cpu = (f", CPU {cpu_best[k]:6.2f} s = {cpu_best[k] / walls[k]:.2f} cores busy" if not k.startswith("dask")
               else ", CPU on the workers")
        print(f"  {LABELS[k]:24s} {walls[k]:7.2f} s wall  {speed:4.2f}x vs {LABELS[base].split(' (')[0]}{cpu}{eq}")
    short = {"jobs1": "--jobs 1", "jobs2": "--jobs 2", "jobs2i": "--jobs 2 no fork", "warm1": "pool of 1",
             "warm2": "pool of 2"}
    per = "; ".join(f"{v} {1e3 * cpu_best[k] / n:.0f}" for k, v in short.items())
    print(f"  CPU per run, every process of the campaign (ms): {per}")
    for k in ("warm1", "warm2"):
        p = parts_best.get(k, {})
        print(f"    {LABELS[k]:22s} lanes (runner, recorder) {1e3 * p.get('lanes', 0) / n:4.0f} ms, "
              f"simulation nodes {1e3 * p.get('nodes', 0) / n:4.0f} ms, caller {1e3 * p.get('caller', 0) / n:3.0f} ms")
    print(f"  lane start (not in the warm figures): 1 lane {starts['warm1']:.2f} s, 2 lanes at once "
          f"{starts['warm2']:.2f} s; local dask cluster start-up (in none): {cluster_start:.2f} s")
    cold, warm = walls["jobs1"] / walls["jobs2"], walls["warm1"] / walls["warm2"]
    print(f"  target >= 1.7x with 2 jobs: cold (lanes started by the campaign) {cold:.2f}x "
          f"{'met' if cold >= 1.7 else 'NOT met'}; warm (pool of 2 vs pool of 1) {warm:.2f}x "
          f"{'met' if warm >= 1.7 else 'NOT met'}; warm pool of 2 vs --jobs 1 {walls['jobs1'] / walls['warm2']:.2f}x")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({
            "runs": n, "rounds": args.rounds, "wall_s": walls, "cpu_s": cpu_best, "cpu_parts_s": parts_best,
            "lane_start_s": starts,
            "cluster_start_s": cluster_start, "load_average_start": load0, "load_average_end": load1,
            "speedup_cold": cold, "speedup_warm": warm, "identical": same}, indent=2))
    return 0 if all(same.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
