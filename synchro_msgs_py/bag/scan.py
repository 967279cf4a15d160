"""Reading an MCAP file record by record up to its first torn or corrupt record.

What a recorder killed outright leaves behind is readable here: every complete,
CRC-checked chunk is yielded, and the scan stops where the file stops making sense
(:attr:`Scan.problem` says why). :mod:`.recover` and :func:`.manifest.read_manifest`
are built on it.
"""
from __future__ import annotations

import io
import struct
from pathlib import Path
from typing import Any, Iterator

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Metadata, Schema
from mcap.stream_reader import breakup_chunk

from .format import MCAP_MAGIC
from .metadata import load_metadata_yaml


def mcap_file_of(bag_dir: Path) -> Path:
    """The (first) .mcap file of a bag directory: metadata.yaml's, else the only one there."""
    meta = bag_dir / "metadata.yaml"
    if meta.exists():
        return bag_dir / load_metadata_yaml(meta)["relative_file_paths"][0]
    cands = sorted(bag_dir.glob("*.mcap"))
    if len(cands) != 1:
        raise FileNotFoundError(f"{bag_dir}: expected one .mcap file, found {len(cands)}")
    return cands[0]


class Scan:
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
            if f.read(8) != MCAP_MAGIC:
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
