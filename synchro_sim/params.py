"""Model parameters: one declaration table, one frozen dataclass, SI units.

:data:`PARAM_SPECS` is the single declaration of every parameter (name,
default, unit, allowed range, description). It drives :class:`Params`
(validation, YAML loading and dumping), ``synchro-sim params`` and the ROS
parameters of the simulation node, so those can never disagree.

Values from Table 2 of Irfan, Berbyuk & Johansson (ICoEV 2015) are converted
to SI (degrees to rad, rpm to rad/s, mm to m). Where the paper gives no value
or no unit the choice and its reason are in ``docs/model.md`` ("Interpretations").
"""
from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import yaml

from .yamlio import load_yaml, short_repr

RPM = 2.0 * math.pi / 60.0
DEG = math.pi / 180.0


@dataclass(frozen=True)
class ParamSpec:
    """Declaration of one parameter.

    Attributes
    ----------
    name : str
        Key in YAML, on the command line and as a ROS parameter.
    default : float
        Default value in ``unit``.
    unit : str
        SI unit (``"1"`` for dimensionless).
    minimum, maximum : float
        Inclusive allowed range (NaN for a parameter with ``choices``).
    description : str
        One line; names the paper's symbol where there is one.
    choices : tuple of str
        For a string parameter (``layout``): its allowed values; empty for a number.
    """

    name: str
    default: Any
    unit: str
    minimum: float
    maximum: float
    description: str
    choices: tuple[str, ...] = ()

    @property
    def is_choice(self) -> bool:
        """The parameter is a string out of :attr:`choices`, not a number."""
        return bool(self.choices)

    def coerce(self, value: Any) -> Any:
        """``value`` in this parameter's type without checking it: str for a choice, else float."""
        return str(value) if self.is_choice else float(value)

    def check(self, value: Any) -> Any:
        """Return ``value`` as float (or as one of ``choices``), or raise ``ValueError`` naming the field."""
        if self.choices:
            if not isinstance(value, str) or value not in self.choices:
                raise ValueError(
                    f"parameter {self.name!r} = {short_repr(value)} is not one of the allowed values "
                    f"{', '.join(self.choices)}")
            return value
        unit = "" if self.unit == "1" else f" {self.unit}"
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(
                f"parameter {self.name!r}: expected a number{unit and ' in' + unit}, got "
                f"{type(value).__name__} {short_repr(value)}")
        v = float(value)
        if not math.isfinite(v) or not (self.minimum <= v <= self.maximum):
            raise ValueError(
                f"parameter {self.name!r} = {short_repr(value)}{unit} is out of range "
                f"[{self.minimum:g}, {self.maximum:g}]{unit}")
        return v


def _p(name, default, unit, lo, hi, description):
    return ParamSpec(name, float(default), unit, float(lo), float(hi), description)


def _choice(name, default, choices, description):
    return ParamSpec(name, default, "-", math.nan, math.nan, description, tuple(choices))


#: The synchronizer layouts (docs/model.md, sections 4 and 12).
LAYOUTS: tuple[str, ...] = ("generic", "modified")


