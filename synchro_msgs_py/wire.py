"""Exact CDR bytes of the simulation node's per-tick messages, for publishing pre-serialized.

rclpy's ``Publisher.publish`` accepts serialized bytes: the middleware sends them
as they are, and a subscriber of the message type receives them decoded. The node
publishes its 1 kHz states that way, because filling a message object costs several
times more than patching a few fields into bytes whose layout never changes:

* ``sensor_msgs/JointState`` with the contract's five joints and a fixed
  ``header.frame_id`` (the run marker, :mod:`synchro_msgs_py.runs`): only the stamp
  and the 15 doubles change from tick to tick;
* ``std_msgs/Float64MultiArray`` of the internal vector with its fixed layout: only
  the data changes;
* ``sensor_msgs/JointState`` of the named internal quantities (``internal_named``):
  fixed names and frame id, ``position`` only (velocity and effort empty); the stamp
  and the values change;
* ``rosgraph_msgs/Clock``: 12 bytes.

The bytes are what the middleware itself produces for the same message object
(XCDR1, little endian, every primitive aligned to its size relative to the first
byte after the 4-byte encapsulation header, no trailing padding): the tests compare
them with what a ``raw=True`` subscription receives from a message-object publisher,
and decode them with ``rosbags`` and ``mcap_ros2``. Never use
``rclpy.serialization.serialize_message`` for this: on these wheels its output is
padded with uninitialised bytes.

Nothing here imports rclpy.
"""
from __future__ import annotations

import struct
from typing import Sequence

from .internal import INTERNAL_LABEL, INTERNAL_NAMED_FIELDS, NUM_INTERNAL
from .joints import JOINT_NAMES

__all__ = ["CDR_LE", "cdr_template", "JointStateWire", "InternalWire", "NamedValuesWire", "clock_bytes"]

#: Encapsulation header of little-endian plain CDR (what Fast DDS sends).
CDR_LE = b"\x00\x01\x00\x00"

_NS = 1_000_000_000
_STAMP = struct.Struct("<iI")
_CLOCK = struct.Struct("<4siI")
_DOUBLE = struct.Struct("<d")


class _Builder:
    """Little-endian CDR writer; remembers offsets (from the start of the whole buffer)."""

    def __init__(self) -> None:
        self.body = bytearray()

    def _pad(self, size: int) -> None:
        self.body += b"\x00" * (-len(self.body) % size)

    @property
    def offset(self) -> int:
        return len(CDR_LE) + len(self.body)

    def u32(self, v: int) -> None:
        self._pad(4)
        self.body += struct.pack("<I", v)

    def stamp(self) -> int:
        self._pad(4)
        at = self.offset
        self.body += _STAMP.pack(0, 0)
        return at

    def string(self, s: str) -> None:
        raw = s.encode("utf-8")
        self.u32(len(raw) + 1)
        self.body += raw + b"\x00"

    def doubles(self, n: int) -> int:
        """A sequence of ``n`` float64 (zeros); returns the offset of the first element."""
        self.u32(n)
        if n:
            self._pad(8)
        at = self.offset
        self.body += b"\x00" * (8 * n)
        return at

    def bytes(self) -> bytearray:
        return bytearray(CDR_LE) + self.body

    def joint_state_head(self, frame_id: str, names: Sequence[str]) -> int:
        """``header`` (zero stamp, ``frame_id``) and ``name`` of a JointState; the stamp's offset."""
        at = self.stamp()
        self.string(frame_id)
        self.u32(len(names))
        for n in names:
            self.string(n)
        return at


def cdr_template(kind: str, **fields) -> bytes:
    """The CDR bytes of a message of ``kind`` with zero values (for tests and tools).

    ``kind``: ``"joint_state"`` (``frame_id``, ``names``), ``"internal"``,
    ``"internal_named"`` (``frame_id``), ``"clock"``.
    """
    if kind == "joint_state":
        return bytes(JointStateWire(fields.get("frame_id", ""), fields.get("names", JOINT_NAMES)).buffer)
    if kind == "internal":
        return bytes(InternalWire().buffer)
    if kind == "internal_named":
        return bytes(NamedValuesWire(fields.get("frame_id", "")).buffer)
    if kind == "clock":
        return clock_bytes(0)
    raise ValueError(f"cdr_template: unknown kind {kind!r}; known: joint_state, internal, internal_named, clock")


