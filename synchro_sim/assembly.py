"""What the sub-phase systems and event tables of one parameter set share, computed once.

A run enters about fifteen sub-phase variants, and a study whose every sample
has its own parameters (Sobol, Monte Carlo, Pareto, calibration) assembles all
of them again for each sample: assembly used to take five times as long as the
simulation itself. The systems of one parameter set share most of their parts:
the mass matrix, the constraint rows (each a function of the parameters
alone, but for the lock rows' constants), the projector of each constraint set
(``(Phi M^-1 Phi^T)^-1`` and ``G``: the same for every variant with those rows)
and the derived scalars of the force laws and event rows. :func:`parts` gives
them for a parameter set, each computed on first use; the structure of a
sub-phase variant (its rows, slots, flags, integer buffer: no parameter enters
them) is built once per process (:func:`structure`).

The inverses are numpy's (LAPACK's getrf/getrs through ``np.linalg.inv``), so
their bits are those of the former one-system-at-a-time assembly; each distinct
matrix is inverted once per process and found again by its bytes
(:func:`augmented_inverse`, :func:`projector`), so a sample that changes only
the cone friction reuses every inverse the cone friction does not enter.
tests/test_assembly.py checks every array against that former assembly, bit
for bit, for random parameter sets of the study ranges.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.linalg._umath_linalg import inv as _inv  # np.linalg.inv's gufunc (its wrapper costs 3 us a call)

from . import kernel
from .constraints import CONSTRAINT_INDEX, LOCK_ROWS, TH_G, TH_R, TH_S, X_R, X_S, chamfer_rate, phase_rows, row
from .forces import (detent_force_coefficients, presync_torque, squeeze_film_coefficient,
                     viscous_torque_coefficient)
from .params import Params

_VISCOUS_PHASES = frozenset({"1a", "1b", "1c", "1d", "1e"})
_FILM_PHASES = frozenset({"1c", "1d", "1e"})
_DRY_CONE_PHASES = frozenset({"1f", "2"})
#: By layout: sub-phases with the film's shear torque, with its squeeze force (the modified layout
#: holds the ring at d_vis through 1a and 1f, and the sleeve squeezes the film from 1b on).
LAYOUT_VISCOUS_PHASES = {"generic": _VISCOUS_PHASES, "modified": frozenset({"1c", "1a", "1f", "1b", "1d", "1e"})}
LAYOUT_FILM_PHASES = {"generic": _FILM_PHASES, "modified": frozenset({"1b", "1d", "1e"})}

#: Inverses and projectors kept by the bytes of their matrix (a few hundred bytes each); the
#: whole table is dropped when it is full (a study of many samples would otherwise grow it forever).
MAX_CACHED = 4096
#: Parameter sets whose parts are kept (by identity: the stepper passes one Params to all its systems).
MAX_PARTS = 8

_MASS_SLOTS = ("sleeve_axial_mass", "sleeve_inertia", "ring_mass", "ring_inertia", "gear_inertia")


class Structure:
    """The parameter-free part of a sub-phase variant: its rows and how its buffers are laid out.

    Attributes
    ----------
    names, slots, m : the active rows, their multiplier slots, their number
    slot_index : int64 array of ``slots``
    dry_cone : bool
        The cone slips with dry Coulomb friction (its friction column in W).
    cone_slot : int
        Position of ``cone_contact`` in ``names`` (-1: none).
    frictions : tuple
        The friction columns of W in order: ("cone", j) or ("chamfer", j, pusher x, pusher theta,
        pushed x or -1, pushed theta, engaging), ``engaging``: its flank sense is the system's.
    ibuf : int64 array
        kernel.pack_phase's integer buffer (shared by every system of this structure: nothing writes it).
    c_offset : int
        Where the constants ``c`` sit in kernel.pack_phase's float buffer.
    locks : tuple of int
        Positions of the lock rows (constants taken at a state).
    """

    __slots__ = ("names", "slots", "m", "slot_index", "dry_cone", "cone_slot", "frictions", "ibuf", "c_offset",
                 "locks", "cone_contact", "cone_stick", "chamfer_row", "spline_row", "checked")

    def __init__(self, layout: str, phase: str, variant: str, cone_state: str):
        names = phase_rows(_LAYOUT_PARAMS[layout], phase, variant)
        if cone_state in ("slipping", "open"):
            names = tuple(n for n in names if n != "cone_stick")
        if cone_state == "open":
            names = tuple(n for n in names if n != "cone_contact")
        self.names = names
        self.slots = tuple(CONSTRAINT_INDEX[n] for n in names)
        self.m = m = len(names)
        self.slot_index = np.array(self.slots, dtype=np.int64)
        self.dry_cone = "cone_contact" in names and ((phase in _DRY_CONE_PHASES and "cone_stick" not in names)
                                                     or cone_state == "slipping")
        self.cone_slot = names.index("cone_contact") if "cone_contact" in names else -1
        frictions = []
        if self.dry_cone:
            frictions.append(("cone", self.cone_slot))
        # the modified layout's blocker chamfer is the sleeve's on the ring, which also moves axially
        blocker = ("chamfer", X_S, TH_S, X_R, TH_R, False) if layout == "modified" else \
            ("chamfer", X_R, TH_R, -1, TH_G, False)
        for name, *rest in (blocker, ("engaging_chamfer", X_S, TH_S, -1, TH_G, True)):
            if name in names:
                frictions.append(("chamfer", names.index(name), *rest))
        self.frictions = tuple(frictions)
        film = phase in LAYOUT_FILM_PHASES[layout] or (phase == "1a" and variant == "held")
        flags = np.array([phase in LAYOUT_VISCOUS_PHASES[layout], film, phase == "1e"], dtype=np.int64)
        fj = np.array([f[1] for f in frictions], dtype=np.int64)
        fkind = np.array([0 if f[0] == "cone" else 1 for f in frictions], dtype=np.int64)
        nf = len(frictions)
        self.ibuf = np.concatenate([np.array([m, nf], dtype=np.int64), flags, fj, fkind])
        self.c_offset = kernel.N_PACKED + 25 + 5 + 16 * m + 5 * nf
        self.locks = tuple(j for j, n in enumerate(names) if n in LOCK_ROWS)
        j = {n: i for i, n in enumerate(names)}.get
        self.cone_contact, self.cone_stick, self.spline_row = j("cone_contact"), j("cone_stick"), j("index")
        # the row of the chamfer output: (j, kind) with kind "block" (1), "chamfer" (d k), "engaging" (flank d k)
        if "ring_block" in names:
            self.chamfer_row = (j("ring_block"), "block")
        elif "chamfer" in names:
            self.chamfer_row = (j("chamfer"), "chamfer")
        elif "engaging_chamfer" in names:
            self.chamfer_row = (j("engaging_chamfer"), "engaging")
        else:
            self.chamfer_row = None
        self.checked = False

    def check(self, pa: np.ndarray, packed: tuple, fbuf: np.ndarray, c: np.ndarray) -> None:
        """Raise unless a system's buffers built from the shared parts are ``packed``, kernel.pack_phase's."""
        if (packed[0].tobytes() != fbuf.tobytes() or packed[1].tobytes() != self.ibuf.tobytes()
                or fbuf[:pa.shape[0]].tobytes() != pa.tobytes()
                or fbuf[self.c_offset:self.c_offset + self.m].tobytes() != c.tobytes()):
            raise RuntimeError("kernel.pack_phase's layout is no longer the one PhaseSystem fills "
                               "(pa first, c where at() writes it)")
        self.checked = True


#: A parameter set of each layout, for phase_rows (which reads only the layout).
_LAYOUT_PARAMS = {"generic": Params(), "modified": Params(layout="modified")}
_STRUCTURES: dict[tuple, Structure] = {}


def structure(layout: str, phase: str, variant: str, cone_state: str) -> Structure:
    """The :class:`Structure` of a sub-phase variant (built once per process)."""
    key = (layout, phase, variant, cone_state)
    found = _STRUCTURES.get(key)
    if found is None:
        found = _STRUCTURES[key] = Structure(layout, phase, variant, cone_state)
    return found


class Projector:
    """What one constraint set's rows give at one mass matrix: the rows ``phi``, ``s_inv``
    = (Phi M^-1 Phi^T)^-1, ``G`` = M^-1 Phi^T s_inv, the lock rows' nonzero terms and their array,
    and the parts of kernel.pack_phase's float buffer they fill (``g_phi``: G then phi; ``s_flat``)."""

    __slots__ = ("phi", "s_inv", "G", "g_phi", "s_flat", "locks", "lock_rows")

    def __init__(self, phi: np.ndarray, a_rows: list, minv: np.ndarray, locks: tuple):
        self.phi = phi
        self.s_inv = inverse((phi * minv) @ phi.T)
        self.G = (minv[:, None] * phi.T) @ self.s_inv  # M^-1 Phi^T (Phi M^-1 Phi^T)^-1
        self.g_phi = np.concatenate([self.G.ravel(), phi.ravel()])
        self.s_flat = self.s_inv.ravel()
        # the lock rows' constants a.q, as the nonzero terms (i, a_i) of a (PhaseSystem.at recomputes them)
        self.locks = tuple((j, tuple((i, a) for i, a in enumerate(a_rows[j]) if a != 0.0)) for j in locks)
        # the lock rows as [j, a_0 .. a_4] (entry.enter_relocked takes their constants at a state)
        lock_rows = self.lock_rows = np.empty((len(locks), 6))
        if locks:
            lock_rows[:, 0] = locks
            lock_rows[:, 1:] = phi[list(locks)]


