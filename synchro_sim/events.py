"""Event functions of every sub-phase, as linear forms in (q, qd, lambda, 1, F_s).

An event fires when its function turns >= 0. Every function of the model is
linear in the coordinates, the velocities, the active multipliers and the
shift force, so each is one row of coefficients; the blocking check of 1f/2
is the minimum of two rows (the index torque must exceed the cone torque
*and* the chamfer must be loaded). The same rows are evaluated by the
compiled integrator (:func:`synchro_sim.kernel.event_values`) and in Python
(:func:`values`), so there is one definition.

Row layout: q[0:5], qd[5:10], lambda[10:16] (active rows, in the order of the
sub-phase's constraint list), constant at 16, shift force at 17.
"""
from __future__ import annotations

import numpy as np

from . import assembly
from .constraints import TH_G, TH_R, TH_S, X_R, X_S
from .forces import detent_force
from .params import Params
from .phases import CLASH, ENGAGED

N_COEF = 18
#: Most event rows of a sub-phase variant (3a: four, and three of the stuck cone).
_MAX_ROWS = 12
_Q, _V, _L, _C, _F = 0, 5, 10, 16, 17

#: Smallest chamfer load for which the blocking condition is judged, N.
BLOCK_LOAD_MIN = 1e-3
#: Hysteresis of the unilateral chamfer contacts of 3a and 3c: re-contact when
#: the gear is this far (rad) behind the chamfer surface, so that the instant of
#: opening does not count as closing again (likewise for positions in m).
CONTACT_GAP = 1e-12
#: Hysteresis of the sliding direction on a chamfer, m/s.
SLIDE_EPS = 1e-9
#: A stuck cone breaks loose when its torque exceeds the static capacity by this much, N m
#: (so that a cone carrying no torque with no normal force does not count as overloaded).
STICK_TORQUE_EPS = 1e-9
#: A slipping cone re-sticks when its relative speed has crossed zero by this much, rad/s.
STICK_SPEED_EPS = 1e-9

#: Sub-phases in which the cone sticks unless it has broken loose (the cone_stick row).
STICK_PHASES = frozenset({"3a", "3b", "3c", "4"})

#: The cone contact of a stick phase opens when its axial force turns tensile beyond this, N.
CONE_OPEN_EPS = 1e-9

#: Event rows appended to a stick phase's table, by cone state.
CONE_EVENTS: dict[str, tuple[tuple[str, str], ...]] = {
    "stuck": (("cone-open", "cone contact force would turn tensile: the ring separates"),
              ("slip+", "stuck cone torque exceeds its static capacity (sleeve drives the ring)"),
              ("slip-", "stuck cone torque exceeds its static capacity (ring drives the sleeve)")),
    "slipping": (("cone-open", "cone contact force would turn tensile: the ring separates"),
                 ("stick", "cone relative speed returns to zero: the cone sticks again")),
    "open": (("cone-close", "cone gap closes again"),),
    "unloaded": (),  # modified layout: the sleeve has passed the ring, nothing presses the ring on the cone
    "stuck-blocked": (("slip+", "stuck cone torque exceeds its static capacity (sleeve drives the ring)"),
                      ("slip-", "stuck cone torque exceeds its static capacity (ring drives the sleeve)")),
    "": (),
}

