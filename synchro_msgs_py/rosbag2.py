"""rosbag2 (ROS 2 Jazzy) bags in MCAP, written in pure Python on the ``mcap`` library.

A bag is a directory ``<bag_dir>/`` holding ``<name>_0.mcap`` and ``metadata.yaml``,
where ``<name>`` is the directory's base name, laid out as ``ros2 bag record -s mcap``
of Jazzy lays them out:

* MCAP header profile ``ros2``; one Schema record per message type with encoding
  ``ros2msg`` whose text is the ``.msg`` definition with its dependencies appended
  (``====`` separator lines and ``MSG: pkg/Type`` headers); one Channel per topic with
  message encoding ``cdr`` and the channel metadata ``offered_qos_profiles`` (the YAML
  sequence of the offered QoS profiles, metadata version 9 spelling: policy names as
  strings, ``[]`` when nothing was offered, as yaml-cpp dumps an empty sequence) and
  ``topic_type_hash`` (``RIHS01_...``);
* messages in chunks (no compression, 768 KiB chunks as the MCAP C++ writer that rosbag2
  uses), each followed by its message indexes; Message ``log_time`` is the receive time,
  ``publish_time`` the source time (the DDS source timestamp) where known; the summary
  section repeats schemas and channels and holds the Statistics record, chunk indexes,
  metadata indexes and summary offsets;
* a Metadata record named ``rosbag2`` with key ``serialized_metadata``: the bag metadata
  (version 9) as YAML, as rosbag2's ``update_metadata`` writes it at close;
* ``metadata.yaml``: ``rosbag2_bagfile_information`` version 9, ``storage_identifier:
  mcap``, ``ros_distro: jazzy``, topics with message counts, files and ``custom_data``.

Two deliberate differences from rosbag2: the header's library string names this
writer (rosbag2 writes ``libmcap <version>``), and chunk CRCs are written (rosbag2
turns them off); both are optional fields for every reader, and the CRCs let
:func:`recover_bag` tell a complete chunk from a torn one.

Beyond rosbag2, a bag made here also carries the run's manifest (how it was made) as a
Metadata record named ``synchro_manifest``, written first, and its outcome as a
Metadata record ``synchro_run_status`` written at close (``status`` ``complete`` or
``interrupted``, with the reason). The same status is in ``metadata.yaml``'s
``custom_data`` under ``synchro.status``.

Crash safety: every completed chunk goes straight to the operating system (no user-space
buffering), so a process killed outright (SIGKILL) leaves a file whose complete chunks
:func:`recover_bag` turns back into a valid bag::

    python -m synchro_msgs_py.rosbag2 recover bags/<campaign>/<run>

Recovery itself can be killed at any point without losing the recording: the rebuilt
file is written beside the original and swapped in with one rename, after the original
got its second name (``.orig``, a hard link).

An existing bag is never overwritten: :class:`BagWriter` refuses a directory that
already exists (:class:`BagExistsError`).
"""
from __future__ import annotations

import argparse
import io
import json
import os
import signal
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import yaml
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk
from mcap.writer import CompressionType, IndexType, Writer

from synchro_msgs_py.qos import DURATION_INFINITE
from synchro_msgs_py.qos import emit_yaml_map  # the contract's yaml-cpp layout
from synchro_sim.phases import PHASE_TABLE_VERSION

__all__ = [
    "BagExistsError",
    "BagWriter",
    "BagSummary",
    "QosProfile",
    "RecoveryReport",
    "StopFlag",
    "TopicSpec",
    "METADATA_VERSION",
    "ROS_DISTRO",
    "DEFAULT_CHUNK_SIZE",
    "MANIFEST_RECORD",
    "STATUS_RECORD",
    "package_versions",
    "read_bag_records",
    "read_manifest",
    "recover_bag",
    "type_description_hash",
    "main",
]

#: rosbag2 bag metadata version written by ROS 2 Jazzy.
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
#: Default chunk size of the MCAP C++ writer used by rosbag2_storage_mcap.
DEFAULT_CHUNK_SIZE = 768 * 1024
MANIFEST_RECORD = "synchro_manifest"
STATUS_RECORD = "synchro_run_status"
WRITER_VERSION = "0.1.0"

_MCAP_MAGIC = b"\x89MCAP0\r\n"


class BagExistsError(FileExistsError):
    """Raised instead of touching a bag directory that already exists."""


# --------------------------------------------------------------------------- QoS
_HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
_RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown",
                4: "best_available"}
_DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown",
               4: "best_available"}
