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
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from synchro_sim.explore import Engine, build_study, sobol
from synchro_sim.explore.localhost import scheduler_with_workers

FACTORS = ["mu_cone=0.12:0.22", "cone_angle=0.105:0.140", "chamfer_angle=0.95:1.15"]


def study(runs: int, out: Path):
    n = max(1, runs // (len(FACTORS) + 2))  # Saltelli without second order: N (D + 2) runs
    return build_study("sobol", {"vary": FACTORS}, samples=n, seed=0, out=str(out), outputs="t_sync,peak_force")


def timed(engine_factory, s):
    t0 = time.perf_counter()
    with engine_factory() as eng:
        t_up = time.perf_counter() - t0
        res = sobol.run(s, eng)
    return res, time.perf_counter() - t0, t_up


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10_000)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-explore-") as tmp:
        tmp = Path(tmp)
        s = study(args.runs, tmp / "one")
        n = len(sobol.design(s))
        print(f"Sobol study, {n} runs ({len(FACTORS)} factors, N = {s.samples}), outputs t_sync and peak_force")
        one, wall_one, _ = timed(lambda: Engine(in_process=True, progress=False), s)
        print(f"  one process:               {wall_one:6.1f} s wall, {n / wall_one:6.0f} runs/s")
        loc, wall_loc, up = timed(lambda: Engine(workers=args.workers, progress=False), study(args.runs, tmp / "loc"))
        print(f"  LocalCluster, {args.workers} workers:   {wall_loc:6.1f} s wall incl. {up:.1f} s cluster start, "
              f"{n / wall_loc:6.0f} runs/s -> speed-up {wall_one / wall_loc:.2f}x "
              f"(targets >= 1.8x, <= 30 s in total)")
        same = one["Y"].tobytes() == loc["Y"].tobytes()
        print(f"  results identical to the one-process run: {same}")
        t0 = time.perf_counter()
        with scheduler_with_workers(args.workers) as address:
            t_start = time.perf_counter() - t0
            rem, wall_rem, _ = timed(lambda: Engine(scheduler=address, progress=False), study(args.runs, tmp / "rem"))
        print(f"  dask scheduler + {args.workers} dask worker processes on localhost (started in {t_start:.1f} s): "
              f"{wall_rem:.1f} s wall, {n / wall_rem:.0f} runs/s")
        same = rem["Y"].tobytes() == loc["Y"].tobytes()
        same_idx = rem["doc"]["indices"] == loc["doc"]["indices"]
        print(f"  results equal the LocalCluster's: runs {same}, Sobol indices {same_idx}")
        for o, t in loc["doc"]["indices"].items():
            print(f"  {o}: " + ", ".join(f"{k} S1 {t['S1'][k]:.3f} ST {t['ST'][k]:.3f}" for k in t["S1"]))


if __name__ == "__main__":
    main()
