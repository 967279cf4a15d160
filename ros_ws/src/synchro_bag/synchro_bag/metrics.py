"""Per-run metrics of a recorded shift.

Every time is in seconds from the first shift-force command (``Run.t0``).
Phase boundaries use the internal vector's ``phase_start`` (the event time
the model located), so they are exact rather than rounded to the tick; without
the internal topic they fall on the first tick of each phase.

Phases shorter than a tick (1e often lasts a third of a millisecond) are
never the phase of a published state, and ``phase_start`` only tells when the
current phase began, so the ticks cannot say how long such a phase or the one
before it lasted. For a lockstep bag the recorded commands are therefore fed
through ``synchro_sim`` again (the model is deterministic): when the
re-simulated states equal the recorded ones (within 1e-9), the phase spans
are the re-simulation's exact ones (``phase_source = "resimulation"``).
Otherwise (``"ticks"``) the phases come from the ticks, and a phase skipped
between two ticks, and the phase before it, are reported as None.

Definitions
-----------
t_sync
    End of main synchronization (phase 2 -> 3a: slip reached zero).
t_engaged
    Start of the terminal ``engaged`` state.
phases
    Label -> time spent in that sub-phase (sum over its visits); None when
    the ticks cannot tell (see above).
phase_source
    ``"resimulation"`` or ``"ticks"``.
peak_force, mean_force
    Maximum and time average of the shift-force commands (each held until
    the next), the average over [first command, t_engaged or end].
peak_cone_torque
    max |cone torque|.
friction_work
    Cone friction work: integral of |cone torque x (omega_sleeve - omega_ring)|
    (the cone pair is sleeve-ring in the generic synchronizer, docs/model.md).
work_per_area
    ``friction_work`` over the cone area 2 pi r b / sin(alpha) (cone_radius,
    cone_length, cone_angle from the run's parameters, defaults otherwise).
peak_friction_power
    max of the internal ``friction_power`` (all friction contacts).
cone_friction_work_per_area, cone_peak_power_per_area
    The cone's thermal load as ``synchro_sim.thermal`` defines it (docs/model.md,
    section 9): the internal ``friction_power`` (the cone's viscous, mixed and
    dry friction) integrated with the ticks' hold, and its maximum, over the
    friction area 2 pi r_c b (J/m^2, W/m^2).
cone_temperature_rise, cone_flash_temperature_max
    Bulk rise of the ring's cone (lumped heat balance) and the largest contact
    temperature rise of its friction surface, K, from the run's parameters.
cone_lining_limits_exceeded
    Linings (``synchro_sim.thermal.LINING_LIMITS``) whose design limit of
    specific friction work or power the run exceeds.
max_slip
    max |omega_sleeve - omega_gear|.
first_bump_peak, double_bump_peak
    max |chamfer force| during blocking (phase 2) and on the engaging-teeth
    chamfers (phase 3b, the second bump of the force trace).
clash
    The run ended in ``clash``.
feasible
    Engaged without clash.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from synchro_sim import PHASES
from synchro_sim.outcome import run_outcome
from synchro_sim.params import SPEC_BY_NAME, Params
from synchro_sim.phases import CLASH, ENGAGED, LAYOUT_PHASES
from synchro_sim.thermal import cone_thermal

from synchro_msgs_py.bag.reader import BagError

from .resim import LOCKSTEP_TOLERANCE, ReplayError, compare_states, resimulate
from .run import Run

#: Columns of the terminal table and the CSV, in order (phases follow as phase_<label>).
SCALAR_KEYS = ("t_sync", "t_engaged", "feasible", "clash", "t_clash", "peak_force", "mean_force",
               "peak_force_applied", "peak_cone_torque", "friction_work", "work_per_area", "total_friction_work",
               "peak_friction_power", "cone_friction_work_per_area", "cone_peak_power_per_area",
               "cone_temperature_rise", "cone_flash_temperature_max", "max_slip", "first_bump_peak", "double_bump_peak", "t_double_bump",
               "phase_source")


def _defaults() -> dict:
    return Params().to_dict()


def cone_area(params: dict | None = None) -> float:
    """Friction area of the cone, 2 pi r b / sin(alpha), in m^2."""
    p = dict(_defaults())
    p.update({k: v for k, v in (params or {}).items() if isinstance(v, (int, float))})
    return 2 * math.pi * float(p["cone_radius"]) * float(p["cone_length"]) / math.sin(float(p["cone_angle"]))


def thermal_load(run: Run, params: dict) -> dict:
    """The cone's thermal figures of a run (docs/model.md, section 11); NaN without ``friction_power``."""
    fp = run.internal.get("friction_power")
    keys = ("cone_friction_work_per_area", "cone_peak_power_per_area", "cone_temperature_rise",
            "cone_flash_temperature_max")
    if fp is None or len(fp) < 1:
        return {**{k: math.nan for k in keys}, "cone_lining_limits_exceeded": []}
    model = {k: v for k, v in params.items()
             if k in SPEC_BY_NAME and (isinstance(v, str) if SPEC_BY_NAME[k].is_choice else isinstance(v, (int, float)))}
    try:
        p = Params.from_dict(model)
    except ValueError:
        p = Params()  # a manifest from another model version: report with the defaults
    th = cone_thermal(p, np.asarray(run.t, dtype=float), np.nan_to_num(np.asarray(fp, dtype=float)))
    d = th.to_dict()
    return {k: d[k] for k in keys + ("cone_lining_limits_exceeded",)}