_LIVELINESS = {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown",
               5: "best_available"}


def _duration_pair(d: Any) -> tuple[int, int]:
    """(sec, nsec) of an rclpy Duration, a nanosecond int or a (sec, nsec) pair."""
    if d is None:
        return (0, 0)
    if isinstance(d, tuple):
        return (int(d[0]), int(d[1]))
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

    Durations are (sec, nsec) pairs; ``synchro_msgs_py.qos.DURATION_INFINITE`` is
    rmw's infinite.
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


# ------------------------------------------------------------------------- YAML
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


def _dump_yaml(obj: Any) -> str:
    return yaml.dump(obj, Dumper=_Rosbag2Dumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=1 << 20)


def serialize_qos_profiles(profiles: Sequence[QosProfile]) -> str:
    """The ``offered_qos_profiles`` channel metadata string, as rosbag2 Jazzy writes it.

    ``rosbag2_storage::serialize_rclcpp_qos_vector``: ``YAML::Dump`` of the sequence, no
    trailing newline; ``[]`` for no profile. Each item is laid out by the contract's
    emitter (the one behind ``synchro_msgs_py.qos.offered_qos_profiles_yaml``), so a
    contract profile serializes to exactly that text.
    """
    if not profiles:
        return "[]"
    return "\n".join("\n".join(emit_yaml_map(p.to_dict(), "  ", "- ")) for p in profiles)


# ----------------------------------------------------------------- type metadata
def type_description_hash(type_name: str) -> str:
    """``RIHS01_...`` hash of an installed ROS 2 interface (``pkg/msg/Type``).

    From the contract (:func:`synchro_msgs_py.schemas.type_hash`, which reads the type
    description rosidl installs beside the ``.msg``); empty string when there is none
    (rosbag2 records an empty hash for such types too).
    """
    from synchro_msgs_py.schemas import DefinitionNotFoundError, type_hash

    try:
        return type_hash(type_name)
    except (DefinitionNotFoundError, ValueError, OSError):
        return ""


def _split_type(type_name: str) -> tuple[str, str, str]:
    parts = type_name.split("/")
    if len(parts) == 2:
        return parts[0], "msg", parts[1]
    if len(parts) == 3:
        return parts[0], parts[1], parts[2]
    raise ValueError(f"not a ROS 2 type name (pkg/msg/Type): {type_name!r}")


def _default_schema_text(type_name: str) -> str:
    from synchro_msgs_py.schemas import ros2msg_schema  # the contract's schema source

    return ros2msg_schema(type_name)


@dataclass(frozen=True)
class TopicSpec:
    """A topic to record.

    Parameters
    ----------
    name : str
        Fully qualified topic name, e.g. ``/synchro/joint_states``.
    type : str
        ``pkg/msg/Type``.
    offered_qos_profiles : sequence of QosProfile
        What the publishers offered (rosbag2 records them from the graph).
    schema_text : str or None
        ``ros2msg`` text; ``None`` takes ``synchro_msgs_py.schemas.ros2msg_schema(type)``.
    type_description_hash : str or None
        ``RIHS01_...``; ``None`` reads it from the installed type description.
    """

    name: str
    type: str
    offered_qos_profiles: tuple[QosProfile, ...] = ()
    schema_text: str | None = None
    type_description_hash: str | None = None
    serialization_format: str = "cdr"

    def resolved(self) -> "TopicSpec":
        """A copy with ``schema_text`` and ``type_description_hash`` filled in."""
        _split_type(self.type)
        schema = self.schema_text if self.schema_text is not None else _default_schema_text(self.type)
        th = (self.type_description_hash if self.type_description_hash is not None
              else type_description_hash(self.type))
        return TopicSpec(self.name, self.type, tuple(self.offered_qos_profiles), schema, th,
                         self.serialization_format)


# ----------------------------------------------------------------- manifest bits
def package_versions(names: Iterable[str] = ()) -> dict[str, str]:
    """Versions of the packages a run depends on (installed distributions), plus git.

    Always includes python, synchro, ros-jazzy-rclpy, mcap, numpy, scipy and numba when
    installed; ``git`` is the repository commit (with ``+dirty``) when available.
    """
    from importlib.metadata import PackageNotFoundError, version

    wanted = ["synchro", "ros-jazzy-rclpy", "ros-jazzy-common-interfaces", "mcap", "numpy",
              "scipy", "numba", "PyYAML", "synchro_controller", "synchro_sim_node"]
    wanted += [n for n in names if n not in wanted]
    out = {"python": sys.version.split()[0]}
    for n in wanted:
        try:
            out[n] = version(n)
        except PackageNotFoundError:
            pass
    commit = _git_commit()
    if commit:
        out["git"] = commit
    return out


