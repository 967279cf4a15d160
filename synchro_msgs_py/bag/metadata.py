"""``metadata.yaml`` (``rosbag2_bagfile_information`` version 9): build it and emit it as rosbag2 does."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from .format import METADATA_VERSION, ROS_DISTRO, TopicMetadata


class _Rosbag2Dumper(yaml.SafeDumper):
    """Block-style YAML laid out like yaml-cpp's (sequences indented under their key)."""

    def increase_indent(self, flow: bool = False, indentless: bool = False):  # noqa: D102
        return super().increase_indent(flow, False)


def _represent_str(dumper: yaml.SafeDumper, data: str):
    style = '"' if data == "" else None
    return dumper.represent_scalar("tag:yaml.org,2002:str", data, style=style)


def _represent_none(dumper: yaml.SafeDumper, _data: None):
    return dumper.represent_scalar("tag:yaml.org,2002:null", "~")


_Rosbag2Dumper.add_representer(str, _represent_str)
_Rosbag2Dumper.add_representer(type(None), _represent_none)


def dump_yaml(obj: Any) -> str:
    """``obj`` as block YAML in yaml-cpp's layout (the metadata.yaml emitter)."""
    return yaml.dump(obj, Dumper=_Rosbag2Dumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=1 << 20)


def build_bag_metadata(*, file_name: str, topics: Sequence[tuple[TopicMetadata, int]],
                       start_ns: int, end_ns: int, custom_data: Mapping[str, str] | None,
                       ros_distro: str = ROS_DISTRO,
                       files: Sequence[tuple[str, int, int, int]] | None = None) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping (version 9), keys in rosbag2's order.

    ``files``: ``(name, start_ns, end_ns, message_count)`` of each file of a split bag,
    in order; by default the bag is the one file ``file_name``.
    """
    count = sum(c for _, c in topics)
    duration = max(0, int(end_ns) - int(start_ns)) if count else 0
    start = int(start_ns) if count else 0
    if files is None:
        files = [(file_name, start, start + duration, count)]
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {
                "name": spec.name,
                "type": spec.type,
                "serialization_format": spec.serialization_format,
                "offered_qos_profiles": [p.to_dict() for p in spec.offered_qos_profiles],
                "type_description_hash": spec.type_description_hash or "",
            }, "message_count": int(c)}
            for spec, c in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [f[0] for f in files],
        "files": [{"path": name,
                   "starting_time": {"nanoseconds_since_epoch": int(f_start) if n else 0},
                   "duration": {"nanoseconds": max(0, int(f_end) - int(f_start)) if n else 0},
                   "message_count": int(n)}
                  for name, f_start, f_end, n in files],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ros_distro,
    }


def serialized_metadata(meta: Mapping[str, Any]) -> dict[str, str]:
    """The ``rosbag2`` Metadata record's contents (``update_metadata`` at close)."""
    return {"serialized_metadata": dump_yaml(dict(meta)).rstrip("\n")}


def write_metadata_yaml(bag_dir: Path, meta: Mapping[str, Any]) -> Path:
    """Write ``<bag_dir>/metadata.yaml`` in one rename (never a half-written file)."""
    path = bag_dir / "metadata.yaml"
    tmp = bag_dir / ".metadata.yaml.tmp"
    try:
        tmp.write_text(dump_yaml({"rosbag2_bagfile_information": dict(meta)}), encoding="utf-8")
        os.replace(tmp, path)
    except OSError as exc:  # a full disk: no temp file left, the error names the file
        tmp.unlink(missing_ok=True)
        raise OSError(exc.errno, exc.strerror, str(path)) from None
    return path


def load_metadata_yaml(path: Path) -> dict[str, Any]:
    """``rosbag2_bagfile_information`` of a metadata.yaml (ValueError/OSError if unreadable)."""
    data = yaml.safe_load(path.read_text(encoding="utf-8"))
    if not isinstance(data, dict):
        raise ValueError(f"{path}: metadata.yaml does not hold a mapping")
    return data.get("rosbag2_bagfile_information", data)
