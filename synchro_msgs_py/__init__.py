"""The ROS 2 topic contract of the synchronizer simulation node.

One place for what the node, its test clients, the recorder and the bag tools
must agree on: topic names (relative, under :data:`NAMESPACE`), message types
(common_interfaces only), QoS, joint names and order, phase codes, the field
order of the internal vector, the conversions between ``synchro_sim`` state
and messages, and the rosbag2 ``ros2msg`` schema text and type hash of every
type. ``docs/interface.md`` shows the same as tables.

Submodules are imported on first use of one of their names, so
``import synchro_msgs_py`` itself is cheap: rclpy's message bindings load only
with the conversions or a QoS profile object, and ``synchro_sim`` only with the
phase or internal-vector names.

=================  ==========================================================
module             contents
=================  ==========================================================
``topics``         NAMESPACE, topic/service names, TOPICS, SERVICES, resolve
``qos``            QOS_SPECS, COMMAND_QOS .. CLOCK_QOS, qos_profile,
                   offered_qos_profiles_yaml
``joints``         JOINT_NAMES and their units
``phases``         PHASES, PHASE_CODES, PHASE_NAMES, PHASE_LABELS
``internal``       INTERNAL_FIELDS, INTERNAL_INDEX, INTERNAL_LABEL
``conversions``    message <-> synchro_sim state, times in integer ns
``schemas``        ros2msg_schema, type_hash
=================  ==========================================================
"""
from __future__ import annotations

import importlib

_EXPORTS: dict[str, tuple[str, ...]] = {
    "topics": (
        "NAMESPACE", "SHIFT_FORCE", "JOINT_STATES", "PHASE", "INTERNAL", "DIAGNOSTICS", "CLOCK",
        "RESET", "IN", "OUT", "TopicSpec", "ServiceSpec", "TOPICS", "SERVICES", "topic_spec", "resolve",
    ),
    "qos": (
        "QosSpec", "QOS_SPECS", "COMMAND_QOS", "STATE_QOS", "PHASE_QOS", "DIAGNOSTICS_QOS", "CLOCK_QOS",
        "qos_spec", "qos_profile", "qos_profile_dict", "offered_qos_profiles_yaml",
    ),
    "joints": (
        "JOINT_NAMES", "JOINT_UNITS", "JOINT_VELOCITY_UNITS", "JOINT_EFFORT_UNITS", "JOINT_INDEX",
        "COORDINATE_NAMES", "NUM_JOINTS",
    ),
    "phases": (
        "PHASES", "PHASE_CODES", "PHASE_NAMES", "PHASE_LABELS", "ENGAGED", "CLASH", "ALL_PHASES",
        "phase_code", "phase_label",
    ),
    "internal": (
        "INTERNAL_FIELDS", "INTERNAL_UNITS", "INTERNAL_MEANINGS", "INTERNAL_INDEX", "INTERNAL_LABEL",
        "LAMBDA_FIELDS", "THERMAL_FIELDS", "NUM_INTERNAL",
    ),
    "conversions": (
        "ns_to_time", "time_to_ns", "clock_from_ns", "phase_msg", "force_msg",
        "joint_state_from_outputs", "internal_values", "internal_from_outputs", "internal_fields_of",
        "internal_to_dict", "joint_arrays", "observation_from_messages",
    ),
    "discovery": ("default_to_localhost", "DISCOVERY_ENV"),
    "schemas": (
        "ros2msg_schema", "ros2msg_schema_bytes", "type_hash", "full_type_name", "msg_text",
        "package_share_directory", "DefinitionNotFoundError", "SCHEMA_ENCODING",
    ),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}

__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
