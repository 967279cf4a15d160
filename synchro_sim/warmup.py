"""Compile and cache every kernel signature, so that no user command pays the first compile.

    python -m synchro_sim.warmup

scripts/setup.sh runs this. numba caches the machine code next to
synchro_sim/kernel.py (``cache=True``); this runs each entry point once with
the argument types the package uses: the compiled open-loop path, the
per-tick path of a closed-loop profile, a vibrating shaft, the stepper's
outputs and a single RK4 substep. When the cache is current it only loads it.
"""
from __future__ import annotations

import sys
import time

from .dynamics import PhaseSystem
from .params import Params
from .profiles import PaperProfile, SequenceProfile, TableProfile
from .simulate import simulate, simulate_commands
from .stepper import Stepper


def warm_up() -> None:
    p = Params()
    simulate(p, PaperProfile())
    simulate(p, PaperProfile())  # again: on the systems the first run assembled (entry.enter_relocked)
    simulate(p, TableProfile([0.0, 0.2], [0.0, 400.0]), t_end=0.01)
    simulate(p, SequenceProfile([100.0] * 5))
    simulate(p, lambda obs: 300.0 if obs.slip > 0 else 100.0, t_end=0.01)  # closed loop: per tick
    simulate(p.replace(vibration_amplitude=5.0), PaperProfile(), stop_at_sync=True, t_end=0.01)
    simulate_commands(p, [0.0, 0.001], [10.0, 20.0], t_end=0.002)
    st = Stepper(p)
    st.apply(10.0)
    st.step_to(1e-3, 10.0)
    st.outputs()
    st.observation(1)
    st.constraint_residual()
    s = PhaseSystem(p, "1a", st.q)
    s.rk4(0.0, st.q, st.qd, [0.0] * 9, 1e-4, 10.0)


def main(argv=None) -> int:
    t0 = time.perf_counter()
    warm_up()
    print(f"synchro_sim: kernels compiled and cached ({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
