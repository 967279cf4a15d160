"""Where the compiled open-loop loop's time goes, per call, tick and RK4 substep.

    .venv/bin/python benchmarks/bench_kernel.py [--repeat 2000] [--vibration]

Records the arguments of every kernel.drive_ticks call of the baseline run
(simulate with the paper profile; ``--vibration``: one run of the vibration
study of benchmarks/bench_sim.py, 100 Hz and 5 rad/s), then replays each call ``--repeat`` times
from fresh copies of its inputs and prints its thread CPU time per call (best
and median). The work each call does (RK4 substeps, right-hand sides, event
search iterations) is counted by running the same calls once through the
kernel's Python source (kernel.py executed without numba), so the per-substep
cost is the compiled time divided by the counted work. The replayed calls must
reproduce the recorded outputs bit for bit, which the script checks.
"""
from __future__ import annotations

import argparse
import inspect
import time

import numpy as np

from synchro_sim import Params, kernel, profiles, simulate


def record_calls(p):
    """Every drive_ticks call of one baseline run: (inputs, outputs), as copies."""
    calls = []
    drive = kernel.drive_ticks

    def recording(*args):
        before = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
        status = drive(*args)
        after = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
        calls.append((before, after, status))
        return status

    kernel.drive_ticks = recording
    try:
        res = simulate(p, profiles.PaperProfile())
    finally:
        kernel.drive_ticks = drive
    return res, calls


def python_kernel():
    """kernel.py's source executed without numba, with counters on its calls."""
    src = inspect.getsource(kernel).replace("from numba import njit\n", "")
    ns = {"njit": lambda *a, **k: (lambda f: f), "__name__": "kernel_py"}
    exec(compile(src, "kernel_py", "exec"), ns)  # noqa: S102 - the project's own source
    counts = {"rk4": 0, "substeps": 0, "evaluate": 0, "advance": 0}
    h_now = [0.0]

    def counter(fn, key, h_arg=None, advance=False):
        def counted(*a):
            counts[key] += 1
            if advance:
                h_now[0] = (a[1] - a[0]) / a[2]  # advance's substep length
            if h_arg is not None:
                counts["substeps"] += a[h_arg] == h_now[0]  # else an event search's re-integration
            return fn(*a)
        return counted

    # the kernel's right-hand side and substep under the names it calls them by
    for name in ("_evaluate_ref_inline",):  # evaluate()'s and rk4's one right-hand side
        ns[name] = counter(ns[name], "evaluate")
    for name in ("advance", "_advance_inline"):
        if name in ns:
            ns[name] = counter(ns[name], "advance", advance=True)
    for name in ("_rk4", "_rk4_inline") if "_rk4" in ns else ("rk4",):
        ns[name] = counter(ns[name], "rk4", h_arg=4)
    return ns, counts


def fresh(before):
    return [a.copy() if isinstance(a, np.ndarray) else a for a in before]


def same(a, b):
    return all((x.tobytes() == y.tobytes()) if isinstance(x, np.ndarray) else x == y for x, y in zip(a, b))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2000)
    ap.add_argument("--vibration", action="store_true", help="a run of the vibration study instead")
    args = ap.parse_args(argv)
    p = Params()
    if args.vibration:
        p = p.replace(vibration_frequency=100.0, vibration_amplitude=5.0, vibration_phase=0.7,
                      engaging_tooth_phase=0.01)
    simulate(p, profiles.PaperProfile())  # load the compiled kernels
    res, calls = record_calls(p)

    ns, counts = python_kernel()
    rows = []
    for before, after, status in calls:
        a = fresh(before)
        for key in counts:
            counts[key] = 0
        st_py = ns["drive_ticks"](*a)
        work = dict(counts)
        if st_py != status or not same(a, after):
            raise RuntimeError("the kernel's Python source does not reproduce the compiled call")
        ticks = int(after[1][kernel.IS_K] - before[1][kernel.IS_K])
        cpu = []
        for _ in range(args.repeat):
            a = fresh(before)
            c0 = time.thread_time_ns()
            kernel.drive_ticks(*a)
            cpu.append(time.thread_time_ns() - c0)
        if not same(a, after):
            raise RuntimeError("a replayed call does not reproduce the recorded outputs")
        rows.append((ticks, work, min(cpu) / 1e3, float(np.median(cpu)) / 1e3))

    print(f"{'vibration run' if args.vibration else 'baseline'}: {len(calls)} drive_ticks calls, t_engaged {res.t_engaged * 1e3:.3f} ms; each call replayed "
          f"{args.repeat} times (thread CPU, us)")
    print(f"{'call':>4} {'ticks':>5} {'advance':>7} {'substeps':>8} {'search':>6} {'rhs':>5} {'best':>8} "
          f"{'median':>8} {'us/tick':>7} {'us/rk4':>7}")
    tot = {"ticks": 0, "rk4": 0, "substeps": 0, "best": 0.0, "median": 0.0, "evaluate": 0}
    for i, (ticks, work, best, med) in enumerate(rows):
        # rk4 calls: the substeps, the search's re-integrations, and the final one to an event
        print(f"{i:>4} {ticks:>5} {work['advance']:>7} {work['substeps']:>8} {work['rk4'] - work['substeps']:>6} "
              f"{work['evaluate']:>5} {best:>8.2f} {med:>8.2f} {best / max(ticks, 1):>7.3f} "
              f"{best / max(work['rk4'], 1):>7.3f}")
        tot["ticks"] += ticks
        tot["rk4"] += work["rk4"]
        tot["substeps"] += work["substeps"]
        tot["evaluate"] += work["evaluate"]
        tot["best"] += best
        tot["median"] += med
    print(f"total: {tot['ticks']} ticks, {tot['substeps']} substeps + {tot['rk4'] - tot['substeps']} event-search "
          f"re-integrations = {tot['rk4']} RK4 calls, "
          f"{tot['evaluate']} right-hand sides; compiled {tot['best']:.1f} us (sum of best), "
          f"{tot['median']:.1f} us (sum of medians) -> {tot['best'] / tot['ticks']:.3f} us per tick, "
          f"{tot['best'] / tot['rk4']:.3f} us per RK4 call, {tot['best'] / tot['evaluate'] * 1e3:.0f} ns per "
          f"right-hand side")


if __name__ == "__main__":
    main()
