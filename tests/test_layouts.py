"""The viewer layouts (Foxglove JSON, PlotJuggler XML) name only what the topic contract has.

Every topic a layout names must be in the contract's topic table
(``synchro_msgs_py.topics.TOPICS``, resolved under the default namespace),
and every field path must exist in that topic's message definition, walked
through the generated rclpy classes (``get_fields_and_field_types``). Array
indices and JointState-style element names must be within the names the
contract publishes for that topic. Every series is plotted on a header
stamp (simulation time), so everything lines up; the internal quantities come
from ``internal_named`` (the contract's names, one value per name), and a
Foxglove series of a name/value topic, which Foxglove can only index, is
labelled with the contract's name at that index. The checks are generic: a
stamped topic added to the contract is checked the same way.
"""
from __future__ import annotations

import importlib
import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from synchro_msgs_py import topics as contract
from synchro_msgs_py.internal import INTERNAL_NAMED_FIELDS
from synchro_msgs_py.joints import JOINT_NAMES
from synchro_msgs_py.phases import PHASE_CODES

LAYOUTS = Path(__file__).resolve().parents[1] / "ros_ws" / "src" / "synchro_bag" / "layouts"
FOXGLOVE = LAYOUTS / "synchro_foxglove.json"
PLOTJUGGLER = LAYOUTS / "synchro_plotjuggler.xml"

TOPICS = {spec.resolved(): spec for spec in contract.TOPICS}
# element names the contract publishes, by topic (the order is the array order)
NAMED = contract.resolve(contract.INTERNAL_NAMED)
NAMES = {contract.resolve(contract.JOINT_STATES): JOINT_NAMES, NAMED: INTERNAL_NAMED_FIELDS}
ANY_NAMES = tuple(n for names in NAMES.values() for n in names)
_TOKEN = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[[^\]]*\])*)$")


def _msg_class(type_name: str):
    """``pkg/msg/Type`` or ``pkg/Type`` (as get_fields_and_field_types spells nested types)."""
    parts = type_name.split("/")
    pkg, name = parts[0], parts[-1]
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _element(field_type: str) -> tuple[str, bool]:
    """(element type, is an array) of a field type such as ``sequence<double>`` or ``double[3]``."""
    m = re.fullmatch(r"sequence<([^,>]+)(?:, \d+)?>", field_type)
    if m:
        return m.group(1), True
    m = re.fullmatch(r"(.+)\[\d*\]", field_type)
    if m:
        return m.group(1), True
    return field_type, False


def _is_message(type_name: str) -> bool:
    return "/" in type_name


def _has_header(topic: str) -> bool:
    return "header" in TOPICS[topic].msg_class.get_fields_and_field_types()


def check_field_path(topic: str, fields: list[str]) -> None:
    """Walk ``fields`` (tokens like ``position[2]``, ``header``, ``stamp``) through the topic's type."""
    assert topic in TOPICS, f"{topic} is not a topic of the contract ({', '.join(sorted(TOPICS))})"
    cls = TOPICS[topic].msg_class
    for k, token in enumerate(fields):
        m = _TOKEN.match(token)
        assert m, f"{topic}: cannot read field {token!r}"
        name, index = m.group(1), m.group(2)
        assert cls is not None, f"{topic}: {'.'.join(fields[:k])} is not a message, has no field {name!r}"
        types = cls.get_fields_and_field_types()
        assert name in types, f"{topic}: {cls.__name__} has no field {name!r} (has {', '.join(types)})"
        elem, is_array = _element(types[name])
        if index:
            assert is_array, f"{topic}: {name} is not an array, cannot index it with {index}"
            i = index.strip("[]")
            assert i.isdigit(), f"{topic}: {name}{index}: only plain indices are used"
            bound = len(NAMES.get(topic, ANY_NAMES))
            assert int(i) < bound, f"{topic}: {name}[{i}] is beyond the {bound} elements the contract publishes"
        cls = _msg_class(elem) if _is_message(elem) else None
        if is_array and not index and k < len(fields) - 1:
            raise AssertionError(f"{topic}: {name} is an array; index it before {fields[k + 1]!r}")


# ---------------------------------------------------------------------------------------------- Foxglove
def _foxglove_paths(layout: dict) -> list[dict]:
    out = []
    for panel, cfg in layout["configById"].items():
        for p in cfg.get("paths", []):
            out.append({"panel": panel, **p})
        x = cfg.get("xAxisPath")
        if isinstance(x, dict) and x.get("value"):
            out.append({"panel": panel, **x})
    return out