def _git_commit() -> str:
    import subprocess

    here = Path(__file__).resolve().parent
    try:
        rev = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5)
        if rev.returncode != 0:
            return ""
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain",
                                "--untracked-files=no"], capture_output=True, text=True,
                               timeout=5)
        return rev.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return ""


def _stringify(mapping: Mapping[str, Any]) -> dict[str, str]:
    """MCAP metadata values are strings: keep strings, JSON-encode everything else."""
    return {str(k): v if isinstance(v, str) else json.dumps(v, sort_keys=True)
            for k, v in mapping.items()}


# -------------------------------------------------------------------- the file
class _DirectFile:
    """Write-through file object: every write reaches the OS immediately.

    ``mcap.writer.Writer`` writes a whole record group per call (a chunk and its
    indexes), so no user-space buffer is needed, and none may hold a completed chunk
    when the process is killed.
    """

    def __init__(self, path: Path):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._pos = 0

    def write(self, data) -> int:
        view = memoryview(data)
        total = len(view)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
        self._pos += total
        return total

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass
class _TopicState:
    spec: TopicSpec
    channel_id: int
    count: int = 0


@dataclass(frozen=True)
class BagSummary:
    """What a closed bag holds (also what ``metadata.yaml`` says)."""

    path: Path
    mcap_path: Path
    message_count: int
    counts: dict[str, int]
    starting_time_ns: int
    duration_ns: int
    status: str
    metadata: dict[str, Any] = field(repr=False, default_factory=dict)


