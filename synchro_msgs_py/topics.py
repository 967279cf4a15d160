"""Topic and service names of the simulation node, with their types and meaning.

Names are *relative* (no leading slash) so that a ``--ros-args -r __ns:=/other``
or a remapping moves them; the node is started in the :data:`NAMESPACE`
namespace, so by default they resolve to ``/synchro/<name>``. ``/diagnostics``
and ``/clock`` are absolute because ROS tools look for them there.

Importing this module does not import rclpy: message classes are resolved on
first use of :attr:`TopicSpec.msg_class`.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass
from functools import lru_cache

from .schemas import split_type_name

#: Namespace the node runs in by default.
NAMESPACE = "synchro"

#: In: axial shift force command, std_msgs/Float64, N.
SHIFT_FORCE = "shift_force"
#: Out: the five coordinates by name, sensor_msgs/JointState.
JOINT_STATES = "joint_states"
#: Out: current sub-phase label, std_msgs/String, latched.
PHASE = "phase"
#: Out: fixed-order vector of internal quantities, std_msgs/Float64MultiArray.
INTERNAL = "internal"
#: Out: the internal quantities by name on simulation time, sensor_msgs/JointState.
INTERNAL_NAMED = "internal_named"
#: Out: node health, diagnostic_msgs/DiagnosticArray (absolute name).
DIAGNOSTICS = "/diagnostics"
#: Out: simulation time when not paced by the wall clock, rosgraph_msgs/Clock (absolute name).
CLOCK = "/clock"
#: Out: the number of the current run (the reset count), std_msgs/UInt32, latched.
RUN = "run"
#: Service: back to the initial conditions, std_srvs/Trigger.
RESET = "reset"

#: Direction seen from the simulation node.
IN = "in"
OUT = "out"


def _import_interface(type_name: str):
    """``"pkg/msg/Type"`` -> the generated Python class (imports rclpy's bindings)."""
    pkg, kind, name = split_type_name(type_name)
    module = importlib.import_module(f"{pkg}.{kind}")
    return getattr(module, name)


@dataclass(frozen=True)
class TopicSpec:
    """One row of the interface table (``docs/interface.md`` mirrors :data:`TOPICS`).

    Attributes
    ----------
    name : str
        Topic name, relative unless it starts with ``/``.
    type : str
        Full interface type name, e.g. ``"sensor_msgs/msg/JointState"``.
    direction : str
        ``"in"`` (the node subscribes) or ``"out"`` (the node publishes).
    qos : str
        Key of the QoS profile in :data:`synchro_msgs_py.qos.QOS_SPECS`.
    rate : str
        When it is published.
    units : str
        Units of the payload.
    meaning : str
        What it carries.
    role : str
        How the tools refer to it (``"command"``, ``"state"``, ``"phase"``, ...).
    required : bool
        A recorded run must have it (the bag tools refuse a bag without it).
    """

    name: str
    type: str
    direction: str
    qos: str
    rate: str
    units: str
    meaning: str
    role: str = ""
    required: bool = False

    @property
    def leaf(self) -> str:
        """Last component of the name: how a bag topic in any namespace is matched."""
        return self.name.rsplit("/", 1)[-1]

    @property
    def msg_class(self):
        """The generated rclpy message class (imported on first use)."""
        return _import_interface(self.type)

    @property
    def short_type(self) -> str:
        """``pkg/Type`` form, as ROS 1 style tools and ``.msg`` fields spell it."""
        pkg, _kind, name = split_type_name(self.type)
        return f"{pkg}/{name}"

    def resolved(self, namespace: str = NAMESPACE) -> str:
        """Full name of the topic under ``namespace`` (see :func:`resolve`)."""
        return resolve(self.name, namespace)


@dataclass(frozen=True)
class ServiceSpec:
    """A service the node offers."""

    name: str
    type: str
    meaning: str

    @property
    def srv_class(self):
        """The generated rclpy service class (imported on first use)."""
        return _import_interface(self.type)

    def resolved(self, namespace: str = NAMESPACE) -> str:
        return resolve(self.name, namespace)


TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec(
        SHIFT_FORCE, "std_msgs/msg/Float64", IN, "command",
        "as the controller sends it (lockstep: exactly one per tick)", "N",
        "axial shift force on the sleeve; the node refuses non-finite values and clamps "
        "out-of-range ones (counted in diagnostics) and holds the last valid command",
        role="command", required=True,
    ),
    TopicSpec(
        JOINT_STATES, "sensor_msgs/msg/JointState", OUT, "state",
        "publish_rate (default 1000 Hz)", "m, rad; m/s, rad/s; N, N m",
        "the five coordinates by name (JOINT_NAMES order): position, velocity, and effort = "
        "the applied generalized force; header.stamp = simulation time",
        role="state", required=True,
    ),
    TopicSpec(
        PHASE, "std_msgs/msg/String", OUT, "phase",
        "on every change (latched)", "-",
        "current sub-phase as the paper's label (1a .. 4), then 'engaged' or 'clash'",
        role="phase", required=False,
    ),
    TopicSpec(
        INTERNAL, "std_msgs/msg/Float64MultiArray", OUT, "state",
        "with every joint_states message", "SI, see INTERNAL_FIELDS",
        "internal quantities in the fixed INTERNAL_FIELDS order (labels in layout.dim[0].label)",
        role="internal", required=False,
    ),
    TopicSpec(
        INTERNAL_NAMED, "sensor_msgs/msg/JointState", OUT, "state",
        "with every joint_states message", "SI, see INTERNAL_NAMED_UNITS",
        "the internal vector by name for viewers: name = INTERNAL_NAMED_FIELDS (INTERNAL_FIELDS, "
        "then shift_force_command, the command as received), position = their values, velocity "
        "and effort empty; header.stamp = simulation time, header.frame_id = the run marker",
        role="internal_named", required=False,
    ),
    TopicSpec(
        DIAGNOSTICS, "diagnostic_msgs/msg/DiagnosticArray", OUT, "diagnostics",
        "1 Hz", "text values, unit in the key name",
        "mode, real-time factor, loop period p50/p99/max, missed ticks, commands received and "
        "refused, watchdog state, t_sync once known",
        role="diagnostics", required=False,
    ),
    TopicSpec(
        CLOCK, "rosgraph_msgs/msg/Clock", OUT, "clock",
        "every tick in scaled and lockstep modes (not in realtime)", "s, ns",
        "simulation time, for nodes run with use_sim_time:=true",
        role="clock", required=False,
    ),
    TopicSpec(
        RUN, "std_msgs/msg/UInt32", OUT, "run",
        "when a run begins: at start and at every reset (latched)", "-",
        "number of the current run (0 from node start, +1 at every successful reset), published "
        "before any state of the run; joint_states carry it in header.frame_id (run_NNNNNN)",
    ),
)

