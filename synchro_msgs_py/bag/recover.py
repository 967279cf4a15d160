"""Rebuilding a bag whose recorder was killed, from every complete chunk of its file.

The one implementation behind ``synchro-bag recover``. Killed at any point, it leaves
the recording intact (see :func:`recover_bag`).
"""
from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, IndexType, Writer

from .format import (DEFAULT_CHUNK_SIZE, MANIFEST_RECORD, PROFILE, ROS_DISTRO, ROSBAG2_RECORD,
                     STATUS_RECORD, WRITER_VERSION, BagExistsError, TopicMetadata, decode_values)
from .metadata import build_bag_metadata, serialized_metadata, write_metadata_yaml
from .qos import parse_qos_profiles
from .scan import Scan
from .writer import DirectFile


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
    probe = Scan(src)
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
    scan = Scan(src)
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
    file = DirectFile(tmp)
    w = Writer(file, chunk_size=DEFAULT_CHUNK_SIZE, compression=CompressionType.NONE,
               index_types=IndexType.ALL, enable_crcs=True, enable_data_crcs=True)
    started = False
    for rec in scan.records():
        if not started:
            header_library = scan.header[1] if scan.header else ""
            w.start(profile=scan.header[0] if scan.header else PROFILE,
                    library=header_library or f"synchro_msgs_py.bag {WRITER_VERSION}")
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
            if rec.name in (ROSBAG2_RECORD, STATUS_RECORD):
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
    topics: list[tuple[TopicMetadata, int]] = []
    for old_id, ch in channels.items():
        sch = schemas.get(ch.schema_id)
        qos = parse_qos_profiles(ch.metadata.get("offered_qos_profiles", ""))
        spec = TopicMetadata(ch.topic, sch.name if sch else "", qos,
                         sch.data.decode("utf-8") if sch else "",
                         ch.metadata.get("topic_type_hash", ""), ch.message_encoding)
        topics.append((spec, counts[old_id]))
    distro = decode_values(manifest).get("ros_distro", ROS_DISTRO) if manifest else ROS_DISTRO
    meta = build_bag_metadata(file_name=src.name, topics=topics, start_ns=t_min or 0,
                              end_ns=t_max or 0, custom_data=custom, ros_distro=str(distro))
    w.add_metadata(ROSBAG2_RECORD, serialized_metadata(meta))
    w.finish()
    file.fsync()
    file.close()
    if link_original:
        _second_name(src, orig)  # src keeps its name: no moment without it
    kept = orig if orig.exists() else None
    os.replace(tmp, src)         # the one step that swaps old for new
    _fsync_dir(bag)
    write_metadata_yaml(bag, meta)
    return RecoveryReport(bag, src, kept, total,
                          {channels[c].topic: n for c, n in counts.items()},
                          scan.valid_end, max(0, scan.size - scan.valid_end), scan.problem,
                          scan.complete)


def _second_name(src: Path, dst: Path) -> None:
    """Give ``src`` the extra name ``dst`` (a hard link; a full copy where links fail)."""
    try:
        os.link(src, dst)
    except OSError:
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
