"""Force laws (docs/model.md, "Force laws"), as plain scalar functions.

All quantities SI. The film laws follow Lovas (the paper's ref. [2]) with the
corrections explained in docs/model.md: dynamic viscosity eta = rho_oil * nu
at the film temperature, and a dimensionally consistent (Petroff) viscous
torque. The per-state laws are evaluated in the compiled kernel
(synchro_sim/kernel.py); here are the coefficients it is built from.
"""
from __future__ import annotations

import math

from . import kernel
from .params import Params


def prescribed_sleeve(p: Params, t: float) -> tuple[float, float, float]:
    """Sleeve angle, speed and acceleration prescribed by the shaft at ``t``.

    omega_s(t) = omega_s0 + A sin(2 pi f t + vartheta), theta_s(0) = 0.
    """
    return kernel.sleeve_motion(p.sleeve_speed, p.vibration_amplitude, 2.0 * math.pi * p.vibration_frequency,
                                p.vibration_phase, float(t))


def squeeze_film_coefficient(p: Params, h: float) -> float:
    """Damping of the cone squeeze film, N s/m (Lovas: 16 pi eta sin(alpha) r_c (b/h)^3)."""
    return (16.0 * math.pi * p.film_viscosity * math.sin(p.cone_angle) * p.cone_radius
            * (p.cone_length / h) ** 3)


def viscous_torque_coefficient(p: Params, h: float) -> float:
    """Torque per slip speed of the cone film, N m s/rad (Petroff: 2 pi eta r_c^3 b / h)."""
    return 2.0 * math.pi * p.film_viscosity * p.cone_radius ** 3 * p.cone_length / h


def presync_torque(p: Params) -> float:
    """Indexing torque of the presynchronizer in 1a, N m: mu_alpha F_pre r_c / sin(alpha).

    The spring ring presses the synchronizer ring onto its cone with F_pre
    (``presync_force``, default F_spr) before the sleeve's own cone arrives
    (docs/model.md, I-17).
    """
    return p.mu_cone * p.presync_force * p.cone_radius / math.sin(p.cone_angle)
