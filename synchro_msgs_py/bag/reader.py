"""Opening rosbag2 MCAP bags and reading their messages in batches.

A bag is a rosbag2 directory (``metadata.yaml`` plus one or more ``.mcap``
files, as ``ros2 bag record`` or the ``rosbags`` writer leave it; every file
it lists must be there), a directory holding a single ``.mcap`` file and no
``metadata.yaml`` (a recorder killed before writing it), or a bare ``.mcap``
file. Several ``.mcap`` files without ``metadata.yaml`` are separate bags. A
directory whose ``metadata.yaml`` names the ``sqlite3`` storage is read through
rosbags (:mod:`.sqlite`) into the same objects. The MCAP structure (schemas, channels, chunk indexes, statistics,
metadata records) is read with the ``mcap`` library's reader. Message records
are then located inside each decompressed chunk from the chunk's message
indexes -- arrays of (log_time, offset) that numpy reads in one go -- and the
payloads of one topic are handed to its batch decoder as a 2-D byte array.
Files without indexes are scanned record by record.

Every problem with the input is raised as :class:`BagError`, whose text names
the file and the problem.

Checksums: MCAP gives three CRC-32s, and each one a file carries (non-zero) is
checked before anything it covers is used:

* the footer's ``summary_crc``, over the summary and summary-offset sections and
  the footer up to that field (schemas, channels, chunk indexes, statistics,
  metadata index), on opening;
* the data-end record's ``data_section_crc``, over every byte before that record
  (magic, header, chunks, message indexes, metadata records), on opening, in one
  sequential read of the file (``verify_data=False`` skips it);
* each chunk's ``uncompressed_crc``, over its records, whenever a chunk is read
  (unless the data-section CRC, which covers the chunk's bytes, was verified).

What no CRC covers: ``metadata.yaml`` (a text file beside the ``.mcap`` files),
and whatever a writer left without one (a zero CRC means "not computed": MCAP
files written with ``enable_data_crcs`` off, as this project's bags were before
it was turned on, have no data-section CRC, so their metadata records and
message indexes are unprotected). A failed check names the file and the
section; ``synchro-bag recover --force`` rebuilds the bag from the chunks that
still pass theirs.
"""
from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np
import yaml
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, ChunkIndex, Message, Schema, Statistics
from mcap.stream_reader import StreamReader

from . import cdr
from .format import MCAP_MAGIC, ROSBAG2_RECORD, normalize_type
from .manifest import decode_manifest

try:  # Python 3.14 has it in the standard library; before that, the backport rosbags depends on
    from compression import zstd as _zstd  # type: ignore[import-not-found]
except ImportError:  # pragma: no cover - depends on the interpreter
    try:
        from backports import zstd as _zstd  # type: ignore[no-redef]
    except ImportError:
        _zstd = None
try:
    import lz4.frame as _lz4
except ImportError:  # pragma: no cover
    _lz4 = None

_OP_FOOTER = 0x02
_OP_MESSAGE = 0x05
_OP_MESSAGE_INDEX = 0x07
_OP_DATA_END = 0x0F
_FOOTER_LEN = 1 + 8 + 8 + 8 + 4      # opcode, length, summary_start, summary_offset_start, summary_crc
_DATA_END_LEN = 1 + 8 + 4            # opcode, length, data_section_crc
_CRC_BLOCK = 8 << 20
_RECOVER_HINT = "the file is damaged; `synchro-bag recover --force` rebuilds it from its intact chunks"
# message record: opcode u8, length u64, channel u16, sequence u32, log_time u64, publish_time u64, data
_MSG_HEAD = 1 + 8 + 2 + 4 + 8 + 8