class BagWriter:
    """Writes one rosbag2 (Jazzy, MCAP) bag. Not thread-safe: use it from one thread.

    Parameters
    ----------
    bag_dir : path
        The bag directory; created here, refused (:class:`BagExistsError`) if it exists.
        Its parents are created as needed.
    topics : iterable of TopicSpec
        Topics known up front (more with :meth:`add_topic`).
    manifest : mapping, optional
        How the run was made (campaign, profile, parameters, ...); written first as the
        ``synchro_manifest`` Metadata record (non-string values JSON-encoded), together
        with ``package_versions`` and ``start_time`` unless given.
    custom_data : mapping of str to str, optional
        ``custom_data`` of ``metadata.yaml``.
    chunk_size : int
        Bytes of messages per chunk; bounds the writer's memory and what a SIGKILL loses.
    """

    def __init__(self, bag_dir: str | os.PathLike, *, topics: Iterable[TopicSpec] = (),
                 manifest: Mapping[str, Any] | None = None,
                 custom_data: Mapping[str, str] | None = None,
                 chunk_size: int = DEFAULT_CHUNK_SIZE, ros_distro: str = ROS_DISTRO):
        self.path = Path(bag_dir)
        if self.path.exists():
            raise BagExistsError(f"refusing to overwrite: bag directory {str(self.path)!r} "
                                 f"already exists (choose another run name or remove it)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.path.mkdir()
        except FileExistsError:
            raise BagExistsError(f"refusing to overwrite: bag directory {str(self.path)!r} "
                                 f"already exists (choose another run name or remove it)"
                                 ) from None
        self.name = self.path.name
        self.file_name = f"{self.name}_0.mcap"
        self.mcap_path = self.path / self.file_name
        self.ros_distro = ros_distro
        self.custom_data: dict[str, str] = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._file = _DirectFile(self.mcap_path)
        self._writer = Writer(self._file, chunk_size=int(chunk_size),
                              compression=CompressionType.NONE, index_types=IndexType.ALL,
                              repeat_channels=True, repeat_schemas=True, use_chunking=True,
                              use_statistics=True, use_summary_offsets=True, enable_crcs=True)
        import mcap

        self._writer.start(profile="ros2", library=(
            f"synchro_msgs_py.rosbag2 {WRITER_VERSION} (mcap-python "
            f"{getattr(mcap, '__version__', '') or _dist_version('mcap')})"))
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _TopicState] = {}
        self._min_t: int | None = None
        self._max_t: int | None = None
        self._count = 0
        self._closed = False
        self._summary: BagSummary | None = None
        man = dict(manifest or {})
        man.setdefault("start_time", time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        man.setdefault("start_time_ns", time.time_ns())
        man.setdefault("package_versions", package_versions())
        man.setdefault("phase_table_version", PHASE_TABLE_VERSION)  # what the phase labels mean
        man.setdefault("ros_distro", ros_distro)
        man.setdefault("custom_data", dict(self.custom_data))
        self.manifest = man
        self._writer.add_metadata(MANIFEST_RECORD, _stringify(man))
        for t in topics:
            self.add_topic(t)

    # -- topics and messages
    @property
    def topics(self) -> dict[str, TopicSpec]:
        return {n: s.spec for n, s in self._topics.items()}

    @property
    def counts(self) -> dict[str, int]:
        return {n: s.count for n, s in self._topics.items()}

    @property
    def message_count(self) -> int:
        return self._count

    @property
    def closed(self) -> bool:
        return self._closed

    def add_topic(self, spec: TopicSpec) -> int:
        """Register a topic (schema once per type, a channel per topic); its channel id."""
        self._check_open()
        if spec.name in self._topics:
            raise ValueError(f"topic {spec.name!r} already added")
        spec = spec.resolved()
        sid = self._schemas.get(spec.type)
        if sid is None:
            sid = self._writer.register_schema(name=spec.type, encoding="ros2msg",
                                               data=spec.schema_text.encode("utf-8"))
            self._schemas[spec.type] = sid
        cid = self._writer.register_channel(
            topic=spec.name, message_encoding=spec.serialization_format, schema_id=sid,
            metadata={"offered_qos_profiles": serialize_qos_profiles(spec.offered_qos_profiles),
                      "topic_type_hash": spec.type_description_hash or ""})
        self._topics[spec.name] = _TopicState(spec, cid)
        return cid

    def write(self, topic: str, data: bytes | bytearray | memoryview, log_time_ns: int,
              publish_time_ns: int | None = None, sequence: int = 0) -> None:
        """Append one serialized (CDR) message exactly as received.

        ``log_time_ns`` is the receive time; ``publish_time_ns`` the source time (the
        receive time when unknown, as rosbag2 does).
        """
        st = self._topics.get(topic)
        if st is None:
            self._check_open()
            raise KeyError(f"unknown topic {topic!r}; add_topic() it first")
        if self._closed:
            self._check_open()
        t = int(log_time_ns)
        if t < 0:
            raise ValueError(f"negative log_time {t} on {topic}")
        pt = t if publish_time_ns is None else int(publish_time_ns)
        self._writer.add_message(channel_id=st.channel_id, log_time=t, data=bytes(data),
                                 publish_time=pt, sequence=int(sequence) & 0xFFFFFFFF)
        st.count += 1
        self._count += 1
        if self._min_t is None or t < self._min_t:
            self._min_t = t
        if self._max_t is None or t > self._max_t:
            self._max_t = t

    def flush(self) -> None:
        """Finish the chunk in progress and hand it to the OS (recoverable from now on)."""
        self._check_open()
        self._writer.flush()

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"bag {str(self.path)!r} is closed")

    # -- closing
    def bag_metadata(self, status: str) -> dict[str, Any]:
        """``rosbag2_bagfile_information`` contents for the messages written so far."""
        custom = dict(self.custom_data)
        custom["synchro.status"] = status
        return build_bag_metadata(
            file_name=self.file_name,
            topics=[(s.spec, s.count) for s in self._topics.values()],
            start_ns=self._min_t or 0,
            end_ns=self._max_t or 0,
            custom_data=custom,
            ros_distro=self.ros_distro)

    def close(self, *, interrupted: bool = False, reason: str = "",
              status: Mapping[str, Any] | None = None) -> BagSummary:
        """Finish the file (summary, statistics, footer) and write ``metadata.yaml``.

        Parameters
        ----------
        interrupted : bool
            The run was cut short (e.g. SIGINT/SIGTERM): marked ``interrupted`` in the
            ``synchro_run_status`` record and in ``custom_data``.
        reason : str
            Why it ended (e.g. ``"engaged"``, ``"SIGTERM"``).
        status : mapping, optional
            More outcome fields for the ``synchro_run_status`` record. Its ``status``
            (e.g. ``"failed"``) replaces ``complete``/``interrupted`` there and in
            ``custom_data``'s ``synchro.status``.
        """
        if self._closed:
            if self._summary is None:
                raise RuntimeError("bag was not closed cleanly")
            return self._summary
        state = "interrupted" if interrupted else "complete"
        if status and isinstance(status.get("status"), str) and status["status"]:
            state = status["status"]
        if interrupted:
            self.custom_data["synchro.interrupted"] = "true"
            if reason:
                self.custom_data["synchro.interrupt_reason"] = reason
        rec = {"reason": reason, "end_time_ns": time.time_ns(),
               "message_count": self._count, "counts": self.counts}
        rec.update(status or {})
        rec["status"] = state
        self._writer.add_metadata(STATUS_RECORD, _stringify(rec))
        meta = self.bag_metadata(state)
        self._writer.add_metadata("rosbag2", {"serialized_metadata": _dump_yaml(meta).rstrip("\n")})
        self._writer.finish()
        self._file.fsync()
        self._file.close()
        self._closed = True
        _write_metadata_yaml(self.path, meta)
        self._summary = BagSummary(self.path, self.mcap_path, self._count, self.counts,
                                   self._min_t or 0,
                                   (self._max_t or 0) - (self._min_t or 0), state, meta)
        return self._summary

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._closed:
            return
        if exc_type is None:
            self.close()
        else:
            self.close(interrupted=True, reason=f"{exc_type.__name__}: {exc}"[:500])