#: (target, reason) of each event row, per sub-phase (and variant).
EVENTS: dict[str, tuple[tuple[str, str], ...]] = {
    "1a": (("1b", "ring reaches its index stop"),
           ("hold", "cone gap reaches d_vis before the ring is indexed")),
    "1a-held": (("1b", "ring reaches its index stop"),
                (CLASH, "ring reaches the gear chamfers before it has indexed (presynchronization failed)")),
    "1b": (("1c", "cone gap reaches d_vis"),),
    "1c": (("1d", "ring chamfers touch the gear chamfers"),),
    "1d": (("1e", "cone gap reaches h_min"),),
    "1e": (("1f", "cone gap closes (dry contact)"),),
    # 1f: the detent holds the sleeve off its seat until the force it passes reaches its override force,
    # then the spring ring climbs its flank ("override") until the sleeve seats on its cone carrier
    "1f": (("detent-slide", "the force through the detent reaches its override force"),
           ("2", "slip = 0"),
           (CLASH, "cone torque below index torque")),
    "1f-override": (("detent-seat", "detent overridden: the sleeve seats on its cone carrier"),
                    ("detent-hold", "the sleeve stops on the detent flank"),
                    ("2", "slip = 0"),
                    (CLASH, "cone torque below index torque")),
    "2": (("3a", "slip = 0"),
          (CLASH, "cone torque below index torque")),
    "2-stuck": (("3a", "the index torque exceeds the torque the stuck cone passes to the gear: released"),),
    # 3a (paper): the engaging-teeth clearance closes; on the way the ring's chamfers turn the
    # gear and pass the gear's ("pass": variant "passed", no phase change)
    "3a": (("pass", "ring chamfers pass the gear chamfers"),
           ("toggle", "chamfer contact opens (its force would turn tensile)"),
           ("reverse", "the ring stops and slides back on the chamfer"),
           ("2", "the ring is pushed back onto its index: blocked again")),
    "3a-open": (("pass", "ring chamfers pass the gear chamfers"),
                ("toggle", "chamfer contact closes"),
                ("2", "the ring is pushed back onto its index: blocked again")),
    "3a-passed": (("3b", "engaging-teeth chamfers touch"),),
    "3a-aligned": (("3c", "engaging teeth enter the gear's tooth gaps without touching a chamfer"),
                   ("unalign", "sleeve backs off the engaging teeth")),
    # 3b (paper): the engaging chamfers are in contact and turn the gear
    "3b": (("3c", "engaging-teeth chamfers come out of contact"),
           ("toggle", "chamfer contact opens (its force would turn tensile)"),
           ("reverse", "the sleeve stops and slides back on the chamfer"),
           ("back", "sleeve backs off the engaging teeth")),
    "3b-open": (("3c", "engaging-teeth chamfers come out of contact"),
                ("toggle", "chamfer contact closes"),
                ("back", "sleeve backs off the engaging teeth")),
    # 3c (paper): out of chamfer contact, the sleeve teeth enter the gaps with the gear free in the backlash
    "3c": (("4", "engaging teeth in mesh: the flanks take up the backlash"),),
    "4": ((ENGAGED, "sleeve reaches x_eng"),),
}


#: The modified layout of Fig. 9 (docs/model.md, section 12): the sub-phases up to main
#: synchronization in the order 1c, 1a, 1f, 1b, 1d, 1e; from 2 on as the generic layout.
MODIFIED_EVENTS: dict[str, tuple[tuple[str, str], ...]] = {
    **EVENTS,
    "1c": (("1a", "the struts carry the ring onto the film (cone gap d_vis)"),),
    "1a": (("1f", "ring reaches its lug stop in the hub (indexed)"),
           (CLASH, "shift force overrides the detent before the ring has indexed (presynchronization failed)")),
    "1f": (("1b", "shift force reaches the detent resistance: the sleeve leaves the struts"),),
    "1b": (("1d", "sleeve chamfers touch the ring chamfers"),),
    "1d": (("1e", "cone gap reaches h_min"),),
    "1e": (("2", "cone gap closes (dry contact)"),),
    "3a": (("pass", "sleeve chamfers pass the ring chamfers: the cone unloads"),) + EVENTS["3a"][1:],
    "3a-open": (("pass", "sleeve chamfers pass the ring chamfers: the cone unloads"),) + EVENTS["3a-open"][1:],
}
LAYOUT_EVENTS = {"generic": EVENTS, "modified": MODIFIED_EVENTS}
#: Sub-phases whose event rows differ in the modified layout (3a's differ too, in EventSpec).
_MODIFIED_PRESYNC = frozenset({"1c", "1a", "1f", "1b", "1d", "1e"})


_TABLES: dict[tuple[str, str, str, str], tuple[tuple[str, str], ...]] = {}
_LAM: dict[tuple, dict[str, int]] = {}


