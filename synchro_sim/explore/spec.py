"""What a study explores: one study file (YAML) or the same content as flags.

A study names its factors (``vary``), the profile, the outputs, the number
of samples, the seed and where the results go. Every check happens here,
before any run: a bad spec raises ``ValueError`` with one line that names
the field, the value and what is allowed.

Factor syntax (values in the units of ``synchro-sim params``, i.e. SI):

    KEY=LOW:HIGH              a range (Sobol and Pareto bounds; uniform in a Monte Carlo)
    KEY=uniform:LOW,HIGH      uniform between LOW and HIGH
    KEY=normal:MEAN,STD       normal, truncated to the parameter's allowed range

KEY is a model parameter, or ``profile.NAME`` for a setting of a paper, ramp
or step profile (e.g. ``profile.max``, the largest shift force in N).
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import yaml

from ..params import SPEC_BY_NAME, Params
from ..profiles import PaperProfile, RampProfile, StepProfile, parse_profile
from .runs import OUTPUTS

KINDS = ("sobol", "montecarlo", "pareto")
_PROFILE_KINDS = {"paper": PaperProfile, "ramp": RampProfile, "step": StepProfile}
#: Keys a study file may hold.
FILE_KEYS = ("kind", "vary", "profile", "outputs", "samples", "seed", "out", "scheduler", "params",
             "objectives", "generations", "workers")


@dataclass(frozen=True)
class Factor:
    """One varied quantity: ``dist`` is range, uniform (a, b = low, high) or normal (a, b = mean, std)."""

    key: str
    dist: str
    a: float
    b: float

    @property
    def bounds(self) -> tuple[float, float]:
        """The interval the factor spans (for a normal: the allowed range it is truncated to)."""
        if self.dist == "normal":
            return allowed_range(self.key)
        return self.a, self.b

    def text(self) -> str:
        if self.dist == "range":
            return f"{self.key}={self.a!r}:{self.b!r}"
        return f"{self.key}={self.dist}:{self.a!r},{self.b!r}"


@dataclass(frozen=True)
class Study:
    """A validated study. ``params`` are the base parameter overrides (SI)."""

    kind: str
    factors: tuple[Factor, ...]
    profile: str = "paper"
    outputs: tuple[str, ...] = ("t_sync", "peak_force", "clash")
    samples: int = 256
    seed: int = 0
    out: str = "out/explore"
    scheduler: str | None = None
    workers: int | None = None
    params: dict = field(default_factory=dict)
    objectives: tuple[str, ...] = ("t_sync", "peak_force")
    generations: int = 10

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(f.key for f in self.factors)

    def fingerprint(self) -> str:
        """What decides the samples and their results (not where they run): resume checks it."""
        doc = {"kind": self.kind, "factors": [f.text() for f in self.factors], "profile": self.profile,
               "outputs": list(self.outputs), "samples": self.samples, "seed": self.seed,
               "params": {k: self.params[k] for k in sorted(self.params)},
               "objectives": list(self.objectives) if self.kind == "pareto" else None,
               "generations": self.generations if self.kind == "pareto" else None}
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def allowed_range(key: str) -> tuple[float, float]:
    """The range a factor may take: the parameter's, or (0, inf) for a profile setting."""
    if key.startswith("profile."):
        return 0.0, math.inf
    s = SPEC_BY_NAME[key]
    return s.minimum, s.maximum


