"""QoS of the contract: profiles, and the rosbag2 text, checked against rosbags and live DDS discovery."""
from __future__ import annotations

import os
import time

import pytest
import yaml
from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy
from rosbags.rosbag2.metadata import parse_qos

import synchro_msgs_py as c
from synchro_msgs_py import qos
import rclpy
from rclpy.context import Context

KEYS = ["history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
        "liveliness_lease_duration", "avoid_ros_namespace_conventions"]


def test_profiles_match_the_documented_choices():
    assert c.COMMAND_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert c.COMMAND_QOS.durability == DurabilityPolicy.VOLATILE
    assert c.COMMAND_QOS.depth == 10
    assert c.STATE_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert c.STATE_QOS.depth >= 100
    assert c.PHASE_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert c.PHASE_QOS.depth == len(c.ALL_PHASES)  # every label of a run survives a burst of changes
    for profile in (c.COMMAND_QOS, c.STATE_QOS, c.PHASE_QOS, c.DIAGNOSTICS_QOS, c.CLOCK_QOS):
        assert profile.history == HistoryPolicy.KEEP_LAST
    assert c.qos_profile(c.JOINT_STATES) is c.STATE_QOS
    assert c.qos_profile(c.INTERNAL) is c.STATE_QOS
    assert c.qos_profile("/synchro/phase") is c.PHASE_QOS
    assert c.qos_profile(c.CLOCK) is c.CLOCK_QOS
    with pytest.raises(AttributeError):
        qos.NO_SUCH_QOS  # noqa: B018


@pytest.mark.parametrize("spec", c.TOPICS, ids=lambda s: s.name)
@pytest.mark.parametrize("as_discovered", [True, False])
def test_offered_qos_yaml_parses(spec, as_discovered):
    text = c.offered_qos_profiles_yaml(spec.name, as_discovered=as_discovered)
    assert not text.endswith("\n")  # YAML::Dump leaves no trailing newline
    items = yaml.safe_load(text)
    assert isinstance(items, list) and len(items) == 1
    item = items[0]
    assert list(item) == KEYS
    want = qos.qos_spec(spec.name)
    assert item["reliability"] == want.reliability
    assert item["durability"] == want.durability
    assert item["avoid_ros_namespace_conventions"] is False
    for k in ("deadline", "lifespan", "liveliness_lease_duration"):
        assert list(item[k]) == ["sec", "nsec"]
    if as_discovered:
        assert (item["history"], item["depth"], item["liveliness"]) == ("unknown", 0, "automatic")
        assert item["deadline"] == {"sec": 9223372036, "nsec": 854775807}
    else:
        assert (item["history"], item["depth"]) == ("keep_last", want.depth)
    # rosbags (an independent rosbag2 reader) understands it the same way.
    (parsed,) = parse_qos(text)
    assert parsed.reliability.name.lower() == want.reliability
    assert parsed.durability.name.lower() == want.durability
    assert parsed.depth == item["depth"]
    # Same content as the dict form used for metadata.yaml (version 9).
    assert item == c.qos_profile_dict(spec.name, as_discovered=as_discovered)


def test_yaml_text_layout_is_yaml_cpp_block_style():
    text = c.offered_qos_profiles_yaml(c.PHASE)
    lines = text.split("\n")
    assert lines[0] == "- history: unknown"
    assert lines[1] == "  depth: 0"
    assert lines[3] == "  durability: transient_local"
    assert lines[4:7] == ["  deadline:", "    sec: 9223372036", "    nsec: 854775807"]
    assert lines[-1] == "  avoid_ros_namespace_conventions: false"


def test_discovery_reports_what_the_text_says(monkeypatch):
    """Publishers with the contract's QoS, seen through DDS discovery as ``ros2 bag record`` sees them."""

    domain = 150 + os.getpid() % 60
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    try:
        node_name = f"contract_qos_{os.getpid()}"
        pub_node = rclpy.create_node(node_name, namespace=c.NAMESPACE, context=ctx)
        probe = rclpy.create_node(f"{node_name}_probe", context=ctx)
        for spec in c.TOPICS:
            pub_node.create_publisher(spec.msg_class, spec.name, c.qos_profile(spec.name))
        found = {}
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and len(found) < len(c.TOPICS):
            for spec in c.TOPICS:
                for info in probe.get_publishers_info_by_topic(spec.resolved()):
                    if info.node_name == node_name:
                        found[spec.name] = info
            time.sleep(0.05)
        assert set(found) == {s.name for s in c.TOPICS}
        for spec in c.TOPICS:
            info = found[spec.name]
            item = yaml.safe_load(c.offered_qos_profiles_yaml(spec.name))[0]
            seen = info.qos_profile
            assert seen.reliability.name.lower() == item["reliability"]
            assert seen.durability.name.lower() == item["durability"]
            assert seen.history.name.lower() == item["history"]
            assert seen.depth == item["depth"]
            assert seen.liveliness.name.lower() == item["liveliness"]
            assert info.topic_type == spec.type
            assert str(info.topic_type_hash) == c.type_hash(spec.type)
    finally:
        rclpy.shutdown(context=ctx)
