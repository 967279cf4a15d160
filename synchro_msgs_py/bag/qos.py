"""Offered QoS profiles as rosbag2 (metadata version 9) spells them: one type, dump and parse.

:class:`QosProfile` is the one representation. :func:`dump_qos_profiles` writes the
``offered_qos_profiles`` channel metadata string exactly as rosbag2 Jazzy does
(``rosbag2_storage::serialize_rclcpp_qos_vector``: ``YAML::Dump`` of the sequence,
no trailing newline, ``[]`` for none); :func:`parse_qos_profiles` reads that string
(or the nested list of ``metadata.yaml``) back. No rclpy import: :meth:`QosProfile.from_rclpy`
only reads attributes.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import yaml

#: rmw's RMW_DURATION_INFINITE as (sec, nsec): what discovery reports for an unset duration.
DURATION_INFINITE = (9223372036, 854775807)
#: rmw's RMW_DURATION_UNSPECIFIED.
DURATION_UNSPECIFIED = (0, 0)

_HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
_RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown",
                4: "best_available"}
_DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown",
               4: "best_available"}
_LIVELINESS = {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown",
               5: "best_available"}


def _duration_pair(d: Any) -> tuple[int, int]:
    """(sec, nsec) of an rclpy Duration, a nanosecond int, a (sec, nsec) pair or a {sec, nsec} map."""
    if d is None:
        return (0, 0)
    if isinstance(d, tuple):
        return (int(d[0]), int(d[1]))
    if isinstance(d, Mapping):
        return (int(d["sec"]), int(d["nsec"]))
    ns = int(d.nanoseconds) if hasattr(d, "nanoseconds") else int(d)
    if ns >= 2**63 - 1:
        return DURATION_INFINITE
    return (ns // 1_000_000_000, ns % 1_000_000_000)


def _policy_name(value: Any, table: Mapping[int, str]) -> str:
    if isinstance(value, str):
        return value.lower()
    name = getattr(value, "name", None)
    if isinstance(name, str):
        return name.lower()
    return table.get(int(value), "unknown")


@dataclass(frozen=True)
class QosProfile:
    """One offered QoS profile, spelled as rosbag2 metadata version 9 spells it.

    Durations are (sec, nsec) pairs; :data:`DURATION_INFINITE` is rmw's infinite.
    """

    history: str = "keep_last"
    depth: int = 10
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline: tuple[int, int] = DURATION_INFINITE
    lifespan: tuple[int, int] = DURATION_INFINITE
    liveliness: str = "automatic"
    liveliness_lease_duration: tuple[int, int] = DURATION_INFINITE
    avoid_ros_namespace_conventions: bool = False

    @classmethod
    def from_rclpy(cls, qos: Any) -> "QosProfile":
        """From an ``rclpy.qos.QoSProfile`` (e.g. ``TopicEndpointInfo.qos_profile``)."""
        return cls(
            history=_policy_name(qos.history, _HISTORY),
            depth=int(qos.depth),
            reliability=_policy_name(qos.reliability, _RELIABILITY),
            durability=_policy_name(qos.durability, _DURABILITY),
            deadline=_duration_pair(qos.deadline),
            lifespan=_duration_pair(qos.lifespan),
            liveliness=_policy_name(qos.liveliness, _LIVELINESS),
            liveliness_lease_duration=_duration_pair(qos.liveliness_lease_duration),
            avoid_ros_namespace_conventions=bool(qos.avoid_ros_namespace_conventions),
        )

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "QosProfile":
        """From one item of ``offered_qos_profiles`` (KeyError/TypeError/ValueError if malformed)."""
        return cls(
            history=_policy_name(d["history"], _HISTORY), depth=int(d["depth"]),
            reliability=_policy_name(d["reliability"], _RELIABILITY),
            durability=_policy_name(d["durability"], _DURABILITY),
            deadline=_duration_pair(d["deadline"]), lifespan=_duration_pair(d["lifespan"]),
            liveliness=_policy_name(d["liveliness"], _LIVELINESS),
            liveliness_lease_duration=_duration_pair(d["liveliness_lease_duration"]),
            avoid_ros_namespace_conventions=bool(d["avoid_ros_namespace_conventions"]))

    def to_dict(self) -> dict[str, Any]:
        """The mapping rosbag2 writes, keys in rosbag2's order."""
        def dur(p: tuple[int, int]) -> dict[str, int]:
            return {"sec": int(p[0]), "nsec": int(p[1])}

        return {
            "history": self.history,
            "depth": int(self.depth),
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": dur(self.deadline),
            "lifespan": dur(self.lifespan),
            "liveliness": self.liveliness,
            "liveliness_lease_duration": dur(self.liveliness_lease_duration),
            "avoid_ros_namespace_conventions": bool(self.avoid_ros_namespace_conventions),
        }


def emit_yaml_map(d: Mapping[str, Any], indent: str, first_prefix: str) -> list[str]:
    """Lines of ``d`` in yaml-cpp's block style (as rosbag2's ``YAML::Dump``): two-space indent, plain scalars."""
    lines = []
    prefix = first_prefix
    for key, value in d.items():
        if isinstance(value, Mapping):
            lines.append(f"{prefix}{key}:")
            lines.extend(emit_yaml_map(value, indent + "  ", indent + "  "))
        else:
            text = ("true" if value else "false") if isinstance(value, bool) else str(value)
            lines.append(f"{prefix}{key}: {text}")
        prefix = indent
    return lines


def dump_qos_profiles(profiles: Sequence[QosProfile]) -> str:
    """The ``offered_qos_profiles`` channel metadata string, as rosbag2 Jazzy writes it."""
    if not profiles:
        return "[]"
    return "\n".join("\n".join(emit_yaml_map(p.to_dict(), "  ", "- ")) for p in profiles)


def parse_qos_profiles(offered: str | Sequence[Mapping[str, Any]] | None) -> tuple[QosProfile, ...]:
    """Profiles of an ``offered_qos_profiles`` string (or metadata.yaml's list); () if unreadable.

    Items that do not have every field of version 9 are skipped.
    """
    if not offered:
        return ()
    items: Any = offered
    if isinstance(offered, str):
        try:
            items = yaml.safe_load(offered) or []
        except yaml.YAMLError:
            return ()
    if not isinstance(items, list):
        return ()
    out = []
    for it in items:
        try:
            out.append(QosProfile.from_dict(it))
        except (KeyError, TypeError, ValueError):
            continue
    return tuple(out)