@dataclass
class Segment:
    label: str
    t_start: float
    t_end: float
    i_start: int
    i_end: int  # exclusive
    hidden_after: tuple[str, ...] = ()  # sub-phases passed between this segment's last tick and the next one


def hidden_between(before: str, after: str, layout: str = "generic") -> tuple[str, ...]:
    """Sub-phases a run passed through between a tick in ``before`` and the next tick in ``after``.

    The model moves forward one sub-phase at a time (``synchro_sim.events``),
    so a forward jump of more than one means phases shorter than the tick.
    ``layout``: the order is the layout's (:data:`synchro_sim.phases.LAYOUT_PHASES`).
    """
    if layout == "modified":
        return _hidden_between_modified(before, after)
    if before not in PHASES:
        return ()
    i = PHASES.index(before)
    if after in PHASES:
        j = PHASES.index(after)
        return PHASES[i + 1:j] if j > i + 1 else ()
    if after == ENGAGED:
        return PHASES[i + 1:]
    if after == CLASH:  # from 1f or 2
        j = PHASES.index("1f")
        return PHASES[i + 1:j + 1] if i < j else ()
    return ()


def _hidden_between_modified(before: str, after: str) -> tuple[str, ...]:
    order = LAYOUT_PHASES["modified"]
    if before not in order:
        return ()
    i = order.index(before)
    if after in order:
        j = order.index(after)
        return order[i + 1:j] if j > i + 1 else ()
    if after == ENGAGED:
        return order[i + 1:]
    if after == CLASH and before not in ("1a", "2"):  # a clash comes from 1a (presynchronization) or 2
        j = order.index("2")
        return order[i + 1:j + 1] if i < j else ()
    return ()


def segments(run: Run) -> list[Segment]:
    """Runs of constant phase, with exact starts where ``phase_start`` is recorded."""
    labels = run.phase
    n = len(labels)
    if n == 0:
        return []
    ps = run.internal.get("phase_start")
    cuts = [0] + [i for i in range(1, n) if labels[i] != labels[i - 1]] + [n]
    segs = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        start = float(run.t[a])
        if ps is not None and math.isfinite(ps[a]):
            lo = run.t[a - 1] if a > 0 else -math.inf
            if lo - 1e-12 <= ps[a] <= run.t[a] + 1e-12:
                start = float(ps[a])  # the located event time, not the tick after it
        segs.append(Segment(labels[a], start, 0.0, a, b))
    for s, nxt in zip(segs[:-1], segs[1:]):
        s.t_end = nxt.t_start
        s.hidden_after = hidden_between(s.label, nxt.label, run.layout)
    segs[-1].t_end = float(run.t[-1])
    return segs


def tick_spans(run: Run, segs: list[Segment]) -> list[tuple[str, float | None, float | None]]:
    """Phase spans as the ticks tell them: a phase that hid between two ticks, and the one
    before it, have unknown bounds (None); so have changes only the phase topic names."""
    spans: list[tuple[str, float | None, float | None]] = []
    for s in segs:
        spans.append((s.label, s.t_start, None if s.hidden_after else s.t_end))
        spans.extend((lab, None, None) for lab in s.hidden_after)
    seen = {s.label for s in segs}
    spans.extend((lab, None, None) for _t, lab in run.phase_events if lab in PHASES and lab not in seen)
    # terminal states only the phase topic shows (the last state was not recorded)
    spans.extend((lab, t, None) for t, lab in run.phase_events if lab in (ENGAGED, CLASH) and lab not in seen)
    return spans


def _resimulated_spans(run: Run, resim):
    """Exact phase spans of the re-simulation, if it reproduces the recorded states."""
    cmp = compare_states(run, resim)
    if cmp.failures or not cmp.n or not cmp.max_deviation <= LOCKSTEP_TOLERANCE:
        return None
    return list(resim.sim.phases)


def _nanmax(x) -> float:
    """max ignoring NaN; NaN (and no warning) when there is nothing to take the max of."""
    x = np.asarray(x, dtype=float)
    if not x.size or np.isnan(x).all():
        return math.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(np.nanmax(x))


def _trapz(y: np.ndarray, x: np.ndarray) -> float:
    if len(x) < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)))


def _hold_mean(values: np.ndarray, t: np.ndarray, t_a: float, t_b: float) -> float:
    """Time average of a zero-order-hold signal (value i holds over [t_i, t_i+1)) on [t_a, t_b]."""
    if t_b <= t_a or not len(values):
        return float(values[0]) if len(values) else math.nan
    edges = np.clip(np.append(t, max(t_b, t[-1])), t_a, t_b)
    w = np.diff(edges)
    return float(np.sum(values * w) / (t_b - t_a))


