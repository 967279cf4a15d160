"""Campaign files: a YAML list of runs, validated completely before anything runs.

A campaign file::

    campaign: paper_baseline          # name: bags go to <output>/<campaign>/<run>/
    description: the paper's schedule at the paper's parameters
    mode: lockstep                    # lockstep (default) or realtime
    publish_rate: 1000.0              # Hz, control/publish rate (default 1000)
    control_rate: 100.0               # Hz, the controller's rate (default publish_rate, which
                                      #   it must divide): a command every publish_rate /
                                      #   control_rate ticks, held in between
    defaults:                         # merged into every run (optional)
      parameters: {oil_temperature_degc: 90.0}
      end: {stop_on: [engaged, clash], timeout: 1.0}
      repetitions: 1
    runs:
      - name: baseline
        profile: paper                # spec string or mapping {kind: ..., ...}
        parameters: {mu_cone: 0.17}   # model parameter overrides (synchro_sim.PARAM_SPECS)
        layout: modified              # the synchronizer layout (generic, modified); also at the
                                      #   top level and in defaults; the parameter 'layout'
        repetitions: 1
        end: {timeout: 1.5}
      - name: fmax                    # a sweep: one run per combination
        profile: {kind: paper, rate: 2000.0}
        sweep:
          profile.max: [200.0, 300.0, 400.0]
          parameters.mu_cone: [0.12, 0.17]

A run may name an outside controller instead of a profile (``controller`` in a run or in
``defaults``; a run gives ``profile`` or ``controller``, not both)::

      - name: my_tcu
        controller:
          command: [python, my_tcu.py, --gain, "2.0"]   # "python": this interpreter
          ready_timeout: 10           # s to wait for its shift_force publisher (default 10)
          stop_timeout: 5             # s after each of SIGINT, SIGTERM before the next (default 5)

The command runs once per run, in the campaign file's folder (see
:mod:`synchro_controller.controller_process` and the runner).

``end``: ``stop_on`` is a subset of ``engaged``, ``clash``, ``synchronized`` (the run
ends at the first of them), ``timeout`` is the simulated time (s) after which the run
ends regardless, ``wall_timeout`` (s, optional) a wall-clock limit.

Validation happens in two stages, both before the first run: the JSON schema
(:data:`CAMPAIGN_SCHEMA`: structure, types, signs) and then the meaning: every profile
is built once (unknown kinds and settings, bad values, missing table files), every
parameter name is checked against ``synchro_sim.PARAM_SPECS`` and every run's merged
parameter set against the table's ranges. Any problem raises :class:`CampaignError`
whose message names the file, the entry and the problem.
"""
from __future__ import annotations

import copy
import difflib
import itertools
import re
import shlex
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import jsonschema

from synchro_sim import profiles
from synchro_sim.params import PARAM_SPECS, Params
from synchro_sim.yamlio import clip, load_yaml, short_repr

from .laws import CLOSED_LOOP_KINDS, OPEN_LOOP_KINDS, make_profile, profile_spec_string

__all__ = ["CampaignError", "Campaign", "RunSpec", "EndCondition", "ControllerSpec", "CAMPAIGN_SCHEMA",
           "load_campaign", "validate_campaign_dict", "STOP_EVENTS"]

STOP_EVENTS = ("engaged", "clash", "synchronized")
MODES = ("lockstep", "realtime")

