"""The ROS 2 topic contract of the synchronizer simulation node.

One place for what the node, its test clients, the recorder and the bag tools
must agree on: topic names (relative, under :data:`NAMESPACE`), message types
(common_interfaces only), QoS, joint names and order, phase codes, the field
order of the internal vector, the conversions between ``synchro_sim`` state
and messages, and the rosbag2 ``ros2msg`` schema text and type hash of every
type. The rosbag2 MCAP format itself is the subpackage :mod:`synchro_msgs_py.bag`. ``docs/interface.md`` shows the same as tables.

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
``internal``       INTERNAL_FIELDS, INTERNAL_INDEX, INTERNAL_LABEL,
                   INTERNAL_NAMED_FIELDS (the internal_named topic)
``conversions``    message <-> synchro_sim state, times in integer ns
``schemas``        ros2msg_schema, type_hash, schema_and_hash, SCHEMA_ENCODING
``side_channels``  reset reply (ResetReply, parse_reset_reply), diagnostics name
                   and keys, PARENT_PID_ENV
``provenance``     package_versions (what a run's manifest records)
``bag``            the rosbag2 MCAP format: writer, reader, CDR, QoS, recovery
``runs``           run markers: run_frame_id, run_of_frame_id
``wire``           exact CDR bytes of the per-tick messages (JointStateWire,
                   InternalWire, NamedValuesWire, clock_bytes)
=================  ==========================================================
"""
from __future__ import annotations

from synchro_msgs_py.lazy import lazy_exports

_EXPORTS: dict[str, tuple[str, ...]] = {
    "topics": (
        "NAMESPACE", "SHIFT_FORCE", "JOINT_STATES", "PHASE", "INTERNAL", "INTERNAL_NAMED", "DIAGNOSTICS", "CLOCK",
        "RUN", "RESET", "IN", "OUT", "TopicSpec", "ServiceSpec", "TOPICS", "SERVICES", "topic_spec", "resolve",
    ),
    "qos": (
        "QosSpec", "QOS_SPECS", "COMMAND_QOS", "STATE_QOS", "PHASE_QOS", "DIAGNOSTICS_QOS", "CLOCK_QOS",
        "RUN_QOS", "qos_spec", "qos_profile", "qos_profile_dict", "offered_profile", "offered_qos_profiles_yaml",
    ),
    "joints": (
        "JOINT_NAMES", "JOINT_UNITS", "JOINT_VELOCITY_UNITS", "JOINT_EFFORT_UNITS", "JOINT_INDEX",
        "COORDINATE_NAMES", "NUM_JOINTS",
    ),
    "phases": (
        "PHASES", "PHASE_CODES", "PHASE_NAMES", "PHASE_LABELS", "ENGAGED", "CLASH", "ALL_PHASES",
        "TERMINAL", "RELEASE", "POST_SYNC", "phase_code", "phase_label",
    ),
    "internal": (
        "INTERNAL_FIELDS", "INTERNAL_UNITS", "INTERNAL_MEANINGS", "INTERNAL_INDEX", "INTERNAL_LABEL",
        "LAMBDA_FIELDS", "THERMAL_FIELDS", "NUM_INTERNAL", "SHIFT_FORCE_COMMAND", "INTERNAL_NAMED_FIELDS", "INTERNAL_NAMED_UNITS",
        "INTERNAL_NAMED_MEANINGS", "NUM_INTERNAL_NAMED",
    ),
    "conversions": (
        "ns_to_time", "time_to_ns", "clock_from_ns", "phase_msg", "force_msg",
        "joint_state_from_outputs", "internal_values", "internal_from_outputs", "internal_fields_of",
        "internal_to_dict", "joint_arrays", "observation_from_messages", "internal_named_msg",
        "internal_named_to_dict",
    ),
    "discovery": ("default_to_localhost", "DISCOVERY_ENV"),
    "side_channels": (
        "PARENT_PID_ENV", "DIAGNOSTIC_NAME", "DIAGNOSTIC_KEYS", "ResetReply", "parse_reset_reply",
        "reset_reply_text", "node_status_values",
    ),
    "runs": ("RUN_FRAME_PREFIX", "run_frame_id", "run_of_frame_id"),
    "wire": ("JointStateWire", "InternalWire", "NamedValuesWire", "clock_bytes", "cdr_template"),
    "schemas": (
        "ros2msg_schema", "ros2msg_schema_bytes", "type_hash", "full_type_name", "msg_text",
        "package_share_directory", "DefinitionNotFoundError", "SCHEMA_ENCODING", "schema_and_hash",
    ),
}
__all__, __getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, globals())
