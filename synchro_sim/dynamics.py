"""The CLF equations of one sub-phase: assembly and solution.

For the active constraint set the augmented system of the paper,

    [ M   Phi_q^T - W ] [ qdd    ]   [ Q0(q, qd, t, F_s) ]
    [ Phi_q     0     ] [ lambda ] = [ gamma(t)          ]

is assembled once per sub-phase and inverted once (it is constant: every
constraint is linear in q, M is constant, and the Coulomb friction that is
proportional to a contact force enters as the constant matrix W, see
docs/model.md). Each evaluation is then two small matrix-vector products.
``Q0`` holds the applied forces and every loss that does not depend on a
multiplier; ``gamma`` is the prescribed sleeve acceleration on the drive row.
"""
from __future__ import annotations

import numpy as np

from . import assembly, entry, kernel
from .constraints import TH_G, TH_R, TH_S
from .forces import prescribed_sleeve
from .params import Params

#: Energy ledger terms integrated with the state, J (powers in W).
ENERGY_TERMS: tuple[str, ...] = (
    "shift_work",           # work of the shift force on the sleeve
    "drive_work",           # work of the shaft that prescribes the sleeve's rotation
    "splash_loss",          # oil splash/drag of sleeve, ring and gear
    "sliding_loss",         # axial sliding friction of sleeve and ring
    "squeeze_film_loss",    # viscous squeeze film between the cones
    "viscous_torque_loss",  # viscous shear torque in the cone film
    "mixed_friction_loss",  # asperity friction in the mixed regime
    "cone_friction_loss",   # dry Coulomb cone friction
    "chamfer_friction_loss",  # friction on the blocker and engaging chamfers
)
N_ENERGY = len(ENERGY_TERMS)
if ENERGY_TERMS[entry.DRIVE_WORK] != "drive_work":  # pragma: no cover - the compiled entry books it there
    raise RuntimeError("entry.DRIVE_WORK must be the index of drive_work in ENERGY_TERMS")

def _inverse_blocks(a: np.ndarray) -> tuple:
    """The blocks of the augmented matrix's inverse that kernel.pack_phase takes."""
    ainv = np.linalg.inv(a)
    return ainv[:5, :5], ainv[:5, 5], ainv[5:, :5], ainv[5:, 5]


