"""Design exploration at scale, printed as figures.

    .venv/bin/python benchmarks/bench_explore.py [--runs 10000] [--workers 2] [--no-scheduler]

Prints, from one run:
- a Sobol study of ``--runs`` runs at the baseline (three factors: mu_cone,
  cone_angle, chamfer_angle; outputs t_sync and peak_force) in one process
  (the reference) and on a Dask LocalCluster of ``--workers`` workers: wall
  time (the cluster's including its start), runs/s and the speed-up
  (targets: >= 1.8x with 2 workers, <= 30 s in total including the start);
- the same study on a real ``dask scheduler`` with ``--workers`` ``dask
  worker`` processes on localhost, started here, and whether its results
  equal the LocalCluster's bit for bit.

On a shared machine the wall times depend on the neighbours' load, so each
path also gives CPU seconds: the main process's (it hosts the LocalCluster's
scheduler and nannies, takes the results, writes them and analyses them),
the forkserver's, the stand-in worker's (forked from the main process, it
runs batches while the cluster starts) and each worker's, their sum (and
the speed-up the two paths' CPU would allow on free cores), what is fixed
in each wall time (not runs) and the speed-up it would leave with runs 4x
cheaper, and each process's batches on the study's timeline: how many runs, from when to
when, busy (wall) and CPU seconds per run, when the cluster was up and how
far apart the workers finished (the tail). ``--no-scheduler`` skips the
real-scheduler run. The load average is printed before and after.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import psutil

from synchro_sim.explore import Engine, build_study, sobol
from synchro_sim.explore.localhost import scheduler_with_workers

FACTORS = ["mu_cone=0.12:0.22", "cone_angle=0.105:0.140", "chamfer_angle=0.95:1.15"]
#: Runs this many times cheaper than today (2.9 ms each, mostly the assembly of each sample's systems): the
#: projection of the speed-up once the fixed costs weigh more.
CHEAPER = 4.0


def study(runs: int, out: Path):
    n = max(1, runs // (len(FACTORS) + 2))  # Saltelli without second order: N (D + 2) runs
    return build_study("sobol", {"vary": FACTORS}, samples=n, seed=0, out=str(out), outputs="t_sync,peak_force")


def cpu_s(proc: psutil.Process) -> float:
    t = proc.cpu_times()
    return t.user + t.system


def reaped_cpu_s() -> float:
    """CPU seconds of this process's children that have exited (the stand-in worker)."""
    t = psutil.Process().cpu_times()
    return t.children_user + t.children_system


def children_cpu_s() -> dict[int, float]:
    """CPU seconds of this process's live descendants (the forkserver and the workers forked from it), by pid."""
    out = {}
    for p in psutil.Process().children(recursive=True):
        try:
            out[p.pid] = cpu_s(p)
        except psutil.NoSuchProcess:
            pass
    return out


def _worker_cpu_s() -> tuple[int, float]:
    return os.getpid(), time.process_time()


def load() -> str:
    return "load average " + " / ".join(f"{x:.2f}" for x in os.getloadavg()) + " (1 / 5 / 15 min)"


def timed(engine_factory, s):
    """Run study ``s``; wall and CPU seconds of the start and of the study, and the engine's batch timeline."""
    me = psutil.Process()
    k0, r0 = children_cpu_s(), reaped_cpu_s()
    t0, e0, c0 = time.perf_counter(), time.time(), cpu_s(me)
    with engine_factory() as eng:
        res = sobol.run(s, eng)
        t2, c2 = time.perf_counter(), cpu_s(me)
        # a forked worker's CPU clock starts at its fork: this is all of its CPU, its start included
        workers = eng.client.run(_worker_cpu_s) if eng.client is not None else {}
        k2 = children_cpu_s()
        fig = {"start": (eng.ready_at - e0) if eng.ready_at else 0.0, "study": t2 - t0, "main": c2 - c0,
               "tasks": eng.tasks, "timeline": eng.timeline, "t0": e0,
               "workers": {pid: cpu for pid, cpu in workers.values()}}
    fig["wall"] = time.perf_counter() - t0  # after the cluster's close, which a user waits for too
    fig["children"] = sum(v - k0.get(pid, 0.0) for pid, v in k2.items() if pid not in fig["workers"])
    fig["reaped"] = reaped_cpu_s() - r0
    fig["cpu"] = fig["main"] + fig["children"] + fig["reaped"] + sum(fig["workers"].values())
    return res, fig