class JointStateWire:
    """``sensor_msgs/JointState`` bytes with fixed names and frame id; stamp and arrays per call.

    Parameters
    ----------
    frame_id : str
        ``header.frame_id`` of every message built (the run marker).
    names : sequence of str
        Joint names (default the contract's :data:`JOINT_NAMES`); position, velocity and
        effort each carry one double per name.
    """

    def __init__(self, frame_id: str = "", names: Sequence[str] = JOINT_NAMES) -> None:
        b = _Builder()
        self._stamp_at = b.joint_state_head(frame_id, names)
        n = len(names)
        self.n = n
        self._pos = b.doubles(n)
        self._vel = b.doubles(n)
        self._eff = b.doubles(n)
        self.frame_id = frame_id
        self.buffer = b.bytes()
        self._view = memoryview(self.buffer)
        self._nbytes = 8 * n

    def encode(self, stamp_ns: int, position, velocity, effort) -> bytes:
        """The message's bytes. ``position``, ``velocity``, ``effort``: float64 buffers of
        ``n`` values each (numpy float64 arrays or ``array('d')``)."""
        sec, nsec = divmod(stamp_ns, _NS)
        _STAMP.pack_into(self.buffer, self._stamp_at, sec, nsec)
        v, nb = self._view, self._nbytes
        v[self._pos:self._pos + nb] = memoryview(position).cast("B")
        v[self._vel:self._vel + nb] = memoryview(velocity).cast("B")
        v[self._eff:self._eff + nb] = memoryview(effort).cast("B")
        return bytes(self.buffer)


class InternalWire:
    """``std_msgs/Float64MultiArray`` bytes of the internal vector (the contract's layout:
    one dimension labelled with the field names, size = stride = their number, data_offset 0)."""

    def __init__(self) -> None:
        b = _Builder()
        b.u32(1)  # layout.dim: one dimension
        b.string(INTERNAL_LABEL)
        b.u32(NUM_INTERNAL)  # size
        b.u32(NUM_INTERNAL)  # stride
        b.u32(0)  # layout.data_offset
        self._data = b.doubles(NUM_INTERNAL)
        self.buffer = b.bytes()
        self._view = memoryview(self.buffer)
        self._nbytes = 8 * NUM_INTERNAL

    def encode(self, values) -> bytes:
        """The message's bytes; ``values``: a float64 buffer of NUM_INTERNAL values
        (``array('d')`` from :func:`synchro_msgs_py.conversions.internal_values`)."""
        data = memoryview(values).cast("B")
        if data.nbytes != self._nbytes:
            raise ValueError(f"internal vector: {data.nbytes // 8} values, the contract has {NUM_INTERNAL}")
        self._view[self._data:] = data
        return bytes(self.buffer)


class NamedValuesWire:
    """``sensor_msgs/JointState`` bytes carrying one value per name in ``position`` (velocity
    and effort empty): the ``internal_named`` topic.

    Parameters
    ----------
    frame_id : str
        ``header.frame_id`` of every message built (the run marker).
    names : sequence of str
        Names of the values (default :data:`synchro_msgs_py.internal.INTERNAL_NAMED_FIELDS`).
    """

    def __init__(self, frame_id: str = "", names: Sequence[str] = INTERNAL_NAMED_FIELDS) -> None:
        b = _Builder()
        self._stamp_at = b.joint_state_head(frame_id, names)
        self.n = len(names)
        self._pos = b.doubles(self.n)
        b.doubles(0)  # velocity
        b.doubles(0)  # effort
        self.frame_id = frame_id
        self.buffer = b.bytes()
        self._view = memoryview(self.buffer)
        self._end = self._pos + 8 * self.n

    def encode(self, stamp_ns: int, values) -> bytes:
        """The message's bytes; ``values``: a float64 buffer of ``n`` values (``array('d')``)."""
        data = memoryview(values).cast("B")
        if data.nbytes != self._end - self._pos:
            raise ValueError(f"named values: {data.nbytes // 8} values for {self.n} names")
        sec, nsec = divmod(stamp_ns, _NS)
        _STAMP.pack_into(self.buffer, self._stamp_at, sec, nsec)
        self._view[self._pos:self._end] = data
        return bytes(self.buffer)


def clock_bytes(stamp_ns: int) -> bytes:
    """``rosgraph_msgs/Clock`` bytes carrying ``stamp_ns``."""
    sec, nsec = divmod(stamp_ns, _NS)
    return _CLOCK.pack(CDR_LE, sec, nsec)