_NUM = {"type": "number"}
_POS = {"type": "number", "exclusiveMinimum": 0}
_NAME = {"type": "string", "pattern": r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$", "maxLength": 100}

_PROFILE = {
    "oneOf": [
        {"type": "string", "minLength": 1},
        {"type": "object", "required": ["kind"],
         "properties": {"kind": {"type": "string",
                                 "enum": list(OPEN_LOOP_KINDS) + list(CLOSED_LOOP_KINDS)}},
         "additionalProperties": {"oneOf": [{"type": "number"}, {"type": "string"},
                                            {"type": "object"}]}},
    ]
}
_END = {
    "type": "object",
    "additionalProperties": False,
    "properties": {
        "stop_on": {"type": "array", "items": {"enum": list(STOP_EVENTS)}, "uniqueItems": True},
        "timeout": _POS,
        "wall_timeout": _POS,
    },
}
# numbers; a string for the string parameters (layout), which the meaning check holds to their values
_PARAMS = {"type": "object", "properties": {s.name: {"type": "string"} for s in PARAM_SPECS if s.is_choice},
           "additionalProperties": {"type": "number"}}
_LAYOUT = {"type": "string"}
_CONTROLLER = {
    "type": "object",
    "required": ["command"],
    "additionalProperties": False,
    "properties": {
        "command": {"type": "array", "minItems": 1, "maxItems": 1000,
                    "items": {"type": "string", "minLength": 1}},
        "ready_timeout": {"type": "number", "exclusiveMinimum": 0, "maximum": 3600},
        "stop_timeout": {"type": "number", "exclusiveMinimum": 0, "maximum": 3600},
    },
}
_RUN_PROPS = {
    "name": _NAME,
    "description": {"type": "string"},
    "profile": _PROFILE,
    "controller": _CONTROLLER,
    "parameters": _PARAMS,
    "layout": _LAYOUT,
    "repetitions": {"type": "integer", "minimum": 1, "maximum": 10000},
    "end": _END,
    "sweep": {"type": "object", "minProperties": 1,
              "propertyNames": {"pattern": r"^(profile|parameters)\.[A-Za-z0-9_.]+$"},
              "additionalProperties": {"type": "array", "minItems": 1,
                                       "items": {"type": "number"}}},
}

#: JSON schema (draft 2020-12) of a campaign file.
CAMPAIGN_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "title": "synchro_controller campaign",
    "type": "object",
    "required": ["campaign", "runs"],
    "additionalProperties": False,
    "properties": {
        "campaign": _NAME,
        "description": {"type": "string"},
        "mode": {"enum": list(MODES)},
        "publish_rate": {"type": "number", "exclusiveMinimum": 0, "maximum": 10000},
        "control_rate": {"type": "number", "exclusiveMinimum": 0, "maximum": 10000},
        "layout": _LAYOUT,
        "defaults": {"type": "object", "additionalProperties": False,
                     "properties": {k: _RUN_PROPS[k] for k in ("parameters", "layout", "repetitions", "end",
                                                               "profile", "controller")}},
        "runs": {"type": "array", "minItems": 1,
                 "items": {"type": "object", "required": ["name"], "additionalProperties": False,
                           "properties": _RUN_PROPS}},
    },
}


class CampaignError(ValueError):
    """A campaign file that cannot run; the message names file, entry and problem."""


@dataclass(frozen=True)
class EndCondition:
    """When a run ends: the first of ``stop_on`` events, or ``timeout`` s of sim time."""

    stop_on: tuple[str, ...] = ("engaged", "clash")
    timeout: float = 2.0
    wall_timeout: float | None = None


