"""Cost of the cone's thermal figures, against the run they come from.

* the thermal post-processing of one baseline run (``SimResult.thermal``: the
  direct Duhamel sum over its ~270 samples) against ``simulate`` of that run;
* the contact temperature of a 10-minute 1 kHz recording (600k samples, by
  FFT, what ``synchro-bag analyze`` does) against reading nothing but its
  friction-power column into numpy (a baseline of the same size);
* a shift-cycle test of N shifts against N single runs.

Each figure is the best of ``--repeat`` runs (the machine is shared). Usage::

    python benchmarks/bench_thermal.py [--repeat 3] [--shifts 5]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from synchro_sim import Params, profiles, simulate
from synchro_sim.shiftcycle import shift_cycle
from synchro_sim.thermal import cone_thermal, contact_temperature


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--shifts", type=int, default=5)
    a = ap.parse_args(argv)
    p, prof = Params(), profiles.PaperProfile()
    simulate(p, prof)  # compile and warm the caches
    t_run = best(lambda: simulate(p, prof), a.repeat)
    res = simulate(p, prof)
    t_th = best(lambda: cone_thermal(p, res.t, res.friction_power), a.repeat)
    print(f"one run: simulate {t_run * 1e3:.1f} ms, thermal figures {t_th * 1e3:.2f} ms "
          f"({t_th / t_run:.3f} of the run)")
    n = 600_001
    t = np.arange(n) * 1e-3
    q = 2e5 * (1 + np.sin(t))
    t_copy = best(lambda: np.array(q, copy=True).sum(), a.repeat)
    t_fft = best(lambda: contact_temperature(t, q, 13000.0), a.repeat)
    print(f"10 min at 1 kHz: contact temperature {t_fft * 1e3:.0f} ms ({t_fft / t_copy:.0f}x a copy of the column)")
    t_cyc = best(lambda: shift_cycle(p, prof, a.shifts, 5.0), 1)
    print(f"shift cycle of {a.shifts}: {t_cyc:.2f} s ({t_cyc / (a.shifts * t_run):.2f}x {a.shifts} single runs)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
