"""ROS parameters of the simulation node, generated from declaration tables.

Model parameters come from :data:`synchro_sim.PARAM_SPECS`, the same table that
drives synchro_sim's YAML and validation, so the ROS side cannot disagree with
it: each becomes a ``double`` parameter whose descriptor carries the
description with the unit and a :class:`FloatingPointRange` (``layout``, a
string parameter, a ``string`` one whose descriptor lists its allowed values). The node's own
parameters (mode, rates, limits) are declared in :data:`NODE_PARAMS` below.

Model parameters take effect at the next reset (``/synchro/reset``); the
command limits (``shift_force_max``, ``command_timeout``) and
``exit_after_engaged`` take effect at once; the others (``mode``,
``publish_rate``, ``real_time_factor``, ``dt_max``, ``max_wall_time``, ...) are
read-only after start. An override of a name the node does not declare
(``-p sleeve_mas:=9.0``) is refused at start, with the closest declared name.
"""
from __future__ import annotations

import difflib
import math
import sys
from dataclasses import dataclass
from typing import Any, Iterable

from rcl_interfaces.msg import (FloatingPointRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)

from synchro_sim.params import PARAM_SPECS, SPEC_BY_NAME, Params
from synchro_sim.profiles import SHIFT_FORCE_MAX
from synchro_sim.stepper import DEFAULT_DT_MAX
from synchro_sim.yamlio import load_yaml
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from synchro_sim.profiles import hold_ticks as sim_hold_ticks

__all__ = ["NodeParam", "NODE_PARAMS", "MODES", "declare_all", "hold_ticks", "model_params_from",
           "validate_changes", "config_yaml", "check_params_files", "main"]

MODES = ("realtime", "scaled", "lockstep")


@dataclass(frozen=True)
class NodeParam:
    """A node (non-model) parameter: name, default, unit, range, mutability."""

    name: str
    default: Any
    unit: str
    minimum: float | None
    maximum: float | None
    description: str
    read_only: bool = False
    choices: tuple[str, ...] = ()

    def check(self, value: Any) -> Any:
        """Return the value or raise ``ValueError`` with the reason."""
        d = self.default
        if isinstance(d, bool):
            if not isinstance(value, bool):
                raise ValueError(f"parameter {self.name!r}: expected a bool, got {value!r}")
            return value
        if isinstance(d, str):
            if not isinstance(value, str) or (self.choices and value not in self.choices):
                raise ValueError(f"parameter {self.name!r} = {value!r}: expected one of "
                                 f"{', '.join(self.choices)}")
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"parameter {self.name!r}: expected a number in {self.unit}, "
                             f"got {value!r}")
        v = float(value)
        if not math.isfinite(v) or not (self.minimum <= v <= self.maximum):
            raise ValueError(f"parameter {self.name!r} = {value!r} {self.unit} is out of range "
                             f"[{self.minimum:g}, {self.maximum:g}] {self.unit}")
        return v


