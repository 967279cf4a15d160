"""Speed of the modified layout (Fig. 9) against the generic one, printed as figures.

    .venv/bin/python benchmarks/bench_layout.py [--repeat 5]

Prints, for each layout, the baseline's real-time factor (simulated s per wall s, best of
``--repeat``) on the compiled open-loop path and on the per-tick path (the profile called from
Python at every tick), the share of its ticks the stepper runs in Python (the film and
presynchronizer sub-phases), and the modified layout's figures as a ratio to the generic
layout's measured in the same run (the target: within 1.5x, both paths).
"""
from __future__ import annotations

import argparse
import time

from synchro_sim import Params, openloop, profiles, simulate


class PerTick:
    """The paper profile, not encodable: simulate() calls it from Python at every tick."""

    open_loop = True

    def __init__(self):
        self.inner = profiles.PaperProfile()

    def __call__(self, obs):
        return self.inner(obs)


def best_rtf(params: Params, make, repeat: int) -> tuple[float, object]:
    best, res = 0.0, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = simulate(params, make())
        wall = time.perf_counter() - t0
        best = max(best, res.t[-1] / wall)
    return best, res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    simulate(Params(layout="modified"), profiles.PaperProfile())  # warm: first calls, caches
    figures = {}
    for layout in ("generic", "modified"):
        p = Params(layout=layout)
        compiled, res = best_rtf(p, profiles.PaperProfile, a.repeat)
        per_tick, _ = best_rtf(p, PerTick, a.repeat)
        python_ticks = sum(ph in openloop._STATE_SUBSTEP_PHASES[layout] for ph in res.phase[:-1])
        figures[layout] = (compiled, per_tick)
        print(f"{layout:9s} compiled {compiled:8.0f}x real time  per-tick {per_tick:7.0f}x real time  "
              f"stepper ticks {python_ticks} of {len(res.phase) - 1}  t_sync {res.t_sync * 1e3:.2f} ms")
    g, m = figures["generic"], figures["modified"]
    print(f"modified / generic: compiled {g[0] / m[0]:.2f}x the time, per-tick {g[1] / m[1]:.2f}x the time "
          f"(target <= 1.5x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