_PROJECTORS: dict[bytes, Projector] = {}
_INVERSES: dict[bytes, np.ndarray] = {}
_RECIPES: dict[bytes, np.ndarray] = {}
_TAKE: dict[int, np.ndarray] = {}


def inverse(a: np.ndarray) -> np.ndarray:
    """``np.linalg.inv(a)`` of a float64 matrix, without its per-call set-up (the same LAPACK call and bits)."""
    ainv = _inv(a, signature="d->d")
    if not math.isfinite(ainv.sum()):  # singular (np.linalg.inv raises LinAlgError there): say so as it does
        return np.linalg.inv(a)
    return ainv


def projector(phi: np.ndarray, a_rows: list, minv: np.ndarray, minv_bytes: bytes, locks: tuple) -> Projector:
    """The :class:`Projector` of rows ``phi`` (``a_rows``: the same as lists) at inverse masses ``minv``
    (computed once per distinct pair)."""
    key = phi.tobytes() + minv_bytes
    found = _PROJECTORS.get(key)
    if found is None:
        if len(_PROJECTORS) >= MAX_CACHED:
            _PROJECTORS.clear()
        found = _PROJECTORS[key] = Projector(phi, a_rows, minv, locks)
    return found


def augmented_inverse(a: np.ndarray) -> np.ndarray:
    """The parts of the inverse of the augmented matrix ``a`` that kernel.pack_phase packs, in its order:
    the 5 x 5 block, the drive row's column of the upper block, the lower 5 columns, the drive row's column
    of the lower block (computed once per distinct matrix)."""
    key = a.tobytes()
    found = _INVERSES.get(key)
    if found is None:
        n = a.shape[0]
        take = _TAKE.get(n)
        if take is None:  # the positions of those parts in the flat inverse
            i = np.arange(n * n).reshape(n, n)
            take = _TAKE[n] = np.concatenate([i[:5, :5].ravel(), i[:5, 5], i[5:, :5].ravel(), i[5:, 5]])
        if len(_INVERSES) >= MAX_CACHED:
            _INVERSES.clear()
        found = _INVERSES[key] = inverse(a).ravel()[take]
    return found