#: The declaration table. Order is the order of the dataclass fields.
PARAM_SPECS: tuple[ParamSpec, ...] = (
    # --- layout (docs/model.md, section 12)
    _choice("layout", "generic", LAYOUTS, "synchronizer layout: generic (paper sections 2-4: cone between sleeve and ring, blocker chamfers between ring and gear) or modified (Fig. 9, the validation rig: blocker chamfers between sleeve and ring, cone between ring and gear)"),
    # --- inertia (Table 2)
    _p("sleeve_mass", 1.5, "kg", 1e-3, 100, "m_s, engaging sleeve mass"),
    _p("ring_mass", 0.5, "kg", 1e-3, 100, "m_r, synchronizer ring mass"),
    _p("spring_ring_mass", 0.2, "kg", 0, 100, "m_spr, detent spring ring mass; it rides in the sleeve and adds to its axial mass"),
    _p("sleeve_inertia", 0.01, "kg m^2", 1e-6, 100, "I_s, sleeve moment of inertia"),
    _p("ring_inertia", 0.004, "kg m^2", 1e-6, 100, "I_r, ring moment of inertia"),
    _p("gear_inertia", 0.2, "kg m^2", 1e-6, 100, "I_g, gearwheel moment of inertia including what the clutch-disengaged input shaft drags along"),
    # --- geometry (Table 2)
    _p("cone_radius", 0.1, "m", 1e-3, 1, "r_alpha, mean cone radius"),
    _p("chamfer_radius", 0.07, "m", 1e-3, 1, "r_beta, mean chamfer contact radius (blocker and engaging teeth)"),
    _p("spring_radius", 0.04, "m", 1e-3, 1, "r_spr, detent spring mean radius (documented only: no force law of the paper uses it)"),
    _p("cone_length", 5e-3, "m", 1e-4, 0.1, "b, cone contact length"),
    _p("cone_angle", 7 * DEG, "rad", 1 * DEG, 45 * DEG, "alpha, cone half angle"),
    _p("chamfer_angle", 60 * DEG, "rad", 5 * DEG, 85 * DEG, "beta, chamfer angle measured from the shaft axis (blocking ratio 4.3 at the defaults)"),
    _p("detent_angle", 45 * DEG, "rad", 0, 85 * DEG, "gamma, flank angle of the detent groove measured from the shaft axis (45 deg: a 90 deg V-groove); the override force is F_spr (tan gamma + mu_spr) / (1 - mu_spr tan gamma), docs/model.md I-21"),
    _p("cone_clearance", 2e-3, "m", 1e-5, 0.05, "d_alpha, initial axial clearance between sleeve cone and ring cone"),
    _p("viscous_clearance", 1e-3, "m", 1e-6, 0.05, "d_vis, cone clearance at which the squeeze film starts to carry load"),
    _p("mixed_clearance", 1e-4, "m", 1e-7, 0.05, "h_min, cone clearance at which asperities start to touch (mixed friction)"),
    _p("index_clearance", 5 * DEG, "rad", 0.1 * DEG, 45 * DEG, "B_ang, angular clearance of the ring index (ring against gear)"),
    _p("chamfer_clearance", 1e-3, "m", 0, 0.05, "B_ax, initial axial clearance between ring chamfers and gear chamfers"),
    _p("ring_chamfer_length", 1e-3, "m", 1e-5, 0.05, "axial length over which the ring chamfer turns the gear in blocker release (first part of 3a)"),
    _p("engaging_clearance", 1e-3, "m", 0, 0.05, "S_eng, axial free travel from the end of blocker release to engaging-teeth chamfer contact (rest of 3a)"),
    _p("engaging_chamfer_length", 1e-3, "m", 1e-5, 0.05, "axial length of engaging-teeth chamfer contact (3b)"),
    _p("engaging_entry_length", 0.5e-3, "m", 0, 0.05, "axial travel from the end of the engaging chamfers until the tooth flanks take up the backlash and mesh (3c)"),
    _p("engagement_travel", 9e-3, "m", 1e-4, 0.1, "x_eng, sleeve travel from neutral at full engagement"),
    _p("engaging_teeth", 30, "1", 1, 200, "number of engaging teeth (sleeve and gear); their pitch is 2 pi / engaging_teeth"),
    _p("engaging_tooth_phase", math.pi / 60, "rad", 0, 2 * math.pi, "relative tooth phase at the first engaging-teeth contact, in [0, pitch): gear tooth tip ahead of the sleeve tooth tip in the shift sense; below half a pitch the chamfers turn the gear forward (+d), above it backward, within half the backlash of half a pitch the teeth fall straight into the gaps"),
    _p("engaging_backlash", 1 * DEG, "rad", 0, 45 * DEG, "circumferential backlash of a sleeve tooth in a gear tooth gap: the window of tooth phases in which the teeth enter without touching a chamfer"),
    _p("engagement_slip_max", 10.0, "rad/s", 0, 1e4, "largest slip with which the engaging teeth can mesh; more is a clash at the engaging teeth"),
    # --- friction
    _p("mu_cone", 0.17, "1", 0, 1, "mu_alpha, dry Coulomb friction coefficient of the cone"),
    _p("mu_cone_static", 0.0, "1", 0, 1, "static (sticking) friction coefficient of the cone; 0: equal to mu_cone; otherwise at least mu_cone"),
    _p("mu_cone_temperature_coefficient", 0.0, "1/K", -0.01, 0.01, "c_T in mu = mu_alpha (1 + c_T Delta T_ring) for the cone's sliding and static friction, Delta T_ring = cone_temperature_start; 0 (default): mu independent of temperature, the paper's runs"),
    _p("mu_chamfer", 0.09, "1", 0, 1, "mu_beta, chamfer friction coefficient"),
    _p("mu_detent", 0.12, "1", 0, 1, "mu_spr, detent friction coefficient"),
    _p("detent_spring_force", 50.0, "N", 0, 1e4, "F_spr, radial preload of the detent spring ring (all its contact points together) at the bottom of its groove"),
    _p("detent_spring_rate", 0.0, "N/m", 0, 1e5, "k_spr, radial rate of the detent spring: its force is F_spr + k_spr u tan(gamma) after the axial detent travel u; 0: the preload holds over the short travel (up to 1e5 the 1 ms substep resolves the sleeve on that spring)"),
    _p("detent_travel", 0.5e-3, "m", 0, 0.05, "L_det, axial travel over which the detent's spring ring climbs its groove flank before the sleeve seats on its cone carrier (1f); 0 with detent_spring_force 0 removes the detent"),
    # --- oil
    _p("oil_viscosity", 15e-6, "m^2/s", 1e-7, 1e-2, "rho in Table 2: kinematic viscosity at oil_temperature_degc"),
    _p("oil_density", 870.0, "kg/m^3", 500, 1500, "oil density, turns the kinematic viscosity into a dynamic one"),
    _p("oil_temperature_degc", 90.0, "degC", -40, 200, "T_oil, sump oil temperature at the start of the shift"),
    _p("oil_temperature_rise", 20.0, "K", 0, 150, "Delta T_oil, film temperature rise by shear heating; film viscosity is taken at T_oil + Delta T_oil"),
    _p("viscosity_temperature_coefficient", 0.025, "1/K", 0, 0.2, "k in nu(T) = nu(T_oil) exp(-k (T - T_oil)); 0.025/K halves a gear oil's viscosity per 28 K"),
    # --- thermal load of the cone (docs/model.md, section 11)
    _p("cone_temperature_start", 0.0, "K", 0, 500, "Delta T_ring at the start of the shift: the ring cone's bulk temperature above the sump oil, left by earlier shifts (synchro-sim run --repeat sets it)"),
    _p("cone_heat_share_ring", 0.5, "1", 0, 1, "share of the cone's friction heat that goes into the ring's cone (the rest into the gear's cone); 0.5: equal effusivities (steel or molybdenum on steel), about 0.6 for brass on steel"),
    _p("ring_thermal_mass", 0.5, "kg", 1e-3, 100, "m_th,r, mass of the ring that takes up its share of the heat (default: the whole ring, Table 2's m_r)"),
    _p("ring_specific_heat", 460.0, "J/(kg K)", 100, 2000, "c_r, specific heat of the ring (steel 460, brass 380)"),
    _p("gear_thermal_mass", 0.3, "kg", 1e-3, 100, "m_th,g, mass of the gear's cone region that takes up the gear's share of the heat within a shift"),
    _p("gear_specific_heat", 460.0, "J/(kg K)", 100, 2000, "c_g, specific heat of the gear cone (steel)"),
    _p("ring_thermal_effusivity", 13000.0, "J/(m^2 K s^0.5)", 100, 1e5, "e_r = sqrt(k rho c) of the ring's friction surface, for the contact temperature (steel 13000, brass 19000, molybdenum coating 8000-19000, carbon lining 1000-2000)"),
    _p("cone_cooling_time_constant", 10.0, "s", 0.1, 1e4, "tau, time constant with which the ring and gear cones cool back to the oil temperature between shifts"),
    # --- losses (eq. 5 oil-loss vector)
    _p("gear_splash_loss", 5e-3, "N m s/rad", 0, 10, "C_g, gear oil splash loss coefficient (Table 2: 5, read as N mm s/rad)"),
    _p("sleeve_splash_loss", 1e-3, "N m s/rad", 0, 10, "C_s, sleeve oil splash loss coefficient (Table 2: 1, read as N mm s/rad)"),
    _p("ring_drag_loss", 3e-6, "N m s/rad", 0, 10, "C_r, ring rotational oil loss coefficient (Table 2: 0.003, read as N mm s/rad)"),
    _p("sleeve_sliding_friction", 0.02, "N", 0, 1e3, "C_s_alpha, Coulomb axial sliding friction of the sleeve on the hub"),
    _p("ring_sliding_friction", 0.002, "N", 0, 1e3, "C_r_alpha, Coulomb axial sliding friction of the ring"),
    _p("sliding_velocity_scale", 1e-3, "m/s", 1e-6, 1, "velocity scale of the tanh regularisation of sign(v) in the sliding friction"),
    # --- speeds and initial state
    _p("sleeve_speed", 1000 * RPM, "rad/s", -2000, 2000, "omega_s0, prescribed mean sleeve (output shaft) speed"),
    _p("gear_speed_initial", 700 * RPM, "rad/s", -2000, 2000, "omega_g0, initial gearwheel speed (below sleeve speed: downshift; above: upshift)"),
    _p("ring_slip_fraction_initial", 0.0, "1", 0, 1, "initial ring speed as omega_g0 + f (omega_s0 - omega_g0); 0 (paper): the ring turns with the gear; 1: with the sleeve (the modified layout of Fig. 9)"),
    _p("ring_index_start", -1.0, "1", -1, 1, "initial ring position in its index clearance, a fraction of B_ang in the shift sense: theta_r - theta_g = d B_ang f; -1 (paper): the splines in contact 'at top', the far stop; 0: centred"),
    _p("ring_index_offset_initial", 0.0, "rad", -45 * DEG, 45 * DEG, "added to the initial theta_r - theta_g given by ring_index_start"),
    _p("presync_force", 50.0, "N", 0, 1e4, "F_pre, axial force with which the spring ring presses the synchronizer ring onto its cone in 1a (default: F_spr of Table 2); it indexes the ring through mu_alpha F_pre r_c / sin(alpha)"),
    _p("presync_speed_scale", 1.0, "rad/s", 1e-6, 100, "speed scale of the tanh regularisation of the presynchronizer's friction sign"),
    # --- driveline vibration (section 4)
    _p("vibration_amplitude", 0.0, "rad/s", 0, 1000, "A in omega_s = omega_s0 + A sin(2 pi f t + phase)"),
    _p("vibration_frequency", 100.0, "Hz", 0, 5000, "f, driveline vibration frequency"),
    _p("vibration_phase", 0.0, "rad", 0, 2 * math.pi, "vartheta, phase shift of the vibration"),
)

