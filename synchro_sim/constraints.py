"""Constraint sets of every sub-phase (Table 1), as linear rows in q.

Every constraint of the model is linear in the coordinates
q = [x_s, theta_s, x_r, theta_r, theta_g]:

    Phi_i(q, t) = a_i . q - c_i - r_i(t) = 0

so its Jacobian ``Phi_q`` is constant within a sub-phase. Only the drive row
is rheonomic: r(t) is the prescribed sleeve angle. Constants ``c_i`` come from
the geometry, except for the lock rows (``cone_stick``, ``gear_lock``,
``engaging_chamfer``) whose constant is the relative angle at the instant the
lock forms (the paper's theta_r_s and theta_g_s).

The sign of each row is chosen so that the multiplier of a compressive
contact is positive for a downshift (``d = +1``); see ``docs/model.md``.
"""
from __future__ import annotations

import math

from .params import Params

X_S, TH_S, X_R, TH_R, TH_G = range(5)

#: Every constraint that can be active, in the fixed order of the multiplier slots.
CONSTRAINTS: tuple[str, ...] = (
    "drive",            # theta_s - theta_ref(t): the shaft prescribes the sleeve's rotation
    "ring_rest",        # x_r - x_r0: ring axially at rest (1a)
    "index",            # theta_r - theta_g - d B_ang: ring against its index stop
    "film_gap",         # x_s - x_r - (d_alpha - d_vis): unused (the film is a force law); slot kept for the wire
    "ring_block",       # x_r - B_ax: ring chamfers on the gear chamfers (axial)
    "cone_contact",     # x_s - x_r - d_alpha: dry cone contact (axial)
    "chamfer",          # theta_r - theta_g + d k x_r - const: ring chamfer turns the gear (3a)
    "cone_stick",       # theta_r - theta_s - const: cone stuck, ring turns with sleeve (3a-4)
    "engaging_chamfer", # theta_s - theta_g + d k x_s - const: engaging chamfers turn the gear (3b)
    "gear_lock",        # theta_g - theta_s - const: teeth in mesh (4)
)
CONSTRAINT_INDEX: dict[str, int] = {n: i for i, n in enumerate(CONSTRAINTS)}
#: The rows whose constant is a . q at the instant the lock forms (in both layouts); every other constant
#: comes from the geometry alone.
LOCK_ROWS = frozenset({"cone_stick", "engaging_chamfer", "gear_lock"})

#: Active constraints per sub-phase (Table 1, completed as in docs/model.md).
PHASE_CONSTRAINTS: dict[str, tuple[str, ...]] = {
    "1a": ("drive", "ring_rest"),
    "1b": ("drive", "index"),
    "1c": ("drive", "index"),  # the squeeze film carries the ring (a force, not a row)
    "1d": ("drive", "index", "ring_block"),
    "1e": ("drive", "index", "ring_block"),
    "1f": ("drive", "index", "ring_block", "cone_contact"),
    "2": ("drive", "index", "ring_block", "cone_contact"),
    "3a": ("drive", "cone_contact", "chamfer", "cone_stick"),
    "3b": ("drive", "cone_contact", "cone_stick", "engaging_chamfer"),
    "3c": ("drive", "cone_contact", "cone_stick"),
    "4": ("drive", "cone_contact", "cone_stick", "gear_lock"),
}

#: Variants of a sub-phase with another constraint set, keyed (phase, variant):
#: 1a once the film carries the ring before it has finished indexing;
#: 3a / 3b while the chamfer contact has opened (the contact is unilateral;
#: driveline vibration can make the gear run ahead of the chamfer); 3a once
#: the ring has passed the gear's chamfers ("passed": the sleeve closes the
#: engaging-teeth clearance) and with the sleeve teeth in line with the gear's
#: tooth gaps ("aligned": they enter without chamfer contact).
VARIANTS: dict[tuple[str, str], tuple[str, ...]] = {
    ("1a", "held"): ("drive",),  # the film carries the ring before it has indexed
    # 1f while the detent is overridden: its force law, not a row, presses the cone carrier on the ring
    ("1f", "override"): ("drive", "index", "ring_block"),
    # 2 with the cone stuck on the blocked ring (pushed back onto its index at zero slip)
    ("2", "stuck"): ("drive", "index", "ring_block", "cone_contact", "cone_stick"),
    ("3a", "open"): ("drive", "cone_contact", "cone_stick"),
    ("3a", "passed"): ("drive", "cone_contact", "cone_stick"),
    ("3a", "aligned"): ("drive", "cone_contact", "cone_stick"),
    ("3b", "open"): ("drive", "cone_contact", "cone_stick"),
}


