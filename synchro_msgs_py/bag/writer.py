"""Writing rosbag2 (ROS 2 Jazzy) bags in MCAP, in pure Python on the ``mcap`` library.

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
:func:`synchro_msgs_py.bag.recover.recover_bag` tell a complete chunk from a torn one.

Beyond rosbag2, a bag made here also carries the run's manifest (how it was made) as a
Metadata record named ``synchro_manifest``, written first, and its outcome as a
Metadata record ``synchro_run_status`` written at close (``status`` ``complete`` or
``interrupted``, with the reason). The same status is in ``metadata.yaml``'s
``custom_data`` under ``synchro.status``.

Crash safety: every completed chunk goes straight to the operating system (no user-space
buffering), so a process killed outright (SIGKILL) leaves a file whose complete chunks
:func:`synchro_msgs_py.bag.recover.recover_bag` turns back into a valid bag::

    synchro-bag recover bags/<campaign>/<run>

Recovery itself can be killed at any point without losing the recording: the rebuilt
file is written beside the original and swapped in with one rename, after the original
got its second name (``.orig``, a hard link).

Like rosbags' writer, :class:`BagWriter` takes what it records about the run from its
caller: the schema text and type hash of each type (``TopicMetadata`` fields, or a
``schemas`` callable) and the manifest (provenance included); it imports neither the
contract nor package metadata.

An existing bag is never overwritten: :class:`BagWriter` refuses a directory that
already exists (:class:`BagExistsError`).
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import mcap
from mcap.writer import CompressionType, IndexType, Writer

from .format import (DEFAULT_CHUNK_SIZE, MANIFEST_RECORD, PROFILE, ROS_DISTRO, ROSBAG2_RECORD,
                     SCHEMA_ENCODING, STATUS_RECORD, WRITER_VERSION, BagExistsError, TopicMetadata,
                     encode_values, split_type_name)
from .metadata import build_bag_metadata, serialized_metadata, write_metadata_yaml
from .qos import dump_qos_profiles

#: ``type name -> (ros2msg schema text, RIHS01 type hash)``: where a writer gets a type's schema.
SchemaSource = Callable[[str], "tuple[str, str]"]


class DirectFile:
    """Write-through file object: every write reaches the OS immediately.

    ``mcap.writer.Writer`` writes a whole record group per call (a chunk and its
    indexes), so no user-space buffer is needed, and none may hold a completed chunk
    when the process is killed.
    """

    def __init__(self, path: Path):
        self.path = Path(path)
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._pos = 0

    def write(self, data) -> int:
        """Write all of ``data``. On an OS error (a full disk) the part of ``data`` that
        got out is cut off again, so the file ends with the last complete write, and the
        error names the file."""
        view = memoryview(data)
        total = len(view)
        start = self._pos
        done = 0
        try:
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
                done += n
        except OSError as exc:
            if done:
                try:
                    os.ftruncate(self._fd, start)
                    os.lseek(self._fd, start, os.SEEK_SET)
                except OSError:
                    pass
            raise OSError(exc.errno, exc.strerror, str(self.path)) from None
        self._pos += total
        return total

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        try:
            os.fsync(self._fd)
        except OSError as exc:
            raise OSError(exc.errno, exc.strerror, str(self.path)) from None

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass
class _TopicState:
    spec: TopicMetadata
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
    topics : iterable of TopicMetadata
        Topics known up front (more with :meth:`add_topic`).
    manifest : mapping, optional
        How the run was made (campaign, profile, parameters, ...); written first as the
        ``synchro_manifest`` Metadata record (non-string values JSON-encoded), together
        with ``start_time`` unless given. Provenance (package versions, commit) is the
        caller's to put in it.
    custom_data : mapping of str to str, optional
        ``custom_data`` of ``metadata.yaml``.
    chunk_size : int
        Bytes of messages per chunk; bounds the writer's memory and what a SIGKILL loses.
    schemas : callable, optional
        ``type -> (schema text, type hash)`` for topics whose :class:`TopicMetadata`
        leaves ``schema_text`` or ``type_description_hash`` as None (the contract's is
        :func:`synchro_msgs_py.schemas.schema_and_hash`).
    """

    def __init__(self, bag_dir: str | os.PathLike, *, topics: Iterable[TopicMetadata] = (),
                 manifest: Mapping[str, Any] | None = None,
                 custom_data: Mapping[str, str] | None = None,
                 chunk_size: int = DEFAULT_CHUNK_SIZE, ros_distro: str = ROS_DISTRO,
                 schemas: SchemaSource | None = None, max_file_size: int | None = None):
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
        if max_file_size is not None and int(max_file_size) <= 0:
            raise ValueError(f"max_file_size must be > 0 bytes, got {max_file_size!r}")
        self.max_file_size = None if max_file_size is None else int(max_file_size)
        self.name = self.path.name
        self.file_name = f"{self.name}_0.mcap"
        self.mcap_path = self.path / self.file_name
        self.ros_distro = ros_distro
        self.chunk_size = int(chunk_size)
        self.custom_data: dict[str, str] = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self._schema_source = schemas
        self._topics: dict[str, _TopicState] = {}
        self._min_t: int | None = None
        self._max_t: int | None = None
        self._count = 0
        self._closed = False
        self._failed: OSError | None = None
        self._summary: BagSummary | None = None
        # the files done so far of a split bag: (name, start_ns, end_ns, messages)
        self._files_done: list[tuple[str, int, int, int]] = []
        man = dict(manifest or {})
        man.setdefault("start_time", time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        man.setdefault("start_time_ns", time.time_ns())
        man.setdefault("ros_distro", ros_distro)
        man.setdefault("custom_data", dict(self.custom_data))
        self.manifest = man
        self._open_file(0)
        for t in topics:
            self.add_topic(t)

    def _open_file(self, index: int) -> None:
        """Start file ``<name>_<index>.mcap``: header, manifest, every topic known so far."""
        self._file_name = f"{self.name}_{index}.mcap"
        self._file = DirectFile(self.path / self._file_name)
        self._writer = Writer(self._file, chunk_size=self.chunk_size,
                              compression=CompressionType.NONE, index_types=IndexType.ALL,
                              repeat_channels=True, repeat_schemas=True, use_chunking=True,
                              use_statistics=True, use_summary_offsets=True, enable_crcs=True,
                              enable_data_crcs=True)
        self._writer.start(profile=PROFILE, library=(
            f"synchro_msgs_py.bag {WRITER_VERSION} (mcap-python {getattr(mcap, '__version__', '')})"))
        self._schemas: dict[str, int] = {}
        self._f_min: int | None = None
        self._f_max: int | None = None
        self._f_count = 0
        self._writer.add_metadata(MANIFEST_RECORD, encode_values(self.manifest))
        for st in self._topics.values():
            st.channel_id = self._register(st.spec)

    def _register(self, spec: TopicMetadata) -> int:
        sid = self._schemas.get(spec.type)
        if sid is None:
            sid = self._writer.register_schema(name=spec.type, encoding=SCHEMA_ENCODING,
                                               data=spec.schema_text.encode("utf-8"))
            self._schemas[spec.type] = sid
        return self._writer.register_channel(
            topic=spec.name, message_encoding=spec.serialization_format, schema_id=sid,
            metadata={"offered_qos_profiles": dump_qos_profiles(spec.offered_qos_profiles),
                      "topic_type_hash": spec.type_description_hash or ""})

    def _file_entry(self) -> tuple[str, int, int, int]:
        return (self._file_name, self._f_min or 0, self._f_max or 0, self._f_count)

    def _split(self) -> None:
        """``max_file_size`` reached: finish this file (a complete MCAP file) and go on in the next."""
        self._writer.finish()
        self._file.fsync()
        self._file.close()
        self._files_done.append(self._file_entry())
        self._open_file(len(self._files_done))

    # -- topics and messages
    @property
    def topics(self) -> dict[str, TopicMetadata]:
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

    @property
    def failed(self) -> OSError | None:
        """The write error that stopped this bag (see :meth:`fail`), or None."""
        return self._failed

    def add_topic(self, spec: TopicMetadata) -> int:
        """Register a topic (schema once per type, a channel per topic); its channel id."""
        self._check_open()
        if spec.name in self._topics:
            raise ValueError(f"topic {spec.name!r} already added")
        spec = self._resolved(spec)
        cid = self._register(spec)
        self._topics[spec.name] = _TopicState(spec, cid)
        return cid

    def add_metadata(self, name: str, values: Mapping[str, Any]) -> None:
        """One more Metadata record (values JSON-encoded unless strings), e.g. the simulation
        node's parameters at a reset."""
        self._check_open()
        self._writer.add_metadata(name, encode_values(dict(values)))

    def _resolved(self, spec: TopicMetadata) -> TopicMetadata:
        split_type_name(spec.type)
        if spec.schema_text is not None and spec.type_description_hash is not None:
            return spec
        if self._schema_source is None:
            raise ValueError(f"topic {spec.name!r}: no schema text or type hash for {spec.type} "
                             f"(give them in TopicMetadata or pass schemas=)")
        text, th = self._schema_source(spec.type)
        return replace(spec, schema_text=text if spec.schema_text is None else spec.schema_text,
                       type_description_hash=(th if spec.type_description_hash is None
                                              else spec.type_description_hash))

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
        if self.max_file_size is not None and self._f_count and self._file.tell() >= self.max_file_size:
            self._split()
        self._writer.add_message(channel_id=st.channel_id, log_time=t, data=bytes(data),
                                 publish_time=pt, sequence=int(sequence) & 0xFFFFFFFF)
        st.count += 1
        self._count += 1
        self._f_count += 1
        if self._min_t is None or t < self._min_t:
            self._min_t = t
        if self._max_t is None or t > self._max_t:
            self._max_t = t
        if self._f_min is None or t < self._f_min:
            self._f_min = t
        if self._f_max is None or t > self._f_max:
            self._f_max = t

    def flush(self) -> None:
        """Finish the chunk in progress and hand it to the OS (recoverable from now on)."""
        self._check_open()
        self._writer.flush()

    def fail(self, error: OSError) -> None:
        """Give up on a bag after a write error (a full disk): the file keeps its complete
        chunks (a failed write is cut off again, see :class:`DirectFile`) and is closed
        without a summary, so ``synchro-bag recover`` rebuilds it once there is room;
        :meth:`close` then raises ``error``. No ``metadata.yaml`` is written."""
        if self._closed:
            return
        self._failed = error
        self._closed = True
        self._file.close()

    def _check_open(self) -> None:
        if self._closed:
            if self._failed is not None:
                raise self._failed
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
            ros_distro=self.ros_distro,
            files=self._files_done + [self._file_entry()])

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

        Raises
        ------
        OSError
            The bag failed on a write error (:meth:`fail`), or fails now.
        """
        if self._closed:
            if self._failed is not None:
                raise self._failed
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
        try:
            self._writer.add_metadata(STATUS_RECORD, encode_values(rec))
            meta = self.bag_metadata(state)
            self._writer.add_metadata(ROSBAG2_RECORD, serialized_metadata(meta))
            self._writer.finish()
            self._file.fsync()
            self._file.close()
            self._closed = True
            write_metadata_yaml(self.path, meta)
        except OSError as exc:
            self.fail(exc)
            raise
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
