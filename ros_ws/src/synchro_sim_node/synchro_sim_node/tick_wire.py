"""The bytes of one tick's state messages, filled straight from the stepper.

Per tick the node publishes ``internal``, ``internal_named`` and ``joint_states``
(plus ``/clock`` outside realtime). Building them through
:meth:`synchro_sim.Stepper.outputs` and the conversions costs several times the
publishing itself (a frozen dataclass of 19 fields, then an intermediate array),
so :class:`TickWire` takes :meth:`~synchro_sim.Stepper.wire_sample`'s tuple and
writes its values into the pre-serialized buffers of :mod:`synchro_msgs_py.wire`.
The values, and so the bytes, are those of ``outputs()`` and
:func:`synchro_msgs_py.conversions.internal_values` (tests/test_node_wire.py
compares both paths).
"""
from __future__ import annotations

from typing import NamedTuple, Optional

from synchro_msgs_py.phases import PHASE_CODES
from synchro_msgs_py.wire import InternalWire, JointStateWire, NamedValuesWire
from synchro_sim.phases import ENGAGED

__all__ = ["TickBytes", "TickWire"]


class TickBytes(NamedTuple):
    """One tick's messages as CDR bytes, and what the node keeps of the state."""

    joint_states: bytes
    internal: bytes
    internal_named: bytes
    stamp_ns: int
    phase: str
    shift_force: float  # applied over the tick that ends at the stamp, N
    t_sync: Optional[float]


class TickWire:
    """The state messages of one run (``frame_id``: its run marker), refilled every tick."""

    def __init__(self, frame_id: str) -> None:
        self._js = JointStateWire(frame_id)
        self._int = InternalWire()
        self._named = NamedValuesWire(frame_id)

    def fill(self, stepper, stamp_ns: int, command: float) -> TickBytes:
        """The messages of ``stepper``'s current state stamped ``stamp_ns``; ``command``: the
        newest command taken, as sent (the last field of ``internal_named``)."""
        (_t, phase, q, qd, lambdas, cone_torque, cone_normal, chamfer, spline, drive, slip, power,
         effort, work, temperature) = stepper.wire_sample()
        t_sync = stepper.t_sync
        force = stepper.force
        # the scalar fields of synchro_msgs_py.internal, in wire order
        head = (cone_torque, cone_normal, chamfer, spline, drive, slip, power, force, PHASE_CODES[phase],
                stepper.phase_start, 0.0 if t_sync is None else 1.0, 1.0 if phase == ENGAGED else 0.0)
        internal = self._int.encode_parts(head, lambdas, (work, temperature))
        named = self._named.encode_internal(stamp_ns, self._int, command)
        js = self._js.encode(stamp_ns, q, qd, effort)
        return TickBytes(js, internal, named, stamp_ns, phase, force, t_sync)