def compute(run: Run, params: dict | None = None, *, resim=None) -> dict:
    """The metrics of one run as a dict (JSON-ready: floats, bools, None for 'not reached').

    ``resim`` is a :class:`synchro_bag.resim.Resimulation` of the run, if
    the caller has one already; for a lockstep run without it the recorded
    commands are re-simulated here (see the module text).
    """
    t = run.t
    t0 = run.t0
    segs = segments(run)
    exact = None
    if run.mode.startswith("lockstep") and len(run.force_cmd):
        try:
            rs = resim if resim is not None else resimulate(run)
        except (ReplayError, BagError):
            rs = None
        if rs is not None and rs.lockstep:
            exact = _resimulated_spans(run, rs)
    phase_source = "resimulation" if exact is not None else "ticks"
    spans = tick_spans(run, segs)
    # t_sync: the first recorded state at or after blocker release, unless no state ever
    # reported the synchronized flag
    t_sync = run_outcome([(s.label, s.t_start, s.t_end) for s in segs]).t_sync
    sync = run.internal.get("synchronized")
    if sync is not None and not (sync > 0.5).any():
        t_sync = None
    out = run_outcome(spans, t_sync=t_sync)
    phases = run_outcome(exact).durations if exact is not None else out.durations
    t_eng, t_clash, clash = out.t_engaged, out.t_clash, out.clash

    # the command stream, held tick by tick (zero-order hold) from the first command
    force, t_force = run.force_cmd, run.t_cmd
    t_stop = t_eng if t_eng is not None else float(t[-1])
    mean_force = _hold_mean(force, t_force, t0, t_stop)
    peak_force = _nanmax(force)

    w_r = run.qd[:, run.coord("theta_r")]
    w_g = run.qd[:, run.coord("theta_g")]
    w_s = run.qd[:, run.coord("theta_s")]
    cone = run.internal.get("cone_torque")
    if cone is not None:
        # the cone pair's relative speed: sleeve and ring, or ring and gear (modified layout)
        p_cone = np.abs(cone * ((w_r - w_g) if run.layout == "modified" else (w_s - w_r)))
        friction_work = _trapz(p_cone, t)
        peak_cone = _nanmax(np.abs(cone))
    else:
        friction_work = peak_cone = math.nan
        p_cone = None
    fp = run.internal.get("friction_power")
    total_work = _trapz(np.abs(fp), t) if fp is not None else math.nan
    peak_fp = _nanmax(np.abs(fp)) if fp is not None else (_nanmax(p_cone) if p_cone is not None else math.nan)
    slip = run.internal.get("slip")
    if slip is None:
        slip = w_s - w_g
    max_slip = _nanmax(np.abs(slip))

    merged = dict(run.params)
    merged.update(params or {})
    area = cone_area(merged)

    ch = run.internal.get("chamfer_force")
    first_bump = double_bump = t_bump = None
    if ch is not None:
        lab = np.array(run.phase)
        m2 = lab == "2"
        m3 = lab == "3b"  # the engaging chamfers (phase table 2)
        if m2.any():
            first_bump = _nanmax(np.abs(ch[m2]))
        if m3.any() and not np.isnan(ch[m3]).all():
            i = int(np.nanargmax(np.where(m3, np.abs(ch), -np.inf)))
            double_bump = float(abs(ch[i]))
            t_bump = float(t[i]) - t0

    def rel(x):
        return None if x is None else float(x) - t0

    applied = run.internal.get("shift_force_applied")
    return {
        "bag": run.bag,
        "run": run.name,
        "mode": run.mode,
        "layout": run.layout,
        "t_sync": rel(t_sync),
        "t_engaged": rel(t_eng),
        "feasible": out.feasible,
        "clash": bool(clash),
        "t_clash": rel(t_clash),
        "phases": phases,
        "phase_source": phase_source,
        "peak_force": peak_force,
        "mean_force": mean_force,
        "peak_force_applied": _nanmax(applied) if applied is not None else None,
        "peak_cone_torque": peak_cone,
        "friction_work": friction_work,
        "cone_area": area,
        "work_per_area": friction_work / area if math.isfinite(friction_work) else math.nan,
        "total_friction_work": total_work,
        "peak_friction_power": peak_fp,
        **thermal_load(run, merged),
        "max_slip": max_slip,
        "first_bump_peak": first_bump,
        "double_bump_peak": double_bump,
        "t_double_bump": t_bump,
        "duration": float(t[-1] - t0),
        "messages": dict(run.counts),
        "commands_ignored": run.commands_ignored,
    }


def to_row(m: dict) -> dict:
    """Flat row for CSV: scalars, then ``phase_<label>`` durations, then the layout."""
    row = {"bag": m.get("bag"), "run": m.get("run"), "mode": m.get("mode")}
    for k in SCALAR_KEYS:
        row[k] = m.get(k)
    for lab in PHASES:
        row[f"phase_{lab}"] = m.get("phases", {}).get(lab)
    row["layout"] = m.get("layout")  # last: the columns before it keep their places
    return row


def json_safe(obj):
    """NaN/inf -> None recursively (JSON has no NaN)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.generic):
        return json_safe(obj.item())
    return obj