def _dist_version(name: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(name)
    except PackageNotFoundError:
        return "unknown"


def build_bag_metadata(*, file_name: str, topics: Sequence[tuple[TopicSpec, int]],
                       start_ns: int, end_ns: int, custom_data: Mapping[str, str] | None,
                       ros_distro: str = ROS_DISTRO) -> dict[str, Any]:
    """The ``rosbag2_bagfile_information`` mapping (version 9), keys in rosbag2's order."""
    count = sum(c for _, c in topics)
    duration = max(0, int(end_ns) - int(start_ns)) if count else 0
    start = int(start_ns) if count else 0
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
        "relative_file_paths": [file_name],
        "files": [{"path": file_name,
                   "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration},
                   "message_count": count}],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ros_distro,
    }


def _write_metadata_yaml(bag_dir: Path, meta: Mapping[str, Any]) -> Path:
    path = bag_dir / "metadata.yaml"
    tmp = bag_dir / ".metadata.yaml.tmp"
    tmp.write_text(_dump_yaml({"rosbag2_bagfile_information": dict(meta)}), encoding="utf-8")
    os.replace(tmp, path)
    return path


# ------------------------------------------------------------------- signals
class StopFlag:
    """SIGINT/SIGTERM to a flag, so a recording loop can finish its bag cleanly.

    The handler only records the signal; the loop polls :meth:`is_set` (or waits on
    :attr:`event`) and closes its bags with ``interrupted=True``. A second signal (SIGINT
    or SIGTERM, while the first is being handled) ends the process at once with that
    signal's default action, so a stuck process can still be stopped.
    """

    def __init__(self, signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM)):
        self.event = threading.Event()
        self.signum: int | None = None
        self._signals = tuple(signals)
        self._previous: dict[int, Any] = {}

    def install(self) -> "StopFlag":
        for s in self._signals:
            self._previous[s] = signal.signal(s, self._handle)
        return self

    def restore(self) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)
        self._previous.clear()

    def _handle(self, signum, _frame) -> None:
        if self.event.is_set():
            signal.signal(signum, signal.SIG_DFL)
            signal.raise_signal(signum)  # the default action: terminate now
            return
        self.signum = signum
        self.event.set()

    def set(self, signum: int | None = None) -> None:
        self.signum = signum
        self.event.set()

    def is_set(self) -> bool:
        return self.event.is_set()

    @property
    def reason(self) -> str:
        if self.signum is None:
            return "stopped"
        try:
            return signal.Signals(self.signum).name
        except ValueError:
            return f"signal {self.signum}"

    def __enter__(self) -> "StopFlag":
        return self.install()

    def __exit__(self, *exc) -> None:
        self.restore()


# ------------------------------------------------------------------ reading
def read_bag_records(mcap_path: str | os.PathLike) -> dict[str, dict[str, str]]:
    """Metadata records of a (complete or torn) bag file by name; the last one wins."""
    out: dict[str, dict[str, str]] = {}
    for rec in _Scan(Path(mcap_path)).records():
        if isinstance(rec, Metadata):
            out[rec.name] = dict(rec.metadata)
    return out


def read_manifest(bag: str | os.PathLike) -> dict[str, Any]:
    """The run manifest (``synchro_manifest`` record) of a bag directory or .mcap file.

    JSON-encoded values are decoded; the outcome record, when present, is under
    ``"run_status"``.
    """
    p = Path(bag)
    mcap_path = p if p.suffix == ".mcap" else _mcap_file_of(p)
    recs = read_bag_records(mcap_path)
    if MANIFEST_RECORD not in recs:
        raise ValueError(f"{mcap_path}: no {MANIFEST_RECORD!r} metadata record")
    man = _decode_values(recs[MANIFEST_RECORD])
    if STATUS_RECORD in recs:
        man["run_status"] = _decode_values(recs[STATUS_RECORD])
    return man


