"""synchro_sim: a generic gearbox synchronizer as a constrained-Lagrangian DAE.

The model of Irfan, Berbyuk & Johansson (ICoEV 2015): five coordinates
q = [x_s, theta_s, x_r, theta_r, theta_g] (sleeve, ring, gearwheel), a
constraint set per sub-phase (1a..4), solved as M qdd + Phi_q^T lambda = Q,
Phi(q, t) = 0. Plain numpy/scipy/numba; no ROS. See docs/model.md.
"""
from . import profiles
from .constraints import CONSTRAINTS
from .dynamics import ENERGY_TERMS
from .params import PARAM_SPECS, Params, ParamSpec
from .phases import CLASH, ENGAGED, PHASE_CODES, PHASE_LABELS, PHASE_NAMES, PHASES, PhaseEvent
from .result import CSV_COLUMNS, PhaseSpan, SimResult
from .simulate import simulate, simulate_commands, simulate_sequence, tick_period_ns
from .stepper import DEFAULT_DT_MAX, EVENT_TOL, Clash, Stepper, StepOutputs

#: Order of the generalized coordinates q.
COORDINATES: tuple[str, ...] = ("x_s", "theta_s", "x_r", "theta_r", "theta_g")

__all__ = [
    "CLASH", "COORDINATES", "CONSTRAINTS", "CSV_COLUMNS", "DEFAULT_DT_MAX", "ENERGY_TERMS", "ENGAGED", "EVENT_TOL",
    "PARAM_SPECS", "PHASES", "PHASE_CODES", "PHASE_LABELS", "PHASE_NAMES", "Clash", "ParamSpec", "Params",
    "PhaseEvent", "PhaseSpan", "SimResult", "StepOutputs", "Stepper", "profiles", "simulate",
    "simulate_commands", "simulate_sequence", "tick_period_ns",
]
