"""Thermal load of the cone: specific friction work and power, bulk and contact temperatures.

Everything here is post-processing of a run's cone friction power (the
ledger's viscous, mixed and dry cone terms, docs/model.md I-16), except the
temperature coupling of mu, which :class:`~synchro_sim.params.Params` applies
through ``cone_temperature_start`` (docs/model.md, section 11):

* friction area A = 2 pi r_c b; specific friction work W / A, J/m^2, and
  peak specific friction power max P / A, W/m^2;
* lumped bulk heat balance: the ring's cone takes the share s of the heat,
  Delta T_ring = s W / (m_r c_r), the gear's cone (1 - s) W / (m_g c_g);
* contact (mean surface) temperature of the ring's friction surface, a
  semi-infinite body under the flux q(t) = s P(t) / A (Carslaw & Jaeger,
  *Conduction of Heat in Solids*, 2nd ed., 1959, ch. II, the semi-infinite
  solid with a prescribed surface flux; Duhamel's superposition):
  Delta T_c(t) = 1 / (e_r sqrt(pi)) int_0^t q(tau) / sqrt(t - tau) dtau,
  which is 2 q sqrt(t / pi) / e_r for a constant flux;
* between repeated shifts both cones cool towards the oil temperature as
  exp(-t / tau).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import Params

#: Ledger terms that are friction at the cone (docs/model.md I-16).
CONE_ENERGY_TERMS: tuple[str, ...] = ("viscous_torque_loss", "mixed_friction_loss", "cone_friction_loss")

#: Usual design limits of cone linings against steel, in oil: (specific friction work J/m^2, peak
#: specific friction power W/m^2). Sources and reading: docs/model.md, section 11.
LINING_LIMITS: dict[str, tuple[float, float]] = {
    "brass": (0.09e6, 0.31e6),
    "steel_molybdenum": (0.53e6, 0.84e6),
    "carbon": (1.0e6, 1.0e6),
}


def friction_area(p: Params) -> float:
    """The cone's friction area 2 pi r_c b, m^2."""
    return 2.0 * math.pi * p.cone_radius * p.cone_length


#: Up to this many samples the Duhamel sum is evaluated directly (exact on any grid, O(N^2)); above it by FFT.
DIRECT_MAX = 4000


def contact_temperature(t: np.ndarray, flux: np.ndarray, effusivity: float) -> np.ndarray:
    """Surface temperature rise of a semi-infinite body under the surface flux ``flux`` (W/m^2), K.

    The flux is held from ``t[i]`` to ``t[i+1]`` (zero-order hold, as the
    samples of a run); Duhamel's integral is then exact:
    Delta T(t_n) = 2 / (e sqrt(pi)) sum_{k<n} q_k (sqrt(t_n - t_k) - sqrt(t_n - t_{k+1})).
    Up to :data:`DIRECT_MAX` samples the sum is taken as written. Longer
    series (recordings of minutes) are held onto a uniform grid at their
    median step and convolved by FFT, exact on a uniform grid and within
    the step's jitter otherwise.
    """
    t = np.asarray(t, dtype=float)
    q = np.asarray(flux, dtype=float)
    if t.shape != q.shape or t.ndim != 1:
        raise ValueError("contact_temperature: t and flux must be 1-D and equally long")
    scale = 2.0 / (effusivity * math.sqrt(math.pi))
    out = np.zeros_like(t)
    if t.size < 2:
        return out
    if t.size <= DIRECT_MAX:
        t0, t1, qk = t[:-1], t[1:], q[:-1]
        for n in range(1, t.size):
            tn = t[n]
            out[n] = float(np.dot(qk[:n], np.sqrt(np.maximum(tn - t0[:n], 0.0))
                                  - np.sqrt(np.maximum(tn - t1[:n], 0.0))))
        return out * scale
    h = float(np.median(np.diff(t)))
    m = int(math.ceil((t[-1] - t[0]) / h - 1e-9)) + 1
    tu = t[0] + h * np.arange(m)
    qu = q[np.clip(np.searchsorted(t, tu + 1e-12 * h, side="right") - 1, 0, t.size - 1)]
    j = np.arange(m, dtype=float)
    g = math.sqrt(h) * (np.sqrt(j + 1.0) - np.sqrt(j))
    size = 1 << int(math.ceil(math.log2(2 * m)))
    conv = np.fft.irfft(np.fft.rfft(qu, size) * np.fft.rfft(g, size), size)[:m]
    tu_rise = np.concatenate([[0.0], conv[:-1]])  # Delta T(t_i) sums the holds k < i
    return np.interp(t, tu, tu_rise) * scale