def _decode_values(d: Mapping[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        try:
            out[k] = json.loads(v)
        except ValueError:
            out[k] = v
    return out


def _mcap_file_of(bag_dir: Path) -> Path:
    meta = bag_dir / "metadata.yaml"
    if meta.exists():
        info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        return bag_dir / info["relative_file_paths"][0]
    cands = sorted(bag_dir.glob("*.mcap"))
    if len(cands) != 1:
        raise FileNotFoundError(f"{bag_dir}: expected one .mcap file, found {len(cands)}")
    return cands[0]


class _Scan:
    """Top-level records of an MCAP file up to the first torn or corrupt record."""

    def __init__(self, path: Path):
        self.path = path
        self.header: tuple[str, str] | None = None
        self.complete = False      # a footer was reached
        self.valid_end = 0         # file offset after the last good record
        self.problem = ""
        self.size = path.stat().st_size

    def records(self) -> Iterator[Any]:
        """Yield Schema, Channel, Message (from complete, CRC-checked chunks), Metadata."""
        with open(self.path, "rb") as f:
            if f.read(8) != _MCAP_MAGIC:
                raise ValueError(f"{self.path}: not an MCAP file (bad magic)")
            self.valid_end = 8
            while True:
                head = f.read(9)
                if len(head) < 9:
                    self.problem = "file ends inside a record header" if head else "no footer"
                    return
                opcode, length = struct.unpack("<BQ", head)
                if length > self.size:
                    self.problem = f"record length {length} beyond end of file"
                    return
                body = f.read(length)
                if len(body) < length:
                    self.problem = (f"torn record (opcode 0x{opcode:02x}) at offset "
                                    f"{self.valid_end}: {len(body)} of {length} bytes")
                    return
                stream = ReadDataStream(io.BytesIO(body))
                try:
                    if opcode == Opcode.HEADER:
                        profile = stream.read_prefixed_string()
                        library = stream.read_prefixed_string()
                        self.header = (profile, library)
                        recs: list[Any] = []
                    elif opcode == Opcode.CHUNK:
                        chunk = Chunk.read(stream)
                        recs = breakup_chunk(chunk, validate_crc=True)
                    elif opcode == Opcode.SCHEMA:
                        recs = [Schema.read(stream)]
                    elif opcode == Opcode.CHANNEL:
                        recs = [Channel.read(stream)]
                    elif opcode == Opcode.MESSAGE:
                        recs = [Message.read(stream, length)]
                    elif opcode == Opcode.METADATA:
                        recs = [Metadata.read(stream)]
                    elif opcode == Opcode.DATA_END:
                        # The data section is over; the summary repeats what we have.
                        self.valid_end = f.tell()
                        self.complete = True
                        return
                    else:
                        recs = []
                except Exception as exc:  # corrupt record body or chunk CRC mismatch
                    self.problem = (f"corrupt record (opcode 0x{opcode:02x}) at offset "
                                    f"{self.valid_end}: {exc}")
                    return
                self.valid_end = f.tell()
                yield from recs


# ------------------------------------------------------------------ recovery
@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover_bag` did."""

    bag_dir: Path
    mcap_path: Path
    original_kept_as: Path | None
    message_count: int
    counts: dict[str, int]
    bytes_recovered_from: int
    bytes_discarded: int
    problem: str
    already_complete: bool


def recover_bag(bag_dir: str | os.PathLike, *, keep_original: bool = True,
                force: bool = False) -> RecoveryReport:
    """Rebuild a valid bag from the complete chunks of a recording that was killed.

    Reads ``<bag_dir>/<name>_0.mcap`` up to its first torn or corrupt record (chunk CRCs
    are checked), writes a new, finished MCAP file with every schema, channel, message
    and metadata record found there (message order and timestamps kept), a
    ``synchro_run_status`` record with status ``recovered``, the ``rosbag2`` record and
    ``metadata.yaml``. The damaged file is kept as ``<name>_0.mcap.orig`` unless
    ``keep_original`` is false.

    Killed at any point, it leaves the recording intact: the new file is written as
    ``<name>_0.mcap.recovering``, the original gets the name ``.orig`` as a second hard
    link while it keeps its own, and one ``os.replace`` puts the new file in its place.
    A ``.orig`` that is a link to the file being recovered is the leftover of such an
    interrupted run and is replaced; any other existing ``.orig`` is never overwritten
    (recovery is refused, unless the ``.mcap`` is already a finished file: then only the
    rebuild and ``metadata.yaml`` are redone).

    A bag that already has ``metadata.yaml`` and a finished file is left alone (raises
    ``ValueError``) unless ``force``.
    """
    bag = Path(bag_dir)
    if not bag.is_dir():
        raise FileNotFoundError(f"{bag}: no such bag directory")
    src = bag / f"{bag.name}_0.mcap"
    if not src.exists():
        cands = sorted(bag.glob("*.mcap"))
        if len(cands) != 1:
            raise FileNotFoundError(f"{bag}: expected one .mcap file, found {len(cands)}")
        src = cands[0]
    probe = _Scan(src)
    for _ in probe.records():
        pass
    if probe.complete and (bag / "metadata.yaml").exists() and not force:
        raise ValueError(f"{bag}: bag is complete (finished file and metadata.yaml); "
                         f"nothing to recover (use force to rebuild anyway)")
    orig = src.with_name(src.name + ".orig")
    link_original = keep_original
    if orig.exists():
        if os.path.samefile(orig, src):
            orig.unlink()  # our own link from a recovery that was killed before its swap
        elif probe.complete:
            link_original = False  # src is already a rebuilt, finished file: orig stays as is
        else:
            raise BagExistsError(f"refusing to overwrite {orig}; move it away first")
    tmp = src.with_name(src.name + ".recovering")
    if tmp.exists():
        tmp.unlink()  # leftover of an earlier recovery attempt that died
    scan = _Scan(src)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    metadata: list[Metadata] = []
    manifest: dict[str, str] = {}
    new_channel: dict[int, int] = {}
    new_schema: dict[int, int] = {}
    counts: dict[int, int] = {}
    t_min: int | None = None
    t_max: int | None = None
    header_library = ""
    file = _DirectFile(tmp)
    w = Writer(file, chunk_size=DEFAULT_CHUNK_SIZE, compression=CompressionType.NONE,
               index_types=IndexType.ALL, enable_crcs=True)
    started = False
    for rec in scan.records():
        if not started:
            header_library = scan.header[1] if scan.header else ""
            w.start(profile=scan.header[0] if scan.header else "ros2",
                    library=header_library or f"synchro_msgs_py.rosbag2 {WRITER_VERSION}")
            started = True
        if isinstance(rec, Schema):
            if rec.id not in schemas:
                schemas[rec.id] = rec
                new_schema[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel):
            if rec.id not in channels:
                channels[rec.id] = rec
                new_channel[rec.id] = w.register_channel(
                    rec.topic, rec.message_encoding, new_schema.get(rec.schema_id, 0),
                    dict(rec.metadata))
                counts[rec.id] = 0
        elif isinstance(rec, Message):
            cid = new_channel.get(rec.channel_id)
            if cid is None:
                continue  # a message without its channel cannot be decoded
            w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
            counts[rec.channel_id] += 1
            t_min = rec.log_time if t_min is None else min(t_min, rec.log_time)
            t_max = rec.log_time if t_max is None else max(t_max, rec.log_time)
        elif isinstance(rec, Metadata):
            if rec.name in ("rosbag2", STATUS_RECORD):
                continue  # rebuilt below
            if rec.name == MANIFEST_RECORD:
                manifest = dict(rec.metadata)
            w.add_metadata(rec.name, dict(rec.metadata))
            metadata.append(rec)
    if not started:
        file.close()
        tmp.unlink()
        raise ValueError(f"{src}: no MCAP header; nothing recoverable")
    total = sum(counts.values())
    custom: dict[str, str] = {}
    if "custom_data" in manifest:
        try:
            custom = {str(k): str(v) for k, v in json.loads(manifest["custom_data"]).items()}
        except (ValueError, AttributeError):
            custom = {}
    custom["synchro.status"] = "recovered"
    custom["synchro.recovered"] = "true"
    status = {"status": "recovered", "reason": scan.problem or "file was complete",
              "end_time_ns": str(t_max or 0), "message_count": str(total),
              "bytes_discarded": str(max(0, scan.size - scan.valid_end)),
              "recovered_at_ns": str(time.time_ns())}
    w.add_metadata(STATUS_RECORD, status)
    topics: list[tuple[TopicSpec, int]] = []
    for old_id, ch in channels.items():
        sch = schemas.get(ch.schema_id)
        qos = _parse_qos_string(ch.metadata.get("offered_qos_profiles", ""))
        spec = TopicSpec(ch.topic, sch.name if sch else "", qos,
                         sch.data.decode("utf-8") if sch else "",
                         ch.metadata.get("topic_type_hash", ""), ch.message_encoding)
        topics.append((spec, counts[old_id]))
    distro = _decode_values(manifest).get("ros_distro", ROS_DISTRO) if manifest else ROS_DISTRO
    meta = build_bag_metadata(file_name=src.name, topics=topics, start_ns=t_min or 0,
                              end_ns=t_max or 0, custom_data=custom, ros_distro=str(distro))
    w.add_metadata("rosbag2", {"serialized_metadata": _dump_yaml(meta).rstrip("\n")})
    w.finish()
    file.fsync()
    file.close()
    if link_original:
        _second_name(src, orig)  # src keeps its name: no moment without it
    kept = orig if orig.exists() else None
    os.replace(tmp, src)         # the one step that swaps old for new
    _fsync_dir(bag)
    _write_metadata_yaml(bag, meta)
    return RecoveryReport(bag, src, kept, total,
                          {channels[c].topic: n for c, n in counts.items()},
                          scan.valid_end, max(0, scan.size - scan.valid_end), scan.problem,
                          scan.complete)


def _second_name(src: Path, dst: Path) -> None:
    """Give ``src`` the extra name ``dst`` (a hard link; a full copy where links fail)."""
    try:
        os.link(src, dst)
    except OSError:
        import shutil

        part = dst.with_name(dst.name + ".part")
        shutil.copyfile(src, part)
        with open(part, "rb") as f:
            os.fsync(f.fileno())
        os.replace(part, dst)
    _fsync_dir(dst.parent)


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _parse_qos_string(text: str) -> tuple[QosProfile, ...]:
    if not text:
        return ()
    try:
        items = yaml.safe_load(text) or []
    except yaml.YAMLError:
        return ()
    out = []
    for it in items:
        def pair(d):
            return (int(d["sec"]), int(d["nsec"]))
        try:
            out.append(QosProfile(
                history=str(it["history"]), depth=int(it["depth"]),
                reliability=str(it["reliability"]), durability=str(it["durability"]),
                deadline=pair(it["deadline"]), lifespan=pair(it["lifespan"]),
                liveliness=str(it["liveliness"]),
                liveliness_lease_duration=pair(it["liveliness_lease_duration"]),
                avoid_ros_namespace_conventions=bool(it["avoid_ros_namespace_conventions"])))
        except (KeyError, TypeError, ValueError):
            continue
    return tuple(out)


# ----------------------------------------------------------------------- CLI
def main(argv: Sequence[str] | None = None) -> int:
    """``python -m synchro_msgs_py.rosbag2 {recover,manifest} BAG_DIR...``."""
    ap = argparse.ArgumentParser(
        prog="python -m synchro_msgs_py.rosbag2",
        description="rosbag2 (Jazzy, MCAP) bag utilities: rebuild a bag whose recorder was "
                    "killed, or print a bag's run manifest.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    rp = sub.add_parser("recover", help="rebuild valid bags from every complete chunk")
    rp.add_argument("bags", nargs="+", help="bag directories (bags/<campaign>/<run>)")
    rp.add_argument("--discard-original", action="store_true",
                    help="do not keep the damaged file as <name>_0.mcap.orig")
    rp.add_argument("--force", action="store_true", help="rebuild even a complete bag")
    mp = sub.add_parser("manifest", help="print the run manifest of a bag as JSON")
    mp.add_argument("bag")
    args = ap.parse_args(argv)
    if args.cmd == "manifest":
        try:
            print(json.dumps(read_manifest(args.bag), indent=2, sort_keys=True))
        except (OSError, ValueError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        return 0
    rc = 0
    for b in args.bags:
        try:
            r = recover_bag(b, keep_original=not args.discard_original, force=args.force)
        except (OSError, ValueError) as exc:
            print(f"{b}: not recovered: {exc}", file=sys.stderr)
            rc = 1
            continue
        kept = f"; damaged file kept as {r.original_kept_as.name}" if r.original_kept_as else ""
        why = r.problem or "no problem found"
        print(f"{b}: recovered {r.message_count} messages ({why}; "
              f"{r.bytes_discarded} bytes discarded){kept}")
    return rc


if __name__ == "__main__":
    sys.exit(main())
