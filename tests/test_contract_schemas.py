"""ros2msg schema text and type hashes: parsed by independent readers, and true to the wire."""
from __future__ import annotations

import re

import pytest
from mcap.records import Schema
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from synchro_msgs_py import TOPICS, schemas
from synchro_msgs_py.schemas import SEPARATOR, ros2msg_schema, type_hash
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension, String

TYPES = [
    "sensor_msgs/msg/JointState",
    "std_msgs/msg/Float64",
    "std_msgs/msg/String",
    "std_msgs/msg/Float64MultiArray",
    "diagnostic_msgs/msg/DiagnosticArray",
    "rosgraph_msgs/msg/Clock",
]

# Dependency headers rosbag2 writes for each type: depth first, each file's
# dependencies in sorted order, every type once.
EXPECTED_DEPS = {
    "sensor_msgs/msg/JointState": ["std_msgs/Header", "builtin_interfaces/Time"],
    "std_msgs/msg/Float64": [],
    "std_msgs/msg/String": [],
    "std_msgs/msg/Float64MultiArray": ["std_msgs/MultiArrayLayout", "std_msgs/MultiArrayDimension"],
    "diagnostic_msgs/msg/DiagnosticArray": [
        "diagnostic_msgs/DiagnosticStatus", "diagnostic_msgs/KeyValue",
        "std_msgs/Header", "builtin_interfaces/Time",
    ],
    "rosgraph_msgs/msg/Clock": ["builtin_interfaces/Time"],
}


def split_sections(text: str) -> list[tuple[str, str]]:
    """(type name, .msg text) of every section, as MCAP readers split a ros2msg schema."""
    parts = text.split("\n" + SEPARATOR + "\n")
    out = [("", parts[0])]
    for part in parts[1:]:
        header, _, body = part.partition("\n")
        assert header.startswith("MSG: "), header
        out.append((header[len("MSG: "):], body))
    return out


def typestore_from_schema(type_name: str):
    store = get_typestore(Stores.EMPTY)
    types = {}
    for name, body in split_sections(ros2msg_schema(type_name)):
        name = name or type_name
        pkg, kind, short = schemas.split_type_name(name)
        types.update(get_types_from_msg(body, f"{pkg}/{kind}/{short}"))
    store.register(types)
    return store


@pytest.mark.parametrize("type_name", TYPES)
def test_layout_matches_rosbag2(type_name):
    text = ros2msg_schema(type_name)
    sections = split_sections(text)
    assert [name for name, _ in sections[1:]] == EXPECTED_DEPS[type_name]
    # Root first, verbatim; each dependency verbatim after its two header lines.
    # Every file verbatim: the split removes exactly the "\n" rosbag2 adds before a separator.
    assert sections[0][1] == schemas.msg_text(type_name)
    for name, body in sections[1:]:
        assert body == schemas.msg_text(name)
    assert text.count(SEPARATOR) == len(EXPECTED_DEPS[type_name])
    assert all(len(line) == 80 for line in text.splitlines() if set(line) == {"="})
    expected = schemas.msg_text(type_name) + "".join(
        f"\n{SEPARATOR}\nMSG: {dep}\n{schemas.msg_text(dep)}" for dep in EXPECTED_DEPS[type_name])
    assert text == expected


@pytest.mark.parametrize("type_name", TYPES)
def test_schema_parses_with_rosbags(type_name):
    store = typestore_from_schema(type_name)
    assert type_name in store.fielddefs
    for dep in EXPECTED_DEPS[type_name]:
        pkg, kind, short = schemas.split_type_name(dep)
        assert f"{pkg}/{kind}/{short}" in store.fielddefs