NODE_PARAMS: tuple[NodeParam, ...] = (
    NodeParam("mode", "realtime", "-", None, None,
              "realtime: paced by the wall clock; scaled: real_time_factor x wall speed, "
              "publishing /clock; lockstep: one tick per command, publishing /clock",
              read_only=True, choices=MODES),
    NodeParam("publish_rate", 1000.0, "Hz", 1.0, 10000.0,
              "tick rate: state messages per second of wall time (realtime, scaled); in lockstep "
              "the control period is 1/publish_rate of simulated time", read_only=True),
    NodeParam("real_time_factor", 1.0, "1", 0.01, 100.0,
              "simulated seconds per wall second in scaled mode (ignored otherwise)", read_only=True),
    NodeParam("command_timeout", 0.5, "s", 0.0, 3600.0,
              "watchdog: no valid command for this long -> shift force 0 N and diagnostics WARN "
              "(realtime, scaled); 0 disables it"),
    NodeParam("shift_force_max", SHIFT_FORCE_MAX, "N", 0.0, 1e6,
              "commands above this are clamped to it (counted); negative ones are clamped to 0"),
    NodeParam("dt_max", DEFAULT_DT_MAX, "s", 1e-7, 1e-2, "largest internal integration substep",
              read_only=True),
    NodeParam("diagnostics_rate", 1.0, "Hz", 0.1, 100.0, "rate of /diagnostics", read_only=True),
    NodeParam("spin_margin", 0.0, "s", 0.0, 0.01,
              "pacing: sleep to this long before each deadline, then busy-wait (0: sleep only)",
              read_only=True),
    NodeParam("realtime_priority", 0.0, "-", 0.0, 99.0,
              "SCHED_FIFO priority of the loop thread (needs the privilege; 0 keeps the normal "
              "scheduler). It protects the loop from CPU contention, not from wake-up latency",
              read_only=True),
    NodeParam("max_wall_time", 0.0, "s", 0.0, 1e7,
              "exit (code 0) after this much wall time; 0 runs until a signal", read_only=True),
    NodeParam("exit_after_engaged", False, "-", None, None,
              "exit (code 0) once the shift reached 'engaged' or 'clash'"),
    NodeParam("control_rate", 0.0, "Hz", 0.0, 10000.0,
              "lockstep: the controller's command rate; the node waits for one command every "
              "publish_rate / control_rate ticks (a whole number) and holds it in between, "
              "publishing every tick. 0 means publish_rate. Realtime, scaled: reported only",
              read_only=True),
    NodeParam("wait_for_command", True, "-", None, None,
              "realtime, scaled: a run (node start, every reset) begins at the first valid "
              "command; until then the initial state goes out stamped 0 at publish_rate. "
              "false: the run's time starts at once (free-running start)", read_only=True),
    NodeParam("owner_check_wait", 1.0, "s", 0.0, 30.0,
              "at start, look this long for another node publishing joint_states in this "
              "namespace and refuse to start (exit 2) if there is one; 0 skips the check",
              read_only=True),
    NodeParam("wait_for_peers", True, "-", None, None,
              "lockstep: publish tick 0 only once a joint_states subscriber and a shift_force "
              "publisher are matched (a tick sent to nobody would stall the run)", read_only=True),
)
NODE_BY_NAME = {p.name: p for p in NODE_PARAMS}


def _model_descriptor(spec) -> ParameterDescriptor:
    if spec.is_choice:  # a string parameter (layout)
        return ParameterDescriptor(
            name=spec.name, type=ParameterType.PARAMETER_STRING, description=spec.description,
            additional_constraints="one of: " + ", ".join(spec.choices) + "; takes effect at the next reset")
    return ParameterDescriptor(
        name=spec.name,
        type=ParameterType.PARAMETER_DOUBLE,
        description=f"{spec.description} [{spec.unit}]",
        additional_constraints=f"{spec.minimum:g} <= {spec.name} <= {spec.maximum:g} {spec.unit}; "
                               "takes effect at the next reset",
        floating_point_range=[FloatingPointRange(from_value=float(spec.minimum),
                                                 to_value=float(spec.maximum), step=0.0)],
    )


def _node_descriptor(p: NodeParam) -> ParameterDescriptor:
    d = ParameterDescriptor(name=p.name, description=f"{p.description} [{p.unit}]",
                            read_only=p.read_only)
    if isinstance(p.default, bool):
        d.type = ParameterType.PARAMETER_BOOL
    elif isinstance(p.default, str):
        d.type = ParameterType.PARAMETER_STRING
        d.additional_constraints = "one of: " + ", ".join(p.choices)
    else:
        d.type = ParameterType.PARAMETER_DOUBLE
        d.floating_point_range = [FloatingPointRange(from_value=float(p.minimum),
                                                     to_value=float(p.maximum), step=0.0)]
    return d


def declare_all(node) -> None:
    """Declare every model and node parameter on ``node`` (overrides applied by rclpy).

    Raises ``ValueError`` with the reason when an override is invalid (wrong
    type, out of range, or inconsistent with the other model parameters) or
    names a parameter that is not declared (with a "did you mean" hint).
    """
    items = [(s.name, s.default if s.is_choice else float(s.default), _model_descriptor(s)) for s in PARAM_SPECS]
    items += [(p.name, p.default, _node_descriptor(p)) for p in NODE_PARAMS]
    for name, default, desc in items:
        try:
            node.declare_parameter(name, default, desc)
        except InvalidParameterTypeException as exc:
            raise ValueError(f"parameter {name!r}: {exc} (write floats with a decimal point)") from None
        except InvalidParameterValueException as exc:
            raise ValueError(f"parameter {name!r}: {exc}") from None
    unknown = sorted(n for n in _overrides(node) if not node.has_parameter(n))
    if unknown:
        declared = sorted(node.get_parameters_by_prefix(""))
        parts = []
        for n in unknown:
            near = difflib.get_close_matches(n, declared, n=1)
            parts.append(f"{n!r}" + (f" (did you mean {near[0]!r}?)" if near else ""))
        raise ValueError(f"unknown parameter{'s' if len(unknown) > 1 else ''} "
                         f"{', '.join(parts)}; `python -m synchro_sim_node.params_ros` lists them")
    for p in NODE_PARAMS:
        p.check(node.get_parameter(p.name).value)
    hold_ticks(node.get_parameter("publish_rate").value, node.get_parameter("control_rate").value)
    model_params_from(node)  # cross-field relations