#: The modified layout of Fig. 9 (docs/model.md, section 12). The rows keep the roles (and the
#: multiplier slots, so the wire is the same) of the generic layout's rows; their geometry is the
#: modified layout's (docs/model.md names them strut, film_hold, index_hub, sleeve_block,
#: cone_contact_ring, sleeve_chamfer, cone_stick_gear): ``ring_rest`` is the struts (x_s - x_r: they carry the ring with the sleeve),
#: ``film_gap`` holds the ring on the film at s_m = d_vis (x_r - (d_alpha - d_vis)) until the detent
#: gives, ``index`` is the ring's lug in the hub (theta_s - theta_r - d B_ang), ``ring_block`` the
#: sleeve blocked on the ring chamfers (x_s - x_r - B_ax), ``cone_contact`` the cone between ring and
#: gear (x_r - d_alpha), ``chamfer`` the sleeve chamfer turning the ring and ``cone_stick`` the
#: ring-gear cone stuck (theta_g - theta_r - const). After the blocker release nothing presses the
#: ring onto the cone: the sleeve meets the gear's engaging teeth alone.
MODIFIED_PHASE_CONSTRAINTS: dict[str, tuple[str, ...]] = {
    "1c": ("drive", "ring_rest"),
    "1a": ("drive", "ring_rest", "film_gap"),
    "1f": ("drive", "ring_rest", "film_gap", "index"),
    "1b": ("drive", "index"),
    "1d": ("drive", "index", "ring_block"),
    "1e": ("drive", "index", "ring_block"),
    "2": ("drive", "index", "ring_block", "cone_contact"),
    "3a": ("drive", "cone_contact", "chamfer", "cone_stick"),
    "3b": ("drive", "engaging_chamfer"),
    "3c": ("drive",),
    "4": ("drive", "gear_lock"),
}
MODIFIED_VARIANTS: dict[tuple[str, str], tuple[str, ...]] = {
    ("2", "stuck"): ("drive", "index", "ring_block", "cone_contact", "cone_stick"),
    ("3a", "open"): ("drive", "cone_contact", "cone_stick"),
    ("3a", "passed"): ("drive",),
    ("3a", "aligned"): ("drive",),
    ("3b", "open"): ("drive",),
}
#: Constraint sets and variants by layout.
LAYOUT_PHASE_CONSTRAINTS = {"generic": PHASE_CONSTRAINTS, "modified": MODIFIED_PHASE_CONSTRAINTS}
LAYOUT_VARIANTS = {"generic": VARIANTS, "modified": MODIFIED_VARIANTS}
def phase_rows(p: Params, phase: str, variant: str = "") -> tuple[str, ...]:
    """Active constraint rows of a sub-phase (variant) in the parameters' layout."""
    if variant:
        return LAYOUT_VARIANTS[p.layout][(phase, variant)]
    return LAYOUT_PHASE_CONSTRAINTS[p.layout][phase]


def _modified_row(name: str, p: Params, q, flank: float) -> tuple[list[float], float]:
    """The rows of the modified layout (see MODIFIED_PHASE_CONSTRAINTS)."""
    d = p.shift_direction
    a = [0.0] * 5
    if name == "ring_rest":  # struts
        a[X_S], a[X_R] = 1.0, -1.0
        return a, 0.0
    if name == "film_gap":  # ring held on the film at s_m = d_vis
        a[X_R] = 1.0
        return a, p.cone_clearance - p.viscous_clearance
    if name == "index":  # ring lug on the hub
        a[TH_S], a[TH_R] = 1.0, -1.0
        return a, d * p.index_clearance
    if name == "ring_block":  # sleeve chamfers on the ring chamfers
        a[X_S], a[X_R] = 1.0, -1.0
        return a, p.chamfer_clearance
    if name == "cone_contact":  # ring cone on the gear cone
        a[X_R] = 1.0
        return a, p.cone_clearance
    k = chamfer_rate(p)
    if name == "chamfer":  # the sleeve chamfer turns the ring
        a[TH_S], a[TH_R], a[X_S], a[X_R] = 1.0, -1.0, d * k, -d * k
        return a, d * (p.index_clearance + k * p.chamfer_clearance)
    if name == "cone_stick":
        a[TH_G], a[TH_R] = 1.0, -1.0
        return a, sum(ai * qi for ai, qi in zip(a, q))
    return row(name, p, q, flank, generic=True)


def chamfer_rate(p: Params) -> float:
    """k = tan(beta) / r_beta: relative rotation per axial travel on a chamfer, rad/m."""
    return math.tan(p.chamfer_angle) / p.chamfer_radius


def row(name: str, p: Params, q, flank: float = 1.0, *, generic: bool = False) -> tuple[list[float], float]:
    """Coefficients ``a`` and constant ``c`` of constraint ``name`` in the parameters' layout.

    ``q`` is the state at the moment the row becomes active; only the lock
    rows read it. ``flank`` (+1 or -1) is the engaging-teeth flank that was
    met: +1 turns the gear in the shift sense d, -1 against it. ``generic``:
    the generic layout's row whatever the layout (the rows both share).
    """
    if p.modified and not generic:
        return _modified_row(name, p, q, flank)
    d = p.shift_direction
    a = [0.0] * 5
    if name == "drive":
        a[TH_S] = 1.0
        return a, 0.0
    if name == "ring_rest":
        a[X_R] = 1.0
        return a, 0.0
    if name == "index":
        a[TH_R], a[TH_G] = 1.0, -1.0
        return a, d * p.index_clearance
    if name == "film_gap":
        a[X_S], a[X_R] = 1.0, -1.0
        return a, p.cone_clearance - p.viscous_clearance
    if name == "ring_block":
        a[X_R] = 1.0
        return a, p.chamfer_clearance
    if name == "cone_contact":
        a[X_S], a[X_R] = 1.0, -1.0
        return a, p.cone_clearance
    k = chamfer_rate(p)
    if name == "chamfer":
        a[TH_R], a[TH_G], a[X_R] = 1.0, -1.0, d * k
        return a, d * (p.index_clearance + k * p.chamfer_clearance)
    if name == "cone_stick":
        a[TH_R], a[TH_S] = 1.0, -1.0
    elif name == "engaging_chamfer":
        a[TH_S], a[TH_G], a[X_S] = 1.0, -1.0, flank * d * k
    elif name == "gear_lock":
        a[TH_G], a[TH_S] = 1.0, -1.0
    else:
        raise ValueError(f"unknown constraint {name!r}")
    return a, sum(ai * qi for ai, qi in zip(a, q))