def _panel_ids(node, config: dict) -> list[str]:
    """Panel ids of a layout tree, the panels inside Tab panels included."""
    if isinstance(node, str):
        inner = [t["layout"] for t in config.get(node, {}).get("tabs", []) if t.get("layout")]
        return [node] + [i for t in inner for i in _panel_ids(t, config)]
    return _panel_ids(node["first"], config) + _panel_ids(node["second"], config)


def split_foxglove(value: str) -> tuple[str, list[str]]:
    """``/synchro/joint_states.position[0]`` -> ("/synchro/joint_states", ["position[0]"])."""
    topic, dot, rest = value.partition(".")
    assert dot and rest, f"{value!r}: a message path is /topic.field"
    return topic, rest.split(".")


def test_foxglove_layout_is_importable_and_names_the_contract():
    layout = json.loads(FOXGLOVE.read_text(encoding="utf-8"))
    assert {"configById", "layout", "globalVariables", "userNodes", "playbackConfig"} <= set(layout)
    # every panel in the tree has a config, every config is in the tree; ids are Type!id
    ids = _panel_ids(layout["layout"], layout["configById"])
    assert sorted(ids) == sorted(layout["configById"])
    assert all(re.fullmatch(r"[A-Za-z]+![A-Za-z0-9_]+", i) for i in ids)
    paths = _foxglove_paths(layout)
    assert paths
    for p in paths:
        topic, fields = split_foxglove(p["value"])
        check_field_path(topic, fields)
        # on sim time: every series has a header stamp
        assert _has_header(topic), f"{p['value']}: {topic} has no header, it cannot be on sim time"
        assert p.get("timestampMethod") == "headerStamp", (p["value"], p.get("timestampMethod"))
        check_foxglove_label(p)


def check_foxglove_label(path: dict) -> None:
    """A series indexing a name/value array is labelled with the contract's name at that index."""
    topic, fields = split_foxglove(path["value"])
    m = re.fullmatch(r"(position|velocity|effort)\[(\d+)\]", fields[-1])
    if topic in NAMES and m:
        name = NAMES[topic][int(m.group(2))]
        label = path.get("label", "")
        assert label.split(" ")[0] == name, f"{path['value']} is {name!r} in the contract, labelled {label!r}"


# ---------------------------------------------------------------------------------------------- PlotJuggler
def split_plotjuggler(curve: str) -> tuple[str, list[str]]:
    """``/synchro/joint_states/ring_axial/position`` -> topic, field tokens.

    The topic is the longest prefix that is a contract topic. PlotJuggler names
    the elements of a JointState-style message (parallel arrays keyed by
    ``name``) ``<topic>/<element name>/<field>``; such a pair becomes the
    token ``<field>[<index of the name>]``.
    """
    parts = curve.split("/")
    for cut in range(len(parts), 1, -1):
        topic = "/".join(parts[:cut])
        if topic in TOPICS:
            rest = parts[cut:]
            break
    else:
        raise AssertionError(f"{curve!r} names no topic of the contract ({', '.join(sorted(TOPICS))})")
    fields = TOPICS[topic].msg_class.get_fields_and_field_types()
    if "name" in fields and len(rest) == 2 and rest[0] not in fields:
        names = NAMES.get(topic, ANY_NAMES)
        assert rest[0] in names, f"{curve!r}: {rest[0]!r} is not an element name of {topic} ({', '.join(names)})"
        rest = [f"{rest[1]}[{names.index(rest[0])}]"]
    return topic, rest


def test_plotjuggler_layout_parses_and_names_the_contract():
    root = ET.parse(PLOTJUGGLER).getroot()
    assert root.tag == "root" and root.find("tabbed_widget") is not None
    curves = [c.get("name") for c in root.iter("curve")]
    assert curves
    for c in curves:
        topic, fields = split_plotjuggler(c)
        check_field_path(topic, fields)
    plugins = root.findall("./Plugins/plugin")
    assert plugins
    for plugin in plugins:
        # joint states on their header stamps: simulation time
        assert plugin.find("use_header_stamp").get("value") == "true"
        selected = plugin.find("selected_topics").get("value").split(";")
        assert set(selected) <= set(TOPICS), set(selected) - set(TOPICS)
        assert {split_plotjuggler(c)[0] for c in curves} <= set(selected)


