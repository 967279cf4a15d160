"""CDR encoding and decoding of the message types the synchronizer bags carry.

The hot types (``sensor_msgs/JointState`` with a fixed set of joints,
``std_msgs/Float64``, ``std_msgs/Float64MultiArray`` of fixed size,
``std_msgs/String`` and ``rosgraph_msgs/Clock``) are decoded a whole batch at
a time with numpy: every message of such a batch has the same byte layout, so
the batch is a 2-D ``uint8`` array whose columns are views of the fields.
A batch that does not fit the fixed layout (joints that change, a big-endian
payload, an unknown type) goes through a per-message decoder instead, built
from the schema stored in the bag by ``mcap_ros2``.

Alignment follows XCDR1 as ROS 2 uses it: every primitive is aligned to its
size, relative to the first byte after the 4-byte encapsulation header.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from ..runs import run_of_frame_id
from .format import normalize_type

#: Encapsulation header of little-endian plain CDR.
CDR_LE = b"\x00\x01\x00\x00"

JOINT_STATE = "sensor_msgs/msg/JointState"
FLOAT64 = "std_msgs/msg/Float64"
FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
STRING = "std_msgs/msg/String"
CLOCK = "rosgraph_msgs/msg/Clock"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"


#: Bytes a payload may carry after its last field (padding to a multiple of 4).
MAX_TRAILING = 3


class CdrError(ValueError):
    """A payload that does not decode as its declared type."""


def _align(offset: int, size: int) -> int:
    return (offset + size - 1) // size * size


# ----------------------------------------------------------------------------
# encoding (used to write bags from simulation results and synthetic data)
# ----------------------------------------------------------------------------
class _Enc:
    """Little-endian CDR builder; offsets are relative to the payload start."""

    def __init__(self) -> None:
        self.buf = bytearray()

    def _pad(self, size: int) -> None:
        n = _align(len(self.buf), size) - len(self.buf)
        self.buf += b"\x00" * n

    def u32(self, v: int) -> None:
        self._pad(4)
        self.buf += struct.pack("<I", v)

    def i32(self, v: int) -> None:
        self._pad(4)
        self.buf += struct.pack("<i", v)

    def u8(self, v: int) -> None:
        self.buf += struct.pack("<B", v)

    def string(self, s: str) -> None:
        raw = s.encode()
        self.u32(len(raw) + 1)
        self.buf += raw + b"\x00"

    def f64s(self, values) -> None:
        values = np.asarray(values, dtype="<f8").ravel()
        self.u32(len(values))
        if len(values):
            self._pad(8)
            self.buf += values.tobytes()

    def f64(self, v: float) -> None:
        self._pad(8)
        self.buf += struct.pack("<d", v)

    def bytes(self) -> bytes:
        return CDR_LE + bytes(self.buf)


def _stamp(enc: _Enc, stamp_ns: int) -> None:
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    enc.i32(sec)
    enc.u32(nsec)


def encode_float64(value: float) -> bytes:
    """``std_msgs/Float64``."""
    return CDR_LE + struct.pack("<d", float(value))


def encode_string(text: str) -> bytes:
    """``std_msgs/String``."""
    enc = _Enc()
    enc.string(text)
    return enc.bytes()


def encode_clock(stamp_ns: int) -> bytes:
    """``rosgraph_msgs/Clock``."""
    enc = _Enc()
    _stamp(enc, stamp_ns)
    return enc.bytes()


def encode_float64_multi_array(values, labels: Sequence[str] = ()) -> bytes:
    """``std_msgs/Float64MultiArray``; ``labels`` become one layout dimension each."""
    values = np.asarray(values, dtype=float).ravel()
    enc = _Enc()
    enc.u32(len(labels))
    for label in labels:
        enc.string(label)
        enc.u32(1)
        enc.u32(1)
    enc.u32(0)  # data_offset
    enc.f64s(values)
    return enc.bytes()


def encode_joint_state(stamp_ns: int, names: Sequence[str], position, velocity=(), effort=(),
                       frame_id: str = "") -> bytes:
    """``sensor_msgs/JointState``."""
    enc = _Enc()
    _stamp(enc, stamp_ns)
    enc.string(frame_id)
    enc.u32(len(names))
    for n in names:
        enc.string(n)
    enc.f64s(position)
    enc.f64s(velocity)
    enc.f64s(effort)
    return enc.bytes()


def encode_diagnostic_array(stamp_ns: int, statuses: Sequence[tuple[int, str, str, str, dict]]) -> bytes:
    """``diagnostic_msgs/DiagnosticArray`` from ``(level, name, message, hardware_id, values)``."""
    enc = _Enc()
    _stamp(enc, stamp_ns)
    enc.string("")
    enc.u32(len(statuses))
    for level, name, message, hw, values in statuses:
        enc.u8(level)
        enc.string(name)
        enc.string(message)
        enc.string(hw)
        enc.u32(len(values))
        for k, v in values.items():
            enc.string(str(k))
            enc.string(str(v))
    return enc.bytes()


def _batch(template: bytes, n: int) -> np.ndarray:
    return np.tile(np.frombuffer(template, dtype=np.uint8), (n, 1))


def _put_stamps(rows: np.ndarray, col: int, stamps_ns) -> None:
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    sec, nsec = np.divmod(stamps_ns, 1_000_000_000)
    rows[:, col:col + 4] = sec.astype("<i4").view(np.uint8).reshape(-1, 4)
    rows[:, col + 4:col + 8] = nsec.astype("<u4").view(np.uint8).reshape(-1, 4)


def _put_f64(rows: np.ndarray, col: int, values: np.ndarray) -> None:
    values = np.ascontiguousarray(values, dtype="<f8")
    values = values.reshape(len(rows), -1)
    rows[:, col:col + 8 * values.shape[1]] = values.view(np.uint8).reshape(len(rows), -1)


def encode_joint_states(stamps_ns, names: Sequence[str], position, velocity, effort) -> np.ndarray:
    """A batch of ``sensor_msgs/JointState`` as an ``(N, L)`` uint8 array (one row per message)."""
    position = np.asarray(position, dtype=float)
    n, k = position.shape
    lay = JointStateLayout.from_template(encode_joint_state(0, names, np.zeros(k), np.zeros(k), np.zeros(k)))
    rows = _batch(lay.template, n)
    _put_stamps(rows, lay.stamp, stamps_ns)
    _put_f64(rows, lay.position, position)
    _put_f64(rows, lay.velocity, np.asarray(velocity, dtype=float))
    _put_f64(rows, lay.effort, np.asarray(effort, dtype=float))
    return rows


def encode_float64s(values) -> np.ndarray:
    """A batch of ``std_msgs/Float64`` as an ``(N, 12)`` uint8 array."""
    values = np.asarray(values, dtype=float).ravel()
    rows = _batch(encode_float64(0.0), len(values))
    _put_f64(rows, 4, values)
    return rows


def encode_clocks(stamps_ns) -> np.ndarray:
    """A batch of ``rosgraph_msgs/Clock`` as an ``(N, 12)`` uint8 array."""
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    rows = _batch(encode_clock(0), len(stamps_ns))
    _put_stamps(rows, 4, stamps_ns)
    return rows


def encode_float64_multi_arrays(values, labels: Sequence[str] = ()) -> np.ndarray:
    """A batch of fixed-size ``std_msgs/Float64MultiArray`` as an ``(N, L)`` uint8 array."""
    values = np.asarray(values, dtype=float)
    template = encode_float64_multi_array(np.zeros(values.shape[1]), labels)
    rows = _batch(template, len(values))
    _put_f64(rows, len(template) - 8 * values.shape[1], values)
    return rows


# ----------------------------------------------------------------------------
# per-message parsing (layouts, and the slow path)
# ----------------------------------------------------------------------------
class _Dec:
    """Little-endian CDR cursor over one payload (``data`` includes the 4-byte header)."""

    def __init__(self, data: bytes) -> None:
        if len(data) < 4:
            raise CdrError(f"payload of {len(data)} bytes is shorter than the CDR header")
        if data[1] != 1:
            raise CdrError("not a little-endian CDR payload")
        self.mv = memoryview(data)[4:]
        self.o = 0

    def _take(self, size: int, align: int) -> int:
        o = _align(self.o, align)
        if o + size > len(self.mv):
            raise CdrError("payload ends inside a field")
        self.o = o + size
        return o

    def u32(self) -> int:
        return struct.unpack_from("<I", self.mv, self._take(4, 4))[0]

    def i32(self) -> int:
        return struct.unpack_from("<i", self.mv, self._take(4, 4))[0]

    def u8(self) -> int:
        return self.mv[self._take(1, 1)]

    def f64(self) -> float:
        return struct.unpack_from("<d", self.mv, self._take(8, 8))[0]

    def string(self) -> str:
        n = self.u32()
        if n == 0:
            return ""
        o = self._take(n, 1)
        return bytes(self.mv[o:o + n - 1]).decode(errors="replace")

    def f64s(self) -> tuple[int, np.ndarray]:
        n = self.u32()
        if n == 0:
            return self.o, np.zeros(0)
        o = self._take(8 * n, 8)
        return o, np.frombuffer(self.mv[o:o + 8 * n], dtype="<f8").copy()

    def stamp_ns(self) -> tuple[int, int]:
        o = self.o
        sec = self.i32()
        nsec = self.u32()
        return _align(o, 4), sec * 1_000_000_000 + nsec

    def end(self) -> None:
        # a payload may carry up to 3 bytes of padding after the last field (to a multiple
        # of 4, as DDS serializes); more is not this type (rosbags draws the same line)
        if len(self.mv) - self.o > MAX_TRAILING:
            raise CdrError(f"{len(self.mv) - self.o} bytes left after the last field")


@dataclass(frozen=True)
class JointStateLayout:
    """Byte positions (in the full payload, header included) of one JointState layout."""

    template: bytes
    names: tuple[str, ...]
    stamp: int
    position: int
    velocity: int
    effort: int
    n_position: int
    n_velocity: int
    n_effort: int
    n_frame: int = 0  # characters of header.frame_id (the run marker, synchro_msgs_py.runs)

    @classmethod
    def from_template(cls, data: bytes) -> "JointStateLayout":
        d = _Dec(data)
        o_stamp, _ = d.stamp_ns()
        frame = d.string()
        names = tuple(d.string() for _ in range(d.u32()))
        o_p, p = d.f64s()
        o_v, v = d.f64s()
        o_e, e = d.f64s()
        d.end()
        return cls(bytes(data), names, o_stamp + 4, o_p + 4, o_v + 4, o_e + 4, len(p), len(v), len(e),
                   len(frame.encode()))

    @property
    def frame(self) -> int:
        """Byte position of the frame id's characters (after the stamp and its length)."""
        return self.stamp + 12

    def constant_mask(self) -> np.ndarray:
        """True for the bytes that every message of this layout shares (not stamps, the
        frame id's characters or values)."""
        mask = np.ones(len(self.template), dtype=bool)
        mask[self.stamp:self.stamp + 8] = False
        mask[self.frame:self.frame + self.n_frame] = False
        for o, n in ((self.position, self.n_position), (self.velocity, self.n_velocity),
                     (self.effort, self.n_effort)):
            mask[o:o + 8 * n] = False
        return mask


