"""Start-up warm-up: one whole shift stepped and filled before the node's first tick.

The first entry of a process into a sub-phase costs far more than any later one
(measured: 7 ms of CPU at the first 1b, 6 ms at the first engagement, 0.3-0.5 ms at
1c-1e and 3a; a whole first shift 33 ms of CPU against 16 ms for the next one):
compiled kernels load lazily and sub-phase systems are built on first use. In a
lockstep run at control_rate 100 Hz one such tick is worth dozens of commands, so
the node pays it once at start-up, on a stepper of its own (the run's stepper is
not touched, so no result changes), before any state goes out.
"""
from __future__ import annotations

from synchro_sim import Params, Stepper

from .tick_wire import TickWire, load_compiled

__all__ = ["warm_shift"]

#: The warm-up's shift force: a ramp at this rate, N/s, held at WARM_FORCE_MAX, N (a shift
#: through every sub-phase to engagement under the paper's parameters, in about 0.26 s).
WARM_FORCE_RATE = 2000.0
WARM_FORCE_MAX = 400.0
#: Longest warm-up, simulated s (parameters under which the ramp never engages).
WARM_MAX_S = 1.0

_warmed: set = set()  # layouts warmed in this process (a forked child inherits them)


def warm_shift(params: Params, dt_max: float, period_ns: int) -> tuple[str, ...]:
    """Step a fresh stepper of ``params`` through a shift at ``period_ns`` ticks, filling each
    tick's messages, until it is done (at most :data:`WARM_MAX_S`); once per layout and
    process. The phases it went through, in order (empty when this layout was warm already)."""
    if params.layout in _warmed:
        return ()
    st = Stepper(params, dt_max=dt_max)
    wire = TickWire("", clock=True)
    phases = [st.phase]
    n = max(1, int(WARM_MAX_S * 1e9 / period_ns))
    for k in range(1, n + 1):
        t = k * period_ns * 1e-9
        events = st.step_to(t, min(WARM_FORCE_RATE * (t - period_ns * 1e-9), WARM_FORCE_MAX))
        phases += [ev.after for ev in events]
        if k == 1:
            load_compiled(st)  # also the finished shift's fill, should this one never finish
        wire.fill(st, k * period_ns, 0.0)
        if st.done:
            break
    wire.fill(st, (n + 1) * period_ns, 0.0)  # a finished shift's fill, too
    _warmed.add(params.layout)
    return tuple(phases)