def _phase_titles(layout: dict, root) -> list[str]:
    code_path = f"{NAMED}.position[{INTERNAL_NAMED_FIELDS.index('phase_code')}]"
    fox = [cfg["title"] for cfg in layout["configById"].values()
           if any(p["value"] == code_path for p in cfg.get("paths", []))]
    pj = [a.get("name") for a in root.iter("DockArea")
          if any(c.get("name") == f"{NAMED}/phase_code/position" for c in a.iter("curve"))]
    return fox + pj[:1]


def test_both_show_the_performance_diagram_and_the_phase():
    layout = json.loads(FOXGLOVE.read_text(encoding="utf-8"))
    fox = {split_foxglove(p["value"])[0] + "." + ".".join(split_foxglove(p["value"])[1])
           for p in _foxglove_paths(layout)}
    root = ET.parse(PLOTJUGGLER).getroot()
    pj = set()
    for c in root.iter("curve"):
        topic, fields = split_plotjuggler(c.get("name"))
        pj.add(topic + "." + ".".join(fields))
    js = contract.resolve(contract.JOINT_STATES)
    idx = {n: i for i, n in enumerate(JOINT_NAMES)}
    want = {f"{js}.position[{idx['sleeve_axial']}]", f"{js}.position[{idx['ring_axial']}]",
            f"{js}.velocity[{idx['sleeve_rotation']}]", f"{js}.velocity[{idx['ring_rotation']}]",
            f"{js}.velocity[{idx['gear_rotation']}]", f"{js}.effort[{idx['sleeve_axial']}]"}
    # every internal quantity by name (the phase code, the applied force and the command included)
    want |= {f"{NAMED}.position[{i}]" for i in range(len(INTERNAL_NAMED_FIELDS))}
    assert want <= fox, want - fox
    assert want <= pj, want - pj
    # the phase panels say which code is which label
    titles = _phase_titles(layout, root)
    assert len(titles) >= 2
    for title in titles:
        for label, code in PHASE_CODES.items():
            assert f"{code}={label}" in title, (title, label)


def test_plotjuggler_names_the_internal_quantities():
    """PlotJuggler's own names for internal_named are the contract's field names."""
    root = ET.parse(PLOTJUGGLER).getroot()
    named = [c.get("name") for c in root.iter("curve") if c.get("name").startswith(NAMED + "/")]
    assert {n.split("/")[-2] for n in named} == set(INTERNAL_NAMED_FIELDS)
    assert all(n.endswith("/position") for n in named)


@pytest.mark.parametrize("bad", [
    "/synchro/joint_states.positions[0]",      # no such field
    "/synchro/joint_states.position[5]",       # five joints: 0..4
    "/synchro/nothing.data",                   # not in the contract
    "/synchro/phase.data[0]",                  # not an array
    "/synchro/joint_states.header.stamp.secs",  # builtin_interfaces/Time has sec
    f"/synchro/internal_named.position[{len(INTERNAL_NAMED_FIELDS)}]",  # one past the named values
])
def test_the_checks_catch(bad):
    with pytest.raises(AssertionError):
        check_field_path(*split_foxglove(bad))


@pytest.mark.parametrize("label", ["slip / rad/s", "cone_torque", ""])
def test_a_mislabelled_foxglove_series_is_caught(label):
    path = {"value": f"{NAMED}.position[{INTERNAL_NAMED_FIELDS.index('cone_normal_force')}]", "label": label}
    with pytest.raises(AssertionError):
        check_foxglove_label(path)
    check_foxglove_label({**path, "label": "cone_normal_force / N"})


@pytest.mark.parametrize("bad", ["/synchro/joint_states/clutch/position", "/synchro/joint_states/sleeve_axial/torque",
                                 "/synchro/shift_force/value", "/synchro/internal_named/slipp/position",
                                 "/synchro/internal_named/slip/velocity_x"])
def test_the_plotjuggler_checks_catch(bad):
    with pytest.raises(AssertionError):
        check_field_path(*split_plotjuggler(bad))


def test_nested_paths_resolve():
    check_field_path(*split_foxglove("/synchro/joint_states.header.stamp.sec"))
    check_field_path(*split_plotjuggler("/synchro/joint_states/header/stamp/nanosec"))