def decode_joint_state(data: bytes) -> dict:
    """One JointState -> ``{stamp_ns, frame_id, name, position, velocity, effort}``."""
    d = _Dec(data)
    _, stamp = d.stamp_ns()
    frame = d.string()
    names = tuple(d.string() for _ in range(d.u32()))
    _, p = d.f64s()
    _, v = d.f64s()
    _, e = d.f64s()
    d.end()
    return {"stamp_ns": stamp, "frame_id": frame, "name": names, "position": p, "velocity": v, "effort": e}


def _run_numbers(frame_ids) -> np.ndarray:
    """Run number of each ``header.frame_id`` (``run_NNNNNN``), -1 where it carries none."""
    cache: dict[str, int] = {}
    out = np.empty(len(frame_ids), dtype=np.int64)
    for i, f in enumerate(frame_ids):
        r = cache.get(f)
        if r is None:
            n = run_of_frame_id(f)
            r = cache[f] = -1 if n is None else n
        out[i] = r
    return out


def _parse_float64_multi_array(data: bytes) -> tuple[tuple[str, ...], int, np.ndarray]:
    """(dimension labels, byte position of the first value in the payload, values)."""
    d = _Dec(data)
    labels = []
    for _ in range(d.u32()):
        labels.append(d.string())
        d.u32()
        d.u32()
    d.u32()
    o, values = d.f64s()
    d.end()
    return tuple(labels), o + 4, values