def _sample(type_name):

    if type_name.endswith("JointState"):
        m = JointState()
        m.header.stamp = Time(sec=12, nanosec=345_678_901)
        m.header.frame_id = "synchro"
        m.name = ["a", "bb", "ccc"]
        m.position = [1.5, -2.25, 3e-9]
        m.velocity = [0.0, 1.0, -1.0]
        m.effort = [10.0, 20.0, 30.0]
        return m
    if type_name.endswith("Float64MultiArray"):
        m = Float64MultiArray()
        m.layout.dim = [MultiArrayDimension(label="x,y,z", size=3, stride=3)]
        m.data = [1.0, 2.0, 3.0]
        return m
    if type_name.endswith("Float64"):
        return Float64(data=-123.456)
    if type_name.endswith("String"):
        return String(data="3a")
    if type_name.endswith("DiagnosticArray"):
        m = DiagnosticArray()
        m.header.stamp = Time(sec=1, nanosec=2)
        m.status = [DiagnosticStatus(level=DiagnosticStatus.WARN, name="synchro: loop", message="late",
                                     hardware_id="sim", values=[KeyValue(key="p99_ms", value="1.3")])]
        return m
    if type_name.endswith("Clock"):
        return Clock(clock=Time(sec=7, nanosec=999_999_999))
    raise AssertionError(type_name)


def _flat(obj):
    """Field values of an rclpy message, a rosbags message or a SimpleNamespace, as plain data."""
    if isinstance(obj, bytes) and len(obj) == 1:  # rclpy's 'byte' fields
        return obj[0]
    if isinstance(obj, (str, bytes, int, float, bool)):
        return obj
    if isinstance(obj, (list, tuple)) or hasattr(obj, "__array__") or type(obj).__name__ == "array":
        return [_flat(v) for v in obj]
    names = [n.lstrip("_") for n in getattr(obj, "__slots__", ())] or list(vars(obj))
    return {n: _flat(getattr(obj, n)) for n in names
            if n != "check_fields" and not n.startswith("_") and not n.isupper()}  # skip constants


@pytest.mark.parametrize("type_name", TYPES)
def test_schema_describes_the_wire(type_name):
    """Codecs built from our schema text alone agree with rclpy's own type support, both ways."""
    msg = _sample(type_name)
    text = ros2msg_schema(type_name)
    # rclpy's serialize_message pads its buffer; mcap_ros2 reads the leading message.
    decode = DecoderFactory().decoder_for(
        "cdr", Schema(id=1, name=type_name, encoding="ros2msg", data=text.encode()))
    assert _flat(decode(serialize_message(msg))) == _flat(msg)

    # Exact CDR from mcap_ros2's encoder (schema text only) is what rclpy and rosbags read.
    exact = serialize_dynamic(type_name, text)[type_name](_flat(msg))
    assert deserialize_message(exact, type(msg)) == msg
    store = typestore_from_schema(type_name)
    rb_msg = store.deserialize_cdr(exact, type_name)
    assert _flat(rb_msg) == _flat(msg)
    assert bytes(store.serialize_cdr(rb_msg, type_name)) == bytes(exact)


@pytest.mark.parametrize("spec", TOPICS, ids=lambda s: s.name)
def test_type_hash_form_and_cache(spec):
    h = type_hash(spec.type)
    assert re.fullmatch(r"RIHS01_[0-9a-f]{64}", h)
    assert type_hash(spec.type) is h
    assert ros2msg_schema(spec.type) is ros2msg_schema(spec.type)


def test_short_and_full_type_names_agree():
    assert ros2msg_schema("std_msgs/Float64") == ros2msg_schema("std_msgs/msg/Float64")
    assert type_hash("std_msgs/Float64") == type_hash("std_msgs/msg/Float64")
    assert type_hash("std_srvs/srv/Trigger").startswith("RIHS01_")


def test_unknown_types_fail_clearly():
    with pytest.raises(schemas.DefinitionNotFoundError, match="no_such_pkg"):
        ros2msg_schema("no_such_pkg/msg/Thing")
    with pytest.raises(schemas.DefinitionNotFoundError, match="NoSuchType"):
        ros2msg_schema("std_msgs/msg/NoSuchType")
    with pytest.raises(ValueError):
        ros2msg_schema("not a type")


def test_dependency_scan_follows_rosbag2_rules():
    text = "# comment Header h\nHeader header\nfoo_msgs/Bar[3] bars\nuint8 X=1\nstring<=5 s\nBaz[<=2] b\n"
    assert schemas.msg_dependencies(text, "pkg") == ["foo_msgs/Bar", "pkg/Baz", "pkg/Header"]