class BagError(Exception):
    """A bag that cannot be read as asked; ``str()`` is ``"<path>: <problem>"``."""

    def __init__(self, path: str | Path, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = str(path)
        self.problem = problem


@dataclass
class TopicInfo:
    """One topic of a bag (all channels with that name)."""

    name: str
    msgtype: str
    count: int = 0
    channel_ids: list[tuple[int, int]] = field(default_factory=list)  # (file index, channel id)
    serialization_format: str = "cdr"
    offered_qos_profiles: str = ""
    type_hash: str = ""
    schema_name: str = ""
    schema_text: str = ""


@dataclass
class Series:
    """The decoded messages of one topic, in log-time order.

    Attributes
    ----------
    topic, msgtype : str
    log_time, publish_time : np.ndarray of int64
        Nanoseconds; ``log_time`` is the receive time.
    columns : dict
        Decoder output: arrays with one row per message, lists, or per-topic
        constants (joint names, array labels).
    """

    topic: str
    msgtype: str
    log_time: np.ndarray
    publish_time: np.ndarray
    columns: dict

    def __len__(self) -> int:
        return len(self.log_time)

    def __getitem__(self, key: str):
        return self.columns[key]


@dataclass
class RawMessage:
    topic: str
    log_time: int
    publish_time: int
    data: bytes


def _decompress(path: Path, compression: str, data: bytes, size: int) -> bytes:
    try:
        if compression == "":
            out = data
        elif compression == "zstd":
            if _zstd is None:
                raise BagError(path, "zstd-compressed chunks need the 'backports.zstd' package")
            out = _zstd.decompress(data)
        elif compression == "lz4":
            if _lz4 is None:
                raise BagError(path, "lz4-compressed chunks need the 'lz4' package")
            out = _lz4.decompress(data)
        else:
            raise BagError(path, f"unsupported chunk compression {compression!r}")
    except BagError:
        raise
    except Exception as exc:  # every codec raises its own error type
        raise BagError(path, f"corrupt chunk: {compression} data does not decompress ({exc})") from None
    if len(out) != size:
        raise BagError(path, f"corrupt chunk: {len(out)} bytes after decompression, {size} declared")
    return out


def _chunk_records_bytes(path: Path, chunk: Chunk, where: str, check_crc: bool = True) -> bytes:
    """The records of a chunk, decompressed and checked against its ``uncompressed_crc``.

    ``check_crc=False`` where the data-section CRC, which covers the chunk's stored bytes,
    has been verified already (computing both would cost twice the time for nothing).
    """
    raw = _decompress(path, chunk.compression, chunk.data, chunk.uncompressed_size)
    if check_crc and chunk.uncompressed_crc and zlib.crc32(raw) != chunk.uncompressed_crc:
        raise BagError(path, f"corrupt chunk {where}: CRC mismatch; {_RECOVER_HINT}")
    return raw


def _crc_of_range(fh, start: int, end: int) -> int:
    fh.seek(start)
    crc, left = 0, end - start
    while left > 0:
        block = fh.read(min(_CRC_BLOCK, left))
        if not block:
            break
        crc = zlib.crc32(block, crc)
        left -= len(block)
    return crc


def _gather_u64(buf: np.ndarray, pos: np.ndarray) -> np.ndarray:
    idx = pos[:, None] + np.arange(8)
    return np.ascontiguousarray(buf[idx]).view("<u8").ravel()


def _rows(buf: np.ndarray, start: np.ndarray, length: int) -> np.ndarray:
    """``(n, length)`` bytes starting at each of ``start``.

    A zero-copy view when the starts are evenly spaced; otherwise rows of a
    sliding-window view are taken, which copies ``length`` bytes per row
    instead of indexing every byte.
    """
    n = len(start)
    if n > 1:
        step = int(start[1] - start[0])
        if step >= length and (np.diff(start) == step).all():
            base = buf[int(start[0]):]
            return np.lib.stride_tricks.as_strided(base, shape=(n, length), strides=(step, 1), writeable=False)
    if length == 0:
        return np.zeros((n, 0), dtype=np.uint8)
    return np.lib.stride_tricks.sliding_window_view(buf, length)[start]


class _File:
    """One ``.mcap`` file: structure read with mcap's SeekingReader."""

    def __init__(self, path: Path, index: int, verify_data: bool = True) -> None:
        self.path = path
        self.index = index
        self.verify_data = verify_data
        self.data_verified = False   # the data-section CRC was there and matched
        try:
            self.fh = open(path, "rb")
        except OSError as exc:
            raise BagError(path, f"cannot open: {exc.strerror}") from None
        try:
            self._load()
        except BagError:
            self.fh.close()
            raise
        except Exception as exc:  # anything the mcap reader raises on a damaged file
            self.fh.close()
            raise BagError(path, f"corrupt MCAP structure ({type(exc).__name__}: {exc})") from None

    def _load(self) -> None:
        fh = self.fh
        size = fh.seek(0, io.SEEK_END)
        fh.seek(0)
        head = fh.read(8)
        if head != MCAP_MAGIC:
            if not head:
                raise BagError(self.path, "empty file")
            raise BagError(self.path, "not an MCAP file (bad magic bytes)")
        fh.seek(size - 8)
        if size < 8 + 9 + 20 + 8 or fh.read(8) != MCAP_MAGIC:
            raise BagError(self.path, "truncated: the file does not end with the MCAP footer "
                                      "(the recorder did not finish); try `synchro-bag recover`")
        self._check_crcs(size)
        fh.seek(0)
        self.reader = SeekingReader(fh, record_size_limit=None)
        try:
            summary = self.reader.get_summary()
        except (McapError, struct.error, ValueError, EOFError) as exc:
            raise BagError(self.path, f"truncated or corrupt summary section ({exc})") from None
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.chunk_indexes: list[ChunkIndex] = []
        self.statistics: Statistics | None = None
        self.linear = summary is None or (not summary.chunk_indexes and summary.statistics is not None
                                          and summary.statistics.message_count > 0)
        if summary is not None:
            self.schemas = dict(summary.schemas)
            self.channels = dict(summary.channels)
            self.chunk_indexes = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
            self.statistics = summary.statistics
        if self.linear:
            self._scan_structure()
        self.metadata: dict[str, dict[str, str]] = {}
        try:
            for rec in self.reader.iter_metadata():
                self.metadata[rec.name] = dict(rec.metadata)
        except Exception as exc:  # damaged metadata section
            raise BagError(self.path, f"corrupt metadata record ({exc})") from None

    def _check_crcs(self, size: int) -> None:
        """The footer's summary CRC and the data-end record's data-section CRC (see the module text)."""
        fh = self.fh
        footer_at = size - 8 - _FOOTER_LEN
        fh.seek(footer_at)
        foot = fh.read(_FOOTER_LEN)
        op, length, summary_start, offsets_start, summary_crc = struct.unpack("<BQQQI", foot)
        if op != _OP_FOOTER or length != _FOOTER_LEN - 9:
            return  # not a footer where one must be: the mcap reader names the problem
        if summary_crc:
            start = summary_start or offsets_start or footer_at
            if not 8 <= start <= footer_at:
                raise BagError(self.path, f"corrupt footer: summary offset {start} outside the file; "
                                          f"{_RECOVER_HINT}")
            if _crc_of_range(fh, start, footer_at + _FOOTER_LEN - 4) != summary_crc:
                raise BagError(self.path, f"summary section fails its CRC check (schemas, channels, indexes "
                                          f"or statistics changed since writing); {_RECOVER_HINT}")
        if not self.verify_data:
            return
        data_end_at = (summary_start or offsets_start or footer_at) - _DATA_END_LEN
        if data_end_at < 8:
            return
        fh.seek(data_end_at)
        op, length, data_crc = struct.unpack("<BQI", fh.read(_DATA_END_LEN))
        plain = (op == _OP_DATA_END, length == _DATA_END_LEN - 9)
        if plain == (True, True) and not data_crc:
            return  # the writer computed no data-section CRC
        if plain != (True, True):
            if any(plain):  # a data-end record with its opcode or length damaged
                raise BagError(self.path, f"corrupt data-end record at byte {data_end_at}; {_RECOVER_HINT}")
            return  # no plain data-end record before the summary (another writer's layout): nothing to check
        if _crc_of_range(fh, 0, data_end_at) != data_crc:
            raise BagError(self.path, f"data section fails its CRC check (a chunk, message index or metadata "
                                      f"record changed since writing); {_RECOVER_HINT}")
        self.data_verified = True

    def _records(self) -> Iterator:
        self.fh.seek(0)
        yield from StreamReader(self.fh, emit_chunks=True, record_size_limit=None).records

    def _scan_structure(self) -> None:
        """No usable index: one pass over the file for schemas, channels and counts."""
        counts: dict[int, int] = {}
        for rec in self._records():
            if isinstance(rec, Schema):
                self.schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                self.channels[rec.id] = rec
            elif isinstance(rec, Message):
                counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
            elif isinstance(rec, Chunk):
                for r in self._chunk_records(rec):
                    if isinstance(r, tuple):
                        counts[r[0]] = counts.get(r[0], 0) + 1
                    elif isinstance(r, Schema):
                        self.schemas[r.id] = r
                    elif isinstance(r, Channel):
                        self.channels[r.id] = r
        self.linear_counts = counts

    def _chunk_records(self, chunk: Chunk) -> Iterator:
        """Records of a chunk: Schema/Channel objects, messages as (channel, offset) tuples."""
        raw = _chunk_records_bytes(self.path, chunk, f"starting at log time {chunk.message_start_time}",
                                   not self.data_verified)
        o = 0
        n = len(raw)
        while o + 9 <= n:
            op = raw[o]
            (length,) = struct.unpack_from("<Q", raw, o + 1)
            end = o + 9 + length
            if end > n:
                raise BagError(self.path, "corrupt chunk: a record runs past the end of its chunk")
            if op == _OP_MESSAGE:
                yield (struct.unpack_from("<H", raw, o + 9)[0], o)
            elif op in (0x03, 0x04):
                stream = ReadDataStream(io.BytesIO(raw[o + 9:end]))
                yield Schema.read(stream) if op == 0x03 else Channel.read(stream)
            o = end

    def counts(self) -> dict[int, int]:
        if self.linear:
            return dict(self.linear_counts)
        if self.statistics is not None and self.statistics.channel_message_counts:
            return dict(self.statistics.channel_message_counts)
        return {}

    def close(self) -> None:
        self.fh.close()

    def channel_span(self, cid: int) -> tuple[int, int] | None:
        """(first, last) log time of a channel's messages in this file, or None without messages.

        Read from the chunks' message indexes where every chunk has them;
        otherwise from the message records themselves.
        """
        lo = hi = None
        if not self.linear and self.chunk_indexes and all(ci.message_index_offsets for ci in self.chunk_indexes):
            for ci in self.chunk_indexes:
                off = ci.message_index_offsets.get(cid)
                if off is None:
                    continue
                self.fh.seek(off)
                head = self.fh.read(15)  # opcode, record length, channel id, entries length
                if len(head) < 15 or head[0] != _OP_MESSAGE_INDEX:
                    break
                (nbytes,) = struct.unpack_from("<I", head, 11)
                ent = np.frombuffer(self.fh.read(nbytes), dtype="<u8")
                if len(ent) != 2 * (nbytes // 16):
                    break
                if len(ent):
                    times = ent[0::2]
                    lo = int(times.min()) if lo is None else min(lo, int(times.min()))
                    hi = int(times.max()) if hi is None else max(hi, int(times.max()))
            else:
                return None if lo is None else (lo, hi)
            lo = hi = None  # an index that does not read: take the records instead
        for _cid, buf, off in self.iter_chunk_batches({cid}):
            times = _gather_u64(buf, off + 15)
            lo = int(times.min()) if lo is None else min(lo, int(times.min()))
            hi = int(times.max()) if hi is None else max(hi, int(times.max()))
        return None if lo is None else (lo, hi)

    # -- message access ----------------------------------------------------------------
    def _read_chunk(self, ci: ChunkIndex) -> tuple[np.ndarray, bytes]:
        self.fh.seek(ci.chunk_start_offset + 9)
        try:
            chunk = Chunk.read(ReadDataStream(self.fh))
        except Exception as exc:
            raise BagError(self.path, f"corrupt chunk at byte {ci.chunk_start_offset} ({exc})") from None
        raw = _chunk_records_bytes(self.path, chunk, f"at byte {ci.chunk_start_offset}", not self.data_verified)
        idx = b""
        if ci.message_index_length:
            self.fh.seek(ci.chunk_start_offset + ci.chunk_length)
            idx = self.fh.read(ci.message_index_length)
        return np.frombuffer(raw, dtype=np.uint8), idx

    def _index_offsets(self, ci: ChunkIndex, idx: bytes, channels: set[int]) -> dict[int, np.ndarray] | None:
        if not ci.message_index_offsets:
            return None
        base = ci.chunk_start_offset + ci.chunk_length
        out = {}
        for cid, off in ci.message_index_offsets.items():
            if cid not in channels:
                continue
            p = off - base
            if p < 0 or p + 15 > len(idx) or idx[p] != _OP_MESSAGE_INDEX:
                return None  # index does not match: scan instead
            (nbytes,) = struct.unpack_from("<I", idx, p + 11)
            ent = np.frombuffer(idx, dtype="<u8", count=2 * (nbytes // 16), offset=p + 15)
            out[cid] = ent[1::2].astype(np.int64)
        return out

    def iter_chunk_batches(self, channels: set[int]) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
        """Per chunk and wanted channel: ``(channel, buffer, record offsets)``."""
        if self.linear:
            yield from self._iter_linear(channels)
            return
        for ci in self.chunk_indexes:
            if ci.message_index_offsets and not channels.intersection(ci.message_index_offsets):
                continue
            buf, idx = self._read_chunk(ci)
            offsets = self._index_offsets(ci, idx, channels)
            if offsets is None:
                offsets = self._scan(buf, channels)
            for cid, off in offsets.items():
                if len(off):
                    yield cid, buf, np.sort(off)

    def _scan(self, buf: np.ndarray, channels: set[int]) -> dict[int, np.ndarray]:
        raw = buf.tobytes() if not isinstance(buf, (bytes, bytearray)) else buf
        found: dict[int, list[int]] = {}
        o, n = 0, len(raw)
        unpack = struct.unpack_from
        while o + 9 <= n:
            op, length = unpack("<BQ", raw, o)
            if op == _OP_MESSAGE:
                cid = unpack("<H", raw, o + 9)[0]
                if cid in channels:
                    found.setdefault(cid, []).append(o)
            o += 9 + length
        if o != n:
            raise BagError(self.path, "corrupt chunk: a record runs past the end of its chunk")
        return {cid: np.array(v, dtype=np.int64) for cid, v in found.items()}

    def _iter_linear(self, channels: set[int]) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
        try:
            for rec in self._records():
                if isinstance(rec, Chunk):
                    buf = np.frombuffer(_chunk_records_bytes(self.path, rec, f"starting at log time "
                                                                          f"{rec.message_start_time}",
                                                             not self.data_verified),
                                        dtype=np.uint8)
                    for cid, off in self._scan(buf, channels).items():
                        yield cid, buf, off
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    # an unchunked message: rebuild its record so the batch path applies
                    head = struct.pack("<BQHIQQ", _OP_MESSAGE, _MSG_HEAD - 9 + len(rec.data), rec.channel_id,
                                       rec.sequence, rec.log_time, rec.publish_time)
                    yield rec.channel_id, np.frombuffer(head + rec.data, dtype=np.uint8), np.zeros(1, np.int64)
        except BagError:
            raise
        except Exception as exc:
            raise BagError(self.path, f"truncated or corrupt data section ({type(exc).__name__}: {exc})") from None


def _load_yaml(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise BagError(path, f"metadata.yaml is not readable YAML ({exc})") from None
    if not isinstance(data, dict):
        raise BagError(path, "metadata.yaml does not hold a mapping")
    return data.get("rosbag2_bagfile_information", data)


class Bag:
    """A rosbag2 bag (directory) or a bare ``.mcap`` file, opened for reading.

    A directory whose ``metadata.yaml`` names the ``sqlite3`` storage is read through
    rosbags (:mod:`.sqlite`); everything else here is the same for both.

    Use :func:`open_bag`. Closing is optional (``with`` works); the files are
    closed when the object is collected.
    """

    def __init__(self, path: str | Path, *, verify_data: bool = True) -> None:
        self.path = Path(path)
        self.files: list[Path] = []
        self.rosbag2: dict = {}
        p = self.path
        if not p.exists():
            raise BagError(p, "no such file or directory")
        if p.is_dir():
            meta = p / "metadata.yaml"
            if meta.exists():
                self.rosbag2 = _load_yaml(meta)
                storage = str(self.rosbag2.get("storage_identifier", "mcap"))
                if storage and storage not in ("mcap", "sqlite3"):
                    raise BagError(p, f"storage {storage!r} is not supported (only mcap and sqlite3)")
                ext = ".db3" if storage == "sqlite3" else ".mcap"
                rel = [str(f) for f in self.rosbag2.get("relative_file_paths", []) or [] if str(f).endswith(ext)]
                missing = [f for f in rel if not (p / f).is_file()]
                if missing:
                    which = "which does not exist" if len(missing) == 1 else "which do not exist"
                    raise BagError(p, f"metadata.yaml lists {', '.join(missing)}, {which} "
                                      f"(a split bag with a file missing)")
                self.files = [p / f for f in rel]
                if storage == "sqlite3":
                    if not self.files:
                        raise BagError(p, "not a bag: metadata.yaml of a sqlite3 bag lists no .db3 file")
                    self._open_sqlite()
                    return
            if not self.files:
                found = sorted(p.glob("*.mcap"))
                if len(found) > 1 and not meta.exists():
                    raise BagError(p, f"{len(found)} .mcap files and no metadata.yaml: each file is a bag "
                                      f"of its own (name one, or name the folder to take them all)")
                self.files = found
            if not self.files:
                raise BagError(p, "not a bag: no .mcap file in the directory")
        elif p.suffix == ".db3":
            raise BagError(p, "a sqlite3 bag file is read through its bag directory (the one with "
                              "metadata.yaml): name the directory")
        else:
            self.files = [p]
        self._files: list = []   # _File per .mcap file, or one SqliteStorage
        try:
            for i, f in enumerate(self.files):
                self._files.append(_File(f, i, verify_data))
        except BagError:
            self.close()
            raise
        self._build_topics()

    def _open_sqlite(self) -> None:
        # rosbags (with apsw) is loaded only for the sqlite3 bags that need it (~0.1 s)
        from .sqlite import SqliteStorage  # noqa: PLC0415 - import cycle: the sqlite storage builds on this module's records

        self._files = [SqliteStorage(self.path)]
        self._build_topics()

    # -- structure ----------------------------------------------------------------------
    def _build_topics(self) -> None:
        self.topics: dict[str, TopicInfo] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        yaml_topics = {}
        for t in self.rosbag2.get("topics_with_message_count", []) or []:
            md = (t or {}).get("topic_metadata", {}) or {}
            if md.get("name"):
                yaml_topics[md["name"]] = md
        for f in self._files:
            counts = f.counts()
            for cid, ch in sorted(f.channels.items()):
                schema = f.schemas.get(ch.schema_id)
                msgtype = normalize_type(schema.name) if schema is not None else ""
                if not msgtype:
                    msgtype = normalize_type(str(yaml_topics.get(ch.topic, {}).get("type", "")))
                info = self.topics.get(ch.topic)
                if info is None:
                    ym = yaml_topics.get(ch.topic, {})
                    qos = ch.metadata.get("offered_qos_profiles", "") or ym.get("offered_qos_profiles", "")
                    if not isinstance(qos, str):
                        qos = yaml.safe_dump(qos)
                    info = TopicInfo(
                        name=ch.topic, msgtype=msgtype,
                        serialization_format=ch.message_encoding or "cdr",
                        offered_qos_profiles=qos,
                        type_hash=ch.metadata.get("topic_type_hash", "") or str(ym.get("type_description_hash", "")),
                        schema_name=schema.name if schema is not None else "",
                        schema_text=schema.data.decode(errors="replace") if schema is not None else "",
                    )
                    self.topics[ch.topic] = info
                elif msgtype and info.msgtype != msgtype:
                    raise BagError(f.path, f"topic {ch.topic} has two types, {info.msgtype} and {msgtype}")
                info.channel_ids.append((f.index, cid))
                info.count += counts.get(cid, 0)
            for name, md in f.metadata.items():
                self.metadata.setdefault(name, md)
        if not self.rosbag2 and ROSBAG2_RECORD in self.metadata:
            try:
                self.rosbag2 = yaml.safe_load(self.metadata[ROSBAG2_RECORD].get("serialized_metadata", "")) or {}
                self.rosbag2 = self.rosbag2.get("rosbag2_bagfile_information", self.rosbag2)
            except yaml.YAMLError:
                self.rosbag2 = {}
        starts, ends = [], []
        for f in self._files:
            st = f.statistics
            if st is not None and st.message_count:
                starts.append(st.message_start_time)
                ends.append(st.message_end_time)
            elif f.chunk_indexes:
                starts.append(min(c.message_start_time for c in f.chunk_indexes))
                ends.append(max(c.message_end_time for c in f.chunk_indexes))
        self.start_ns = min(starts) if starts else 0
        self.end_ns = max(ends) if ends else 0

    @property
    def duration(self) -> float:
        """Seconds from the first to the last message (log time)."""
        return (self.end_ns - self.start_ns) * 1e-9

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    def manifest(self) -> tuple[dict, dict]:
        """(run manifest, run status) from the records already read; empty dicts if absent.

        Taken from the summary this bag has read (:func:`.manifest.read_manifest` would read
        the whole file a second time: it is made for torn files); a bag from another
        recorder has no manifest at all.
        """
        return decode_manifest(self.metadata, (self.rosbag2 or {}).get("custom_data"))

    def topic_span(self, topic: str) -> tuple[int, int] | None:
        """(first, last) log time in ns of one topic's messages, or None if it has none."""
        spans = [self._files[fi].channel_span(cid) for fi, cid in self._wanted([topic])[topic].channel_ids]
        spans = [sp for sp in spans if sp is not None]
        if not spans:
            return None
        return min(sp[0] for sp in spans), max(sp[1] for sp in spans)

    def close(self) -> None:
        for f in getattr(self, "_files", []):
            f.close()

    def __enter__(self) -> "Bag":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()

    # -- reading ------------------------------------------------------------------------
    def _wanted(self, topics: Iterable[str] | None) -> dict[str, TopicInfo]:
        if topics is None:
            return dict(self.topics)
        out = {}
        for t in topics:
            if t not in self.topics:
                raise BagError(self.path, f"no topic {t}")
            out[t] = self.topics[t]
        return out

    def read(self, topics: Iterable[str] | None = None) -> dict[str, Series]:
        """Decode the messages of ``topics`` (all by default) into :class:`Series`."""
        wanted = self._wanted(topics)
        decoders: dict[str, cdr.BatchDecoder] = {}
        for name, info in wanted.items():
            if info.serialization_format != "cdr":
                raise BagError(self.path, f"topic {name}: serialization {info.serialization_format!r} is not cdr")
            try:
                decoders[name] = cdr.decoder_for(info.msgtype, info.schema_name, info.schema_text)
            except cdr.CdrError as exc:
                raise BagError(self.path, f"topic {name}: {exc}") from None
        parts: dict[str, list[tuple[np.ndarray, np.ndarray, dict]]] = {n: [] for n in wanted}
        for f in self._files:
            by_cid = {cid: name for name, info in wanted.items() for (fi, cid) in info.channel_ids if fi == f.index}
            if not by_cid:
                continue
            for cid, buf, off in f.iter_chunk_batches(set(by_cid)):
                name = by_cid[cid]
                try:
                    parts[name].append(self._decode_batch(f.path, decoders[name], buf, off))
                except cdr.CdrError as exc:
                    raise BagError(f.path, f"topic {name}: message does not decode as "
                                           f"{wanted[name].msgtype} ({exc})") from None
        out = {}
        for name, plist in parts.items():
            dec = decoders[name]
            if plist:
                log = np.concatenate([p[0] for p in plist])
                pub = np.concatenate([p[1] for p in plist])
                try:
                    cols = dec.finish([p[2] for p in plist])
                except cdr.CdrError as exc:
                    raise BagError(self.path, f"topic {name}: {exc}") from None
            else:
                log = np.zeros(0, np.int64)
                pub = np.zeros(0, np.int64)
                cols = dec.empty()
            if len(log) > 1 and (np.diff(log) < 0).any():
                order = np.argsort(log, kind="stable")
                log, pub = log[order], pub[order]
                cols = {k: (v[order] if isinstance(v, np.ndarray) and len(v) == len(order) else
                            [v[i] for i in order] if isinstance(v, list) else v) for k, v in cols.items()}
            out[name] = Series(name, wanted[name].msgtype, log, pub, cols)
        return out

    @staticmethod
    def _decode_batch(path: Path, dec: cdr.BatchDecoder, buf: np.ndarray, off: np.ndarray):
        n = len(buf)
        if (off + _MSG_HEAD > n).any() or (buf[off] != _OP_MESSAGE).any():
            raise BagError(path, "corrupt chunk: message index points at something that is not a message")
        length = _gather_u64(buf, off + 1).astype(np.int64)
        end = off + 9 + length
        if (end > n).any() or (length < _MSG_HEAD - 9).any():
            raise BagError(path, "corrupt chunk: a message runs past the end of its chunk")
        log = _gather_u64(buf, off + 15).astype(np.int64)
        pub = _gather_u64(buf, off + 23).astype(np.int64)
        data_start = off + _MSG_HEAD
        data_len = length - (_MSG_HEAD - 9)
        lengths = np.unique(data_len)
        if len(lengths) == 1:
            rows = _rows(buf, data_start, int(lengths[0]))
            return log, pub, cdr.decode_rows_or_list(dec, rows)
        # mixed sizes (strings, changing joints): decode each size, then restore the order
        groups = []
        for L in lengths:
            sel = np.nonzero(data_len == L)[0]
            groups.append((sel, cdr.decode_rows_or_list(dec, _rows(buf, data_start[sel], int(L)))))
        return log, pub, _merge_groups(groups, len(off))

    def iter_raw(self, topics: Iterable[str] | None = None) -> list[RawMessage]:
        """All messages of ``topics`` as stored bytes, sorted by log time (for playback)."""
        wanted = self._wanted(topics)
        msgs: list[RawMessage] = []
        for f in self._files:
            by_cid = {cid: name for name, info in wanted.items() for (fi, cid) in info.channel_ids if fi == f.index}
            if not by_cid:
                continue
            for cid, buf, off in f.iter_chunk_batches(set(by_cid)):
                length = _gather_u64(buf, off + 1).astype(np.int64)
                log = _gather_u64(buf, off + 15).astype(np.int64)
                pub = _gather_u64(buf, off + 23).astype(np.int64)
                raw = buf.tobytes()
                name = by_cid[cid]
                for o, L, lt, pt in zip(off.tolist(), length.tolist(), log.tolist(), pub.tolist()):
                    msgs.append(RawMessage(name, lt, pt, raw[o + _MSG_HEAD:o + 9 + L]))
        msgs.sort(key=lambda m: m.log_time)
        return msgs


def _merge_groups(groups: list[tuple[np.ndarray, dict]], n: int) -> dict:
    out: dict = {}
    for sel, cols in groups:
        for key, val in cols.items():
            if isinstance(val, np.ndarray) and val.ndim >= 1 and len(val) == len(sel):
                if key not in out:
                    out[key] = np.zeros((n,) + val.shape[1:], dtype=val.dtype)
                    if val.dtype.kind == "f":
                        out[key][:] = np.nan
                if out[key].shape[1:] != val.shape[1:]:
                    raise cdr.CdrError(f"field {key} changes size between messages")
                out[key][sel] = val
            elif isinstance(val, list):
                lst = out.setdefault(key, [None] * n)
                for i, v in zip(sel.tolist(), val):
                    lst[i] = v
            else:
                out.setdefault(key, val)
    return out


def open_bag(path: str | Path, *, verify_data: bool = True) -> Bag:
    """Open a rosbag2 directory (mcap or sqlite3 storage) or a bare ``.mcap`` file.

    ``verify_data=False`` skips the data-section CRC (one sequential read of each
    file); the summary CRC and the chunk CRCs are still checked.

    Raises
    ------
    BagError
        Missing path, not an MCAP file, truncated or corrupt structure, a failed CRC check.
    """
    return Bag(path, verify_data=verify_data)