def decode_float64_multi_array(data: bytes) -> dict:
    """One Float64MultiArray -> ``{labels, data}``."""
    labels, _, values = _parse_float64_multi_array(data)
    return {"labels": labels, "data": values}


def decode_string(data: bytes) -> str:
    d = _Dec(data)
    s = d.string()
    d.end()
    return s


def decode_float64(data: bytes) -> float:
    d = _Dec(data)
    v = d.f64()
    d.end()
    return v


def decode_clock(data: bytes) -> int:
    d = _Dec(data)
    _, ns = d.stamp_ns()
    d.end()
    return ns


# ----------------------------------------------------------------------------
# batch decoding
# ----------------------------------------------------------------------------
def _stamps_from(rows: np.ndarray, col: int) -> np.ndarray:
    raw = np.ascontiguousarray(rows[:, col:col + 8])
    sec = raw[:, :4].copy().view("<i4").ravel().astype(np.int64)
    nsec = raw[:, 4:].copy().view("<u4").ravel().astype(np.int64)
    return sec * 1_000_000_000 + nsec


def _f64_from(rows: np.ndarray, col: int, n: int) -> np.ndarray:
    return np.ascontiguousarray(rows[:, col:col + 8 * n]).view("<f8").reshape(len(rows), n)


class BatchDecoder:
    """Decodes batches of one topic's payloads into columns.

    ``decode(rows)`` takes an ``(N, L)`` uint8 array (every payload the same
    size) and returns a dict of arrays, or ``None`` when the batch does not
    fit the fast layout; ``decode_list(payloads)`` is the per-message path.
    Both return the same keys. ``finish(parts)`` concatenates partial results.
    """

    msgtype = ""

    def decode(self, rows: np.ndarray) -> dict | None:
        return None

    def decode_list(self, payloads: list[bytes]) -> dict:
        raise NotImplementedError

    def empty(self) -> dict:
        return self.decode_list([])

    @staticmethod
    def finish(parts: list[dict]) -> dict:
        """Join the columns of several batches.

        Raises
        ------
        CdrError
            A field has another size in one batch than in another (e.g. the
            internal vector gained an entry halfway through the bag).
        """
        if not parts:
            return {}
        out = {}
        for key in parts[0]:
            vals = [p[key] for p in parts]
            if isinstance(vals[0], np.ndarray):
                shapes = {v.shape[1:] for v in vals}
                if len(shapes) > 1:
                    sizes = " and ".join(sorted({"x".join(map(str, sh)) or "scalar" for sh in shapes}))
                    raise CdrError(f"field {key} changes size between messages ({sizes})")
                out[key] = np.concatenate(vals) if len(vals) > 1 else vals[0]
            elif isinstance(vals[0], list):
                out[key] = [x for v in vals for x in v]
            else:  # per-batch constants (names, labels): keep the first non-empty
                out[key] = next((v for v in vals if v), vals[0])
        return out


