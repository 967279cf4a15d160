"""Names, types, joints, phases and the internal vector agree with synchro_sim and with the docs."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

import synchro_msgs_py as c
import synchro_sim
from synchro_sim import phases as sim_phases

ROOT = Path(__file__).resolve().parents[1]


def test_import_is_cheap():
    """Importing the package, its names, QoS specs and schemas loads neither rclpy nor synchro_sim."""
    code = (
        "import sys, synchro_msgs_py as c\n"
        "c.TOPICS, c.JOINT_NAMES, c.resolve('phase'), c.QOS_SPECS, c.ros2msg_schema('std_msgs/msg/String')\n"
        "c.offered_qos_profiles_yaml('phase')\n"
        "print(sorted(m for m in ('rclpy', 'synchro_sim', 'numpy') if m in sys.modules))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"


def test_topic_names_and_resolution():
    assert c.NAMESPACE == "synchro"
    assert (c.SHIFT_FORCE, c.JOINT_STATES, c.PHASE, c.INTERNAL) == ("shift_force", "joint_states", "phase", "internal")
    assert (c.DIAGNOSTICS, c.CLOCK, c.RESET) == ("/diagnostics", "/clock", "reset")
    assert c.resolve(c.SHIFT_FORCE) == "/synchro/shift_force"
    assert c.resolve(c.JOINT_STATES, "/rig2/synchro/") == "/rig2/synchro/joint_states"
    assert c.resolve(c.PHASE, "") == "/phase"
    assert c.resolve(c.DIAGNOSTICS, "anything") == "/diagnostics"
    with pytest.raises(ValueError):
        c.resolve("")
    with pytest.raises(ValueError):
        c.resolve("~/private")
    assert c.topic_spec("/synchro/joint_states") is c.topic_spec(c.JOINT_STATES)
    assert c.topic_spec("/other_ns/phase").name == c.PHASE
    with pytest.raises(KeyError):
        c.topic_spec("/x/diagnostics")  # absolute topics only match exactly
    with pytest.raises(KeyError):
        c.topic_spec("odom")


@pytest.mark.parametrize("spec", c.TOPICS, ids=lambda s: s.name)
def test_table_rows_are_complete_and_types_import(spec):
    assert spec.direction in (c.IN, c.OUT)
    assert spec.qos in c.QOS_SPECS
    assert spec.rate and spec.units and spec.meaning
    cls = spec.msg_class
    pkg, kind, name = spec.type.split("/")
    assert (cls.__module__.split(".")[0], cls.__name__) == (pkg, name) and kind == "msg"
    assert spec.short_type == f"{pkg}/{name}"


def test_table_directions_and_types():
    rows = {s.name: (s.type, s.direction) for s in c.TOPICS}
    assert rows == {
        "shift_force": ("std_msgs/msg/Float64", "in"),
        "joint_states": ("sensor_msgs/msg/JointState", "out"),
        "phase": ("std_msgs/msg/String", "out"),
        "internal": ("std_msgs/msg/Float64MultiArray", "out"),
        "internal_named": ("sensor_msgs/msg/JointState", "out"),
        "/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", "out"),
        "/clock": ("rosgraph_msgs/msg/Clock", "out"),
        "run": ("std_msgs/msg/UInt32", "out"),
    }
    (reset,) = c.SERVICES
    assert (reset.name, reset.type) == ("reset", "std_srvs/srv/Trigger")
    assert reset.srv_class.__name__ == "Trigger"
    assert reset.resolved() == "/synchro/reset"


def test_joints_follow_synchro_sim_coordinates():
    assert c.JOINT_NAMES == ("sleeve_axial", "sleeve_rotation", "ring_axial", "ring_rotation", "gear_rotation")
    assert c.COORDINATE_NAMES == tuple(synchro_sim.COORDINATES)
    assert c.JOINT_UNITS == ("m", "rad", "m", "rad", "rad")
    for unit, vel in zip(c.JOINT_UNITS, c.JOINT_VELOCITY_UNITS):
        assert vel == f"{unit}/s"
    assert c.JOINT_EFFORT_UNITS == tuple("N" if u == "m" else "N m" for u in c.JOINT_UNITS)
    assert [c.JOINT_INDEX[n] for n in c.JOINT_NAMES] == list(range(5))


def test_phases_are_synchro_sims():
    assert c.PHASES is sim_phases.PHASES
    assert c.PHASE_CODES is sim_phases.PHASE_CODES
    assert c.PHASE_NAMES is sim_phases.PHASE_NAMES
    assert c.PHASE_LABELS is sim_phases.PHASE_LABELS
    assert c.ALL_PHASES[-2:] == ("engaged", "clash")


def test_internal_fields_order():
    head = ("cone_torque", "cone_normal_force", "chamfer_force", "spline_torque", "drive_torque", "slip",
            "friction_power", "shift_force_applied", "phase_code", "phase_start", "synchronized", "engaged")
    assert c.INTERNAL_FIELDS[: len(head)] == head
    lam = tuple(f"lambda_{n}" for n in synchro_sim.CONSTRAINTS)
    assert c.INTERNAL_FIELDS[len(head):len(head) + len(lam)] == lam
    # the thermal state comes after the multipliers, so every earlier index stays
    assert c.INTERNAL_FIELDS[len(head) + len(lam):] == ("cone_friction_work", "cone_temperature")
    assert len(set(c.INTERNAL_FIELDS)) == len(c.INTERNAL_FIELDS)
    assert len(c.INTERNAL_UNITS) == len(c.INTERNAL_MEANINGS) == c.NUM_INTERNAL
    assert "," not in "".join(c.INTERNAL_FIELDS)


def test_interface_doc_mirrors_the_contract():
    """docs/interface.md lists every topic with its type, direction and QoS, and the internal order."""
    doc = (ROOT / "docs" / "interface.md").read_text(encoding="utf-8")
    for spec in c.TOPICS:
        row = next((line for line in doc.splitlines()
                    if line.startswith("|") and f"`{spec.resolved()}`" in line.split("|")[1]), None)
        assert row is not None, spec.name
        cells = [cell.strip() for cell in row.strip("|").split("|")]
        assert f"`{spec.type}`" in cells[1]
        assert cells[2] == spec.direction
        assert c.QOS_SPECS[spec.qos].describe() in cells[3]
    section = doc[doc.index("## Internal quantities"):doc.index("## Phases")]
    listed = re.findall(r"^\| (\d+) \| `([a-z_]+)` \|", section, flags=re.M)
    # the internal vector's fields, then the one internal_named adds
    assert [name for _i, name in listed] == list(c.INTERNAL_NAMED_FIELDS)
    assert [int(i) for i, _n in listed] == list(range(c.NUM_INTERNAL_NAMED))
    for name in c.JOINT_NAMES:
        assert f"`{name}`" in doc
    for label, code in c.PHASE_CODES.items():
        assert f"| `{label}` | {code} |" in doc
    assert "ROS_AUTOMATIC_DISCOVERY_RANGE" in doc and "ROS_STATIC_PEERS" in doc