def shared_recipe(orec: np.ndarray) -> np.ndarray:
    """One array for each distinct output recipe (kernel.pack_output_recipe), so that what is checked once
    per recipe (openloop's compiled sample) is checked once per distinct one."""
    key = orec.tobytes()
    found = _RECIPES.get(key)
    if found is None:
        if len(_RECIPES) >= MAX_CACHED:
            _RECIPES.clear()
        found = _RECIPES[key] = orec
    return found


class Parts:
    """The parts of one parameter set's systems and event rows, each computed on first use.

    The derived scalars are computed by the expressions the systems and event rows used before
    (the Params properties, forces and constraints functions), so their bits are the same.
    """

    def __init__(self, p: Params):
        self.p = p
        self.mass = np.array([getattr(p, name) for name in _MASS_SLOTS])
        self.minv = 1.0 / self.mass
        self.minv_bytes = self.minv.tobytes()
        self.mass_block = np.diag(self.mass)
        self.d = p.shift_direction
        self.modified = p.modified
        self.cone_torque = p.cone_torque_per_axial_force
        self.index_torque = p.index_torque_per_axial_force
        self.sin_cone = math.sin(p.cone_angle)
        self.mu_b, self.tan_b = p.mu_chamfer, math.tan(p.chamfer_angle)
        self.k = chamfer_rate(p)
        self._film = None
        self._presync = None
        self._static = None
        self._detent = None
        self._rows: dict = {}
        self._phis: dict = {}
        self._packed: dict = {}

    # ------------------------------------------------------------------ systems
    def row(self, name: str, flank: float) -> tuple:
        """constraints.row's (a, c) of a row that is not a lock row (their constants read a state)."""
        key = (name, flank)
        found = self._rows.get(key)
        if found is None:
            found = self._rows[key] = row(name, self.p, _ZERO_STATE, flank)
        return found

    def projector(self, st: Structure, flank: float) -> tuple:
        """(the :class:`Projector` of structure ``st``'s rows, their constants as a list (None at the lock
        rows), the lock rows' coefficients as lists); ``flank``: the engaging chamfer's."""
        key = (st.names, flank)
        found = self._phis.get(key)
        if found is None:
            rows = [self.row(n, flank) for n in st.names]
            a_rows = [a for a, _ in rows]
            phi = np.array(a_rows, dtype=float)
            consts = [None if n in LOCK_ROWS else c for n, (_, c) in zip(st.names, rows)]
            found = self._phis[key] = (projector(phi, a_rows, self.minv, self.minv_bytes, st.locks), consts,
                                       [(j, a_rows[j]) for j in st.locks])
        return found

    @staticmethod
    def constants(st: Structure, found: tuple, q, detent_travel: float) -> np.ndarray:
        """The rows' constants at state ``q`` (``found``: :meth:`projector`'s); the lock rows' are a.q as
        constraints.row sums it, the cone contact's includes the detent travel taken."""
        consts = found[1]
        if st.locks:
            consts = consts.copy()
            for j, a in found[2]:
                consts[j] = sum(ai * qi for ai, qi in zip(a, q))
        c = np.array(consts, dtype=float)
        if st.cone_slot >= 0 and detent_travel != 0.0:
            c[st.cone_slot] += detent_travel
        return c

    def film(self) -> tuple[float, float]:
        """(viscous torque, squeeze film) coefficients at unit gap."""
        if self._film is None:
            self._film = (viscous_torque_coefficient(self.p, 1.0), squeeze_film_coefficient(self.p, 1.0))
        return self._film

    def presync_torque(self) -> float:
        """forces.presync_torque."""
        if self._presync is None:
            self._presync = presync_torque(self.p)
        return self._presync

    def detent(self) -> tuple[float, float]:
        """forces.detent_force_coefficients (climbing the flank)."""
        if self._detent is None:
            self._detent = detent_force_coefficients(self.p)
        return self._detent

    def packed(self, args: tuple) -> tuple[np.ndarray, bytes]:
        """kernel.pack_params(p, *args) and its bytes."""
        found = self._packed.get(args)
        if found is None:
            pa = kernel.pack_params(self.p, *args)
            found = self._packed[args] = (pa, pa.tobytes())
        return found

    # ------------------------------------------------------------------ event rows
    def static_torque(self) -> float:
        """Params.cone_static_torque_per_axial_force."""
        if self._static is None:
            self._static = self.p.cone_static_torque_per_axial_force
        return self._static

    def detent_force(self, travel: float) -> float:
        """forces.detent_force after ``travel``, climbing."""
        f0, k = self.detent()
        return f0 + k * travel


_ZERO_STATE = (0.0, 0.0, 0.0, 0.0, 0.0)
_PARTS: dict[int, Parts] = {}


def parts(p: Params) -> Parts:
    """The :class:`Parts` of ``p`` (kept for the last few parameter sets, by identity: Params is frozen)."""
    found = _PARTS.get(id(p))
    if found is None or found.p is not p:
        if len(_PARTS) >= MAX_PARTS:
            _PARTS.clear()
        found = _PARTS[id(p)] = Parts(p)
    return found


def clear() -> None:
    """Forget every cached part, inverse, projector and recipe (the next system computes its own again)."""
    _PARTS.clear()
    _PROJECTORS.clear()
    _INVERSES.clear()
    _RECIPES.clear()
