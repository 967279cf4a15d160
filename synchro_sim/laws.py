"""Closed-loop shift-force laws: profiles that react to the state, and the spec strings of all profiles.

Pure Python: every law is a callable ``law(obs) -> force_N`` on a
:class:`synchro_sim.profiles.Observation`, like the open-loop profiles, so the same
object drives an offline :func:`synchro_sim.simulate` (``synchro-sim run``, ``sweep``)
and the live loop (the campaign runner of ``synchro_controller`` builds the observation
from ``joint_states`` and ``internal``). Laws keep state between ticks (filters,
integrators); a law starts afresh when the time of its observations goes back (a new
run), so one object may serve several runs one after another (the studies do that),
never two at once.

Laws
----
``slip_scheduled``
    Before synchronization the force follows the ramp ``rate * t`` but is capped by a
    schedule on the slip speed: full ``max`` while ``|slip| >= slip_ref``, falling
    linearly to ``min`` as the slip goes to zero, so the cone torque eases off before
    the speeds meet. From blocker release on (3a .. 4) it is ``after``.
``chamfer_limit``
    Any base profile, with the force cut whenever the measured chamfer force exceeds
    ``limit``: ``cap = F_prev * limit / chamfer_force`` (chamfer force is proportional
    to shift force while the blocker holds, so this lands on the limit in one tick);
    the cap relaxes upwards at ``recover_rate`` while the chamfer force is below the
    limit.
``sleeve_pi``
    Any base profile until the sleeve travels freely to engagement (3b, 3c, 4); there
    a PI controller tracks a sleeve travel speed ``v_ref`` (m/s): ``F = F0 + kp e +
    ki integral(e)``, ``e = v_ref - v_s``, with ``F0`` the base force at entry
    (bumpless transfer), output clamped to ``[min, max]`` and anti-windup (no
    integration while saturated).

Spec strings (``kind:key=value,...``; a wrapper's base in parentheses, e.g.
``chamfer_limit:limit=300,base=(paper:max=600,rate=4000)``) and mappings (``{kind: ...,
key: value, base: ...}``) are both accepted by :func:`make_profile`; open-loop kinds go
to :func:`synchro_sim.profiles.parse_profile`. :func:`profile_spec_string` writes a
mapping back as a spec string that :func:`make_profile` reads to the same profile.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Mapping

from .phases import PHASES, TERMINAL
from .profiles import PROFILE_KINDS, Observation, parse_profile

__all__ = ["SlipScheduledProfile", "ChamferLimitProfile", "SleevePIProfile", "CLOSED_LOOP_KINDS",
           "OPEN_LOOP_KINDS", "make_profile", "profile_spec_string", "Profile"]

Profile = Callable[[Observation], float]

_POST_SYNC = PHASES[PHASES.index("3a"):]  # blocker release (3a) .. engagement (4)
_AFTER_SYNC = _POST_SYNC + TERMINAL
_FREE_TRAVEL = _POST_SYNC[1:]  # past the blocker: 3b .. 4


def _check(kind: str, name: str, value: float, *, positive: bool = False, nonneg: bool = False):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"profile {kind}: {name} must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise ValueError(f"profile {kind}: {name} must be > 0, got {value!r}")
    if nonneg and value < 0:
        raise ValueError(f"profile {kind}: {name} must be >= 0, got {value!r}")


@dataclass
class SlipScheduledProfile:
    """Ramp capped by a slip-speed schedule; constant ``after`` from blocker release on."""

    rate: float = 4000.0     # N/s, initial ramp
    max: float = 500.0       # N, force while |slip| >= slip_ref
    min: float = 150.0       # N, force as the slip reaches zero
    slip_ref: float = 10.0   # rad/s, slip at which the schedule starts to ease off
    after: float = 300.0     # N, from blocker release (3a) on

    def __post_init__(self):
        k = "slip_scheduled"
        _check(k, "rate", self.rate, positive=True)
        _check(k, "max", self.max, positive=True)
        _check(k, "min", self.min, nonneg=True)
        _check(k, "slip_ref", self.slip_ref, positive=True)
        _check(k, "after", self.after, nonneg=True)
        if self.min > self.max:
            raise ValueError(f"profile {k}: min ({self.min}) must not exceed max ({self.max})")

    def __call__(self, obs: Observation) -> float:
        if obs.phase in _AFTER_SYNC:
            return self.after
        frac = min(1.0, abs(obs.slip) / self.slip_ref)
        cap = self.min + (self.max - self.min) * frac
        return min(self.rate * obs.t, cap)


@dataclass
class ChamferLimitProfile:
    """``base`` with the force cut so the measured chamfer force stays below ``limit``."""

    base: Profile = field(default=None)  # type: ignore[assignment]
    limit: float = 800.0          # N, chamfer force limit
    recover_rate: float = 2000.0  # N/s, how fast the cap relaxes below the limit
    _cap: float = field(default=math.inf, init=False, repr=False)
    _last_force: float = field(default=0.0, init=False, repr=False)
    _last_t: float | None = field(default=None, init=False, repr=False)

    def __post_init__(self):
        if self.base is None:
            self.base = parse_profile("paper")
        _check("chamfer_limit", "limit", self.limit, positive=True)
        _check("chamfer_limit", "recover_rate", self.recover_rate, nonneg=True)

    def __call__(self, obs: Observation) -> float:
        if self._last_t is not None and obs.t < self._last_t:  # time went back: a new run
            self._cap, self._last_force, self._last_t = math.inf, 0.0, None
        dt = 0.0 if self._last_t is None else max(0.0, obs.t - self._last_t)
        self._last_t = obs.t
        base = float(self.base(obs))
        cf = abs(obs.chamfer_force)
        if cf > self.limit and self._last_force > 0.0:
            self._cap = min(self._cap, self._last_force * self.limit / cf)
        elif math.isfinite(self._cap):
            self._cap += self.recover_rate * dt
            if self._cap >= base:
                self._cap = math.inf
        f = min(base, self._cap)
        self._last_force = f
        return f


@dataclass
class SleevePIProfile:
    """``base`` until free travel to engagement (3b, 3c, 4), then PI on the sleeve speed."""

    base: Profile = field(default=None)  # type: ignore[assignment]
    v_ref: float = 0.15      # m/s, sleeve travel speed to hold
    kp: float = 2000.0       # N/(m/s)
    ki: float = 2.0e5        # N/m  (N per (m/s) per s)
    min: float = 0.0         # N
    max: float = 800.0       # N
    _f0: float | None = field(default=None, init=False, repr=False)
    _integral: float = field(default=0.0, init=False, repr=False)
    _last_t: float | None = field(default=None, init=False, repr=False)

    def __post_init__(self):
        if self.base is None:
            self.base = parse_profile("paper")
        k = "sleeve_pi"
        _check(k, "v_ref", self.v_ref, positive=True)
        _check(k, "kp", self.kp, nonneg=True)
        _check(k, "ki", self.ki, nonneg=True)
        _check(k, "min", self.min, nonneg=True)
        _check(k, "max", self.max, positive=True)
        if self.min > self.max:
            raise ValueError(f"profile {k}: min ({self.min}) must not exceed max ({self.max})")

    def __call__(self, obs: Observation) -> float:
        base = float(self.base(obs))  # always called: stateful bases stay in step
        if obs.phase not in _FREE_TRAVEL or (self._last_t is not None and obs.t < self._last_t):
            self._f0, self._integral, self._last_t = None, 0.0, None
            return base
        if self._f0 is None:
            self._f0 = base
        dt = 0.0 if self._last_t is None else max(0.0, obs.t - self._last_t)
        self._last_t = obs.t
        e = self.v_ref - obs.v_s
        trial = self._f0 + self.kp * e + self.ki * (self._integral + e * dt)
        if self.min < trial < self.max:
            self._integral += e * dt  # integrate only while the output is not saturated
        f = self._f0 + self.kp * e + self.ki * self._integral
        return min(self.max, max(self.min, f))


_CLOSED = {"slip_scheduled": SlipScheduledProfile, "chamfer_limit": ChamferLimitProfile,
           "sleeve_pi": SleevePIProfile}
#: Closed-loop kinds: their settings (name -> default).
CLOSED_LOOP_KINDS: dict[str, dict[str, Any]] = {
    k: {f.name: f.default for f in fields(c) if f.init and f.name != "base"} for k, c in _CLOSED.items()}
#: Open-loop kinds handled by synchro_sim.profiles.parse_profile.
OPEN_LOOP_KINDS = PROFILE_KINDS
_WRAPPERS = ("chamfer_limit", "sleeve_pi")


def _number(kind: str, key: str, value: Any) -> float:
    if isinstance(value, bool):
        raise ValueError(f"profile {kind}: {key} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"profile {kind}: {key} must be a number, got {value!r}") from None
    return v


def _split_items(spec: str, rest: str) -> list[str]:
    """``rest`` split at the commas outside parentheses."""
    items, depth, cur = [], 0, ""
    for ch in rest:
        if ch == "," and depth == 0:
            items.append(cur)
            cur = ""
            continue
        depth += (ch == "(") - (ch == ")")
        if depth < 0:
            raise ValueError(f"profile {spec!r}: unbalanced ')'")
        cur += ch
    if depth:
        raise ValueError(f"profile {spec!r}: unbalanced '('")
    return items + [cur]


def _parse_string(spec: str) -> dict[str, Any]:
    kind, _, rest = spec.strip().partition(":")
    if kind not in _CLOSED:  # open loop (or unknown: parse_profile names the known kinds)
        return {"kind": kind, "_spec": spec.strip()}
    out: dict[str, Any] = {"kind": kind}
    if rest:
        for item in _split_items(spec, rest):
            key, eq, val = item.partition("=")
            if not eq:
                raise ValueError(f"profile {spec!r}: expected key=value, got {item!r}")
            val = val.strip()
            if key.strip() == "base" and val.startswith("(") and val.endswith(")"):
                val = val[1:-1]
            out[key.strip()] = val
    return out


def make_profile(spec: str | Mapping[str, Any], *, base_dir: str | Path | None = None) -> Profile:
    """A new profile object from a spec string or mapping.

    Parameters
    ----------
    spec : str or mapping
        ``"paper"``, ``"ramp:rate=R,max=F"``, ``"step:force=F"``, ``"table:FILE.csv"``,
        ``"slip_scheduled:max=500,min=150"``, ... or ``{kind: chamfer_limit, limit: 800,
        base: {kind: paper, max: 600}}``. ``base`` (wrappers only) is itself a spec.
    base_dir : path, optional
        Directory that relative table files are resolved against.

    Raises
    ------
    ValueError
        Unknown kind or setting, or a value out of range, with the reason.
    """
    if isinstance(spec, str):
        if not spec.strip():
            raise ValueError("empty profile spec")
        d = _parse_string(spec)
    elif isinstance(spec, Mapping):
        d = dict(spec)
    else:
        raise ValueError(f"a profile is a spec string or a mapping with 'kind', got {spec!r}")
    kind = d.get("kind")
    if not isinstance(kind, str):
        raise ValueError(f"profile {spec!r} has no 'kind'")
    if kind in OPEN_LOOP_KINDS:
        if "_spec" in d:
            text = d["_spec"]
        elif kind == "table":
            extra = sorted(k for k in d if k not in ("kind", "file"))
            if extra:
                raise ValueError(f"profile table: unknown setting(s) {', '.join(extra)}; allowed: file")
            if "file" not in d or not isinstance(d["file"], str):
                raise ValueError("profile table needs 'file' (a CSV of t,F rows)")
            text = f"table:{d['file']}"
        else:
            items = []
            for k, v in d.items():
                if k == "kind":
                    continue
                items.append(f"{k}={_number(kind, k, v)!r}")
            text = kind + (":" + ",".join(items) if items else "")
        if text.startswith("table:") and base_dir is not None:
            p = Path(text[len("table:"):])
            if not p.is_absolute():
                text = f"table:{Path(base_dir) / p}"
        return parse_profile(text)
    cls = _CLOSED.get(kind)
    if cls is None:
        known = ", ".join(list(OPEN_LOOP_KINDS) + list(_CLOSED))
        raise ValueError(f"unknown profile kind {kind!r}; known: {known}")
    allowed = CLOSED_LOOP_KINDS[kind]
    kwargs: dict[str, Any] = {}
    for k, v in d.items():
        if k == "kind":
            continue
        if k == "base":
            if kind not in _WRAPPERS:
                raise ValueError(f"profile {kind}: takes no base profile")
            kwargs["base"] = make_profile(v, base_dir=base_dir)
            continue
        if k not in allowed:
            extra = ", base" if kind in _WRAPPERS else ""
            raise ValueError(f"profile {kind}: unknown setting {k!r}; allowed: "
                             f"{', '.join(allowed)}{extra}")
        kwargs[k] = _number(kind, k, v)
    return cls(**kwargs)


def profile_spec_string(spec: str | Mapping[str, Any]) -> str:
    """A one-line text of a profile spec, for summaries and manifests."""
    if isinstance(spec, str):
        return spec
    d = dict(spec)
    kind = d.pop("kind", "?")
    parts = []
    for k, v in d.items():
        if k == "base":
            parts.append(f"base=({profile_spec_string(v)})")
        else:
            parts.append(f"{k}={v}")
    return kind + (":" + ",".join(parts) if parts else "")