class Float64Decoder(BatchDecoder):
    msgtype = FLOAT64

    def decode(self, rows):
        if rows.shape[1] != 12 or not (rows[:, 1] == 1).all():
            return None
        return {"data": _f64_from(rows, 4, 1).ravel().copy()}

    def decode_list(self, payloads):
        return {"data": np.array([decode_float64(p) for p in payloads], dtype=float)}


class ClockDecoder(BatchDecoder):
    msgtype = CLOCK

    def decode(self, rows):
        if rows.shape[1] != 12 or not (rows[:, 1] == 1).all():
            return None
        return {"clock_ns": _stamps_from(rows, 4)}

    def decode_list(self, payloads):
        return {"clock_ns": np.array([decode_clock(p) for p in payloads], dtype=np.int64)}


class StringDecoder(BatchDecoder):
    """Strings of one length per batch: only the distinct rows are decoded."""

    msgtype = STRING

    def decode(self, rows):
        if not len(rows):
            return {"data": []}
        if not (rows[:, 1] == 1).all():
            return None
        uniq, inverse = np.unique(rows, axis=0, return_inverse=True)
        texts = [decode_string(u.tobytes()) for u in uniq]
        return {"data": [texts[i] for i in inverse.ravel()]}

    def decode_list(self, payloads):
        return {"data": [decode_string(p) for p in payloads]}


