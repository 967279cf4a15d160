"""Design exploration at scale, printed as figures.

    .venv/bin/python benchmarks/bench_explore.py [--runs 10000] [--workers 2]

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
line also gives CPU seconds: the main process's (it hosts the LocalCluster's
scheduler and nannies, takes the results and writes them), the worker
processes' (with the forkserver they are forked from) and each worker's
share of the study's wall time that it did not compute ("idle": waiting for
work, or for a core the neighbours hold). The load average is printed
before and after.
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


def study(runs: int, out: Path):
    n = max(1, runs // (len(FACTORS) + 2))  # Saltelli without second order: N (D + 2) runs
    return build_study("sobol", {"vary": FACTORS}, samples=n, seed=0, out=str(out), outputs="t_sync,peak_force")


def cpu_s(proc: psutil.Process) -> float:
    t = proc.cpu_times()
    return t.user + t.system


def children_cpu_s() -> float:
    """CPU seconds of this process's live descendants (the forkserver and the workers forked from it)."""
    total = 0.0
    for p in psutil.Process().children(recursive=True):
        try:
            total += cpu_s(p)
        except psutil.NoSuchProcess:
            pass
    return total


def _worker_cpu_s() -> tuple[int, float]:
    return os.getpid(), time.process_time()


def load() -> str:
    return "load average " + " / ".join(f"{x:.2f}" for x in os.getloadavg()) + " (1 / 5 / 15 min)"


def timed(engine_factory, s):
    """Run study ``s``; wall and CPU seconds of the start and of the study."""
    me = psutil.Process()
    t0, c0, k0 = time.perf_counter(), cpu_s(me), children_cpu_s()
    with engine_factory() as eng:
        t1, c1, k1 = time.perf_counter(), cpu_s(me), children_cpu_s()
        w0 = eng.client.run(_worker_cpu_s) if eng.client is not None else {}
        res = sobol.run(s, eng)
        t2, c2 = time.perf_counter(), cpu_s(me)
        w1 = eng.client.run(_worker_cpu_s) if eng.client is not None else {}
        tasks, busy = eng.tasks, eng.busy_s
    t3 = time.perf_counter()  # after the cluster's close, which a user waits for too
    workers = [(w1[k][1] - w0[k][1], busy.get(w0[k][0], 0.0)) for k in sorted(w0)]
    fig = {"wall": t3 - t0, "start": t1 - t0, "study": t2 - t1, "main_start": c1 - c0, "children_start": k1 - k0,
           "main_study": c2 - c1, "workers": workers, "tasks": tasks}
    return res, fig


def accounting(fig) -> str:
    text = f"      CPU s: main {fig['main_study']:.2f} in the study"
    if fig["workers"]:
        work = ", ".join(f"{c:.1f}" for c, _ in fig["workers"])
        held = ", ".join(f"{b - c:.1f}" for c, b in fig["workers"])
        wait = ", ".join(f"{fig['study'] - b:.1f}" for _, b in fig["workers"])
        text += (f" ({fig['main_start']:.2f} in the start, {fig['children_start']:.2f} in child processes); "
                 f"workers {work}\n      of the study's {fig['study']:.1f} s wall each worker was held off its core "
                 f"in a task {held} s and waited for a task {wait} s; {fig['tasks']} tasks")
    return text


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10_000)
    ap.add_argument("--workers", type=int, default=2)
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
        same = one["Y"].tobytes() == loc["Y"].tobytes()
        print(f"  results identical to the one-process run: {same}")
        t0 = time.perf_counter()
        with scheduler_with_workers(args.workers) as address:
            t_start = time.perf_counter() - t0
            rem, fr = timed(lambda: Engine(scheduler=address, progress=False), study(args.runs, tmp / "rem"))
        print(f"  dask scheduler + {args.workers} dask worker processes on localhost (started in {t_start:.1f} s): "
              f"{fr['wall']:.1f} s wall, {n / fr['wall']:.0f} runs/s")
        print(accounting(fr).replace(" in child processes", " here"))
        same = rem["Y"].tobytes() == loc["Y"].tobytes()
        same_idx = rem["doc"]["indices"] == loc["doc"]["indices"]
        print(f"  results equal the LocalCluster's: runs {same}, Sobol indices {same_idx}")
        for o, t in loc["doc"]["indices"].items():
            print(f"  {o}: " + ", ".join(f"{k} S1 {t['S1'][k]:.3f} ST {t['ST'][k]:.3f}" for k in t["S1"]))
    print(load())


if __name__ == "__main__":
    main()
