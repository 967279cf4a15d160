"""Force laws (docs/model.md, "Force laws"), as plain scalar functions.

All quantities SI. The film laws are those of a narrow conical film with the
normal gap h_n = s sin(alpha) (docs/model.md, I-4 and I-5): dynamic viscosity
eta = rho_oil * nu at the film temperature, a narrow-band squeeze film and a
Petroff shear torque. The per-state laws are evaluated in the compiled kernel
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


def squeeze_film_coefficient(p: Params, s: float) -> float:
    """Axial damping of the cone squeeze film at axial gap ``s``, N s/m.

    Narrow-band squeeze film of width b on the circumference 2 pi r_c, normal
    gap h_n = s sin(alpha), normal approach speed s' sin(alpha); its normal load
    2 pi r_c eta b^3 h_n' / h_n^3 has the axial component sin(alpha) of itself:
    F_a = 2 pi eta r_c b^3 s' / (s^3 sin(alpha)) (docs/model.md, I-4).
    """
    numerator, sin_alpha = squeeze_film_factors(p)
    return numerator / (s ** 3 * sin_alpha)


def squeeze_film_factors(p: Params) -> tuple[float, float]:
    """(2 pi eta r_c b^3, sin(alpha)): :func:`squeeze_film_coefficient` is numerator / (s^3 sin(alpha)).

    The compiled substep rule of the film phases (kernel.film_step) evaluates
    the same law with these factors, in the same order of operations.
    """
    return 2.0 * math.pi * p.film_viscosity * p.cone_radius * p.cone_length ** 3, math.sin(p.cone_angle)


def viscous_torque_coefficient(p: Params, s: float) -> float:
    """Torque per slip speed of the cone film at axial gap ``s``, N m s/rad.

    Petroff shear over the cone surface 2 pi r_c b with the normal gap
    h_n = s sin(alpha): 2 pi eta r_c^3 b / (s sin(alpha)).
    """
    return 2.0 * math.pi * p.film_viscosity * p.cone_radius ** 3 * p.cone_length / (s * math.sin(p.cone_angle))


def presync_torque(p: Params) -> float:
    """Indexing torque of the presynchronizer in 1a, N m: mu_alpha F_pre r_c / sin(alpha).

    The spring ring presses the synchronizer ring onto its cone with F_pre
    (``presync_force``, default F_spr) before the sleeve's own cone arrives
    (docs/model.md, I-17).
    """
    return p.cone_mu * p.presync_force * p.cone_radius / math.sin(p.cone_angle)


def detent_force_coefficients(p: Params, sense: float = 1.0) -> tuple[float, float]:
    """(F_0 N, K N/m) of the detent's axial force F = F_0 + K u over its travel u.

    The spring ring is pressed radially with F_spr + k_spr u tan(gamma) onto a
    groove flank at gamma to the shaft axis, with friction mu_spr. Sliding in
    ``sense`` (+1: climbing the flank, the override; -1: sliding back down),
    radial and axial balance give the axial force
    (F_spr + k_spr u tan g) (tan g + sense mu) / (1 - sense mu tan g)
    (docs/model.md, I-21).
    """
    tg, mu = math.tan(p.detent_angle), sense * p.mu_detent
    wedge = (tg + mu) / (1.0 - mu * tg)
    return p.detent_spring_force * wedge, p.detent_spring_rate * tg * wedge


def detent_force(p: Params, u: float = 0.0, sense: float = 1.0) -> float:
    """Axial force of the detent after the travel ``u`` (m), the spring ring sliding in ``sense``, N."""
    f0, k = detent_force_coefficients(p, sense)
    return f0 + k * u


def detent_work(p: Params, u0: float, u1: float) -> float:
    """Work of the shift against the climbing detent from travel ``u0`` to ``u1`` (m), J: the integral of F du."""
    f0, k = detent_force_coefficients(p, 1.0)
    return f0 * (u1 - u0) + 0.5 * k * (u1 * u1 - u0 * u0)
