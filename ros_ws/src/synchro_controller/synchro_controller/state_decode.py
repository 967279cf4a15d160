"""The simulation node's per-tick state messages read straight from their CDR bytes.

The runner pairs ``joint_states`` k with ``internal`` k and reads a few fields of each
(the stamp, the joint arrays, the internal vector). ``rclpy``'s deserialization built a
full message object of each (about 40 us a message here, a fifth of the runner's CPU in
a lockstep tick); the node's messages have one layout per run that never changes but
for the stamp and the values (:mod:`synchro_msgs_py.wire`), so :class:`StateDecoder`
learns a layout from the first message that has it (with the project's CDR reader,
:mod:`synchro_msgs_py.bag.cdr`), then checks that every later message has the same
bytes outside those fields and unpacks the values with one ``struct`` call each. Any
other message (another publisher's layout) is deserialized by rclpy as before. The
values are the same doubles either way: both read the bytes as IEEE little endian.

The views have the attributes the runner and the conversions read: a joint state's
``header.stamp.sec`` / ``nanosec``, ``header.frame_id``, ``name``, ``position``,
``velocity``, ``effort`` (tuples); an internal message's ``layout.dim[i].label`` /
``size`` / ``stride``, ``layout.data_offset`` and ``data``.
"""
from __future__ import annotations

import struct
from typing import Any, NamedTuple

from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from synchro_msgs_py.bag.cdr import CdrError, JointStateLayout, _parse_float64_multi_array

__all__ = ["StateDecoder"]

_STAMP = struct.Struct("<iI")
_U32 = struct.Struct("<I")


class Stamp(NamedTuple):
    sec: int
    nanosec: int


class Header(NamedTuple):
    stamp: Stamp
    frame_id: str


class JointStateView(NamedTuple):
    header: Header
    name: tuple
    position: tuple
    velocity: tuple
    effort: tuple


class Dimension(NamedTuple):
    label: str
    size: int
    stride: int


class Layout(NamedTuple):
    dim: tuple
    data_offset: int


class MultiArrayView(NamedTuple):
    layout: Layout
    data: tuple


class _JsLayout:
    """One joint-state layout: the constant byte ranges and where the values are."""

    def __init__(self, raw: bytes) -> None:
        lay = JointStateLayout.from_template(raw)
        self.size = len(raw)
        self.template = bytes(raw)
        self.names = lay.names
        self.stamp = lay.stamp
        self.frame = (lay.frame, lay.frame + lay.n_frame)
        arrays = ((lay.position, lay.n_position), (lay.velocity, lay.n_velocity), (lay.effort, lay.n_effort))
        self.arrays = tuple((o, struct.Struct(f"<{n}d")) for o, n in arrays)
        cuts = [(0, lay.stamp), (lay.stamp + 8, lay.frame), (lay.frame + lay.n_frame, arrays[0][0])]
        for (o, n), nxt in zip(arrays, [a[0] for a in arrays[1:]] + [len(raw)]):
            cuts.append((o + 8 * n, nxt))
        self.constant = tuple((a, b, self.template[a:b]) for a, b in cuts if b > a)

    def matches(self, raw: bytes) -> bool:
        return len(raw) == self.size and all(raw[a:b] == part for a, b, part in self.constant)

    def decode(self, raw: bytes) -> JointStateView:
        sec, nsec = _STAMP.unpack_from(raw, self.stamp)
        a, b = self.frame
        (po, ps), (vo, vs), (eo, es) = self.arrays
        return JointStateView(Header(Stamp(sec, nsec), raw[a:b].decode()), self.names,
                              ps.unpack_from(raw, po), vs.unpack_from(raw, vo), es.unpack_from(raw, eo))


class _ArrayLayout:
    """One Float64MultiArray layout: the bytes before the data, and the data's format."""

    def __init__(self, raw: bytes) -> None:
        labels, at, values = _parse_float64_multi_array(raw)
        msg = deserialize_message(raw, Float64MultiArray)  # the dimensions, as rclpy reads them
        if tuple(d.label for d in msg.layout.dim) != labels:
            raise CdrError("dimension labels differ from rclpy's")
        self.size = len(raw)
        self.prefix = bytes(raw[:at])
        self.at = at
        self.values = struct.Struct(f"<{len(values)}d")
        self.layout = Layout(tuple(Dimension(d.label, d.size, d.stride) for d in msg.layout.dim),
                             msg.layout.data_offset)

    def matches(self, raw: bytes) -> bool:
        return len(raw) == self.size and raw[:self.at] == self.prefix

    def decode(self, raw: bytes) -> MultiArrayView:
        return MultiArrayView(self.layout, self.values.unpack_from(raw, self.at))


class StateDecoder:
    """``joint_states`` and ``internal`` bytes -> views (see the module docstring)."""

    def __init__(self) -> None:
        self._js: _JsLayout | None = None
        self._int: _ArrayLayout | None = None

    def joint_state(self, raw: bytes) -> Any:
        lay = self._js
        if lay is None or not lay.matches(raw):
            try:
                lay = self._js = _JsLayout(raw)
            except CdrError:
                return deserialize_message(raw, JointState)
        return lay.decode(raw)

    def internal(self, raw: bytes) -> Any:
        lay = self._int
        if lay is None or not lay.matches(raw):
            try:
                lay = self._int = _ArrayLayout(raw)
            except CdrError:
                return deserialize_message(raw, Float64MultiArray)
        return lay.decode(raw)