def hold_ticks(publish_rate: float, control_rate: float) -> int:
    """Ticks per command, ``publish_rate / control_rate`` (``control_rate`` 0: 1).

    ``ValueError`` naming ``control_rate`` when it does not divide ``publish_rate``.
    """
    if control_rate == 0.0:
        return 1

    try:
        return sim_hold_ticks(publish_rate, control_rate)
    except ValueError as exc:
        raise ValueError(f"parameter 'control_rate' = {control_rate!r} Hz: {exc}") from None


def _overrides(node) -> list[str]:
    """Names given to this node with ``-p`` or ``--params-file`` (rclpy keeps them privately)."""
    return list(getattr(node, "_parameter_overrides", {}) or {})


def model_params_from(node, changes: Iterable = ()) -> Params:
    """The node's model parameters as :class:`Params`, with ``changes`` applied."""
    values = {s.name: node.get_parameter(s.name).value for s in PARAM_SPECS}
    for param in changes:
        if param.name in SPEC_BY_NAME:
            values[param.name] = param.value
    return Params.from_dict(values)


def validate_changes(node, params: list) -> SetParametersResult:
    """``add_on_set_parameters_callback`` body: refuse invalid values with the reason."""
    try:
        for param in params:
            if param.name in NODE_BY_NAME:
                NODE_BY_NAME[param.name].check(param.value)
            elif param.name in SPEC_BY_NAME:
                SPEC_BY_NAME[param.name].check(param.value)
        if any(p.name in SPEC_BY_NAME for p in params):
            model_params_from(node, params)
    except ValueError as exc:
        return SetParametersResult(successful=False, reason=str(exc))
    return SetParametersResult(successful=True)


def check_params_files(argv: Iterable[str]) -> list[str]:
    """Check every ``--params-file F`` of a ROS command line before ``rclpy.init`` reads it.

    rcl would refuse a broken file with a traceback; this gives one line
    naming the file (and line and column for a syntax error) and holds the
    files to the limits of :func:`synchro_sim.yamlio.load_yaml`. rcl does not
    support YAML aliases, so none is allowed. Returns the files checked;
    raises ``ValueError``.
    """
    args = list(argv)
    files, in_ros = [], False
    for i, a in enumerate(args):
        if a == "--ros-args":
            in_ros = True
        elif a == "--":
            in_ros = False
        elif in_ros and a == "--params-file" and i + 1 < len(args):
            files.append(args[i + 1])
    for f in files:
        load_yaml(f, "params file", max_aliases=0)
    return files


def _yaml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return v
    # "3e-06" is a string to YAML 1.1 readers (PyYAML); "3.0e-06" is a float to every reader.
    r = repr(float(v))
    mantissa, e, exponent = r.partition("e")
    if "." not in mantissa:
        mantissa += ".0"
    return mantissa + e + exponent


def config_yaml() -> str:
    """The shipped ``config/synchro_sim_node.yaml``: every parameter at its default."""
    lines = ["# Parameters of synchro_sim_node (generated by `python -m synchro_sim_node.params_ros`).",
             "# Load with: --ros-args --params-file <this file>. Units and ranges: see the",
             "# parameter descriptors; model parameters follow synchro_sim.PARAM_SPECS.",
             "/**:", "  ros__parameters:", "    # node"]
    for p in NODE_PARAMS:
        lines.append(f"    {p.name}: {_yaml_value(p.default)}  # {p.unit}")
    lines.append("    # model (SI units)")
    for s in PARAM_SPECS:
        lines.append(f"    {s.name}: {_yaml_value(s.default)}  # {s.unit}")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    """Print the params file (``--write PATH`` writes it)."""
    argv = sys.argv[1:] if argv is None else argv
    text = config_yaml()
    if len(argv) == 2 and argv[0] == "--write":
        with open(argv[1], "w") as fh:
            fh.write(text)
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
