"""Stateful time stepping of the synchronizer DAE.

:class:`Stepper` holds the state and advances it with :meth:`Stepper.step_to`
under a zero-order-held shift force, in internal RK4 substeps of at most
``dt_max``, projecting onto the constraint manifold after every substep.
Phase transitions are located as events to ``EVENT_TOL`` (10 ns) of
simulated time by re-integrating the substep with a regula-falsi
(Illinois) search on its length, so no transition is ever stepped past. On
entry into a sub-phase the velocities are projected onto the new constraint
set (a plastic impact), and the kinetic energy that removes is booked in the
energy ledger.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .constraints import CONSTRAINTS, TH_G, TH_R, TH_S, X_R, X_S
from . import entry, kernel
from .assembled import assembled
from .dynamics import ENERGY_TERMS, N_ENERGY, LockView, PhaseSystem
from .thermal import CONE_ENERGY_TERMS, ring_temperature
from .events import STICK_PHASES, EventSpec
from .forces import detent_work, prescribed_sleeve, squeeze_film_factors
from .params import Params
from .phases import CLASH, ENGAGED, LAYOUT_PHASES, PHASES, TERMINAL, PhaseEvent, phase_event
from .profiles import Observation
from .synchronization import ConeStickLog, final_sync_time, live_sync_time

#: Tolerance of event location in simulated time, s.
EVENT_TOL = 1e-8
#: Default largest substep, s: one RK4 substep per 1 kHz tick. Halving it moves
#: t_sync by 4e-7 (relative); the stiffest film time constant is 2.8 ms.
DEFAULT_DT_MAX = 1e-3


def _checked_force(value) -> float:
    """The shift force as float, or ValueError: finite and >= 0 N (contacts cannot pull)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"shift force must be a finite number of N, got {value!r}")
    if value < 0.0:
        raise ValueError(f"shift force must be >= 0 N (contacts cannot pull), got {value!r}")
    return float(value)


#: A ring pushed back onto its index with the cone stuck and less relative speed than this (rad/s)
#: stays stuck on the blocked ring (phase 2, variant "stuck").
_STUCK_REBLOCK_SLIP = 1e-6

#: In the film phases a substep may close the cone gap by at most this share of itself (h^-3 law).
_FILM_GAP_STEP = 0.1
#: ... and at most this share of the film's damping time constant m / c(h).
_FILM_TAU_STEP = 0.25
#: Substeps taken at the film's step before it is chosen again.
_FILM_CHUNK = 3
_FILM_STEP_PHASES = frozenset({"1c", "1d", "1e"})
#: ... by layout: in the modified one the sleeve squeezes the ring's film from 1b on.
LAYOUT_FILM_STEP_PHASES = {"generic": _FILM_STEP_PHASES, "modified": frozenset({"1b", "1d", "1e"})}

#: Substeps per driveline vibration period at least (RK4 resolves the sine). 40 keeps the
#: energy ledger closed to 1e-6 of its largest term at 100 Hz up to 60 rad/s (20 left 1.6e-5).
_SUBSTEPS_PER_VIBRATION = 40
#: What a transition does, by its target (Stepper._transition): the detent gives or holds (1f), the cone
#: sticks, slips, opens or closes in the same sub-phase, a change within 3a, a chamfer contact made, opened or
#: reversed in the same sub-phase; any other target is a change of sub-phase (a PhaseEvent).
_DETENT, _CONE, _WITHIN_3A, _CONTACT, _PHASE_CHANGE = range(5)
_TRANSITION_KIND = {"detent-slide": _DETENT, "detent-hold": _DETENT,
                    **dict.fromkeys(("slip+", "slip-", "stick", "cone-open", "cone-close"), _CONE),
                    "pass": _WITHIN_3A, "unalign": _WITHIN_3A,
                    **dict.fromkeys(("hold", "toggle", "reverse"), _CONTACT)}
#: Transitions fired at one instant, one after another, before the stepper gives up (they do not settle).
_MAX_CHAIN = 4 * len(PHASES)
_CONE_ENERGY_INDEX = tuple(ENERGY_TERMS.index(k) for k in CONE_ENERGY_TERMS)
_N_SLOTS = len(CONSTRAINTS)
#: The key of a run's start state (Stepper._start_state) among its entries (RunSystems.entries, whose other
#: keys are Stepper._entry's tuples).
_START = "stepper-start"
#: ... what it holds for parameters that only one stepper has started from so far.
_SEEN = "seen"


@dataclass(frozen=True)
class Clash:
    """An infeasible synchronization: the blocker let the sleeve through with slip."""

    t: float
    slip: float


@dataclass(frozen=True)
class StepOutputs:
    """Everything observable at one instant (SI units).

    ``effort`` is the generalized force applied to each coordinate from
    outside the constraint set: the shift force and sliding losses on x_s,
    the drive torque on theta_s, film forces and losses on the others, plus
    the Coulomb friction that a contact force causes.
    """

    t: float
    phase: str
    phase_start: float
    q: np.ndarray
    qd: np.ndarray
    effort: np.ndarray
    shift_force: float
    cone_torque: float
    cone_normal_force: float
    chamfer_force: float
    spline_torque: float
    drive_torque: float
    slip: float
    friction_power: float
    lambdas: np.ndarray
    synchronized: bool
    engaged: bool
    cone_friction_work: float = 0.0  # J, heat generated at the cone so far (docs/model.md, section 11)
    cone_temperature: float = 0.0  # K, the ring cone's bulk temperature above the oil