SERVICES: tuple[ServiceSpec, ...] = (
    ServiceSpec(
        RESET, "std_srvs/srv/Trigger",
        "back to the initial conditions, applying any parameters changed since; "
        "success=false with the reason in message if it cannot",
    ),
)

_BY_NAME = {spec.name: spec for spec in TOPICS}


def topic_spec(name: str) -> TopicSpec:
    """Row of :data:`TOPICS` for a relative (or absolute, for /diagnostics, /clock) name.

    A name resolved under a namespace (``/synchro/joint_states``) is accepted too.
    """
    spec = _BY_NAME.get(name)
    if spec is None and name.startswith("/"):
        rel = _BY_NAME.get(name.rsplit("/", 1)[-1])
        if rel is not None and not rel.name.startswith("/"):
            spec = rel
    if spec is None:
        raise KeyError(f"unknown topic {name!r}; known: {', '.join(_BY_NAME)}")
    return spec


@lru_cache(maxsize=64)
def resolve(name: str, namespace: str = NAMESPACE) -> str:
    """Full name of ``name`` as a node in ``namespace`` resolves it.

    Absolute names (leading ``/``) are returned unchanged; relative ones are
    put under ``/<namespace>``. ``namespace`` may be given with or without
    the leading slash, and ``""`` or ``"/"`` means the root.

    Examples
    --------
    >>> resolve("joint_states")
    '/synchro/joint_states'
    >>> resolve("/clock", "robot1")
    '/clock'
    >>> resolve("phase", "/bench/synchro")
    '/bench/synchro/phase'
    """
    if not name:
        raise ValueError("empty topic name")
    if name.startswith("~"):
        raise ValueError(f"private names are not used by this contract: {name!r}")
    if name.startswith("/"):
        return name
    ns = namespace.strip("/")
    return f"/{ns}/{name}" if ns else f"/{name}"