SPEC_BY_NAME: dict[str, ParamSpec] = {s.name: s for s in PARAM_SPECS}


class _ParamsMethods:
    """Behaviour of :class:`Params`; the fields come from :data:`PARAM_SPECS`."""

    def __post_init__(self):
        for spec in PARAM_SPECS:
            object.__setattr__(self, spec.name, spec.check(getattr(self, spec.name)))
        self._check_relations()

    def _check_relations(self) -> None:
        if not self.viscous_clearance < self.cone_clearance:
            raise ValueError(
                f"parameter 'viscous_clearance' = {self.viscous_clearance!r} m must be below "
                f"'cone_clearance' = {self.cone_clearance!r} m")
        if not self.mixed_clearance < self.viscous_clearance:
            raise ValueError(
                f"parameter 'mixed_clearance' = {self.mixed_clearance!r} m must be below "
                f"'viscous_clearance' = {self.viscous_clearance!r} m")
        before = self.engaging_mesh_start
        if not self.engagement_travel > before:
            raise ValueError(
                f"parameter 'engagement_travel' = {self.engagement_travel!r} m must exceed the sleeve "
                f"position where the engaging teeth mesh, {before:.6g} m (cone_clearance + "
                f"chamfer_clearance + ring_chamfer_length + engaging_clearance + engaging_chamfer_length "
                f"+ engaging_entry_length)")
        if self.sleeve_speed == self.gear_speed_initial:
            raise ValueError(
                f"parameters 'sleeve_speed' and 'gear_speed_initial' are both {self.sleeve_speed!r} rad/s: "
                "there is nothing to synchronize")
        if self.mu_chamfer * math.tan(self.chamfer_angle) >= 1.0:
            raise ValueError(
                f"parameters 'mu_chamfer' = {self.mu_chamfer!r} and 'chamfer_angle' = {self.chamfer_angle!r} rad "
                f"make the chamfer self-locking (mu_chamfer * tan(chamfer_angle) = "
                f"{self.mu_chamfer * math.tan(self.chamfer_angle):.3g} >= 1): the ring could never index through")
        if self.mu_detent * math.tan(self.detent_angle) >= 1.0:
            raise ValueError(
                f"parameters 'mu_detent' = {self.mu_detent!r} and 'detent_angle' = {self.detent_angle!r} rad "
                f"make the detent self-locking (mu_detent * tan(detent_angle) = "
                f"{self.mu_detent * math.tan(self.detent_angle):.3g} >= 1): the sleeve could never override it")
        if self.detent_travel > 0.0 and not self.detent_travel < self.engaging_clearance:
            raise ValueError(
                f"parameter 'detent_travel' = {self.detent_travel!r} m must be below 'engaging_clearance' = "
                f"{self.engaging_clearance!r} m: the sleeve's teeth would reach the gear's before the ring "
                "has passed its chamfers")
        if self.mu_cone_static != 0.0 and self.mu_cone_static < self.mu_cone:
            raise ValueError(
                f"parameter 'mu_cone_static' = {self.mu_cone_static!r} must be 0 (equal to mu_cone) or at least "
                f"'mu_cone' = {self.mu_cone!r}: a cone that sticks below its sliding friction would chatter")
        if self.engaging_teeth != int(self.engaging_teeth):
            raise ValueError(
                f"parameter 'engaging_teeth' = {self.engaging_teeth!r} must be a whole number of teeth")
        if not self.engaging_tooth_phase < self.engaging_pitch:
            raise ValueError(
                f"parameter 'engaging_tooth_phase' = {self.engaging_tooth_phase!r} rad must lie within one tooth "
                f"pitch [0, {self.engaging_pitch:.6g}) rad (2 pi / engaging_teeth)")
        if not self.engaging_backlash < self.engaging_pitch:
            raise ValueError(
                f"parameter 'engaging_backlash' = {self.engaging_backlash!r} rad must be below one tooth pitch "
                f"{self.engaging_pitch:.6g} rad")
        rel = self.ring_index_relative_initial
        if not -self.index_clearance - 1e-12 <= self.shift_direction * rel < self.index_clearance:
            raise ValueError(
                f"parameters 'ring_index_start' = {self.ring_index_start!r} and 'ring_index_offset_initial' = "
                f"{self.ring_index_offset_initial!r} rad put the ring at theta_r - theta_g = {rel:.6g} rad, outside "
                f"its index clearance [-{self.index_clearance:g}, {self.index_clearance:g}) rad in the shift sense")

    # --- derived quantities (documented in docs/model.md)
    @property
    def shift_direction(self) -> int:
        """+1 for a downshift (gear slower than sleeve), -1 for an upshift."""
        return 1 if self.sleeve_speed > self.gear_speed_initial else -1

    @property
    def modified(self) -> bool:
        """The modified layout of Fig. 9 (ring indexed to the sleeve, cone between ring and gear)."""
        return self.layout == "modified"

    @property
    def ring_index_relative_initial(self) -> float:
        """Initial angle of the ring against the body it is indexed to, rad.

        Generic layout: theta_r - theta_g = d B_ang ring_index_start + ring_index_offset_initial.
        Modified layout: theta_r - theta_s = ring_index_offset_initial (the struts hold the ring
        centred in its hub lugs).
        """
        if self.modified:
            return self.ring_index_offset_initial
        return self.shift_direction * self.index_clearance * self.ring_index_start + self.ring_index_offset_initial

    @property
    def sleeve_axial_mass(self) -> float:
        """Axial mass of the sleeve with the spring ring it carries, kg."""
        return self.sleeve_mass + self.spring_ring_mass

    @property
    def film_viscosity(self) -> float:
        """Dynamic viscosity of the cone film at T_oil + Delta T_oil, Pa s."""
        nu = self.oil_viscosity * math.exp(-self.viscosity_temperature_coefficient * self.oil_temperature_rise)
        return nu * self.oil_density

    @property
    def cone_mu_temperature_factor(self) -> float:
        """1 + c_T Delta T_ring, at least 0: how the ring cone's temperature scales the cone's friction."""
        return max(0.0, 1.0 + self.mu_cone_temperature_coefficient * self.cone_temperature_start)

    @property
    def cone_mu(self) -> float:
        """Sliding friction coefficient of the cone at its temperature, mu_alpha (1 + c_T Delta T_ring)."""
        return self.mu_cone * self.cone_mu_temperature_factor

    @property
    def cone_static_mu(self) -> float:
        """Static friction coefficient of the cone (mu_cone_static, or mu_cone when that is 0), at its temperature."""
        mu_s = self.mu_cone_static if self.mu_cone_static > 0.0 else self.mu_cone
        return mu_s * self.cone_mu_temperature_factor

    @property
    def cone_static_torque_per_axial_force(self) -> float:
        """mu_static r_c / sin(alpha), m: torque a stuck cone can hold per axial cone force."""
        return self.cone_static_mu * self.cone_radius / math.sin(self.cone_angle)

    @property
    def engaging_pitch(self) -> float:
        """Angular pitch of the engaging teeth, 2 pi / engaging_teeth, rad."""
        return 2.0 * math.pi / self.engaging_teeth

    @property
    def blocking_ratio(self) -> float:
        """Cone torque over index torque at equal axial force (blocks while > 1)."""
        return self.cone_torque_per_axial_force / self.index_torque_per_axial_force

    @property
    def cone_torque_per_axial_force(self) -> float:
        """mu r_c / sin(alpha), m (mu at the cone's temperature, :attr:`cone_mu`)."""
        return self.cone_mu * self.cone_radius / math.sin(self.cone_angle)

    @property
    def index_torque_per_axial_force(self) -> float:
        """r_b (1 - mu_b tan b) / (tan b + mu_b), m: the chamfer's unblocking torque per axial force."""
        tb = math.tan(self.chamfer_angle)
        return self.chamfer_radius * (1.0 - self.mu_chamfer * tb) / (tb + self.mu_chamfer)

    @property
    def engaging_teeth_start(self) -> float:
        """Sleeve position at engaging-teeth chamfer contact (end of 3a, start of 3b), m."""
        return (self.cone_clearance + self.chamfer_clearance + self.ring_chamfer_length
                + self.engaging_clearance)

    @property
    def engaging_teeth_end(self) -> float:
        """Sleeve position where the engaging chamfers come out of contact (end of 3b), m."""
        return self.engaging_teeth_start + self.engaging_chamfer_length

    @property
    def engaging_mesh_start(self) -> float:
        """Sleeve position where the engaging teeth mesh (end of 3c, start of 4), m."""
        return self.engaging_teeth_end + self.engaging_entry_length

    # --- conversions
    def to_dict(self) -> dict[str, Any]:
        """Plain ``{name: value}`` in SI units (``layout``: a string), in declaration order."""
        return {s.name: getattr(self, s.name) for s in PARAM_SPECS}

    def replace(self, **changes: Any) -> "Params":
        """A validated copy with some fields changed (unknown keys raise).

        Only the changed fields and the relations between fields are checked
        again: the others were checked when ``self`` was built. A study builds
        one copy per run, and checking every field took most of the copy's time.
        """
        _reject_unknown(changes)
        new = copy.copy(self)
        for name, value in changes.items():
            object.__setattr__(new, name, SPEC_BY_NAME[name].check(value))
        new._check_relations()
        return new

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, base: "Params | None" = None) -> "Params":
        """Build from a mapping; missing keys take ``base`` (or the defaults)."""
        if not isinstance(data, Mapping):
            raise ValueError(f"parameters must be a mapping of name to value, got {type(data).__name__} "
                             f"{short_repr(data)}")
        _reject_unknown(data)
        start = (base or cls()).to_dict()
        start.update(data)
        return cls(**start)

    @classmethod
    def from_yaml(cls, path: str | Path, *, base: "Params | None" = None) -> "Params":
        """Load a YAML mapping of parameters.

        Accepts a plain mapping, or a ROS 2 params file
        (``<node>: {ros__parameters: {...}}``) whose non-model keys
        (``mode``, ``publish_rate``...) are ignored.
        """
        p = Path(path)
        data = load_yaml(p, "parameter file")
        if data is None:
            data = {}
        if isinstance(data, Mapping) and len(data) == 1:
            (only,) = data.values()
            if isinstance(only, Mapping) and "ros__parameters" in only:
                ros = only["ros__parameters"] or {}
                if not isinstance(ros, Mapping):
                    raise ValueError(f"{p}: ros__parameters must be a mapping, got {short_repr(ros)}")
                data = {k: v for k, v in ros.items() if k in SPEC_BY_NAME}
        try:
            return cls.from_dict(data, base=base)
        except ValueError as exc:
            raise ValueError(f"{p}: {exc}") from None

    def to_yaml(self) -> str:
        """YAML text ``name: value`` that :meth:`from_yaml` reads back exactly."""
        return yaml.safe_dump(self.to_dict(), sort_keys=False)