class JointStateDecoder(BatchDecoder):
    """JointState batches; every output uses the joint order of the first message decoded,
    so batches whose joints come in another order (or with other joints) line up by name."""

    msgtype = JOINT_STATE

    def __init__(self) -> None:
        self.names: tuple[str, ...] | None = None

    def _perm(self, names: tuple[str, ...]) -> list[int] | None:
        """Column of each canonical joint in ``names`` (None: the batch needs the per-message path)."""
        if self.names is None:
            self.names = tuple(names)
        if tuple(names) == self.names:
            return list(range(len(names)))
        if set(names) >= set(self.names) and len(set(names)) == len(names):
            return [names.index(n) for n in self.names]
        return None

    def decode(self, rows):
        if not len(rows):
            return self.empty()
        # the layout of every batch is read from its own first message: batches of equal
        # length may still differ (e.g. velocity and effort sizes swapped)
        try:
            lay = JointStateLayout.from_template(rows[0].tobytes())
        except CdrError:
            return None
        const = rows[:, lay.constant_mask()]
        if not (const == const[0]).all():
            return None
        k = len(lay.names)
        if not (lay.n_position == k and lay.n_velocity in (0, k) and lay.n_effort in (0, k)):
            return None
        perm = self._perm(lay.names)
        if perm is None:
            return None
        nan = np.full((len(rows), len(perm)), np.nan)
        if lay.n_frame:
            chars = rows[:, lay.frame:lay.frame + lay.n_frame]
            uniq, inverse = np.unique(chars, axis=0, return_inverse=True)
            runs = _run_numbers([u.tobytes().decode(errors="replace") for u in uniq])[inverse.ravel()]
        else:
            runs = np.full(len(rows), -1, dtype=np.int64)
        return {
            "stamp_ns": _stamps_from(rows, lay.stamp),
            "run": runs,
            "name": self.names,
            "position": _f64_from(rows, lay.position, k)[:, perm],
            "velocity": _f64_from(rows, lay.velocity, k)[:, perm] if lay.n_velocity else nan,
            "effort": _f64_from(rows, lay.effort, k)[:, perm] if lay.n_effort else nan.copy(),
        }

    def decode_list(self, payloads):
        msgs = [decode_joint_state(p) for p in payloads]
        if msgs and self.names is None:
            self.names = msgs[0]["name"]
        names = self.names or ()
        k = len(names)
        out = {"stamp_ns": np.array([m["stamp_ns"] for m in msgs], dtype=np.int64),
               "run": _run_numbers([m["frame_id"] for m in msgs]), "name": names}
        for field in ("position", "velocity", "effort"):
            arr = np.full((len(msgs), k), np.nan)
            for i, m in enumerate(msgs):
                # joints are matched by name so that a reordered message still lands right
                vals = m[field]
                if m["name"] == names and len(vals) == k:
                    arr[i] = vals
                else:
                    for j, nm in enumerate(m["name"]):
                        if nm in names and j < len(vals):
                            arr[i, names.index(nm)] = vals[j]
            out[field] = arr
        return out


class MultiArrayDecoder(BatchDecoder):
    msgtype = FLOAT64_MULTI_ARRAY

    def decode(self, rows):
        if not len(rows):
            return self.empty()
        first = rows[0].tobytes()
        try:
            labels, start, values = _parse_float64_multi_array(first)
        except CdrError:
            return None
        m = len(values)
        # the data is the last field (what follows it is padding); everything before it
        # must be identical for the rows to share the first one's layout
        if m == 0 or not (rows[:, :start] == rows[0, :start]).all():
            return None
        return {"labels": labels, "data": _f64_from(rows, start, m).copy()}

    def decode_list(self, payloads):
        msgs = [decode_float64_multi_array(p) for p in payloads]
        m = max((len(x["data"]) for x in msgs), default=0)
        arr = np.full((len(msgs), m), np.nan)
        for i, x in enumerate(msgs):
            arr[i, :len(x["data"])] = x["data"]
        return {"labels": msgs[0]["labels"] if msgs else (), "data": arr}


class GenericDecoder(BatchDecoder):
    """Any type with a ``ros2msg`` schema, one message at a time (``mcap_ros2``)."""

    def __init__(self, msgtype: str, decode_one: Callable[[bytes], object]) -> None:
        self.msgtype = msgtype
        self._one = decode_one

    def decode_list(self, payloads):
        return {"messages": [self._one(p) for p in payloads]}


_FAST = {
    JOINT_STATE: JointStateDecoder,
    FLOAT64: Float64Decoder,
    FLOAT64_MULTI_ARRAY: MultiArrayDecoder,
    STRING: StringDecoder,
    CLOCK: ClockDecoder,
}


def decoder_for(msgtype: str, schema_name: str = "", schema_text: str = "") -> BatchDecoder:
    """The batch decoder for ``msgtype``; a generic one built from the schema otherwise.

    Raises
    ------
    CdrError
        When the type has no fast decoder and the schema cannot be parsed.
    """
    msgtype = normalize_type(msgtype)
    cls = _FAST.get(msgtype)
    if cls is not None:
        return cls()
    from mcap_ros2._dynamic import generate_dynamic  # noqa: PLC0415 - only needed for odd types

    name = schema_name or msgtype
    try:
        types = generate_dynamic(name, schema_text)
        return GenericDecoder(msgtype, types[name])
    except Exception as exc:  # the schema text comes from the file; any parse failure is bad input
        raise CdrError(f"cannot build a decoder for {msgtype!r} from the bag's schema: {exc}") from None


def decode_rows_or_list(decoder: BatchDecoder, rows: np.ndarray) -> dict:
    """``rows`` (one payload of equal length per row): the fast path when the batch fits it,
    else message by message."""
    out = decoder.decode(rows)
    if out is not None:
        return out
    return decoder.decode_list([r.tobytes() for r in rows])