@dataclass(frozen=True)
class ControllerSpec:
    """An outside controller command, started once per run (see the module docstring)."""

    command: tuple[str, ...]
    ready_timeout: float = 10.0   # s, until its shift_force publisher is matched
    stop_timeout: float = 5.0     # s, after SIGINT and after SIGTERM

    @property
    def text(self) -> str:
        return shlex.join(self.command)


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign (after sweeps and repetitions are expanded)."""

    name: str                 # unique within the campaign: the bag directory name
    entry: str                # where it came from, e.g. "runs[1] 'fmax'"
    profile: Any              # spec string or mapping (build with make()); None with a controller
    parameters: dict[str, float]
    end: EndCondition
    repetition: int = 1
    repetitions: int = 1
    sweep_values: dict[str, float] = field(default_factory=dict)
    base_dir: str = "."
    controller: ControllerSpec | None = None

    def make_profile(self):
        """A fresh profile object for this run (None: an outside controller drives it)."""
        if self.controller is not None:
            return None
        return make_profile(self.profile, base_dir=self.base_dir)

    @property
    def profile_text(self) -> str:
        if self.controller is not None:
            return f"command: {self.controller.text}"
        return profile_spec_string(self.profile)


@dataclass(frozen=True)
class Campaign:
    """A validated campaign."""

    name: str
    path: Path | None
    mode: str
    publish_rate: float
    description: str
    runs: tuple[RunSpec, ...]
    source: dict[str, Any]
    control_rate: float | None = None  # Hz; None: publish_rate

    @property
    def hold_ticks(self) -> int:
        """Ticks per command (publish_rate / control_rate)."""
        if self.control_rate is None:
            return 1

        return profiles.hold_ticks(self.publish_rate, self.control_rate)


def _entry_of(path: list) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else str(p))
    return out or "(top level)"


def _schema_problem(err: jsonschema.ValidationError) -> str:
    v = err.validator
    if v == "additionalProperties" and isinstance(err.instance, dict):
        allowed = sorted(err.schema.get("properties", {}))
        extra = sorted(set(err.instance) - set(allowed))
        if allowed:
            return f"unknown key(s) {', '.join(map(short_repr, extra))}; allowed: {', '.join(allowed)}"
    if v == "required":
        return clip(err.message).replace("is a required property", "is missing (required)")
    if v == "oneOf" and err.schema is _PROFILE:
        if isinstance(err.instance, dict) and "kind" in err.instance:
            known = ", ".join(list(OPEN_LOOP_KINDS) + list(CLOSED_LOOP_KINDS))
            return f"unknown profile kind {short_repr(err.instance['kind'])}; known: {known}"
        return "a profile is a spec string (e.g. 'paper') or a mapping with 'kind'"
    if v == "type":
        return f"{short_repr(err.instance)} has the wrong type: expected {err.validator_value}"
    if v in ("exclusiveMinimum", "minimum"):
        return f"{short_repr(err.instance)} must be {'>' if v == 'exclusiveMinimum' else '>='} {err.validator_value}"
    return clip(err.message)


def _run_label(doc: Mapping, path: list) -> str:
    if len(path) >= 2 and path[0] == "runs" and isinstance(path[1], int):
        try:
            name = doc["runs"][path[1]].get("name")
        except (AttributeError, IndexError, KeyError, TypeError):
            name = None
        rest = _entry_of(list(path[2:]))
        label = f"runs[{path[1]}]" + (f" ({name!r})" if isinstance(name, str) else "")
        return label + ("" if rest == "(top level)" else f" {rest}")
    return _entry_of(list(path))


def _param_specs():
    return {s.name: s for s in PARAM_SPECS}


def _check_parameters(where: str, params: Mapping[str, Any], specs) -> None:
    for k, v in params.items():
        if k not in specs:
            near = difflib.get_close_matches(k, specs, n=1)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise CampaignError(f"{where}: unknown parameter {k!r}{hint}; the model parameters "
                                f"are those of synchro_sim.PARAM_SPECS")
        s = specs[k]
        if s.is_choice or isinstance(v, str):
            try:
                s.check(v)
            except ValueError as exc:
                raise CampaignError(f"{where}: {exc}") from None
            continue
        if not (s.minimum <= float(v) <= s.maximum):
            raise CampaignError(f"{where}: parameter {k} = {v!r} {s.unit} is out of range "
                                f"[{s.minimum:g}, {s.maximum:g}] {s.unit}")


def _set_dotted(d: dict, dotted: str, value: float, where: str) -> None:
    keys = dotted.split(".")
    cur = d
    for k in keys[:-1]:
        nxt = cur.get(k)
        if nxt is None or isinstance(nxt, str):
            if isinstance(nxt, str):
                raise CampaignError(f"{where}: cannot sweep {dotted!r}: the profile is given as "
                                    f"the string {nxt!r}; write it as a mapping with 'kind'")
            nxt = {}
            cur[k] = nxt
        if not isinstance(nxt, dict):
            raise CampaignError(f"{where}: cannot sweep {dotted!r}: {k!r} is not a mapping")
        cur = nxt
    cur[keys[-1]] = value


def _fmt_value(v: float) -> str:
    return f"{v:g}".replace("+", "")


def validate_campaign_dict(doc: Any, *, source: str = "<campaign>",
                           base_dir: str | Path = ".") -> Campaign:
    """Validate a parsed campaign document and expand it into runs.

    Raises
    ------
    CampaignError
        ``"<source>: <entry>: <problem>"``.
    """
    if not isinstance(doc, dict):
        raise CampaignError(f"{source}: (top level): a campaign is a mapping with 'campaign' "
                            f"and 'runs', got {type(doc).__name__}")
    validator = jsonschema.Draft202012Validator(CAMPAIGN_SCHEMA)
    # the most specific error (deepest path: it names the entry best); of those, the first
    # by path, so the message does not depend on the validator's order
    err = min(validator.iter_errors(doc), default=None,
              key=lambda e: (-len(e.absolute_path), [str(p) for p in e.absolute_path]))
    if err is not None:
        raise CampaignError(f"{source}: {_run_label(doc, list(err.absolute_path))}: "
                            f"{_schema_problem(err)}")
    specs = _param_specs()
    defaults = doc.get("defaults", {})
    d_params = dict(defaults.get("parameters", {}))
    _check_parameters(f"{source}: defaults.parameters", d_params, specs)
    # the layout key (campaign, defaults, run) is the model parameter 'layout'
    for where, holder in ((f"{source}: layout", doc), (f"{source}: defaults.layout", defaults)):
        if "layout" in holder:
            _check_parameters(where, {"layout": holder["layout"]}, specs)
            d_params["layout"] = holder["layout"]
    d_end = dict(defaults.get("end", {}))
    d_reps = int(defaults.get("repetitions", 1))
    d_profile = defaults.get("profile")
    d_ctrl = defaults.get("controller")
    if d_profile is not None and d_ctrl is not None:
        raise CampaignError(f"{source}: defaults: give 'profile' or 'controller', not both")
    runs: list[RunSpec] = []
    names: dict[str, str] = {}
    for i, r in enumerate(doc["runs"]):
        where = f"{source}: runs[{i}] ({r['name']!r})"
        if "profile" in r and "controller" in r:
            raise CampaignError(f"{where}: give 'profile' or 'controller', not both")
        if "profile" in r or "controller" in r:
            profile, ctrl_d = r.get("profile"), r.get("controller")
        else:
            profile, ctrl_d = d_profile, d_ctrl
        if profile is None and ctrl_d is None:
            raise CampaignError(f"{where}: no profile (give 'profile' or 'controller' here or in defaults)")
        ctrl = None
        if ctrl_d is not None:
            ctrl = ControllerSpec(tuple(ctrl_d["command"]), float(ctrl_d.get("ready_timeout", 10.0)),
                                  float(ctrl_d.get("stop_timeout", 5.0)))
            swept = [k for k in r.get("sweep", {}) if k.startswith("profile.")]
            if swept:
                raise CampaignError(f"{where}: cannot sweep {swept[0]!r}: the run has a controller "
                                    f"command, not a profile")
        params = dict(d_params)
        own = dict(r.get("parameters", {}))
        _check_parameters(f"{where} parameters", own, specs)
        if "layout" in r:
            _check_parameters(f"{where} layout", {"layout": r["layout"]}, specs)
            if own.get("layout", r["layout"]) != r["layout"]:
                raise CampaignError(f"{where}: layout {r['layout']!r} and parameters.layout "
                                    f"{own['layout']!r} disagree")
            own["layout"] = r["layout"]
        params.update(own)
        end_d = dict(d_end)
        end_d.update(r.get("end", {}))
        end = EndCondition(tuple(end_d.get("stop_on", ("engaged", "clash"))),
                           float(end_d.get("timeout", 2.0)),
                           float(end_d["wall_timeout"]) if "wall_timeout" in end_d else None)
        reps = int(r.get("repetitions", d_reps))
        sweep = r.get("sweep", {})
        keys = list(sweep)
        combos = list(itertools.product(*(sweep[k] for k in keys))) if keys else [()]
        for combo in combos:
            prof = copy.deepcopy(profile)
            prm = dict(params)
            values = dict(zip(keys, (float(v) for v in combo)))
            for k, v in values.items():
                if k.startswith("parameters."):
                    pname = k[len("parameters."):]
                    _check_parameters(f"{where} sweep {k}", {pname: v}, specs)
                    prm[pname] = v
                else:
                    holder = {"profile": prof}
                    _set_dotted(holder, k, v, f"{where} sweep")
                    prof = holder["profile"]
            try:
                if ctrl is None:
                    make_profile(prof, base_dir=base_dir)   # built once here: refuse bad ones now
            except ValueError as exc:
                extra = f" (sweep {values})" if values else ""
                raise CampaignError(f"{where} profile{extra}: {exc}") from None
            try:
                Params.from_dict(prm)
            except ValueError as exc:
                raise CampaignError(f"{where} parameters: {exc}") from None
            suffix = "".join(f"_{k.split('.')[-1]}{_fmt_value(v)}" for k, v in values.items())
            for rep in range(1, reps + 1):
                name = r["name"] + suffix + (f"_r{rep:02d}" if reps > 1 else "")
                name = re.sub(r"[^A-Za-z0-9_.\-]", "_", name)
                if name in names:
                    raise CampaignError(f"{where}: run name {name!r} is also produced by "
                                        f"{names[name]}; names must be unique")
                names[name] = f"runs[{i}]"
                runs.append(RunSpec(name=name, entry=f"runs[{i}] ({r['name']!r})", profile=prof,
                                    parameters=prm, end=end, repetition=rep, repetitions=reps,
                                    sweep_values=values, base_dir=str(base_dir), controller=ctrl))
    camp = Campaign(name=doc["campaign"], path=None, mode=doc.get("mode", "lockstep"),
                    publish_rate=float(doc.get("publish_rate", 1000.0)),
                    description=doc.get("description", ""), runs=tuple(runs), source=doc,
                    control_rate=(float(doc["control_rate"]) if "control_rate" in doc else None))
    try:
        _ = camp.hold_ticks  # validates control_rate against publish_rate
    except ValueError as exc:
        raise CampaignError(f"{source}: control_rate: {exc}") from None
    return camp


def load_campaign(path: str | Path) -> Campaign:
    """Read and validate a campaign file (see the module docstring)."""
    p = Path(path)
    try:
        doc = load_yaml(p, "campaign file")
    except ValueError as exc:  # one line naming the file: size, aliases, syntax (line, column)
        raise CampaignError(str(exc)) from None
    c = validate_campaign_dict(doc, source=str(p), base_dir=p.parent)
    return Campaign(c.name, p, c.mode, c.publish_rate, c.description, c.runs, c.source, c.control_rate)