class PhaseSystem:
    """Assembled and inverted CLF system of one sub-phase.

    Parameters
    ----------
    p : Params
    phase : str
        Sub-phase label.
    q : sequence of float
        State at entry (fixes the constants of the lock rows).
    variant : str
        "" or a key of :data:`~synchro_sim.constraints.VARIANTS` ("held", "open").
    cone_slip_sign : float
        Sign of omega_s - omega_r for the dry cone friction (1f, 2).
    slide_sign : float
        Direction of the pusher's axial sliding on a chamfer (3a, 3c): +1 forward.
    cone_state : str
        In a sub-phase whose cone is normally stuck (``cone_stick`` row):
        "stuck"; "slipping" (the cone has broken loose and slips with kinetic
        friction in the sense ``cone_slip_sign``: the row is dropped); or
        "open" (the ring has separated from the sleeve's cone: ``cone_contact``
        is dropped too).
    flank : float
        Engaging-teeth flank met in 3c: +1 turns the gear in the shift sense, -1 against it.
    detent_travel : float
        Axial travel the detent has taken so far, m: the dry cone contact then holds
        x_s - x_r = d_alpha + detent_travel (docs/model.md, I-21).
    """

    def __init__(self, p: Params, phase: str, q, *, variant: str = "", cone_slip_sign: float = 1.0,
                 slide_sign: float = 1.0, cone_state: str = "stuck", flank: float = 1.0,
                 detent_travel: float = 0.0):
        # the parts this system shares with the parameter set's other systems (synchro_sim.assembly)
        parts = assembly.parts(p)
        st = assembly.structure(p.layout, phase, variant, cone_state)
        self.p = p
        self.phase = phase
        self.variant = variant
        self.cone_slip_sign = cone_slip_sign
        self.names: tuple[str, ...] = st.names
        self.slots = st.slots
        self.m = m = st.m
        self.slot_index = st.slot_index
        self.flank = flank
        self.detent_travel = detent_travel
        found = parts.projector(st, flank)
        proj = found[0]
        self.phi_q = phi = proj.phi
        self.c = c = parts.constants(st, found, q, detent_travel)
        self.mass = parts.mass
        self.dry_cone = st.dry_cone
        self.cone_slot = st.cone_slot

        w = np.zeros((5, m))
        fw = np.empty((len(st.frictions), 5))
        d = parts.d
        for f, fric in enumerate(st.frictions):
            j = fric[1]
            if fric[0] == "cone":
                tq = cone_slip_sign * parts.cone_torque
                # the faster body of the cone pair is braked: sleeve on ring, or (modified) ring on gear
                fast, slow = (TH_R, TH_G) if parts.modified else (TH_S, TH_R)
                w[fast, j] = -tq
                w[slow, j] = tq
            else:
                _, _, pusher_x, pusher_th, pushed_x, pushed_th, engaging = fric
                e = flank if engaging else 1.0
                mu_b, tb = parts.mu_b, parts.tan_b
                # friction opposes the pusher's sliding along the flank
                w[pusher_x, j] = -slide_sign * mu_b * e * d / p.chamfer_radius
                if pushed_x >= 0:
                    w[pushed_x, j] = slide_sign * mu_b * e * d / p.chamfer_radius
                w[pusher_th, j] = slide_sign * mu_b * tb
                w[pushed_th, j] = -slide_sign * mu_b * tb
            fw[f] = w[:, j]
        self.w = w

        a = np.zeros((5 + m, 5 + m))
        a[:5, :5] = parts.mass_block
        a[:5, 5:] = phi.T - w
        a[5:, :5] = phi
        inverse = assembly.augmented_inverse(a)
        self._build_output_recipe(st, parts)
        # the recipe as the compiled loop reads it (openloop), built once with the system
        self.orec = assembly.shared_recipe(kernel.pack_output_recipe(self, parts.sin_cone))
        self._locks = proj.locks
        self._lock_c = [float(c[j]) for j, _ in proj.locks]  # their constants now, for at()
        self.lock_rows = proj.lock_rows
        self.s_inv = proj.s_inv
        self.G = proj.G

        # c(h) = k_sq / h^3 and c_t(h) = k_vt / h
        self.presync_torque = parts.presync_torque() if phase == "1a" else 0.0
        # the detent's force law while it is overridden (1f, variant "override")
        detent = parts.detent() if (phase, variant) == ("1f", "override") else (0.0, 0.0)
        # pack_params' arguments beside p: they depend only on fields outside assembled.RUN_FIELDS
        self.pa_args = (*parts.film(), self.presync_torque, detent)
        self.pa, self._pa_bytes = parts.packed(self.pa_args)
        # kernel.pack_phase's buffers: pa, the inverse's parts, the friction columns, G, phi, c, s_inv
        self.fbuf = np.concatenate([self.pa, inverse, fw.ravel(), proj.g_phi, c, proj.s_flat])
        self.ibuf = st.ibuf
        self._c_offset = st.c_offset
        if not st.checked:  # once per structure and process: the buffers are kernel.pack_phase's
            st.check(self.pa, kernel.pack_phase(self.pa, st.ibuf[2:5], *_inverse_blocks(a), st.ibuf[5:5 + len(fw)],
                                                st.ibuf[5 + len(fw):], fw, self.G, phi, c, self.s_inv),
                     self.fbuf, c)

    def for_run(self, p: Params, pa: np.ndarray, pa_bytes: bytes | None = None) -> "PhaseSystem":
        """This system for parameters ``p`` that differ from its own only in assembled.RUN_FIELDS.

        ``pa`` is ``kernel.pack_params(p, *self.pa_args)`` (``pa_bytes``: its bytes, if known); it
        replaces the head of ``fbuf`` (kernel.pack_phase puts it first), the rest is shared.
        """
        new = self._clone()
        new.p = p
        if (pa.tobytes() if pa_bytes is None else pa_bytes) != self._pa_bytes:
            new.pa = pa
            new._pa_bytes = pa.tobytes() if pa_bytes is None else pa_bytes
            new.fbuf = fbuf = self.fbuf.copy()
            fbuf[:pa.shape[0]] = pa
        return new

    def at(self, q) -> "PhaseSystem":
        """The same system with the lock-row constants taken at state ``q``.

        Only the constants of the lock rows (cone_stick, engaging_chamfer,
        gear_lock) depend on the entry state; the assembled and inverted
        matrices do not, so a sub-phase entered again reuses them.
        """
        locks = self._locks
        if not locks:
            return self
        qs = q.tolist() if isinstance(q, np.ndarray) else [float(x) for x in q]
        # the sums constraints.row forms, without their zero terms (adding +-0.0 to them changes no bit)
        values = [sum([a * qs[i] for i, a in terms]) for _, terms in locks]
        if values == self._lock_constants():  # elementwise ==, as the constants compare
            return self
        new = self._clone()
        new.fbuf = fbuf = self.fbuf.copy()
        o = self._c_offset
        for (j, _), cj in zip(locks, values):
            fbuf[o + j] = cj
        new.c = fbuf[o:o + self.m]  # where the compiled code reads them (fbuf is not written after this)
        new._lock_c = values
        return new

    def at_for_run(self, q, p: Params, pa: np.ndarray, pa_bytes: bytes) -> "PhaseSystem":
        """``self.for_run(p, pa, pa_bytes).at(q)`` (the same attributes and bits), with one copy instead of two."""
        locks = self._locks
        own_pa = pa_bytes != self._pa_bytes
        qs = q.tolist() if isinstance(q, np.ndarray) else [float(x) for x in q]
        values = [sum([a * qs[i] for i, a in terms]) for _, terms in locks]
        if values == self._lock_constants():
            return self.for_run(p, pa, pa_bytes)
        new = self._clone()
        new.p = p
        new.fbuf = fbuf = self.fbuf.copy()
        if own_pa:
            new.pa = pa
            new._pa_bytes = pa_bytes
            fbuf[:pa.shape[0]] = pa
        o = self._c_offset
        for (j, _), cj in zip(locks, values):
            fbuf[o + j] = cj
        new.c = fbuf[o:o + self.m]
        new._lock_c = values
        return new

    def _lock_constants(self) -> list:
        """The lock rows' constants as floats (kept from the last at(), or read from c)."""
        if self._lock_c is None:
            self._lock_c = [float(self.c[j]) for j, _ in self._locks]
        return self._lock_c

    def _clone(self) -> "PhaseSystem":
        """A shallow copy (copy.copy's, without its protocol)."""
        new = object.__new__(PhaseSystem)
        new.__dict__ = self.__dict__.copy()
        return new

    def _build_output_recipe(self, st, parts) -> None:
        """Which rows give the cone, chamfer and spline outputs in this phase."""
        if self.dry_cone:
            self.cone_recipe = ("dry", st.cone_contact, self.cone_slip_sign * parts.cone_torque)
        elif st.cone_stick is not None:
            self.cone_recipe = ("stick", st.cone_contact, st.cone_stick)
        else:
            self.cone_recipe = ("film",)
        chamfer = st.chamfer_row
        if chamfer is None:
            self.chamfer_recipe = None
        elif chamfer[1] == "block":
            self.chamfer_recipe = (chamfer[0], 1.0)
        elif chamfer[1] == "chamfer":
            self.chamfer_recipe = (chamfer[0], parts.d * parts.k)
        else:
            self.chamfer_recipe = (chamfer[0], self.flank * parts.d * parts.k)
        self.spline_row = st.spline_row

    def derived(self, lam, aux):
        """(cone axial force N, cone torque N m, chamfer axial force N, spline torque N m, drive torque N m).

        ``lam``, ``aux``: arrays of an evaluation. Python floats (the same arithmetic as on numpy's).
        """
        lam = lam.tolist()
        r = self.cone_recipe
        if r[0] == "dry":
            cone_axial = lam[r[1]]
            cone_torque = r[2] * cone_axial
        elif r[0] == "stick":
            cone_axial = lam[r[1]]
            cone_torque = -lam[r[2]]  # torque the sleeve passes to the ring
        else:
            film, visc, mix = aux.tolist()
            cone_axial = film
            cone_torque = visc + mix
        c = self.chamfer_recipe
        chamfer = c[1] * lam[c[0]] if c is not None else 0.0
        spline = lam[self.spline_row] if self.spline_row is not None else 0.0
        return cone_axial, cone_torque, chamfer, spline, -lam[0]

    # ------------------------------------------------------------ evaluation
    def new_evaluation(self) -> tuple[np.ndarray, ...]:
        """A buffer for one evaluation and its views (acc, lam, powers, aux)."""
        m = self.m
        out = np.empty(17 + m)
        return out, (out[0:5], out[5:5 + m], out[5 + m:14 + m], out[14 + m:17 + m])

    def evaluate(self, t: float, q, v, force: float):
        """Accelerations, multipliers (active rows), powers and film-law values.

        Returns ``(acc, lam, powers, aux)`` as numpy arrays; ``aux`` is
        (squeeze-film force N, viscous torque N m, mixed-friction torque N m).
        """
        out, views = self.new_evaluation()
        kernel.evaluate_packed(float(t), np.asarray(q, float), np.asarray(v, float), float(force),
                               self.fbuf, self.ibuf, out)
        return views

    def rk4(self, t: float, q, v, e, h: float, force: float):
        """One projected RK4 substep.

        Returns (q, v, e) at t + h and the evaluation there, (acc, lam, powers, aux).
        """
        qn, vn, en = np.empty(5), np.empty(5), np.empty(N_ENERGY)
        out, views = self.new_evaluation()
        kernel.rk4_packed(t, np.asarray(q, float), np.asarray(v, float), np.asarray(e, float), h, force,
                          self.fbuf, self.ibuf, qn, vn, en, out)
        return qn, vn, en, views

    def project(self, t: float, q, v):
        """Projection onto the constraint manifold (the impact law at entry).

        Returns new (q, v) and the constraint impulses per row.
        """
        q = q.copy() if isinstance(q, np.ndarray) and q.dtype == np.float64 else np.array(q, dtype=float)
        v = v.copy() if isinstance(v, np.ndarray) and v.dtype == np.float64 else np.array(v, dtype=float)
        imp = np.empty(self.m)
        kernel.project_packed(float(t), q, v, self.fbuf, self.ibuf, imp)
        return q, v, imp

    def residual(self, t: float, q) -> np.ndarray:
        """Phi(q, t) of the active rows."""
        r = self.phi_q @ np.asarray(q, float) - self.c
        r[0] -= prescribed_sleeve(self.p, t)[0]
        return r

    def kinetic_energy(self, v) -> float:
        """0.5 sum(mass v^2), J (summed as entry.kinetic_energy sums it, the compiled entry's definition)."""
        return float(entry.kinetic_energy(self.mass, np.ascontiguousarray(v, dtype=np.float64)))