class Stepper:
    """Advances the synchronizer from its initial conditions (Problem A).

    Parameters
    ----------
    params : Params
    dt_max : float
        Largest internal substep, s.
    """

    def __init__(self, params: Params | None = None, *, dt_max: float = DEFAULT_DT_MAX):
        if not (isinstance(dt_max, (int, float)) and 1e-7 <= dt_max <= 1e-2):
            raise ValueError(f"dt_max = {dt_max!r} s is out of range [1e-07, 0.01] s")
        self.dt_max = float(dt_max)
        self.params = params if params is not None else Params()
        self.reset()

    @property
    def _h_max(self) -> float:
        """Largest substep: dt_max, and at most 1/20 of a driveline vibration period (no aliasing)."""
        p = self.params
        if p.vibration_amplitude > 0.0 and p.vibration_frequency > 0.0:
            return min(self.dt_max, 1.0 / (_SUBSTEPS_PER_VIBRATION * p.vibration_frequency))
        return self.dt_max

    def _film_step(self) -> float:
        """Largest substep that resolves the squeeze film: the gap may close by FILM_GAP_STEP of itself.

        The film's force grows as h^-3, so a sleeve that reaches it fast (the
        paper's start state holds it on the film while the ring indexes) crosses
        d_vis to h_min in a fraction of a millisecond. In 1a the presynchronizer's
        regularized friction sign is resolved likewise. inf elsewhere. The rule
        is compiled (kernel.film_step) so that the open-loop path's compiled
        loop takes the same substeps.
        """
        return kernel.film_step(self._film_rule(), self._q, self._v)

    def _film_rule(self) -> np.ndarray:
        """The current sub-phase's substep rule as the numbers of kernel.film_step (FR_*)."""
        rule = self._rule
        if rule is None:
            key = (self.phase, self._variant)
            rule = self._run.film_rules.get(key)
            if rule is None:
                rule = self._run.shared_film_rules.get(key)
                if rule is None:
                    rule = self._run.shared_film_rules[key] = self._shared_film_rule()
                p = self.params
                if self.phase == "1a" and p.presync_force > 0.0:
                    # the presynchronizer's friction turns with the sign of the cone slip over presync_speed_scale
                    # (the rate reads the vibration: these numbers are this run's)
                    rule = rule.copy()
                    rule[kernel.FR_PRESYNC] = 1.0
                    rule[kernel.FR_PRESYNC_RATE] = (self._sys.presync_torque / p.ring_inertia
                                                    + p.vibration_amplitude * 2.0 * math.pi * p.vibration_frequency)
                    rule[kernel.FR_PRESYNC_SPEED] = p.presync_speed_scale
                self._run.film_rules[key] = rule
            self._rule = rule
        return rule

    def _shared_film_rule(self) -> np.ndarray:
        """The substep rule but for the presynchronizer's numbers: it reads no field of assembled.RUN_FIELDS."""
        p = self.params
        modified = p.modified
        rule = np.zeros(kernel.N_FR)
        # the cone pair's relative speed and axial gap: sleeve and ring (generic), ring and gear (modified,
        # the film between ring and gear, s_m = d_alpha - x_r)
        rule[kernel.FR_DW_A], rule[kernel.FR_DW_B] = (TH_R, TH_G) if modified else (TH_S, TH_R)
        rule[kernel.FR_GAP_I], rule[kernel.FR_GAP_J] = (X_R, -1) if modified else (X_S, X_R)
        held = self.phase == "1a" and self._variant == "held"
        film = (self.phase in LAYOUT_FILM_STEP_PHASES["modified"] if modified
                else self.phase in _FILM_STEP_PHASES or held)
        if film:
            # the gap, and the film's damping time constant m / c(h). Generic: the sleeve against the
            # blocked ring (1d, 1e), or sleeve and ring against each other while the film carries the ring
            # (1a held, 1c). Modified: the ring alone on the film (1b), or pushed by the blocked sleeve
            m_s, m_r = p.sleeve_axial_mass, p.ring_mass
            if modified:
                mass = m_r if self.phase == "1b" else m_s + m_r
            else:
                mass = m_s if self.phase in ("1d", "1e") else m_s * m_r / (m_s + m_r)
            rule[kernel.FR_FILM] = 1.0
            rule[kernel.FR_GAP0] = p.cone_clearance
            rule[kernel.FR_HMIX] = p.mixed_clearance
            rule[kernel.FR_FILM_NUM], rule[kernel.FR_SIN] = squeeze_film_factors(p)
            rule[kernel.FR_MASS] = mass
        rule[kernel.FR_GAP_STEP] = _FILM_GAP_STEP
        rule[kernel.FR_TAU_STEP] = _FILM_TAU_STEP
        rule[kernel.FR_CHUNK] = _FILM_CHUNK
        return rule

    def _cone_slip(self) -> float:
        """Relative speed of the cone pair: omega_s - omega_r (generic), omega_r - omega_g (modified)."""
        if self.params.modified:
            return float(self._v[TH_R] - self._v[TH_G])
        return float(self._v[TH_S] - self._v[TH_R])

    # ------------------------------------------------------------------ state
    def reset(self, params: Params | None = None) -> None:
        """Back to the initial conditions, with ``params`` if given."""
        if params is not None:
            self.params = params
        p = self.params
        # assembled systems by sub-phase, variant and friction senses, and their event rows: built once and
        # shared with every stepper whose parameters give the same ones (synchro_sim.assembled)
        run = self._run = assembled(p)
        self._specs = run.specs
        self._g_buffers: dict[int, np.ndarray] = {}  # event values by number of rows (see _enter)
        start = run.entries.get(_START)
        if start is None or start is _SEEN:
            # the first stepper at these parameters only marks them (a study's runs each have their own); the
            # second keeps copies of its start for the later ones
            seen = start is _SEEN
            start = self._start_state(p)
            (self._sin_cone, self._modified, self._direction, q, v, self.phase, self._sys, self._spec,
             self.kinetic_energy_initial, g, out) = start
            run.entries[_START] = (*start[:3], q.copy(), v.copy(), *start[5:9], g.copy(), out[0].copy()) if seen \
                else _SEEN
            buf = out
        else:
            (self._sin_cone, self._modified, self._direction, q, v, self.phase, self._sys, self._spec,
             self.kinetic_energy_initial, g, out) = start
            q, v, g = q.copy(), v.copy(), g.copy()
            buf = self._sys.new_evaluation()
            buf[0][:] = out
        self.t = 0.0
        self._q = q
        self._v = v
        self._e = np.zeros(N_ENERGY)
        self.impact_loss = 0.0
        self.force = 0.0
        self.phase_start = 0.0
        self.events: list[PhaseEvent] = []
        self.stick_log = ConeStickLog()
        self._cone_state = "stuck"  # in a stick phase: "stuck", "slipping" (broken loose) or "open" (separated)
        self._cone_sign = self._direction  # sense of omega_s - omega_r while the cone slips
        self.t_engaged: float | None = None
        self.clash: Clash | None = None
        self.contact_changes = 0  # chamfer contact openings and closings in 3a/3c
        self._variant = ""
        self._rule = None  # the current sub-phase's substep rule, once looked up (_film_rule)
        self._chamfer_row = None
        self._slide = 1.0  # sliding direction of the pusher on a chamfer (3a, 3c)
        self.reblocks = 0  # times the ring was pushed back onto its index after synchronization
        self._flank = 1.0  # engaging-teeth flank met in 3c: +1 turns the gear in the shift sense
        self._tooth_offset: float | None = None  # d (theta_g - theta_s) minus the tooth phase, fixed at first contact
        self.tooth_phase_at_contact: float | None = None  # relative tooth phase at the last engaging contact, rad
        self.butted = False  # the engaging teeth met on their chamfers (second bump) at least once
        self._detent_u = 0.0  # axial travel the detent has taken, m (the seated cone contact: d_alpha + this)
        self._detent_slide_from: float | None = None  # travel at the start of the override in progress
        self.detent_work_done = 0.0  # work done against the detent in finished overrides, J
        self.t_detent_override: float | None = None  # first instant the detent began to give way (1f), s
        # the evaluation and the event functions at the initial state, under no force (_event_values's), in
        # the first of the evaluation buffers by number of rows (see _buffer)
        self._buffers: dict[int, tuple] = {self._sys.m: buf}
        self._eval = buf[1]
        self._g = g
        self._pending: list[PhaseEvent] = []
        self._chain = 0  # transitions in the chain being fired (_immediate)

    def _start_state(self, p: Params) -> tuple:
        """What :meth:`reset` takes from ``p`` alone, worked out once per parameter set (it keeps it in the
        run's entries, see _START): the constants, the initial state, the start system and its event rows,
        the initial kinetic energy, and the event values and evaluation there under no force (a buffer and
        its views, PhaseSystem.new_evaluation's; the entry keeps the buffer alone)."""
        _, w_s0, _ = prescribed_sleeve(p, 0.0)
        if p.modified:  # the struts carry the ring with the sleeve, centred in its hub lugs, at the sleeve's
            w_r0 = p.sleeve_speed  # mean speed: free in its lug clearance, it does not follow the vibration
        else:
            w_r0 = p.gear_speed_initial + p.ring_slip_fraction_initial * (p.sleeve_speed - p.gear_speed_initial)
        q0 = np.array([0.0, 0.0, 0.0, p.ring_index_relative_initial, 0.0])
        v0 = np.array([0.0, w_s0, 0.0, w_r0, p.gear_speed_initial])
        phase = LAYOUT_PHASES[p.layout][0]
        system = self._run.system("start", lambda: PhaseSystem(p, phase, q0)).at(q0)
        spec = self._specs.get("start")
        if spec is None:
            spec = self._specs["start"] = EventSpec(p, phase, "", system.names)
        # the event values as _event_values computes them at t = 0 under no force (the stepper's state is not
        # set up yet: the same call on the initial state)
        buf = system.new_evaluation()
        g0 = np.empty(spec.n)
        kernel.events_packed(0.0, q0, v0, 0.0, system.fbuf, system.ibuf, spec.ebuf, buf[0], g0)
        return (math.sin(p.cone_angle), p.modified, float(p.shift_direction), q0, v0, phase, system, spec,
                system.kinetic_energy(v0), g0, buf)

    @property
    def t_sync(self) -> float | None:
        """Start of the cone's final stick (s): from then on it stays stuck until the ring has passed.

        While the run is in progress: the start of the stick in progress (None while
        the cone slips before the ring's passage); after engagement: the final stick;
        None after a clash (docs/model.md, "What synchronized means").
        """
        if self.phase == ENGAGED:
            return final_sync_time(self.stick_log, engaged=True, clashed=self.clash is not None)
        return live_sync_time(self.stick_log, clashed=self.clash is not None)

    @property
    def t_first_zero_slip(self) -> float | None:
        """First instant the slip reached zero in dry cone contact (the cone first stuck), s."""
        return self.stick_log.first_zero_slip

    @property
    def cone_stuck(self) -> bool:
        """The cone is stuck (sleeve and ring turn together) at the current state."""
        if self.phase == "2":
            return self._variant == "stuck"
        return self.phase in STICK_PHASES and self._cone_state == "stuck"

    @property
    def q(self) -> np.ndarray:
        """Coordinates [x_s, theta_s, x_r, theta_r, theta_g] (a copy), m and rad."""
        return self._q.copy()

    @property
    def qd(self) -> np.ndarray:
        """Velocities (a copy), m/s and rad/s."""
        return self._v.copy()

    @property
    def done(self) -> bool:
        return self.phase in TERMINAL

    @property
    def energy(self) -> dict[str, float]:
        """Energy ledger so far, J. ``residual`` closes it (should be ~0)."""
        out = dict(zip(ENERGY_TERMS, self._e.tolist()))
        out["impact_loss"] = self.impact_loss
        out["detent_work"] = self.detent_work_done
        if self._detent_slide_from is not None:  # an override in progress: its work so far (closed form)
            out["detent_work"] += detent_work(self.params, self._detent_slide_from, self._detent_travel_now())
        ke = self._sys.kinetic_energy(self._v) if not self.done else self._ke_final
        out["kinetic_energy_change"] = ke - self.kinetic_energy_initial
        losses = sum(out[k] for k in ENERGY_TERMS[2:]) + self.impact_loss + out["detent_work"]
        out["residual"] = out["shift_work"] + out["drive_work"] - out["kinetic_energy_change"] - losses
        return out

    @property
    def cone_friction_work(self) -> float:
        """Heat generated at the cone so far, J: the ledger's viscous, mixed and dry cone terms."""
        return float(sum(self._e[i] for i in _CONE_ENERGY_INDEX))

    def constraint_residual(self) -> float:
        """max |Phi(q, t)| over the active constraints (m or rad)."""
        if self.done:
            return 0.0
        return float(np.max(np.abs(self._sys.residual(self.t, self._q))))

    # --------------------------------------------------------------- stepping
    def step_to(self, t_target: float, shift_force: float) -> list[PhaseEvent]:
        """Advance to ``t_target`` (s) holding ``shift_force`` (N).

        Returns the phase changes that happened, in order.
        """
        force = _checked_force(shift_force)
        if not isinstance(t_target, (int, float)) or not math.isfinite(t_target):
            raise ValueError(f"step_to: target time must be a finite number of s, got {t_target!r}")
        if t_target < self.t:
            raise ValueError(f"step_to({t_target!r}): target lies before the current time {self.t!r} s")
        self._pending = []
        # a new force re-evaluates force-dependent events: in the first advance call
        recheck = force != self.force and self.phase not in TERMINAL and self._spec.force_dependent
        if force != self.force:
            self.force = force
            self._eval = None
        h_max = self._h_max
        while self.phase not in TERMINAL and self.t < t_target:
            h_film = self._film_step()
            if h_film < h_max:
                # a fast approach through the film: a few short substeps, then look again
                target = min(t_target, self.t + _FILM_CHUNK * h_film)
                n = max(1, math.ceil((target - self.t) / h_film - 1e-9))
                self._advance(target, n, recheck)
            else:
                n = max(1, math.ceil((t_target - self.t) / h_max - 1e-9))
                self._advance(t_target, n, recheck)
            recheck = False
        if self.t < t_target:  # terminal state reached: time still advances
            self.t = t_target
        out, self._pending = self._pending, []
        return out

    def apply(self, shift_force: float) -> list[PhaseEvent]:
        """Hold ``shift_force`` (N) from now on without advancing time.

        Force-driven events (detent, blocking) fire at once. ``step_to`` with
        the same force afterwards continues exactly as ``step_to`` alone.
        """
        force = _checked_force(shift_force)
        self._pending = []
        self._apply(force)
        out, self._pending = self._pending, []
        return out

    def _apply(self, force: float) -> None:
        if force == self.force:
            return
        self.force = force
        if self.done:
            return
        self._eval = None
        if self._spec.force_dependent:
            self._g = self._event_values()
            self._immediate()

    def _advance(self, t_target: float, n: int, recheck: bool = False) -> None:
        """Up to ``n`` equal substeps toward ``t_target``; stop at (and fire) the first event.

        ``recheck``: first re-evaluate the events at the start (the force changed).
        """
        s = self._sys
        out, ev = self._buffer()
        t, fired = kernel.advance_packed(self.t, t_target, n, self._q, self._v, self._e, self._g, self.force,
                                         EVENT_TOL, s.fbuf, s.ibuf, self._spec.ebuf, out, recheck)
        self.t = t
        self._eval = ev
        if fired == -2:  # an event holds at the start under the new force
            self._immediate()
        elif fired >= 0:
            self._eval = None
            target, reason = self._event_table()[fired]
            self._transition(target, reason)

    def _event_table(self):
        """(target, reason) of each event row of the current sub-phase (its EventSpec's)."""
        return self._spec.table

    # ----------------------------------------------------------------- events
    def _event_values(self) -> np.ndarray:
        """Event functions of the current phase at the current state (fires when one turns >= 0)."""
        if self.phase in TERMINAL:
            return np.zeros(0)
        s, spec = self._sys, self._spec
        out, ev = self._buffer()
        g = np.empty(spec.n)
        kernel.events_packed(self.t, self._q, self._v, self.force, s.fbuf, s.ibuf, spec.ebuf, out, g)
        self._eval = ev
        return g

    def _immediate(self, fired: int | None = None) -> None:
        """Fire events that already hold (zero-duration phases, force events).

        ``fired``: the first row of ``_g`` that holds (-1: none), when the caller knows it.
        The transition it fires settles the new sub-phase in turn (each entry reports the
        row that holds at once), so one call fires one chain of transitions.
        """
        if fired is None:
            for r, g in enumerate(self._g.tolist()):
                if g >= 0.0:
                    fired = r
                    break
            else:
                return
        elif fired < 0:  # the entry found none
            return
        if self.phase in TERMINAL:
            return
        self._chain += 1
        try:
            if self._chain > _MAX_CHAIN:
                raise RuntimeError("phase transitions did not settle")
            target, reason = self._spec.table[fired]
            self._transition(target, reason)
        finally:
            self._chain -= 1

    def _detent_travel_now(self) -> float:
        """u = x_s - x_r - d_alpha: how far the sleeve has passed its cone carrier, m."""
        return float(self._q[X_S] - self._q[X_R]) - self.params.cone_clearance

    def _end_detent_slide(self, travel: float) -> None:
        """Book the work of the override in progress and hold the detent at ``travel``."""
        self.detent_work_done += detent_work(self.params, self._detent_slide_from, self._detent_travel_now())
        self._detent_slide_from = None
        self._detent_u = travel

    def _transition(self, target: str, reason: str) -> None:
        kind = _TRANSITION_KIND.get(target, _PHASE_CHANGE)
        if kind == _DETENT:
            # the detent gives way (the force it passes reached its override force) or holds the sleeve
            # again where it stopped on the flank (docs/model.md, I-21); 1f either way
            if target == "detent-slide":
                self._detent_slide_from = self._detent_u
                if self.t_detent_override is None:
                    self.t_detent_override = self.t
                self._variant = "override"
            else:
                self._end_detent_slide(min(max(self._detent_travel_now(), 0.0), self.params.detent_travel))
                self._variant = ""
            fired = self._enter("1f", variant=self._variant, approaching=False)
            if fired >= 0:
                self._immediate(fired)
            return
        if self._detent_slide_from is not None:
            # the override ends: seated (1f -> 2), or the cone sticks or the blocker clashes with the detent
            # part-way (it then stays where it is)
            travel = self.params.detent_travel
            seated = target == "detent-seat"
            self._end_detent_slide(travel if seated else min(self._detent_travel_now(), travel))
            if seated:
                target, kind = "2", _PHASE_CHANGE
        if kind == _CONE:
            # the cone breaks loose (in the sense of the torque it could not hold), sticks again,
            # or the ring separates from the sleeve's cone and meets it again
            if target == "stick":
                self._cone_state = "stuck"
                self.stick_log.stick(self.t)
            elif target == "cone-close":
                dw = self._cone_slip()
                self._cone_state = "slipping"
                self._cone_sign = math.copysign(1.0, dw) if dw != 0.0 else self._direction
            else:
                if target == "cone-open":
                    self._cone_state = "open"
                else:
                    self._cone_state = "slipping"
                    self._cone_sign = 1.0 if target == "slip+" else -1.0
                self.stick_log.slip(self.t)
                if self.phase == "2":  # stuck on the blocked ring: main synchronization slips again
                    self._variant = ""
            fired = self._enter(self.phase, variant=self._variant, approaching=False)
            if fired >= 0:
                self._immediate(fired)
            return
        before = self.phase
        if kind == _WITHIN_3A or (target == "3b" and before == "3a" and self._teeth_aligned()):
            # within 3a: the ring's chamfers have passed the gear's (Table 1 keeps phase 3a until the
            # engaging teeth meet), the sleeve backed off the engaging teeth, or the sleeve teeth are
            # in line with the gear's tooth gaps: no chamfer contact, no second bump
            if target == "pass":
                self.stick_log.ring_passed(self.t)
                if self._modified:  # the sleeve has passed the ring: nothing presses the ring onto the cone
                    self._cone_state = "unloaded"
            self._variant = "aligned" if target == "3b" else "passed"
            fired = self._enter("3a", variant=self._variant, approaching=False)
            if fired >= 0:
                self._immediate(fired)
            return
        if kind == _CONTACT:
            if target == "reverse":
                self._slide = -self._slide
                fired = self._enter(self.phase, variant=self._variant, approaching=False)
            else:
                if target == "toggle":
                    self._variant = "" if self._variant == "open" else "open"
                    self.contact_changes += 1
                else:
                    self._variant = "held"
                fired = self._enter(self.phase, variant=self._variant)
            if fired >= 0:
                self._immediate(fired)
            return
        variant_after = ""
        if target == "back":  # the sleeve backed off the engaging teeth: 3a, with the ring already passed
            target, variant_after = "3a", "passed"
        elif target == "2" and before == "3a":
            self.reblocks += 1
            if self._cone_state == "stuck" and abs(self._cone_slip()) < _STUCK_REBLOCK_SLIP:
                # pushed back onto the index with the cone stuck: the stuck cone now carries the gear
                # through the index until the index torque wins again or the cone breaks loose
                variant_after = "stuck"
            else:
                self.stick_log.slip(self.t)
        elif target == "3a" and before == "2":
            self._cone_state = "stuck"
            self.stick_log.stick(self.t)  # the slip reached zero in dry contact: the cone sticks
        elif target == "4" or target == CLASH:
            v = self._v
            slip = v[TH_S] - v[TH_G]
            if target == "4" and abs(slip) > self.params.engagement_slip_max:
                # the engaging teeth would mesh with slip: they clash (ratchet) instead
                target, reason = CLASH, f"engaging teeth meet with slip {slip:.3g} rad/s > engagement_slip_max"
            if target == CLASH:
                self.clash = Clash(self.t, slip)
        event = phase_event(self.t, before, target, reason)
        self.events.append(event)
        self._pending.append(event)
        if target in TERMINAL:
            if target == ENGAGED:
                self.t_engaged = self.t
            # the outputs at this instant, built when asked for (_final_outputs; a run that only samples
            # never needs their effort): the state stays as it is from now on
            acc, lam, _, _ = self._evaluation()
            self._final = (self.sample_row(), acc.copy(), lam.copy(), self.phase_start, self.force,
                           self.t_sync is not None)
            self._outputs_final = None
            self._ke_final = self._sys.kinetic_energy(self._v)
            self._rule = None
            self.phase = target
            self.phase_start = self.t
            return
        self.phase = target
        self.phase_start = self.t
        self._variant = variant_after
        fired = self._enter(target, variant=variant_after)
        if fired >= 0:
            self._immediate(fired)

    def _teeth_aligned(self) -> bool:
        """At engaging-teeth contact: the relative tooth phase, the flank it meets, or alignment with a gap.

        The first contact takes ``engaging_tooth_phase``; later ones follow from
        the relative rotation since then. Sets the flank for 3c and returns True
        when the teeth fall straight into the gaps (docs/model.md, I-19).
        """
        p = self.params
        d = p.shift_direction
        pitch = p.engaging_pitch
        rel = d * (self._q[TH_G] - self._q[TH_S])
        if self._tooth_offset is None:
            self._tooth_offset = rel - p.engaging_tooth_phase
        psi = math.fmod(rel - self._tooth_offset, pitch)
        if psi < 0.0:
            psi += pitch
        self.tooth_phase_at_contact = psi
        if abs(psi - 0.5 * pitch) < 0.5 * p.engaging_backlash:
            return True
        self._flank = 1.0 if psi < 0.5 * pitch else -1.0
        self.butted = True
        return False

    def _enter(self, phase: str, variant: str = "", approaching: bool = True) -> int:
        """Build the sub-phase's system and apply the impact of its new contacts.

        Leaves the evaluation and the event functions at the new state in ``_eval``
        and ``_g``; returns the first event row that already holds (-1: none).

        ``approaching``: a chamfer contact is being made (check that it is
        compressive); False when only its sliding direction changes.
        """
        modified = self._modified
        cone = self._cone_state if phase in STICK_PHASES else ""
        v = self._v
        dw = v.item(TH_R) - v.item(TH_G) if modified else v.item(TH_S) - v.item(TH_R)  # _cone_slip()
        if cone == "slipping" or (phase == "2" and abs(dw) < _STUCK_REBLOCK_SLIP):
            # a slipping stick phase, or main synchronization right after a breakaway or a stuck reblock:
            # the sense is the one the torque gives, not the round-off of a zero slip
            slip_sign = self._cone_sign
        else:
            slip_sign = math.copysign(1.0, dw) if dw != 0.0 else self._direction
            self._cone_sign = slip_sign
        chamfer = not variant and (phase == "3a" or phase == "3b")
        if chamfer and approaching:
            pusher = X_R if phase == "3a" and not modified else X_S
            self._slide = -1.0 if v.item(pusher) < 0.0 else 1.0
            key = (phase, variant, slip_sign, self._slide, cone, self._flank, self._detent_u)  # (_entry's key)
            found = self._run.entries.get(key)
            view, spec, j, a = found if found is not None else self._entry(phase, variant, slip_sign, cone, key)
            if not (modified and phase == "3a" and self.phase_start == self.t
                    and self.events and self.events[-1].before == "2"):
                # a contact only closes if the bodies approach: a tensile impulse means they part (in the
                # modified layout the sleeve arrives in 3a already pressed on the ring chamfers: phase 2's
                # blocking contact carries on, whatever the round-off of the impulse at the stick). The
                # check and the entry are one compiled call (entry.enter_chamfer)
                fired = self._enter_chamfer(view, spec, j, a, self._direction * (self._flank if phase == "3b" else 1.0))
                if fired is not None:
                    return fired
                self._variant = variant = "open"
                chamfer = False  # its row is taken
        key = (phase, variant, slip_sign, self._slide, cone, self._flank, self._detent_u)  # (_entry's key)
        found = self._run.entries.get(key)
        view, spec, j, a = found if found is not None else self._entry(phase, variant, slip_sign, cone, key)
        if spec is None:  # the open variant: its rows depend on where the chamfer contact opened
            key = (phase, variant, view.names, self._slide, cone, slip_sign, self._flank, self._detent_u,
                   (self._chamfer_row[0].tobytes(), self._chamfer_row[1]))
            spec = self._specs.get(key)
            if spec is None:
                spec = self._specs[key] = EventSpec(self.params, phase, variant, view.names, self._chamfer_row,
                                                    self._slide, cone=cone, cone_slip_sign=slip_sign,
                                                    flank=self._flank, detent_travel=self._detent_u)
        self._spec = spec
        # the impact, its energy, and the evaluation and event functions at the new state, in one compiled
        # call; a system with lock rows takes their constants at the state in the same call (PhaseSystem.at's)
        buf = self._buffers.get(view.m)
        if buf is None:
            buf = self._buffer(view)
        out, self._eval = buf
        n = spec.n
        g = self._g_buffers.get(n)
        if g is None:
            g = self._g_buffers[n] = np.empty(n)
        if type(view) is LockView:
            base = view.base
            fbuf = base.fbuf.copy()
            loss, fired, same = entry.enter_relocked(self.t, self.force, self._q, v, self._e, base.mass, fbuf,
                                                     base.ibuf, spec.ebuf, out, g, view.pa, base.lock_rows)
            s = view.settle(fbuf, same)
        else:
            s = view.at(self._q)
            loss, fired = entry.enter(self.t, self.force, self._q, v, self._e, s.mass, s.fbuf, s.ibuf,
                                      spec.ebuf, out, g)
        self._sys = s
        if chamfer:  # the chamfer surface, for detecting re-contact after it opens
            self._chamfer_row = (a, s.c.item(j))
        self.impact_loss += loss
        self._g = g
        self._rule = None  # the sub-phase (variant) may have changed: its substep rule is looked up again
        return fired

    def _enter_chamfer(self, view, spec, j: int, a, sense: float) -> int | None:
        """:meth:`_enter`'s entry into a chamfer contact (row ``j``, coefficients ``a``) that closes only if the
        bodies approach: the impulse on it, times ``sense``, is compressive.

        Returns the first event row that already holds (-1: none), or None when the contact opens (then
        nothing but ``_chamfer_row`` has changed: the caller enters the open variant).
        """
        out, ev = self._buffer(view)
        g = self._g_buffers.get(spec.n)
        if g is None:
            g = self._g_buffers[spec.n] = np.empty(spec.n)
        locked = type(view) is LockView
        s = view.base if locked else view.at(self._q)
        fbuf = s.fbuf.copy() if locked else s.fbuf
        loss, fired, same, opened, cj = entry.enter_chamfer(
            self.t, self.force, self._q, self._v, self._e, s.mass, fbuf, s.ibuf, spec.ebuf, out, g,
            view.pa if locked else s.pa, s.lock_rows, locked, j, sense)
        self._chamfer_row = (a, cj)  # the chamfer surface, for detecting re-contact
        if opened:
            return None
        self._spec = spec
        self._eval = ev
        self._sys = view.settle(fbuf, same) if locked else s
        self.impact_loss += loss
        self._g = g
        self._rule = None
        return fired

    def _entry(self, phase: str, variant: str, slip_sign: float, cone: str, key: tuple | None = None) -> tuple:
        """What entering a sub-phase variant takes that depends only on discrete state, looked up once per run.

        (the system for this run, before its lock rows are taken at the state; the event rows, None for
        the open variant of a chamfer contact, whose rows depend on where it opened; the chamfer row's
        index and coefficients, where there is one). ``key``: the look-up's key, when the caller has
        already missed it in this run's entries.
        """
        run = self._run
        if key is None:
            key = (phase, variant, slip_sign, self._slide, cone, self._flank, self._detent_u)
            found = run.entries.get(key)
            if found is not None:
                return found
        shared = run.shared_entries.get(key)
        if shared is not None:  # assembled by an earlier run: this run's view of its system
            found = run.entries[key] = (run.entry_view(shared[0]), *shared[1:])
            return found
        p, q, slide, flank, travel = self.params, self._q, self._slide, self._flank, self._detent_u
        view = run.system(key, lambda: PhaseSystem(
            p, phase, q, variant=variant, cone_slip_sign=slip_sign, slide_sign=slide,
            cone_state=cone or "stuck", flank=flank, detent_travel=travel))
        names = view.names
        name = "chamfer" if phase == "3a" else "engaging_chamfer"
        j = names.index(name) if name in names else -1
        a = view.phi_q[j].copy() if j >= 0 else None
        spec = None
        if variant != "open":
            blocked = "stuck-blocked" if phase == "2" and variant == "stuck" else cone
            spec_key = (phase, variant, names, slide, blocked, slip_sign, flank, travel, None)
            spec = self._specs.get(spec_key)
            if spec is None:
                spec = self._specs[spec_key] = EventSpec(p, phase, variant, names, None, slide, cone=blocked,
                                                         cone_slip_sign=slip_sign, flank=flank,
                                                         detent_travel=travel)
        # this run enters it as later runs do: a system with lock rows as a LockView (entry.enter_relocked
        # takes their constants at the state, in the entry's compiled call)
        shared = run.share_entry(key, spec, j, a)
        found = run.entries[key] = (run.entry_view(shared[0]), *shared[1:])
        return found

    # ---------------------------------------------------------------- outputs
    def outputs(self) -> StepOutputs:
        """Observable quantities at the current state."""
        if self.done:
            base = self._final_outputs()
            return StepOutputs(**{**base.__dict__, "t": self.t, "phase": self.phase,
                                  "phase_start": self.phase_start,
                                  "shift_force": self.force,
                                  "synchronized": self.t_sync is not None,
                                  "engaged": self.phase == ENGAGED})
        t, phase, q, qd, lambdas, cone_torque, cone_normal, chamfer, spline, drive, slip, fpower = self.sample_row()
        effort = self._effort(drive)
        return StepOutputs(
            t=t, phase=phase, phase_start=self.phase_start, q=q, qd=qd, effort=effort, shift_force=self.force,
            cone_torque=cone_torque, cone_normal_force=cone_normal, chamfer_force=chamfer, spline_torque=spline,
            drive_torque=drive, slip=slip, friction_power=fpower, lambdas=lambdas,
            synchronized=self.t_sync is not None, engaged=False,
            cone_friction_work=self.cone_friction_work,
            cone_temperature=ring_temperature(self.params, self.cone_friction_work))

    def _final_outputs(self) -> StepOutputs:
        """What :meth:`outputs` gave at the instant the shift ended (built once, when first asked for)."""
        o = self._outputs_final
        if o is None:
            row, acc, lam, phase_start, force, synchronized = self._final
            t, phase, q, qd, lambdas, cone_torque, cone_normal, chamfer, spline, drive, slip, fpower = row
            effort = self._effort(drive, acc, lam)  # the system stays as it was at the end
            work = self.cone_friction_work
            o = self._outputs_final = StepOutputs(
                t=t, phase=phase, phase_start=phase_start, q=q, qd=qd, effort=effort, shift_force=force,
                cone_torque=cone_torque, cone_normal_force=cone_normal, chamfer_force=chamfer,
                spline_torque=spline, drive_torque=drive, slip=slip, friction_power=fpower, lambdas=lambdas,
                synchronized=synchronized, engaged=False, cone_friction_work=work,
                cone_temperature=ring_temperature(self.params, work))
        return o

    def _effort(self, drive: float, acc=None, lam=None) -> np.ndarray:
        """The applied forces with the contact-force friction, from the evaluation ``acc``, ``lam``
        (default: at the current state)."""
        # Q0 + W lam = M qdd + Phi_q^T lam
        s = self._sys
        if acc is None:
            acc, lam, _, _ = self._evaluation()
        effort = s.mass * acc + s.phi_q.T @ lam
        effort[TH_S] += drive
        return effort

    def wire_sample(self) -> tuple:
        """The values of :meth:`outputs` without building :class:`StepOutputs` (for a per-tick publisher).

        :meth:`sample_row`'s tuple, then ``effort``, ``cone_friction_work`` and
        ``cone_temperature``; ``outputs()`` at the same state carries the same values.
        """
        row = self.sample_row()
        if self.done:
            o = self._final_outputs()
            return (*row, o.effort, o.cone_friction_work, o.cone_temperature)
        work = self.cone_friction_work
        return (*row, self._effort(row[9]), work, ring_temperature(self.params, work))

    def wire_state(self) -> tuple | None:
        """The arrays :meth:`wire_sample`'s values come from, for a compiled per-tick publisher.

        ``(system, q, qd, ledger, acc, lam, powers, aux)``: the sub-phase's
        :class:`~synchro_sim.dynamics.PhaseSystem`, the state, the energy ledger
        (``ENERGY_TERMS`` order) and the evaluation at the current state and force
        (:meth:`PhaseSystem.evaluate`). Not copies: read them before the next step or
        reset. ``None`` once the shift is over (:attr:`done`).
        """
        if self.done:
            return None
        return (self._sys, self._q, self._v, self._e, *self._evaluation())

    def sample_row(self) -> tuple:
        """The recorded quantities at the current state, without building :class:`StepOutputs`.

        (t, phase, q, qd, lambdas, cone_torque, cone_normal_force, chamfer_force,
        spline_torque, drive_torque, slip, friction_power)
        """
        if self.done:
            return (self.t, self.phase, *self._final[0][2:])
        s = self._sys
        _, lam, powers, aux = self._eval or self._evaluation()
        lambdas = np.zeros(_N_SLOTS)
        lambdas[s.slot_index] = lam
        cone_axial, cone_torque, chamfer, spline, drive = s.derived(lam, aux)
        v = self._v
        w = v.tolist()
        pw = powers.tolist()
        return (self.t, self.phase, self._q.copy(), v.copy(), lambdas, cone_torque, cone_axial / self._sin_cone,
                chamfer, spline, drive, w[TH_S] - w[TH_G], pw[5] + pw[6] + pw[7])

    def _evaluation(self):
        if self._eval is None:
            s = self._sys
            out, self._eval = self._buffer()
            kernel.evaluate_packed(float(self.t), self._q, self._v, self.force, s.fbuf, s.ibuf, out)
        return self._eval

    def _buffer(self, system=None) -> tuple:
        """The stepper's buffer for an evaluation of ``system`` (default: the current one), and its views
        (acc, lam, powers, aux).

        One per number of rows, reused: an evaluation is read before the next one is made
        (``_eval`` always holds the latest), so there is no need for a new array each time.
        """
        system = self._sys if system is None else system
        m = system.m
        buf = self._buffers.get(m)
        if buf is None:
            buf = self._buffers[m] = system.new_evaluation()
        return buf

    def observation(self, k: int = 0) -> Observation:
        """What a controller sees at tick ``k`` (for profiles)."""
        if self.done:
            row = self._final[0]
            cone_torque, chamfer = row[5], row[7]
        else:
            _, lam, _, aux = self._evaluation()
            _, cone_torque, chamfer, _, _ = self._sys.derived(lam, aux)
        return Observation(k=k, t=self.t, phase=self.phase, phase_start=self.phase_start,
                           q=tuple(self._q.tolist()), qd=tuple(self._v.tolist()),
                           cone_torque=cone_torque, chamfer_force=chamfer)
