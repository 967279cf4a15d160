"""Shared helpers of the simulator tests (no ROS)."""
from __future__ import annotations

from synchro_sim import Params, Stepper, profiles


def stepped_paper_run(params: Params) -> tuple[Stepper, float]:
    """The paper profile stepped tick by tick (1 kHz) to the end of the shift: the stepper and the
    largest constraint residual |Phi| seen at a tick."""
    st = Stepper(params)
    prof = profiles.PaperProfile()
    worst, k = 0.0, 0
    while not st.done:
        st.step_to((k + 1) * 1e-3, prof(st.observation(k)))
        worst = max(worst, st.constraint_residual())
        k += 1
    return st, worst
