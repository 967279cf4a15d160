"""rosbag2 sqlite3 bags, read through rosbags, in the shape the MCAP reader works in.

A bag directory whose ``metadata.yaml`` names the ``sqlite3`` storage (``ros2 bag
record -s sqlite3``, ``rosbags-convert --dst-storage sqlite3``, rosbags' writer) is
opened with :class:`rosbags.rosbag2.Reader`. :class:`SqliteStorage` then stands in
for one MCAP file of :class:`~synchro_msgs_py.bag.reader.Bag`: its topics become
channels, their message definitions schemas, and each topic's payloads are laid out
as MCAP message records in one buffer, so that the reader's batch decoders apply
unchanged.

What such a bag does not have: MCAP metadata records (so no run manifest and no run
status: :meth:`Bag.manifest` gives empty dicts), publish times (rosbag2's sqlite3
schema stores the receive time only; it stands in for both), and checksums (sqlite3
keeps none over the data).
"""
from __future__ import annotations

import struct
from pathlib import Path
from typing import Iterator

import numpy as np
from mcap.records import Channel, Schema, Statistics

try:  # needed for sqlite3 bags only (as lz4 and zstd for compressed chunks); synchro_bag depends on it
    from rosbags.interfaces import MessageDefinitionFormat
    from rosbags.rosbag2 import Reader, ReaderError
except ImportError:  # pragma: no cover - depends on the installation
    Reader = None

from .format import SCHEMA_ENCODING
from .reader import _MSG_HEAD, _OP_MESSAGE, BagError


class SqliteStorage:
    """All ``.db3`` files of one sqlite3 bag, through rosbags' reader.

    Offers what :class:`~synchro_msgs_py.bag.reader.Bag` uses of an MCAP file:
    ``channels``, ``schemas``, ``statistics``, ``chunk_indexes`` (none),
    ``metadata`` (none), :meth:`counts`, :meth:`channel_span`,
    :meth:`iter_chunk_batches` and :meth:`close`.
    """

    def __init__(self, bag_dir: Path, index: int = 0) -> None:
        self.path = bag_dir
        self.index = index
        self.chunk_indexes: list = []
        self.metadata: dict[str, dict[str, str]] = {}
        if Reader is None:
            raise BagError(bag_dir, "sqlite3 bags need the 'rosbags' package")
        try:
            self.reader = Reader(bag_dir)
            self.reader.open()
        except (ReaderError, OSError, ValueError, KeyError) as exc:
            raise BagError(bag_dir, f"sqlite3 bag does not open ({exc})") from None
        except Exception as exc:  # sqlite/apsw errors on a damaged database
            raise BagError(bag_dir, f"sqlite3 bag does not open ({type(exc).__name__}: {exc})") from None
        self._conn = {}
        self.channels: dict[int, Channel] = {}
        self.schemas: dict[int, Schema] = {}
        counts: dict[int, int] = {}
        for c in self.reader.connections:
            self._conn[c.id] = c
            msgdef = c.msgdef
            text = msgdef.data if msgdef is not None and msgdef.format == MessageDefinitionFormat.MSG else ""
            self.schemas[c.id] = Schema(id=c.id, name=c.msgtype, encoding=SCHEMA_ENCODING, data=text.encode())
            fmt = getattr(c.ext, "serialization_format", "cdr") or "cdr"
            self.channels[c.id] = Channel(id=c.id, schema_id=c.id, topic=c.topic, message_encoding=fmt,
                                          metadata={})
            counts[c.id] = int(c.msgcount)
        n = int(self.reader.message_count)
        self.statistics = Statistics(
            message_count=n, schema_count=len(self.schemas), channel_count=len(self.channels),
            attachment_count=0, metadata_count=0, chunk_count=0,
            message_start_time=int(self.reader.start_time) if n else 0,
            message_end_time=int(self.reader.end_time) - 1 if n else 0,  # rosbags' end is one past the last
            channel_message_counts=counts)

    def counts(self) -> dict[int, int]:
        return dict(self.statistics.channel_message_counts)

    def close(self) -> None:
        reader = getattr(self, "reader", None)
        if reader is not None and reader.is_open:
            reader.close()

    def _messages(self, cid: int) -> Iterator[tuple[int, bytes]]:
        try:
            for _c, stamp, data in self.reader.messages(connections=[self._conn[cid]]):
                yield stamp, data
        except Exception as exc:  # sqlite/apsw errors from a damaged database
            raise BagError(self.path, f"sqlite3 bag: messages do not read ({type(exc).__name__}: {exc})") from None

    def iter_chunk_batches(self, channels: set[int]) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
        """Per wanted channel: ``(channel, buffer of message records, record offsets)``."""
        pack = struct.Struct("<BQHIQQ").pack
        for cid in sorted(channels):
            parts: list[bytes] = []
            offsets: list[int] = []
            pos = 0
            for seq, (stamp, data) in enumerate(self._messages(cid)):
                # the sqlite3 schema keeps one time per message: it is both log and publish time
                parts.append(pack(_OP_MESSAGE, _MSG_HEAD - 9 + len(data), cid, seq & 0xFFFFFFFF, stamp, stamp))
                parts.append(data)
                offsets.append(pos)
                pos += _MSG_HEAD + len(data)
            if offsets:
                yield cid, np.frombuffer(b"".join(parts), dtype=np.uint8), np.array(offsets, dtype=np.int64)

    def channel_span(self, cid: int) -> tuple[int, int] | None:
        """(first, last) log time of a channel's messages, or None without messages."""
        lo = hi = None
        for stamp, _data in self._messages(cid):
            lo = stamp if lo is None else min(lo, stamp)
            hi = stamp if hi is None else max(hi, stamp)
        return None if lo is None else (lo, hi)