def accounting(fig) -> str:
    """CPU seconds by process, and each process's share of the study's runs on the timeline."""
    here = os.getpid()
    study = fig["study"]
    lines = [f"      CPU s: main {fig['main']:.2f} (scheduler, nannies, client, Parquet, analysis"
             + (", and its own runs)" if fig["workers"] else ", runs)")]
    by_pid: dict[int, list] = {}
    for pid, start, seconds, cpu, runs in fig["timeline"]:
        by_pid.setdefault(pid, []).append((start - fig["t0"], seconds, cpu, runs))
    if fig["workers"]:
        lines[0] += (f"; other child processes (forkserver, dask scheduler) {fig['children']:.2f}; exited ones "
                     f"(the stand-in worker) {fig['reaped']:.2f}; workers "
                     + ", ".join(f"{c:.1f}" for c in fig["workers"].values()) + " (incl. their start)")
    ends = []
    for pid in [here] + [p for p in by_pid if p != here and p not in fig["workers"]] + list(fig["workers"]):
        spans = by_pid.get(pid, [])
        if not spans:
            continue
        busy, cpu, runs = (sum(x[i] for x in spans) for i in (1, 2, 3))
        first, last = min(x[0] for x in spans), max(x[0] + x[1] for x in spans)
        who = ("main process" if pid == here else f"worker {pid}" if pid in fig["workers"]
               else "stand-in worker (forked from the main process while the cluster starts)")
        lines.append(f"      {who}: {runs} runs in {len(spans)} batches from {first:.2f} s to {last:.2f} s, "
                     f"busy {busy:.1f} s, CPU {cpu:.1f} s = {cpu / runs * 1e3:.2f} ms per run")
        if pid in fig["workers"]:
            ends.append(last)
    if len(ends) > 1:
        lines.append(f"      cluster up at {fig['start']:.2f} s; tail: workers finished {max(ends) - min(ends):.2f} s "
                     f"apart; runs over at {max(ends):.2f} s, study (analysis, files) over at {study:.2f} s; "
                     f"{fig['tasks']} batches")
    return "\n".join(lines)


def projection(f1, fl, workers: int, k: float) -> str:
    """What is fixed in each path's wall time (not runs), and the speed-up if every run cost ``k`` times less.

    The runs' share of a wall time is their busy seconds (divided by the workers for the cluster, as if they
    ran side by side); the rest (the cluster's start, the batches' hand-over, the analysis, the files, the
    close) is taken as fixed. On a loaded machine the busy seconds include waiting for a core.
    """
    runs1 = sum(seconds for _, _, seconds, _, _ in f1["timeline"])
    runs2 = sum(seconds for _, _, seconds, _, _ in fl["timeline"]) / workers
    fixed1, fixed2 = f1["wall"] - runs1, fl["wall"] - runs2
    t1, t2 = fixed1 + runs1 / k, fixed2 + runs2 / k
    return (f"      fixed (not runs) of the wall: one process {fixed1:.2f} s, LocalCluster {fixed2:.2f} s; with runs "
            f"{k:g}x cheaper: {t1:.1f} s and {t2:.1f} s -> about {t1 / t2:.2f}x")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10_000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-scheduler", action="store_true", help="skip the run on a real dask scheduler")
    args = ap.parse_args(argv)
    print(f"{os.cpu_count()} cores, {load()}")
    with tempfile.TemporaryDirectory(prefix="bench-explore-") as tmp:
        tmp = Path(tmp)
        s = study(args.runs, tmp / "one")
        n = len(sobol.design(s))
        print(f"Sobol study, {n} runs ({len(FACTORS)} factors, N = {s.samples}), outputs t_sync and peak_force")
        one, f1 = timed(lambda: Engine(in_process=True, progress=False), s)
        print(f"  one process:               {f1['wall']:6.1f} s wall, {n / f1['wall']:6.0f} runs/s")
        print(accounting(f1))
        loc, fl = timed(lambda: Engine(workers=args.workers, progress=False), study(args.runs, tmp / "loc"))
        print(f"  LocalCluster, {args.workers} workers:   {fl['wall']:6.1f} s wall incl. {fl['start']:.1f} s cluster "
              f"start, {n / fl['wall']:6.0f} runs/s -> speed-up {f1['wall'] / fl['wall']:.2f}x "
              f"(targets >= 1.8x, <= 30 s in total)")
        print(accounting(fl))
        # what the neighbours' load changes least: the CPU each path takes in all its processes
        print(f"      CPU s of all processes: one process {f1['cpu']:.1f}, LocalCluster {fl['cpu']:.1f}; on "
              f"{args.workers} free cores at best {f1['cpu'] / (fl['cpu'] / args.workers):.2f}x")
        print(projection(f1, fl, args.workers, CHEAPER))
        same = one["Y"].tobytes() == loc["Y"].tobytes()
        print(f"  results identical to the one-process run: {same}")
        if args.no_scheduler:
            return
        t0 = time.perf_counter()
        with scheduler_with_workers(args.workers) as address:
            t_start = time.perf_counter() - t0
            rem, fr = timed(lambda: Engine(scheduler=address, progress=False), study(args.runs, tmp / "rem"))
        print(f"  dask scheduler + {args.workers} dask worker processes on localhost (started in {t_start:.1f} s): "
              f"{fr['wall']:.1f} s wall, {n / fr['wall']:.0f} runs/s")
        print(accounting(fr))
        same = rem["Y"].tobytes() == loc["Y"].tobytes()
        same_idx = rem["doc"]["indices"] == loc["doc"]["indices"]
        print(f"  results equal the LocalCluster's: runs {same}, Sobol indices {same_idx}")
        for o, t in loc["doc"]["indices"].items():
            print(f"  {o}: " + ", ".join(f"{k} S1 {t['S1'][k]:.3f} ST {t['ST'][k]:.3f}" for k in t["S1"]))
    print(load())


if __name__ == "__main__":
    main()
