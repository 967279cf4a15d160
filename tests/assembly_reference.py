"""The sub-phase assembly as it was before it shared its parts between the systems of a parameter set.

A frozen copy of the former ``PhaseSystem.__init__`` and ``EventSpec.__init__`` (one system or event
table at a time, every row and inverse computed afresh), kept only as the reference that
tests/test_assembly.py compares the shared assembly with, array for array and bit for bit.
"""
from __future__ import annotations

import math

import numpy as np

from synchro_sim import kernel
from synchro_sim.constraints import CONSTRAINT_INDEX, LOCK_ROWS, TH_G, TH_R, TH_S, X_R, X_S, chamfer_rate, phase_rows, row
from synchro_sim.events import (_C, _F, _L, _MODIFIED_PRESYNC, _Q, _V, BLOCK_LOAD_MIN, CONE_OPEN_EPS, CONTACT_GAP,
                                N_COEF, SLIDE_EPS, STICK_SPEED_EPS, STICK_TORQUE_EPS, table)
from synchro_sim.forces import (detent_force, detent_force_coefficients, presync_torque, squeeze_film_coefficient,
                                viscous_torque_coefficient)
from synchro_sim.params import Params

_DRY_CONE_PHASES = frozenset({"1f", "2"})
LAYOUT_VISCOUS_PHASES = {"generic": frozenset({"1a", "1b", "1c", "1d", "1e"}),
                         "modified": frozenset({"1c", "1a", "1f", "1b", "1d", "1e"})}
LAYOUT_FILM_PHASES = {"generic": frozenset({"1c", "1d", "1e"}), "modified": frozenset({"1b", "1d", "1e"})}


