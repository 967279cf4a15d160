"""A stepper's start state, worked out once per parameter set, is the one a stepper on nothing shared builds."""
from __future__ import annotations

import numpy as np
import pytest

from synchro_sim import Params, Stepper, assembled, profiles, simulate
from synchro_sim.phases import TERMINAL

_ARRAYS = ("t", "q", "qd", "lambdas", "shift_force", "cone_torque", "cone_normal_force", "chamfer_force",
           "spline_torque", "drive_torque", "slip", "friction_power", "commands")


def _start(st: Stepper) -> tuple:
    """Everything observable of a stepper at its initial state, as exact bits."""
    o = st.outputs()
    values = [st.t, st.phase, st.force, st.kinetic_energy_initial, o.cone_torque, o.cone_normal_force,
              o.chamfer_force, o.spline_torque, o.drive_torque, o.slip, o.friction_power, o.cone_temperature]
    arrays = [st.q, st.qd, o.effort, o.lambdas, st._g, *st._evaluation()]
    return (np.array(values[:1] + values[2:], dtype=float).tobytes(), values[1],
            tuple(a.tobytes() for a in arrays), tuple(sorted(st.energy.items())))


def _fresh(p: Params) -> tuple:
    assembled.clear()  # nothing shared: this stepper assembles and evaluates its start itself
    return _start(Stepper(p))


def _series(res) -> tuple:
    return (tuple(getattr(res, k).tobytes() for k in _ARRAYS), tuple(res.phase), res.t_sync, res.t_engaged,
            tuple(sorted(res.energy.items())))


def _run_to_end(st: Stepper) -> None:
    prof = profiles.PaperProfile()
    k = 0
    while st.phase not in TERMINAL and k < 2000:
        st.step_to((k + 1) * 1e-3, prof(st.observation(k)))
        k += 1
    assert st.phase in TERMINAL


@pytest.mark.parametrize("layout", ["generic", "modified"])
def test_reset_after_a_run_is_a_fresh_start(layout):
    p = Params(layout=layout)
    reference = _fresh(p)
    st = Stepper(p)
    _run_to_end(st)
    st.reset()
    assert _start(st) == reference
    equal = Params(layout=layout)  # an equal parameter set, another object
    assert equal is not p
    assert _start(Stepper(equal)) == reference


def test_reset_to_other_parameters_takes_theirs():
    p, other = Params(), Params(sleeve_speed=90.0, ring_slip_fraction_initial=0.3)
    reference = _fresh(other)
    st = Stepper(p)
    _run_to_end(st)
    st.reset(other)
    assert st.params is other
    assert _start(st) == reference
    st.reset(p)
    assert _start(st) == _fresh(p)


def test_repeated_runs_equal_a_run_on_nothing_shared():
    p = Params()
    reference = _fresh(p)
    first = _series(simulate(p, profiles.PaperProfile()))
    # the same object again, an equal one, an equal copy; a run must leave the kept start as it was
    for params in (p, p, Params(), p.replace(vibration_phase=0.0)):
        assert _series(simulate(params, profiles.PaperProfile())) == first
        assert _start(Stepper(params)) == reference


def test_negative_zero_is_another_parameter_set():
    # equal parameter sets are found by their bits: 0.0 and -0.0 must not share a start
    p = Params(vibration_phase=0.0)
    q = Params(vibration_phase=-0.0)
    assert p == q
    st_p, st_q = Stepper(p), Stepper(q)
    assert st_p._run is not st_q._run
    assert _start(st_q) == _fresh(q)