def _number(text, what: str) -> float:
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: expected a number, got {text!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{what}: expected a finite number, got {text!r}")
    return v


def _check_key(key: str, profile: str) -> None:
    if key.startswith("profile."):
        kind = profile.partition(":")[0].strip()
        cls = _PROFILE_KINDS.get(kind)
        name = key[len("profile."):]
        if cls is None:
            raise ValueError(f"--vary {key}: profile settings can be varied for paper, ramp or step profiles, "
                             f"not {kind!r}")
        allowed = [k for k in cls.__dataclass_fields__ if not k.startswith("_")]
        if name not in allowed:
            raise ValueError(f"--vary {key}: unknown setting of profile {kind}; allowed: "
                             + ", ".join(f"profile.{k}" for k in allowed))
        return
    if key not in SPEC_BY_NAME:
        raise ValueError(f"--vary: unknown parameter {key!r} (see 'synchro-sim params')")
    if SPEC_BY_NAME[key].is_choice:
        raise ValueError(f"--vary {key}: a choice ({', '.join(SPEC_BY_NAME[key].choices)}), not a number; "
                         f"fix it with --set {key}=VALUE and run one study per value")


def parse_factor(item: str, profile: str = "paper") -> Factor:
    """``KEY=LOW:HIGH``, ``KEY=uniform:LOW,HIGH`` or ``KEY=normal:MEAN,STD`` as a checked Factor."""
    key, eq, rhs = str(item).partition("=")
    key, rhs = key.strip(), rhs.strip()
    if not eq or not key or not rhs:
        raise ValueError(f"--vary expects KEY=LOW:HIGH, KEY=uniform:LOW,HIGH or KEY=normal:MEAN,STD, got {item!r}")
    _check_key(key, profile)
    head, colon, tail = rhs.partition(":")
    if head.strip() in ("uniform", "normal"):
        dist = head.strip()
        parts = tail.split(",")
        if len(parts) != 2:
            raise ValueError(f"--vary {key}: {dist} needs two numbers {dist}:A,B, got {rhs!r}")
        a, b = (_number(x.strip(), f"--vary {key}") for x in parts)
    elif colon and head.strip() and head.strip()[0].isalpha() and not _is_number(head):
        raise ValueError(f"--vary {key}: unknown distribution {head.strip()!r}; use LOW:HIGH, uniform:LOW,HIGH "
                         "or normal:MEAN,STD")
    else:
        if not colon:
            raise ValueError(f"--vary {key}: expected LOW:HIGH, got {rhs!r}")
        dist = "range"
        a, b = _number(head.strip(), f"--vary {key}"), _number(tail.strip(), f"--vary {key}")
    lo, hi = allowed_range(key)
    if dist == "normal":
        if b <= 0.0:
            raise ValueError(f"--vary {key}: the standard deviation must be > 0, got {b!r}")
        if not lo <= a <= hi:
            raise ValueError(f"--vary {key}: mean {a!r} is outside the allowed range [{lo:g}, {hi:g}]")
    else:
        if not a < b:
            raise ValueError(f"--vary {key}: empty or inverted range {a!r}:{b!r} (LOW must be < HIGH)")
        if a < lo or b > hi:
            raise ValueError(f"--vary {key}: range {a!r}:{b!r} leaves the allowed range [{lo:g}, {hi:g}]")
    return Factor(key, dist, a, b)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _outputs(value, what: str) -> tuple[str, ...]:
    items = value.split(",") if isinstance(value, str) else list(value or ())
    names = tuple(str(x).strip() for x in items if str(x).strip())
    if not names:
        raise ValueError(f"{what}: name at least one of {', '.join(OUTPUTS)}")
    for n in names:
        if n not in OUTPUTS:
            raise ValueError(f"{what}: unknown output {n!r}; allowed: {', '.join(OUTPUTS)}")
    return tuple(dict.fromkeys(names))


def _count(value, what: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise ValueError(f"{what} must be an integer >= {minimum}, got {value!r}")
    try:
        n = int(value)
    except ValueError:
        raise ValueError(f"{what} must be an integer >= {minimum}, got {value!r}") from None
    if float(value) != n or n < minimum:
        raise ValueError(f"{what} must be an integer >= {minimum}, got {value!r}")
    return n


def load_study_file(path: str | Path) -> dict:
    """The raw mapping of a study file (checked by :func:`build_study`)."""
    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise ValueError(f"cannot read study file {str(p)!r}: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise ValueError(f"study file {str(p)!r} is not valid YAML: {str(exc).splitlines()[0]}") from None
    if not isinstance(doc, dict):
        raise ValueError(f"study file {str(p)!r} must hold a mapping of {', '.join(FILE_KEYS)}")
    unknown = sorted(set(doc) - set(FILE_KEYS))
    if unknown:
        raise ValueError(f"study file {str(p)!r}: unknown key {unknown[0]!r}; allowed: {', '.join(FILE_KEYS)}")
    return doc


def _vary_items(value) -> list[str]:
    """Factors of a study file: a mapping KEY: SPEC or a list of KEY=SPEC."""
    if isinstance(value, dict):
        return [f"{k}={v}" for k, v in value.items()]
    if isinstance(value, (list, tuple)):
        return [str(v) for v in value]
    raise ValueError(f"study file: vary must be a mapping KEY: LOW:HIGH or a list of KEY=..., got {value!r}")


def build_study(kind: str, doc: dict | None = None, **flags) -> Study:
    """A checked :class:`Study` from a study file's mapping and flags (flags win; None: not given)."""
    doc = dict(doc or {})
    doc.update({k: v for k, v in flags.items() if v is not None})
    if doc.get("kind") not in (None, kind):
        raise ValueError(f"the study file describes a {doc['kind']!r} study, not {kind!r}")
    if kind not in KINDS:
        raise ValueError(f"unknown study kind {kind!r}; use {', '.join(KINDS)}")
    profile = str(doc.get("profile", "paper"))
    parse_profile(profile)  # a bad profile is refused now, not on a worker
    params = doc.get("params") or {}
    if not isinstance(params, dict):
        raise ValueError(f"params must be a mapping of parameter to value, got {params!r}")
    Params.from_dict(params)
    items = _vary_items(doc["vary"]) if "vary" in doc else []
    if not items:
        raise ValueError("nothing to vary: give at least one --vary KEY=LOW:HIGH")
    factors = tuple(parse_factor(i, profile) for i in items)
    keys = [f.key for f in factors]
    if len(set(keys)) != len(keys):
        dup = next(k for k in keys if keys.count(k) > 1)
        raise ValueError(f"--vary {dup}: given twice")
    if kind in ("sobol", "pareto"):
        for f in factors:
            if f.dist == "normal":
                raise ValueError(f"--vary {f.key}: a {kind} study needs a range LOW:HIGH, not a normal distribution")
    study = Study(kind=kind, factors=factors, profile=profile, params=dict(params),
                  samples=_count(doc.get("samples", 256), "--samples"),
                  seed=_count(doc.get("seed", 0), "--seed", minimum=0),
                  out=str(doc.get("out", f"out/explore-{kind}")),
                  scheduler=(str(doc["scheduler"]) if doc.get("scheduler") else None),
                  workers=_count(doc["workers"], "--workers") if doc.get("workers") is not None else None)
    outputs_default = {"sobol": ("t_sync", "peak_force"), "montecarlo": ("t_sync", "peak_force", "clash"),
                       "pareto": ("t_sync", "peak_force", "clash")}[kind]
    study = replace(study, outputs=_outputs(doc.get("outputs", outputs_default), "--outputs"))
    if kind == "pareto":
        objectives = _outputs(doc.get("objectives", "t_sync,peak_force"), "--objectives")
        if "clash" in objectives:
            raise ValueError("--objectives: clash is the constraint of a Pareto study, not an objective")
        outputs = tuple(dict.fromkeys(objectives + study.outputs + ("clash",)))
        study = replace(study, objectives=objectives, outputs=outputs,
                        generations=_count(doc.get("generations", 10), "--generations"))
        if study.samples < 4:
            raise ValueError(f"--samples: a Pareto population needs at least 4 members, got {study.samples}")
    return study