class ReferencePhaseSystem:
    """The former PhaseSystem's assembly (its attributes; no evaluation methods)."""

    def __init__(self, p: Params, phase: str, q, *, variant: str = "", cone_slip_sign: float = 1.0,
                 slide_sign: float = 1.0, cone_state: str = "stuck", flank: float = 1.0,
                 detent_travel: float = 0.0):
        self.p = p
        self.phase = phase
        self.variant = variant
        self.cone_slip_sign = cone_slip_sign
        names = phase_rows(p, phase, variant)
        if cone_state in ("slipping", "open"):
            names = tuple(n for n in names if n != "cone_stick")
        if cone_state == "open":
            names = tuple(n for n in names if n != "cone_contact")
        cone_slipping = cone_state == "slipping"
        self.names: tuple[str, ...] = names
        self.slots = tuple(CONSTRAINT_INDEX[n] for n in self.names)
        m = len(self.names)
        self.flank = flank
        self.detent_travel = detent_travel
        phi = np.array([row(n, p, q, flank)[0] for n in self.names], dtype=float)
        self.c = self._constants(q)
        self.phi_q = phi
        mass = np.array([p.sleeve_axial_mass, p.sleeve_inertia, p.ring_mass, p.ring_inertia, p.gear_inertia])
        self.mass = mass

        w = np.zeros((5, m))
        d = p.shift_direction
        self.dry_cone = "cone_contact" in names and ((phase in _DRY_CONE_PHASES and "cone_stick" not in names)
                                                     or cone_slipping)
        self.cone_slot = self.names.index("cone_contact") if "cone_contact" in self.names else -1
        fric_cols = []
        if self.dry_cone:
            j = self.cone_slot
            tq = cone_slip_sign * p.cone_torque_per_axial_force
            # the faster body of the cone pair is braked: sleeve on ring, or (modified) ring on gear
            fast, slow = (TH_R, TH_G) if p.modified else (TH_S, TH_R)
            w[fast, j] = -tq
            w[slow, j] = tq
            fric_cols.append((j, "cone"))
        mu_b, tb = p.mu_chamfer, math.tan(p.chamfer_angle)
        # (row, pusher x, pusher theta, pushed x or -1, pushed theta, flank): the modified layout's blocker
        # chamfer is the sleeve's on the ring, which also moves axially
        blocker = ("chamfer", X_S, TH_S, X_R, TH_R, 1.0) if p.modified else ("chamfer", X_R, TH_R, -1, TH_G, 1.0)
        for name, pusher_x, pusher_th, pushed_x, pushed_th, e in (
                blocker, ("engaging_chamfer", X_S, TH_S, -1, TH_G, flank)):
            if name in self.names:
                j = self.names.index(name)
                # friction opposes the pusher's sliding along the flank
                w[pusher_x, j] = -slide_sign * mu_b * e * d / p.chamfer_radius
                if pushed_x >= 0:
                    w[pushed_x, j] = slide_sign * mu_b * e * d / p.chamfer_radius
                w[pusher_th, j] = slide_sign * mu_b * tb
                w[pushed_th, j] = -slide_sign * mu_b * tb
                fric_cols.append((j, "chamfer"))
        self.w = w

        a = np.zeros((5 + m, 5 + m))
        a[:5, :5] = np.diag(mass)
        a[:5, 5:] = phi.T - w
        a[5:, :5] = phi
        ainv = np.linalg.inv(a)
        self.m = m
        self.slot_index = np.array(self.slots, dtype=np.int64)
        self._build_output_recipe(p)
        # the recipe as the compiled loop reads it (openloop), built once with the system
        self.orec = kernel.pack_output_recipe(self, math.sin(p.cone_angle))
        # the lock rows' constants a.q, as the nonzero terms (i, a_i) of a (at() recomputes them)
        self._locks = tuple((j, tuple((i, a) for i, a in enumerate(phi[j].tolist()) if a != 0.0))
                            for j, n in enumerate(names) if n in LOCK_ROWS)
        self._lock_c = [float(self.c[j]) for j, _ in self._locks]  # their constants now, for at()
        # the lock rows as [j, a_0 .. a_4] (entry.enter_relocked takes their constants at a state)
        self.lock_rows = np.array([[j, *phi[j]] for j, _ in self._locks], dtype=float).reshape(len(self._locks), 6)

        minv = 1.0 / mass
        self.s_inv = np.linalg.inv((phi * minv) @ phi.T)
        self.G = (minv[:, None] * phi.T) @ self.s_inv  # M^-1 Phi^T (Phi M^-1 Phi^T)^-1

        film = phase in LAYOUT_FILM_PHASES[p.layout] or (phase == "1a" and variant == "held")
        flags = np.array([phase in LAYOUT_VISCOUS_PHASES[p.layout], film, phase == "1e"], dtype=np.int64)
        # c(h) = k_sq / h^3 and c_t(h) = k_vt / h
        self.presync_torque = presync_torque(p) if phase == "1a" else 0.0
        # the detent's force law while it is overridden (1f, variant "override")
        detent = detent_force_coefficients(p) if (phase, variant) == ("1f", "override") else (0.0, 0.0)
        # pack_params' arguments beside p: they depend only on fields outside assembled.RUN_FIELDS
        self.pa_args = (viscous_torque_coefficient(p, 1.0), squeeze_film_coefficient(p, 1.0), self.presync_torque,
                        detent)
        self.pa = kernel.pack_params(p, *self.pa_args)
        self._pa_bytes = self.pa.tobytes()
        fj = np.array([j for j, _ in fric_cols], dtype=np.int64)
        fkind = np.array([0 if kind == "cone" else 1 for _, kind in fric_cols], dtype=np.int64)
        fw = np.array([w[:, j] for j, _ in fric_cols], dtype=float).reshape(len(fric_cols), 5)
        self.fbuf, self.ibuf = kernel.pack_phase(self.pa, flags, ainv[:5, :5], ainv[:5, 5], ainv[5:, :5],
                                                 ainv[5:, 5], fj, fkind, fw, self.G, phi, self.c, self.s_inv)
        # where c sits in fbuf (layout of kernel.pack_phase), for at(); for_run replaces pa at its head
        self._c_offset = kernel.N_PACKED + 25 + 5 + 16 * m + 5 * len(fric_cols)
        if (self.fbuf[:self.pa.shape[0]].tobytes() != self.pa.tobytes()
                or self.fbuf[self._c_offset:self._c_offset + m].tobytes() != self.c.tobytes()):
            raise RuntimeError("kernel.pack_phase no longer puts pa first and c where at() writes it")

    def _constants(self, q) -> np.ndarray:
        """The rows' constants at state ``q``; the cone contact's includes the detent travel taken."""
        c = np.array([row(n, self.p, q, self.flank)[1] for n in self.names], dtype=float)
        if "cone_contact" in self.names and self.detent_travel != 0.0:
            c[self.names.index("cone_contact")] += self.detent_travel
        return c

    def _build_output_recipe(self, p: Params) -> None:
        """Which rows give the cone, chamfer and spline outputs in this phase."""
        j = {n: i for i, n in enumerate(self.names)}.get
        d = p.shift_direction
        k = chamfer_rate(p)
        if self.dry_cone:
            self.cone_recipe = ("dry", j("cone_contact"), self.cone_slip_sign * p.cone_torque_per_axial_force)
        elif "cone_stick" in self.names:
            self.cone_recipe = ("stick", j("cone_contact"), j("cone_stick"))
        else:
            self.cone_recipe = ("film",)
        if "ring_block" in self.names:
            self.chamfer_recipe = (j("ring_block"), 1.0)
        elif "chamfer" in self.names:
            self.chamfer_recipe = (j("chamfer"), d * k)
        elif "engaging_chamfer" in self.names:
            self.chamfer_recipe = (j("engaging_chamfer"), self.flank * d * k)
        else:
            self.chamfer_recipe = None
        self.spline_row = j("index")

