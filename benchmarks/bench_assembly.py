"""What a study run at a parameter set not seen before costs over one at an assembled set, printed as figures.

    .venv/bin/python benchmarks/bench_assembly.py [--runs 60] [--repeat 3]

Every sample of a Sobol, Monte Carlo or Pareto study has its own parameters,
so each run assembles its sub-phase systems and event rows before it
simulates. For two samples of ``--runs`` runs each (explore.runs.run_one):

- a Sobol design of benchmarks/bench_explore.py's three factors (mu_cone,
  cone_angle, chamfer_angle; Saltelli's rows share values between samples),
- a Monte Carlo tolerance study, five factors drawn from normal distributions
  (mu_cone, cone_radius, chamfer_angle, sleeve_mass, cone_angle: no two
  samples share a value),

prints the thread CPU time per run with the caches emptied (new parameters)
and the same samples run again at once (assembled), the best of ``--repeat``,
and their ratio (target: <= 1.5x). Both are measured in the same process, one
after the other, so the ratio holds under a shared machine's load; say what
load the figures were taken under (the load average is printed). Then the
same per run for the outputs without peak_force, which run_one takes from
simulate_final's stepper instead of a full result.
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path
from tempfile import TemporaryDirectory

from synchro_sim import Params, assembled
from synchro_sim.explore import build_study, montecarlo, sobol
from synchro_sim.explore.runs import run_one

SOBOL = ["mu_cone=0.12:0.22", "cone_angle=0.105:0.140", "chamfer_angle=0.95:1.15"]
TOLERANCES = ["mu_cone=normal:0.17,0.01", "cone_radius=normal:0.1,0.001", "chamfer_angle=normal:1.047,0.01",
              "sleeve_mass=normal:1.5,0.05", "cone_angle=normal:0.122,0.002"]


def per_run_cpu_s(base: Params, study, rows, outputs) -> float:
    t0 = time.thread_time()
    for row in rows:
        run_one(base, study.profile, study.keys, outputs, row)
    return (time.thread_time() - t0) / len(rows)


def measure(base: Params, study, X, outputs, runs: int, repeat: int) -> tuple[float, float]:
    """(best CPU s per run at new parameters, best at assembled ones) over ``repeat`` disjoint slices."""
    new, again = [], []
    for k in range(repeat):
        rows = X[k * runs:(k + 1) * runs]
        assembled.clear()
        new.append(per_run_cpu_s(base, study, rows, outputs))
        again.append(per_run_cpu_s(base, study, rows, outputs))
    return min(new), min(again)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=60, help="runs per slice (at most assembled.MAX_PARAMETER_SETS)")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    runs = min(args.runs, assembled.MAX_PARAMETER_SETS)
    print("load average " + " / ".join(f"{x:.2f}" for x in os.getloadavg()) + " (1 / 5 / 15 min)")
    base = Params()
    with TemporaryDirectory() as tmp:
        n = runs * args.repeat
        s = build_study("sobol", {"vary": SOBOL}, samples=-(-n // (len(SOBOL) + 2)), seed=0,
                        out=str(Path(tmp) / "s"), outputs="t_sync,peak_force")
        m = build_study("montecarlo", {"vary": TOLERANCES}, samples=n, seed=0, out=str(Path(tmp) / "m"),
                        outputs="t_sync,peak_force,clash")
        samples = (("sobol", s, sobol.design(s)), ("montecarlo", m, montecarlo.draw(m)))
        run_one(base, s.profile, s.keys, s.outputs, samples[0][2][0])  # the kernels loaded, not timed
        for name, study, X in samples:
            for outputs in (study.outputs, ("t_sync", "cone_friction_work", "clash")):
                new, again = measure(base, study, X, outputs, runs, args.repeat)
                print(f"{name:10s} outputs {','.join(outputs):32s} new parameters {new * 1e3:6.3f} ms CPU/run, "
                      f"assembled {again * 1e3:6.3f} ms, ratio {new / again:4.2f}x (target <= 1.5x)")
    print("load average " + " / ".join(f"{x:.2f}" for x in os.getloadavg()) + " (1 / 5 / 15 min)")


if __name__ == "__main__":
    main()
