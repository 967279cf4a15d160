"""Names and constants of the rosbag2 (Jazzy) MCAP layout, and its topic metadata.

Everything a writer and a reader of these bags must agree on, and nothing else:
the MCAP magic, the record names, the metadata version, the schema and message
encodings, the grammar of interface type names and the rosbag2 ``TopicMetadata``
shape. No import of the contract, rclpy or numpy.
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Any, Mapping

from .qos import QosProfile

#: First (and last) eight bytes of every MCAP file.
MCAP_MAGIC = b"\x89MCAP0\r\n"
#: rosbag2 bag metadata version written by ROS 2 Jazzy.
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
#: Default chunk size of the MCAP C++ writer used by rosbag2_storage_mcap.
DEFAULT_CHUNK_SIZE = 768 * 1024
#: Schema encoding of ROS 2 ``.msg`` text in MCAP / rosbag2.
SCHEMA_ENCODING = "ros2msg"
#: Message encoding of every channel rosbag2 writes.
MESSAGE_ENCODING = "cdr"
#: MCAP header profile of rosbag2 files.
PROFILE = "ros2"
#: Metadata record rosbag2 writes at close (key ``serialized_metadata``).
ROSBAG2_RECORD = "rosbag2"
#: Metadata record with the run's manifest (how it was made), written first.
MANIFEST_RECORD = "synchro_manifest"
#: Metadata record with the run's outcome, written at close.
STATUS_RECORD = "synchro_run_status"
WRITER_VERSION = "0.1.0"

_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_RE = re.compile(rf"^({_NAME})/(?:({_NAME})/)?({_NAME})$")


class BagExistsError(FileExistsError):
    """Raised instead of touching a bag directory that already exists."""


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """``"pkg/Type"`` or ``"pkg/msg/Type"`` -> ``(pkg, "msg", Type)``."""
    m = _TYPE_RE.match(type_name)
    if m is None:
        raise ValueError(f"not an interface type name: {type_name!r} (expected 'pkg/msg/Type')")
    pkg, kind, name = m.groups()
    return pkg, kind or "msg", name


def normalize_type(name: str) -> str:
    """``pkg/Type`` or ``pkg/msg/Type`` -> ``pkg/msg/Type``; anything else is returned as it is
    (a type name read from a file is not trusted to be one)."""
    try:
        pkg, kind, short = split_type_name(name)
    except ValueError:
        return name
    return f"{pkg}/{kind}/{short}"


def encode_values(mapping: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata values are strings: keep strings, JSON-encode everything else."""
    return {str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True)
            for k, v in mapping.items()}


def decode_values(mapping: Mapping[str, str]) -> dict[str, Any]:
    """Inverse of :func:`encode_values`: JSON values decoded, other strings kept."""
    out: dict[str, Any] = {}
    for k, v in mapping.items():
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


@dataclass(frozen=True)
class TopicMetadata:
    """One recorded topic, as rosbag2's ``TopicMetadata`` (and ``metadata.yaml``) has it.

    Parameters
    ----------
    name : str
        Fully qualified topic name, e.g. ``/synchro/joint_states``.
    type : str
        ``pkg/msg/Type``.
    offered_qos_profiles : sequence of QosProfile
        What the publishers offered (rosbag2 records them from the graph).
    schema_text : str
        ``ros2msg`` text (the ``.msg`` with its dependencies appended).
    type_description_hash : str
        ``RIHS01_...``; empty when unknown (rosbag2 records an empty hash too).
    """

    name: str
    type: str
    offered_qos_profiles: tuple[QosProfile, ...] = ()
    schema_text: str | None = None
    type_description_hash: str | None = None
    serialization_format: str = MESSAGE_ENCODING