class LockView:
    """A system with lock rows as one run sees it, not yet copied: :meth:`at` makes the run's copy with the
    lock-row constants at the state in one step (:meth:`PhaseSystem.at_for_run`)."""

    __slots__ = ("base", "p", "pa", "pa_bytes", "names", "m")

    def __init__(self, base: PhaseSystem, p: Params, pa: np.ndarray, pa_bytes: bytes):
        self.base, self.p, self.pa, self.pa_bytes = base, p, pa, pa_bytes
        self.names, self.m = base.names, base.m

    def at(self, q) -> PhaseSystem:
        return self.base.at_for_run(q, self.p, self.pa, self.pa_bytes)

    def new_evaluation(self) -> tuple[np.ndarray, ...]:
        return self.base.new_evaluation()

    def settle(self, fbuf: np.ndarray, same: bool) -> PhaseSystem:
        """The run's copy on ``fbuf``, a copy of the shared system's into which entry.enter_relocked wrote this
        run's pa and the lock rows' constants (``same``: they were the shared system's): what at() returns."""
        base = self.base
        new = base._clone()
        new.p = self.p
        new.fbuf = fbuf
        if self.pa_bytes != base._pa_bytes:
            new.pa = self.pa
            new._pa_bytes = self.pa_bytes
        if not same:
            o = base._c_offset
            new.c = fbuf[o:o + base.m]
            new._lock_c = None
        return new
