"""Shift-force profiles: what the shift actuator does, as a function of what it sees.

A profile is any callable ``profile(obs) -> force_N`` where ``obs`` is an
:class:`Observation` of the synchronizer at control tick ``k``. Open-loop
profiles read only ``obs.t`` (and the phase, for the paper's schedule);
closed-loop ones may read the state. The same objects drive offline
simulation (:func:`synchro_sim.simulate`) and the controller node.

On the command line a profile is a spec string, see :func:`parse_profile`.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .yamlio import read_text, short_repr


@dataclass(frozen=True)
class Observation:
    """State of the synchronizer as a controller sees it at tick ``k``.

    ``q`` and ``qd`` are in the order [x_s, theta_s, x_r, theta_r, theta_g];
    SI units throughout.
    """

    k: int
    t: float
    phase: str
    phase_start: float
    q: tuple
    qd: tuple
    cone_torque: float = 0.0
    chamfer_force: float = 0.0

    @property
    def x_s(self) -> float:
        return self.q[0]

    @property
    def x_r(self) -> float:
        return self.q[2]

    @property
    def v_s(self) -> float:
        return self.qd[0]

    @property
    def omega_s(self) -> float:
        return self.qd[1]

    @property
    def omega_r(self) -> float:
        return self.qd[3]

    @property
    def omega_g(self) -> float:
        return self.qd[4]

    @property
    def slip(self) -> float:
        """omega_s - omega_g, rad/s."""
        return self.qd[1] - self.qd[4]


Profile = Callable[[Observation], float]

#: A profile class with ``open_loop = True`` reads only ``k``, ``t``, ``phase``
#: and ``phase_start`` of the observation; offline simulation then skips
#: building the state part (``q``, ``qd`` and the contact forces are empty).

#: Largest shift force an offline profile may ask for, N: the node's default
#: ``shift_force_max``, which clamps live commands. Profiles built from a spec
#: string or a table are refused past it (see :func:`_force_limit`).
SHIFT_FORCE_MAX = 5000.0

_RELEASE_PHASES = ("3a",)
_LATE_PHASES = ("3b", "3c", "4", "engaged")


@dataclass
class PaperProfile:
    """The piecewise shift-force schedule of the paper's section 3.2.

    F = min(rate t, max) until blocker release; from the start of 3a
    F = release + release_rate (t - t_3a); from the end of 3a (the double
    bump) F = bump + release_rate (t - t_3b); never below ``floor`` and never
    above ``max`` (F_s,max is the largest acceptable shift force).

    The paper gives the 300 N release level only; the other values are ours
    (docs/model.md, "Interpretations").

    t_3b is the start of the first late phase the profile sees (it remembers
    it, so one object serves one run at a time). An observation carries only
    the current phase's start, so when 3b is shorter than a control tick the
    bump segment starts at the start of 3c instead, for the offline run and
    the live controller alike.
    """

    open_loop = True

    rate: float = 2000.0          # N/s
    max: float = 400.0            # N, F_s,max
    release: float = 300.0        # N, level at the start of blocker release
    release_rate: float = -1000.0  # N/s, the decreasing rate F_s,3
    bump: float = 300.0           # N, F_bump
    floor: float = 50.0           # N

    def __post_init__(self):
        _positive("paper", "rate", self.rate)
        _positive("paper", "max", self.max)
        for name in ("release", "bump", "floor"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"profile paper: {name} must be >= 0 N, got {getattr(self, name)!r}")
        if not math.isfinite(self.release_rate):
            raise ValueError(f"profile paper: release_rate must be finite, got {self.release_rate!r}")
        for name in ("max", "release", "bump", "floor"):
            _force_limit("paper", name, getattr(self, name))

    def __call__(self, obs: Observation) -> float:
        if obs.phase in _RELEASE_PHASES:
            f = self.release + self.release_rate * (obs.t - obs.phase_start)
        elif obs.phase in _LATE_PHASES:
            t_bump = self._bump_start if self._bump_start is not None else obs.phase_start
            if self._bump_start is None:
                self._bump_start = t_bump
            f = self.bump + self.release_rate * (obs.t - t_bump)
        else:
            self._bump_start = None
            return min(self.rate * obs.t, self.max)
        return min(max(f, self.floor), self.max)

    _bump_start: float | None = None


@dataclass(frozen=True)
class RampProfile:
    """F = min(rate t, max): ramp at ``rate`` (N/s), then hold ``max`` (N)."""

    open_loop = True

    rate: float
    max: float

    def __post_init__(self):
        _positive("ramp", "rate", self.rate)
        _positive("ramp", "max", self.max)
        _force_limit("ramp", "max", self.max)

    def __call__(self, obs: Observation) -> float:
        return min(self.rate * obs.t, self.max)


@dataclass(frozen=True)
class StepProfile:
    """F = ``force`` (N) from t = 0."""

    open_loop = True

    force: float

    def __post_init__(self):
        _positive("step", "force", self.force)
        _force_limit("step", "force", self.force)

    def __call__(self, obs: Observation) -> float:
        return self.force


class TableProfile:
    """Linear interpolation in a table of (t, F) points; held beyond its ends."""

    open_loop = True

    def __init__(self, t: Sequence[float], force: Sequence[float], *, source: str = "table"):
        t = np.asarray(t, dtype=float)
        f = np.asarray(force, dtype=float)
        if t.ndim != 1 or t.shape != f.shape or t.size < 1:
            raise ValueError(f"{source}: need equally long columns t and F with at least one row")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(f))):
            raise ValueError(f"{source}: every t and F must be a finite number")
        if np.any(np.diff(t) <= 0):
            raise ValueError(f"{source}: t must increase strictly from row to row")
        if np.any(f < 0):
            raise ValueError(f"{source}: forces must be >= 0 N")
        if np.any(f > SHIFT_FORCE_MAX):
            raise ValueError(f"{source}: force {f.max():g} N is above the shift-force limit "
                             f"{SHIFT_FORCE_MAX:g} N (the node's default shift_force_max)")
        self.t, self.force, self.source = t, f, source

    @classmethod
    def from_csv(cls, path: str | Path) -> "TableProfile":
        """Read ``t,F`` rows (s, N); a header line is allowed."""
        p = Path(path)
        try:
            rows = list(csv.reader(read_text(p, "profile table").splitlines()))
        except csv.Error as exc:
            raise ValueError(f"{p}: profile table is not CSV: {exc}") from None
        ts, fs = [], []
        for n, r in enumerate(rows, 1):
            if not r or not "".join(r).strip() or r[0].lstrip().startswith("#"):
                continue
            try:
                ts.append(float(r[0]))
                fs.append(float(r[1]))
            except (ValueError, IndexError):
                if n == 1 and not ts:
                    continue  # header
                raise ValueError(f"{p}: line {n}: expected two numbers 't,F', got {short_repr(','.join(r))}") from None
        return cls(ts, fs, source=str(p))

    def __call__(self, obs: Observation) -> float:
        return float(np.interp(obs.t, self.t, self.force))


class SequenceProfile:
    """Force ``forces[k]`` at tick ``k`` (a recorded lockstep command stream); the last one holds."""

    open_loop = True

    def __init__(self, forces: Sequence[float]):
        self.forces = [float(f) for f in forces]
        if not self.forces:
            raise ValueError("sequence profile: no forces")

    def __call__(self, obs: Observation) -> float:
        k = obs.k if obs.k < len(self.forces) else len(self.forces) - 1
        return self.forces[k]


def hold_ticks(tick_rate_hz: float, control_rate_hz: float) -> int:
    """Ticks per command when a controller at ``control_rate_hz`` drives ticks at ``tick_rate_hz``.

    ``ValueError`` unless ``control_rate_hz`` is positive, at most ``tick_rate_hz`` and
    divides it (the ratio a whole number to within 1e-9).
    """
    if not (isinstance(control_rate_hz, (int, float)) and math.isfinite(control_rate_hz)
            and 0.0 < control_rate_hz <= tick_rate_hz):
        raise ValueError(f"control rate {control_rate_hz!r} Hz must lie in (0, {tick_rate_hz:g}] Hz "
                         f"(the tick rate)")
    ratio = tick_rate_hz / control_rate_hz
    n = int(round(ratio))
    if abs(ratio - n) > 1e-9 * ratio:
        raise ValueError(f"control rate {control_rate_hz:g} Hz does not divide the tick rate "
                         f"{tick_rate_hz:g} Hz (ratio {ratio:g}, must be a whole number)")
    return n


class ZeroOrderHold:
    """A controller at a slower rate: ``profile`` is asked every ``every`` ticks, its force held.

    ``simulate(params, ZeroOrderHold(profile, every), control_rate_hz=tick_rate)`` is the
    lockstep node with ``control_rate = tick_rate / every``: states every tick, one command
    every ``every`` ticks. The wrapped profile sees ``k`` counted in commands
    (``tick // every``), so a recorded command stream replays with a SequenceProfile.
    """

    def __init__(self, profile: "Profile", every: int):
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"zero-order hold: every must be an integer >= 1, got {every!r}")
        self.profile = profile
        self.every = every
        self.open_loop = getattr(profile, "open_loop", False)
        self._held = 0.0

    def __call__(self, obs: Observation) -> float:
        if obs.k % self.every == 0:
            self._held = float(self.profile(replace(obs, k=obs.k // self.every)))
        return self._held


def _positive(kind: str, name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"profile {kind}: {name} must be a positive number, got {short_repr(value)}")


def _force_limit(kind: str, name: str, value: float) -> None:
    """Refuse a force setting above :data:`SHIFT_FORCE_MAX` (the live node would clamp it)."""
    if value > SHIFT_FORCE_MAX:
        raise ValueError(f"profile {kind}: {name} = {value:g} N is above the shift-force limit "
                         f"{SHIFT_FORCE_MAX:g} N (the node's default shift_force_max)")


_KINDS = {"paper": PaperProfile, "ramp": RampProfile, "step": StepProfile}
#: Every kind :func:`parse_profile` builds (the closed-loop laws are in :mod:`.laws`).
PROFILE_KINDS: tuple[str, ...] = (*_KINDS, "table")


def parse_profile(spec: str) -> Profile:
    """Build a profile from a spec string.

    ``paper`` or ``paper:rate=R,max=F[,release=..,release_rate=..,bump=..,floor=..]``,
    ``ramp:rate=R,max=F``, ``step:force=F``, ``table:FILE.csv``. Units N and
    N/s. Raises ``ValueError`` with the reason on a bad spec.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError("empty profile spec; use paper, ramp:rate=R,max=F, step:force=F or table:FILE.csv")
    kind, _, rest = spec.strip().partition(":")
    if kind == "table":
        if not rest:
            raise ValueError("profile table needs a file: table:FILE.csv")
        return TableProfile.from_csv(rest)
    if kind not in _KINDS:
        raise ValueError(f"unknown profile kind {short_repr(kind)} in {short_repr(spec)}; use paper, ramp, step or table")
    cls = _KINDS[kind]
    kwargs = {}
    if rest:
        for item in rest.split(","):
            key, eq, val = item.partition("=")
            key = key.strip()
            if not eq:
                raise ValueError(f"profile {short_repr(spec)}: expected key=value, got {short_repr(item)}")
            if key not in cls.__dataclass_fields__ or key.startswith("_"):
                allowed = [k for k in cls.__dataclass_fields__ if not k.startswith("_")]
                raise ValueError(f"profile {kind}: unknown setting {short_repr(key)}; allowed: {', '.join(allowed)}")
            try:
                kwargs[key] = float(val)
            except ValueError:
                raise ValueError(f"profile {short_repr(spec)}: {key} must be a number, got {short_repr(val)}") from None
    try:
        return cls(**kwargs)
    except TypeError:
        missing = [k for k in cls.__dataclass_fields__ if k not in kwargs and not k.startswith("_")]
        raise ValueError(f"profile {kind} needs {', '.join(missing)} (e.g. {kind}:"
                         + ",".join(f"{k}=..." for k in missing) + ")") from None


# --------------------------------------------------------------------------------------------
# Open-loop encoding: the profiles that read only (k, t, phase, phase_start) as numbers, so that
# the compiled driver (synchro_sim.kernel.drive_ticks) evaluates them inside its loop. Each kind
# computes its force with the same floating-point operations, in the same order, as its __call__.

#: Kind codes of :class:`OpenLoopCode` (the compiled driver switches on them).
OL_PAPER, OL_RAMP, OL_STEP, OL_TABLE, OL_SEQUENCE = range(5)
#: Phase classes the paper schedule distinguishes: before blocker release, release, late.
PHASE_EARLY, PHASE_RELEASE, PHASE_LATE = range(3)


@dataclass(frozen=True)
class OpenLoopCode:
    """An open-loop profile as numbers.

    ``fpar``: the scalar settings (paper: rate, max, release, release_rate,
    bump, floor; ramp: rate, max; step: force). ``tab``: rows of the table
    kind (t; F) or the sequence (F), an empty (2, 0) array otherwise.
    ``state``: the paper schedule's remembered bump start (NaN: none).
    """

    kind: int
    fpar: np.ndarray
    tab: np.ndarray
    state: float = math.nan


def phase_class(phase: str) -> int:
    """The paper schedule's view of a sub-phase label (PHASE_EARLY, PHASE_RELEASE or PHASE_LATE)."""
    if phase in _RELEASE_PHASES:
        return PHASE_RELEASE
    return PHASE_LATE if phase in _LATE_PHASES else PHASE_EARLY


def encode_open_loop(profile) -> OpenLoopCode | None:
    """The compiled form of ``profile``, or None if it must be called from Python at every tick.

    Only the exact built-in classes are encoded (a subclass may override
    ``__call__``); a sequence with a force the stepper would refuse (negative
    or not finite) is not encoded, so that the per-tick path raises its error.
    """
    empty = np.zeros((2, 0))
    kind = type(profile)
    if kind is PaperProfile:
        fpar = np.array([profile.rate, profile.max, profile.release, profile.release_rate, profile.bump,
                         profile.floor], dtype=float)
        state = math.nan if profile._bump_start is None else float(profile._bump_start)
        return OpenLoopCode(OL_PAPER, fpar, empty, state)
    if kind is RampProfile:
        return OpenLoopCode(OL_RAMP, np.array([profile.rate, profile.max], dtype=float), empty)
    if kind is StepProfile:
        return OpenLoopCode(OL_STEP, np.array([float(profile.force)]), empty)
    if kind is TableProfile:
        return OpenLoopCode(OL_TABLE, np.zeros(0), np.ascontiguousarray(np.vstack([profile.t, profile.force])))
    if kind is SequenceProfile:
        f = np.array(profile.forces, dtype=float)
        if not (np.all(np.isfinite(f)) and np.all(f >= 0.0)):
            return None
        return OpenLoopCode(OL_SEQUENCE, np.zeros(0), f.reshape(1, -1))
    return None


def store_open_loop_state(profile, code_state: float) -> None:
    """Write the compiled run's remembered bump start back into a paper profile (as its __call__ would)."""
    if type(profile) is PaperProfile:
        profile._bump_start = None if math.isnan(code_state) else float(code_state)