def table(phase: str, variant: str, cone: str = "", layout: str = "generic") -> tuple[tuple[str, str], ...]:
    """The (target, reason) rows of a sub-phase; ``cone`` is "stuck", "slipping" or "" (see CONE_EVENTS)."""
    rows = _TABLES.get((phase, variant, cone, layout))
    if rows is None:  # the tables are constant: each combination is put together once
        events = LAYOUT_EVENTS[layout]
        key = f"{phase}-{variant}" if f"{phase}-{variant}" in events else phase
        rows = _TABLES[(phase, variant, cone, layout)] = events[key] + CONE_EVENTS[cone]
    return rows


class EventSpec:
    """Coefficient rows of the events of one sub-phase variant.

    Parameters
    ----------
    p : Params
    phase, variant : str
    names : tuple of str
        Active constraint rows (gives the multiplier positions).
    chamfer_row : (a, c) or None
        The closed chamfer's row a.q = c, for re-contact in the open variant.
    slide_sign : float
        Direction in which the pusher slides on a closed chamfer (+1 forward).
    cone : str
        Cone state in a stick phase: "stuck" (opening and breakaway rows),
        "slipping" (opening and re-stick rows), "open" (closing row) or ""
        (no cone rows).
    cone_slip_sign : float
        Sense of omega_s - omega_r while the cone slips (1f, 2 and a slipping stick phase).
    flank : float
        Engaging-teeth flank met in 3c (+1: the gear is turned in the shift sense).
    detent_travel : float
        Axial travel the detent has taken, m (the seated cone contact is at d_alpha + this).
    """

    def __init__(self, p: Params, phase: str, variant: str, names, chamfer_row=None, slide_sign: float = 1.0,
                 cone: str = "", cone_slip_sign: float | None = None, flank: float = 1.0,
                 detent_travel: float = 0.0):
        parts = assembly.parts(p)
        d = parts.d
        # the rows are filled in place: plain rows in buf[0], the rows combined with them by minimum in buf[1]
        buf = np.zeros((2, _MAX_ROWS, N_COEF))
        plain, second = buf[0], buf[1]
        use_min = []

        def new():
            r = plain[len(use_min)]
            use_min.append(0)
            return r

        def paired():
            """The row the last new() row is combined with by minimum."""
            use_min[-1] = 1
            return second[len(use_min) - 1]

        def gap_plus(r, const):
            # const - gap, gap = d_alpha - (x_s - x_r)
            r[_Q + X_S], r[_Q + X_R], r[_C] = 1.0, -1.0, const - p.cone_clearance

        names = names if type(names) is tuple else tuple(names)
        lam = _LAM.get(names)
        if lam is None:  # the multipliers' columns by row name (a few dozen constraint sets in all)
            lam = _LAM[names] = {n: _L + j for j, n in enumerate(names)}
        if parts.modified and phase in _MODIFIED_PRESYNC:
            self._modified_rows(p, phase, new)
        elif phase == "1a":
            r = new()
            r[_Q + TH_R], r[_Q + TH_G], r[_C] = d, -d, -p.index_clearance
            r = new()
            if variant == "held":  # carried on the film: the ring arrives at the gear chamfers unindexed
                r[_Q + X_R], r[_C] = 1.0, -p.chamfer_clearance
            else:
                gap_plus(r, p.viscous_clearance)
        elif phase == "1b":
            gap_plus(new(), p.viscous_clearance)
        elif phase == "1c":
            r = new()
            r[_Q + X_R], r[_C] = 1.0, -p.chamfer_clearance
        elif phase == "1d":
            gap_plus(new(), p.mixed_clearance)
        elif phase == "1e":
            gap_plus(new(), 0.0)
        elif phase == "2" and variant == "stuck":
            # released when the chamfer's index torque exceeds what the index passes to the gear
            r = new()
            r[lam["ring_block"]], r[lam["index"]] = parts.index_torque, -d
        elif phase == "1f" and variant == "override":
            f0, k = parts.detent()
            r = new()  # u = x_s - x_r - d_alpha reaches the detent travel: the sleeve seats
            r[_Q + X_S], r[_Q + X_R], r[_C] = 1.0, -1.0, -(p.cone_clearance + p.detent_travel)
            r = new()  # the sleeve stops on the flank (u' turns negative): the detent holds it again
            r[_V + X_S], r[_V + X_R], r[_C] = -1.0, 1.0, -SLIDE_EPS
            r = new()  # the slip crosses zero (driveline vibration): the cone sticks with the detent part-way
            sg = d if cone_slip_sign is None else cone_slip_sign
            r[_V + TH_S], r[_V + TH_G], r[_C] = -sg, sg, -STICK_SPEED_EPS
            # blocking check with the cone force of the detent law, F_0 + K (x_s - x_r - d_alpha)
            ctq = parts.cone_torque
            r = new()
            r[lam["ring_block"]] = parts.index_torque
            r[_Q + X_S], r[_Q + X_R], r[_C] = -ctq * k, ctq * k, -ctq * (f0 - k * p.cone_clearance)
            r2 = paired()
            r2[lam["ring_block"]], r2[_C] = 1.0, -BLOCK_LOAD_MIN
        elif phase in ("1f", "2"):
            if phase == "1f":
                # the force the detent passes to the cone carrier (the cone's multiplier) reaches its override
                # force at the travel taken so far
                r = new()
                r[lam["cone_contact"]], r[_C] = 1.0, -parts.detent_force(detent_travel)
            r = new()  # the slip crosses zero from the sense it had at entry (by more than round-off)
            sg = d if cone_slip_sign is None else cone_slip_sign
            r[_V + TH_S], r[_V + TH_G], r[_C] = -sg, sg, -STICK_SPEED_EPS
            r = new()
            r[lam["ring_block"]] = parts.index_torque
            r[lam["cone_contact"]] = -parts.cone_torque
            r2 = paired()
            r2[lam["ring_block"]], r2[_C] = 1.0, -BLOCK_LOAD_MIN
        elif phase == "3a" and variant == "passed":
            r = new()
            r[_Q + X_S], r[_C] = 1.0, -p.engaging_teeth_start
        elif phase == "3a" and variant == "aligned":
            r = new()
            r[_Q + X_S], r[_C] = 1.0, -p.engaging_teeth_end
            r = new()
            r[_Q + X_S], r[_C] = -1.0, p.engaging_teeth_start - CONTACT_GAP
        elif phase in ("3a", "3b") and not (p.modified and phase == "3a"):
            x_p = X_R if phase == "3a" else X_S
            e = d * (1.0 if phase == "3a" else flank)  # the sense in which the chamfer pushes the gear
            r = new()
            r[_Q + x_p] = 1.0
            r[_C] = -(p.chamfer_clearance + p.ring_chamfer_length) if phase == "3a" else -p.engaging_teeth_end
            r = new()
            if variant == "open":
                a, c = chamfer_row  # closes when the gear falls back onto the chamfer surface
                r[_Q:_Q + 5], r[_C] = e * np.asarray(a), -e * c - CONTACT_GAP
            else:
                r[lam["chamfer" if phase == "3a" else "engaging_chamfer"]] = -e  # opens when it would pull
                r = new()  # the pusher's sliding direction reverses
                r[_V + x_p], r[_C] = -slide_sign, -SLIDE_EPS
            r = new()
            if phase == "3a":  # back onto the index: blocked again
                r[_Q + X_R], r[_C] = -1.0, p.chamfer_clearance - CONTACT_GAP
            else:  # back off the engaging teeth
                r[_Q + X_S], r[_C] = -1.0, p.engaging_teeth_start - CONTACT_GAP
        elif phase == "3a":  # modified: the sleeve chamfer pushes the ring (on the cone) and the stuck gear
            r = new()
            r[_Q + X_S], r[_Q + X_R], r[_C] = 1.0, -1.0, -(p.chamfer_clearance + p.ring_chamfer_length)
            r = new()
            if variant == "open":
                a, c = chamfer_row
                r[_Q:_Q + 5], r[_C] = d * np.asarray(a), -d * c - CONTACT_GAP
            else:
                r[lam["chamfer"]] = -d
                r = new()
                r[_V + X_S], r[_V + X_R], r[_C] = -slide_sign, slide_sign, -SLIDE_EPS
            r = new()  # the sleeve back on the ring chamfers' index: blocked again
            r[_Q + X_S], r[_Q + X_R], r[_C] = -1.0, 1.0, p.chamfer_clearance - CONTACT_GAP
        elif phase == "3c":
            r = new()
            r[_Q + X_S], r[_C] = 1.0, -p.engaging_mesh_start
        elif phase == "4":
            r = new()
            r[_Q + X_S], r[_C] = 1.0, -p.engagement_travel
        else:
            raise ValueError(f"no events for phase {phase!r}")
        if cone in ("stuck", "slipping"):
            r = new()
            r[lam["cone_contact"]], r[_C] = -1.0, -CONE_OPEN_EPS
        if cone in ("stuck", "stuck-blocked"):
            # torque the sleeve passes to the ring is -lambda_stick; capacity mu_s r_c / sin(alpha) * lambda_cone
            cap = parts.static_torque()
            for sense in (1.0, -1.0):
                r = new()
                r[lam["cone_stick"]], r[lam["cone_contact"]], r[_C] = -sense, -cap, -STICK_TORQUE_EPS
        elif cone == "slipping":
            r = new()
            sg = d if cone_slip_sign is None else cone_slip_sign
            fast, slow = (TH_R, TH_G) if p.modified else (TH_S, TH_R)
            r[_V + fast], r[_V + slow], r[_C] = -sg, sg, -STICK_SPEED_EPS
        elif cone == "open":
            r = new()
            if p.modified:
                r[_Q + X_R], r[_C] = 1.0, -p.cone_clearance - CONTACT_GAP
            else:
                r[_Q + X_S], r[_Q + X_R], r[_C] = 1.0, -1.0, -(p.cone_clearance + detent_travel) - CONTACT_GAP
        n = len(use_min)
        #: (target, reason) of each row, in order (the table of the sub-phase, variant and cone rows)
        self.table = table(phase, variant, cone, p.layout)
        if len(self.table) != n:  # pragma: no cover - a row added without its target, or the reverse
            raise RuntimeError(f"{phase!r} {variant!r} {cone!r}: {n} event rows but {len(self.table)} targets")
        # kernel.pack_events' buffer: the plain rows, then the rows combined by minimum (zeros: unused)
        self.ebuf = ebuf = buf[:, :n].reshape(2 * n, N_COEF)
        self.rows = ebuf[:n]
        self.rows2 = ebuf[n:]
        self.use_min = np.array(use_min, dtype=np.int64)
        self.needs_lam = bool(ebuf[:, _L:_C].any())
        # multipliers depend on the shift force, so such rows must be re-evaluated when it changes
        self.force_dependent = self.needs_lam or bool(ebuf[:, _F].any())
        self.n = n

    @staticmethod
    def _modified_rows(p: Params, phase: str, new) -> None:
        """Rows of 1a-1f in the modified layout (docs/model.md, section 12); from 2 on the shared ones."""
        d = p.shift_direction

        def gap_plus(r, const):  # const - s_m, s_m = d_alpha - x_r
            r[_Q + X_R], r[_C] = 1.0, const - p.cone_clearance

        if phase == "1c":
            gap_plus(new(), p.viscous_clearance)
        elif phase == "1a":
            r = new()  # the ring, dragged towards the gear speed, reaches its lug stop: d (theta_s - theta_r) = B_ang
            r[_Q + TH_S], r[_Q + TH_R], r[_C] = d, -d, -p.index_clearance
            r = new()
            r[_F], r[_C] = 1.0, -detent_force(p)
        elif phase == "1f":
            r = new()
            r[_F], r[_C] = 1.0, -detent_force(p)
        elif phase == "1b":
            r = new()
            r[_Q + X_S], r[_Q + X_R], r[_C] = 1.0, -1.0, -p.chamfer_clearance
        elif phase == "1d":
            gap_plus(new(), p.mixed_clearance)
        elif phase == "1e":
            gap_plus(new(), 0.0)

    def values(self, q, v, lam, force: float) -> np.ndarray:
        """Event function values at one state (``lam`` may be None if not needed)."""
        x = np.zeros(N_COEF)
        x[_Q:_Q + 5] = q
        x[_V:_V + 5] = v
        if lam is not None:
            x[_L:_L + len(lam)] = lam
        x[_C] = 1.0
        x[_F] = force
        g = self.rows @ x
        if self.use_min.any():
            g = np.where(self.use_min.astype(bool), np.minimum(g, self.rows2 @ x), g)
        return g
