"""Results of a simulation: named time series, the phase timeline, the verdict."""
from __future__ import annotations

import csv
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from .constraints import CONSTRAINTS
from .outcome import Outcome, run_outcome
from .outputs import csv_number
from .params import Params
from .phases import PhaseEvent, phase_name
from .stepper import Clash
from .thermal import CONE_ENERGY_TERMS, ConeThermal, cone_thermal

#: CSV columns, SI units (see docs/model.md).
CSV_COLUMNS: tuple[str, ...] = (
    "t", "phase", "x_s", "x_r", "theta_s", "theta_r", "theta_g", "v_s", "v_r", "omega_s", "omega_r", "omega_g",
    "F_s", "T_cone", "slip", "F_cone", "F_cone_normal", "F_chamfer", "T_spline", "T_drive", "P_friction",
) + tuple(f"lambda_{n}" for n in CONSTRAINTS)


@dataclass(frozen=True)
class PhaseSpan:
    """One visited sub-phase, [t_start, t_end] in s."""

    name: str
    t_start: float
    t_end: float

    @property
    def duration(self) -> float:
        return self.t_end - self.t_start


@dataclass
class SimResult:
    """Solution of Problem A for one run.

    Time series are sampled at every control tick, before the tick's force
    is applied (what the live node publishes), and once at the end;
    ``shift_force[i]`` is the force held from ``t[i]`` on. Angles in rad,
    speeds in rad/s, lengths in m.
    """

    params: Params
    t: np.ndarray
    phase: list
    q: np.ndarray
    qd: np.ndarray
    lambdas: np.ndarray
    shift_force: np.ndarray
    cone_torque: np.ndarray
    cone_normal_force: np.ndarray
    chamfer_force: np.ndarray
    spline_torque: np.ndarray
    drive_torque: np.ndarray
    slip: np.ndarray
    friction_power: np.ndarray
    events: list
    phases: list
    t_sync: float | None
    t_engaged: float | None
    clash: Clash | None
    energy: dict
    commands: np.ndarray
    t_end: float
    timed_out: bool = False
    stopped_at_sync: bool = False
    reblocks: int = 0
    t_first_zero_slip: float | None = None
    stick_slip_transitions: int = 0
    butted: bool = False
    t_ring_passed: float | None = None

    # named coordinate views
    @property
    def x_s(self) -> np.ndarray:
        return self.q[:, 0]

    @property
    def x_r(self) -> np.ndarray:
        return self.q[:, 2]

    @property
    def cone_axial_force(self) -> np.ndarray:
        """Axial force across the cone, N (dry contact, or the film's load in 1d-1e; 0 without contact)."""
        return self.cone_normal_force * np.sin(self.params.cone_angle)

    @property
    def omega_s(self) -> np.ndarray:
        return self.qd[:, 1]

    @property
    def omega_r(self) -> np.ndarray:
        return self.qd[:, 3]

    @property
    def omega_g(self) -> np.ndarray:
        return self.qd[:, 4]

    @property
    def outcome(self) -> Outcome:
        """t_sync, t_engaged, feasibility and phase durations (:func:`synchro_sim.outcome.run_outcome`)."""
        return run_outcome(self.phases, t_sync=self.t_sync, t_engaged=self.t_engaged,
                           clash=self.clash is not None, stopped_at_sync=self.stopped_at_sync)

    @property
    def feasible(self) -> bool:
        """Synchronized without a clash: the cone stuck from t_sync on, and fully engaged
        (unless the run stopped at sync on purpose); :func:`synchro_sim.outcome.run_outcome`."""
        return self.outcome.feasible

    @property
    def cone_stick_ratio(self) -> float:
        """Largest cone torque over the cone's static capacity mu_static F_n r_c in phases 3-4.

        A stuck cone breaks loose at 1 (docs/model.md, I-11), so this is at most
        1 (to the event tolerance); a slipping cone sits at mu_cone / mu_static.
        NaN if the run never reached phase 3.
        """
        p = self.params
        stuck = np.array([ph in ("3a", "3b", "3c", "4") for ph in self.phase])
        if not stuck.any():
            return float("nan")
        capacity = p.cone_static_mu * np.abs(self.cone_normal_force[stuck]) * p.cone_radius
        torque = np.abs(self.cone_torque[stuck])
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(capacity > 0, torque / capacity, np.where(torque > 0, np.inf, 0.0))
        return float(ratio.max())

    @cached_property
    def thermal(self) -> ConeThermal:
        """Thermal load of the cone in this shift (docs/model.md, section 11)."""
        work = sum(self.energy.get(k, 0.0) for k in CONE_ENERGY_TERMS)
        return cone_thermal(self.params, self.t, self.friction_power, friction_work=work)

    @property
    def cone_friction_work_per_area(self) -> float:
        """Specific friction work of the cone, J/m^2 on 2 pi r_c b."""
        return self.thermal.friction_work_per_area

    @property
    def cone_peak_power_per_area(self) -> float:
        """Peak specific friction power of the cone, W/m^2 on 2 pi r_c b."""
        return self.thermal.peak_power_per_area

    @property
    def cone_temperature_rise(self) -> float:
        """Bulk temperature rise of the ring's cone in this shift, K (lumped heat balance)."""
        return self.thermal.temperature_rise

    @property
    def cone_flash_temperature_max(self) -> float:
        """Largest contact temperature rise of the ring's friction surface in this shift, K."""
        return self.thermal.flash_temperature_max

    @property
    def final(self) -> dict:
        """End state by coordinate name."""
        names = ("x_s", "theta_s", "x_r", "theta_r", "theta_g")
        vel = ("v_s", "omega_s", "v_r", "omega_r", "omega_g")
        out = {"t": float(self.t[-1]), "phase": self.phase[-1]}
        out.update({n: float(x) for n, x in zip(names, self.q[-1])})
        out.update({n: float(x) for n, x in zip(vel, self.qd[-1])})
        return out

    def to_json_dict(self) -> dict:
        """The summary written by ``synchro-sim run --json``."""
        return {
            "layout": self.params.layout,
            "t_sync": self.t_sync,
            "t_engaged": self.t_engaged,
            "t_first_zero_slip": self.t_first_zero_slip,
            "stick_slip_transitions": self.stick_slip_transitions,
            "butted": self.butted,
            "t_ring_passed": self.t_ring_passed,
            "feasible": self.feasible,
            "clash": None if self.clash is None else {"t": self.clash.t, "slip": self.clash.slip},
            "timed_out": self.timed_out,
            "reblocks": self.reblocks,
            "cone_stick_ratio": self.cone_stick_ratio,
            **self.thermal.to_dict(),
            "phases": [{"name": s.name, "t_start": s.t_start, "t_end": s.t_end} for s in self.phases],
            "events": [{"t": e.t, "from": e.before, "to": e.after, "reason": e.reason} for e in self.events],
            "energy": dict(self.energy),
            "final": self.final,
            "params": self.params.to_dict(),
        }

    def to_csv(self, path: str | Path) -> None:
        """One row per sample, columns :data:`CSV_COLUMNS`, SI units."""
        cols = [self.t, self.phase, self.q[:, 0], self.q[:, 2], self.q[:, 1], self.q[:, 3], self.q[:, 4],
                self.qd[:, 0], self.qd[:, 2], self.qd[:, 1], self.qd[:, 3], self.qd[:, 4],
                self.shift_force, self.cone_torque, self.slip, self.cone_axial_force, self.cone_normal_force, self.chamfer_force,
                self.spline_torque, self.drive_torque, self.friction_power] + [self.lambdas[:, j]
                                                                             for j in range(len(CONSTRAINTS))]
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(CSV_COLUMNS)
            for i in range(len(self.t)):
                w.writerow([c[i] if isinstance(c[i], str) else csv_number(c[i]) for c in cols])

    def phase_table(self) -> str:
        """The phase timeline as a text table (ms)."""
        lines = [f"{'phase':<6}{'start ms':>10}{'end ms':>10}{'duration ms':>13}  name"]
        for s in self.phases:
            lines.append(f"{s.name:<6}{s.t_start * 1e3:>10.3f}{s.t_end * 1e3:>10.3f}{s.duration * 1e3:>13.3f}"
                         f"  {phase_name(s.name, self.params.layout)}")
        return "\n".join(lines)

    def summary(self) -> str:
        """Verdict and key times, one line each."""
        fmt = lambda x: "-" if x is None else f"{x * 1e3:.3f} ms"  # noqa: E731
        lines = [f"layout    {self.params.layout}", f"t_sync    {fmt(self.t_sync)}", f"t_engaged {fmt(self.t_engaged)}"]
        if self.t_first_zero_slip is not None and self.t_first_zero_slip != self.t_sync:
            lines.append(f"first zero slip {fmt(self.t_first_zero_slip)}; the cone stuck and slipped again "
                         f"({self.stick_slip_transitions} stick-slip transitions)")
        if self.clash is not None:
            lines.append(f"CLASH at {self.clash.t * 1e3:.3f} ms with slip {self.clash.slip:.3f} rad/s: "
                         "the blocker could not hold (infeasible synchronization)")
        elif self.timed_out:
            lines.append(f"not engaged within {self.t_end:g} s")
        else:
            lines.append("feasible: synchronized and engaged")
        if self.reblocks:
            lines.append(f"the ring was pushed back onto its index {self.reblocks} time(s) after synchronizing")
        th = self.thermal
        lines.append(f"cone: {th.friction_work_per_area * 1e-6:.4f} J/mm^2, peak {th.peak_power_per_area * 1e-6:.3f} W/mm^2, "
                     f"ring +{th.temperature_rise:.2f} K bulk, contact +{th.flash_temperature_max:.1f} K"
                     + (f"; beyond the limits of {', '.join(th.limits_exceeded())}" if th.limits_exceeded() else ""))
        e = self.energy
        big = max(abs(v) for k, v in e.items() if k != "residual")
        lines.append(f"energy residual {e['residual']:.3e} J ({abs(e['residual']) / big:.1e} of the largest term)")
        return "\n".join(lines)


def _span(name: str, t_start: float, t_end: float, _new=object.__new__) -> PhaseSpan:
    """PhaseSpan(name, t_start, t_end), written into its __dict__ (a frozen dataclass's __init__ sets each
    field through object.__setattr__: several times slower, and every run builds a dozen)."""
    span = _new(PhaseSpan)
    d = span.__dict__
    d["name"] = name
    d["t_start"] = t_start
    d["t_end"] = t_end
    return span


def spans_from_events(events: list[PhaseEvent], t_last: float, first: str = "1a") -> list[PhaseSpan]:
    """Visited sub-phases from the event list (``first`` starts at 0: 1a, or 1c in the modified layout)."""
    spans = []
    current, start = first, 0.0
    for e in events:
        t = e.t
        spans.append(_span(current, start, t))
        current, start = e.after, t
    if current not in ("engaged", "clash"):
        spans.append(_span(current, start, t_last))
    return spans
