"""Force laws (docs/model.md, "Force laws"), as plain scalar functions.

All quantities SI. The film laws follow Lovas (the paper's ref. [2]) with the
corrections explained in docs/model.md: dynamic viscosity eta = rho_oil * nu
at the film temperature, and a dimensionally consistent (Petroff) viscous
torque.
"""
from __future__ import annotations

import math

from .params import Params


def prescribed_sleeve(p: Params, t: float) -> tuple[float, float, float]:
    """Sleeve angle, speed and acceleration prescribed by the shaft at ``t``.

    omega_s(t) = omega_s0 + A sin(2 pi f t + vartheta), theta_s(0) = 0.
    """
    w0, amp = p.sleeve_speed, p.vibration_amplitude
    if amp == 0.0:
        return w0 * t, w0, 0.0
    om = 2.0 * math.pi * p.vibration_frequency
    ph = om * t + p.vibration_phase
    if om == 0.0:
        s = math.sin(p.vibration_phase)
        return (w0 + amp * s) * t, w0 + amp * s, 0.0
    theta = w0 * t + amp / om * (math.cos(p.vibration_phase) - math.cos(ph))
    return theta, w0 + amp * math.sin(ph), amp * om * math.cos(ph)


def squeeze_film_coefficient(p: Params, h: float) -> float:
    """Damping of the cone squeeze film, N s/m (Lovas: 16 pi eta sin(alpha) r_c (b/h)^3)."""
    return (16.0 * math.pi * p.film_viscosity * math.sin(p.cone_angle) * p.cone_radius
            * (p.cone_length / h) ** 3)


def viscous_torque_coefficient(p: Params, h: float) -> float:
    """Torque per slip speed of the cone film, N m s/rad (Petroff: 2 pi eta r_c^3 b / h)."""
    return 2.0 * math.pi * p.film_viscosity * p.cone_radius ** 3 * p.cone_length / h


def asperity_share(p: Params, gap: float) -> float:
    """Share of the axial cone load carried by asperities in mixed friction, 0..1."""
    if gap >= p.mixed_clearance:
        return 0.0
    if gap <= 0.0:
        return 1.0
    return 1.0 - gap / p.mixed_clearance


def sliding_friction(coefficient: float, v: float, v_scale: float) -> float:
    """Regularised Coulomb sliding friction force opposing ``v``, N."""
    if coefficient == 0.0:
        return 0.0
    return coefficient * math.tanh(v / v_scale)


def cone_torque_per_axial_force(p: Params) -> float:
    """Dry cone torque per axial cone force, mu r_c / sin(alpha), m."""
    return p.cone_torque_per_axial_force


def index_torque_per_axial_force(p: Params) -> float:
    """Unblocking (index) torque of the chamfer per axial force, m."""
    return p.index_torque_per_axial_force