class ReferenceEventSpec:
    """The former EventSpec's assembly."""

    def __init__(self, p: Params, phase: str, variant: str, names, chamfer_row=None, slide_sign: float = 1.0,
                 cone: str = "", cone_slip_sign: float | None = None, flank: float = 1.0,
                 detent_travel: float = 0.0):
        d = p.shift_direction
        rows, rows2 = [], []

        def new():
            r = np.zeros(N_COEF)
            rows.append(r)
            rows2.append(None)
            return r

        def gap_plus(r, const):
            # const - gap, gap = d_alpha - (x_s - x_r)
            r[_Q + X_S], r[_Q + X_R], r[_C] = 1.0, -1.0, const - p.cone_clearance

        lam = {n: _L + j for j, n in enumerate(names)}
        if p.modified and phase in _MODIFIED_PRESYNC:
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
            r[lam["ring_block"]], r[lam["index"]] = p.index_torque_per_axial_force, -d
        elif phase == "1f" and variant == "override":
            f0, k = detent_force_coefficients(p)
            r = new()  # u = x_s - x_r - d_alpha reaches the detent travel: the sleeve seats
            r[_Q + X_S], r[_Q + X_R], r[_C] = 1.0, -1.0, -(p.cone_clearance + p.detent_travel)
            r = new()  # the sleeve stops on the flank (u' turns negative): the detent holds it again
            r[_V + X_S], r[_V + X_R], r[_C] = -1.0, 1.0, -SLIDE_EPS
            r = new()  # the slip crosses zero (driveline vibration): the cone sticks with the detent part-way
            sg = d if cone_slip_sign is None else cone_slip_sign
            r[_V + TH_S], r[_V + TH_G], r[_C] = -sg, sg, -STICK_SPEED_EPS
            # blocking check with the cone force of the detent law, F_0 + K (x_s - x_r - d_alpha)
            ctq = p.cone_torque_per_axial_force
            r = new()
            r[lam["ring_block"]] = p.index_torque_per_axial_force
            r[_Q + X_S], r[_Q + X_R], r[_C] = -ctq * k, ctq * k, -ctq * (f0 - k * p.cone_clearance)
            r2 = np.zeros(N_COEF)
            r2[lam["ring_block"]], r2[_C] = 1.0, -BLOCK_LOAD_MIN
            rows2[-1] = r2
        elif phase in ("1f", "2"):
            if phase == "1f":
                # the force the detent passes to the cone carrier (the cone's multiplier) reaches its override
                # force at the travel taken so far
                r = new()
                r[lam["cone_contact"]], r[_C] = 1.0, -detent_force(p, detent_travel)
            r = new()  # the slip crosses zero from the sense it had at entry (by more than round-off)
            sg = d if cone_slip_sign is None else cone_slip_sign
            r[_V + TH_S], r[_V + TH_G], r[_C] = -sg, sg, -STICK_SPEED_EPS
            r = new()
            r[lam["ring_block"]] = p.index_torque_per_axial_force
            r[lam["cone_contact"]] = -p.cone_torque_per_axial_force
            r2 = np.zeros(N_COEF)
            r2[lam["ring_block"]], r2[_C] = 1.0, -BLOCK_LOAD_MIN
            rows2[-1] = r2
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
            cap = p.cone_static_torque_per_axial_force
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
        n = len(rows)
        #: (target, reason) of each row, in order (the table of the sub-phase, variant and cone rows)
        self.table = table(phase, variant, cone, p.layout)
        if len(self.table) != n:  # pragma: no cover - a row added without its target, or the reverse
            raise RuntimeError(f"{phase!r} {variant!r} {cone!r}: {n} event rows but {len(self.table)} targets")
        self.rows = np.array(rows)
        self.rows2 = np.array([r2 if r2 is not None else np.zeros(N_COEF) for r2 in rows2])
        self.use_min = np.array([r2 is not None for r2 in rows2], dtype=np.int64)
        self.needs_lam = bool(np.any(self.rows[:, _L:_C]) or np.any(self.rows2[:, _L:_C]))
        # multipliers depend on the shift force, so such rows must be re-evaluated when it changes
        self.force_dependent = self.needs_lam or bool(np.any(self.rows[:, _F]) or np.any(self.rows2[:, _F]))
        self.n = n

        self.ebuf = kernel.pack_events(self.rows, self.rows2)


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