Params = dataclasses.make_dataclass(
    "Params",
    [(s.name, str if s.is_choice else float, dataclasses.field(default=s.default)) for s in PARAM_SPECS],
    bases=(_ParamsMethods,),
    frozen=True,

)
Params.__module__ = __name__
Params.__doc__ = """All model parameters, SI units, validated on construction.

Build with keywords (``Params(mu_cone=0.12)``), from a mapping
(:meth:`from_dict`) or a YAML file (:meth:`from_yaml`). Every field is
described in :data:`PARAM_SPECS`. Invalid input raises ``ValueError``
naming the field, the value and the allowed range.
"""


def _reject_unknown(keys) -> None:
    unknown = [k for k in keys if k not in SPEC_BY_NAME]
    if unknown:
        raise ValueError(
            f"unknown parameter {short_repr(unknown[0])}; known parameters: {', '.join(SPEC_BY_NAME)}")


def specs_yaml() -> str:
    """Every parameter with default, unit, range and description, as YAML."""
    doc = {
        s.name: ({"default": s.default, "choices": list(s.choices), "description": s.description} if s.is_choice
                 else {"default": s.default, "unit": s.unit, "range": [s.minimum, s.maximum],
                       "description": s.description})
        for s in PARAM_SPECS
    }
    return yaml.safe_dump(doc, sort_keys=False, width=120)