@dataclass(frozen=True)
class ConeThermal:
    """Thermal load of the cone in one shift (SI units).

    Attributes
    ----------
    friction_work : float
        Heat generated at the cone, J (from the energy ledger).
    friction_work_per_area : float
        ``friction_work`` over 2 pi r_c b, J/m^2.
    peak_power_per_area : float
        Largest sampled cone friction power over 2 pi r_c b, W/m^2.
    temperature_rise : float
        Bulk temperature rise of the ring's cone in this shift, K.
    gear_temperature_rise : float
        Bulk temperature rise of the gear's cone in this shift, K.
    flash_temperature_max : float
        Largest contact (surface) temperature rise of the ring's friction
        surface over its temperature at the shift's start, K.
    temperature_start : float
        The ring cone's bulk temperature above the oil at the shift's start, K.
    """

    friction_work: float
    friction_work_per_area: float
    peak_power_per_area: float
    temperature_rise: float
    gear_temperature_rise: float
    flash_temperature_max: float
    temperature_start: float

    @property
    def temperature_end(self) -> float:
        """The ring cone's bulk temperature above the oil at the shift's end, K."""
        return self.temperature_start + self.temperature_rise

    def limits_exceeded(self) -> list[str]:
        """Linings of :data:`LINING_LIMITS` whose work or power limit this shift exceeds."""
        return [name for name, (w, pw) in LINING_LIMITS.items()
                if self.friction_work_per_area > w or self.peak_power_per_area > pw]

    def to_dict(self) -> dict:
        """The JSON fields (names as in docs/model.md, section 11)."""
        return {
            "cone_friction_work": self.friction_work,
            "cone_friction_work_per_area": self.friction_work_per_area,
            "cone_peak_power_per_area": self.peak_power_per_area,
            "cone_temperature_start": self.temperature_start,
            "cone_temperature_rise": self.temperature_rise,
            "gear_cone_temperature_rise": self.gear_temperature_rise,
            "cone_flash_temperature_max": self.flash_temperature_max,
            "cone_lining_limits_exceeded": self.limits_exceeded(),
        }


def ring_temperature(p: Params, friction_work: float) -> float:
    """Bulk temperature of the ring's cone above the oil after ``friction_work`` J of cone heat, K.

    cone_temperature_start + s W / (m_th,r c_r): the lumped heat balance.
    """
    return p.cone_temperature_start + p.cone_heat_share_ring * friction_work / (p.ring_thermal_mass * p.ring_specific_heat)


def cone_thermal(p: Params, t: np.ndarray, power: np.ndarray, friction_work: float | None = None) -> ConeThermal:
    """Thermal load of one shift from its cone friction power ``power`` (W) sampled at ``t`` (s).

    ``friction_work`` (J) is the ledger's exact cone heat; without it the
    sampled power is integrated with the zero-order hold of the samples.
    """
    t = np.asarray(t, dtype=float)
    power = np.asarray(power, dtype=float)
    area = friction_area(p)
    if friction_work is None:
        friction_work = float(np.dot(power[:-1], np.diff(t))) if t.size > 1 else 0.0
    s = p.cone_heat_share_ring
    flux = s * power / area
    flash = contact_temperature(t, flux, p.ring_thermal_effusivity)
    return ConeThermal(
        friction_work=float(friction_work),
        friction_work_per_area=float(friction_work) / area,
        peak_power_per_area=float(np.max(np.abs(power))) / area if power.size else 0.0,
        temperature_rise=ring_temperature(p, float(friction_work)) - p.cone_temperature_start,
        gear_temperature_rise=(1.0 - s) * float(friction_work) / (p.gear_thermal_mass * p.gear_specific_heat),
        flash_temperature_max=float(flash.max()) if flash.size else 0.0,
        temperature_start=p.cone_temperature_start,
    )


def cooled(temperature: float, seconds: float, time_constant: float) -> float:
    """A bulk temperature above the oil after cooling for ``seconds``: T exp(-seconds / tau)."""
    return temperature * math.exp(-seconds / time_constant)
