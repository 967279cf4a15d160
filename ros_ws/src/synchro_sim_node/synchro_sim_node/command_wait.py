"""Waiting for shift-force commands on the subscription itself, outside any executor.

The node's loop thread (realtime, scaled) and its lockstep thread take the
commands themselves, with their message info (sequence numbers count lost
commands, source timestamps tell stale ones). Asking the middleware whether a
command is waiting costs as much as taking one (about 30 us right after a
sleep on these machines, against the few us of a whole tick's other work), so
rather than ask every tick the threads *sleep in* a wait set that holds only
this subscription: it returns at the timeout when nothing came, and at once
when a command arrives (lockstep: the tick is stepped and published with no
executor in between).
"""
from __future__ import annotations

import struct

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

__all__ = ["CommandWait"]

_F64_LE, _F64_BE = struct.Struct("<d"), struct.Struct(">d")


class CommandWait:
    """A wait set over one subscription (``sub``) of ``node``.

    Only the thread that owns it may call :meth:`wait` and :meth:`take`.
    """

    def __init__(self, node, sub) -> None:
        self._sub = sub
        self._context = node.context
        self._ws = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, self._context.handle)

    def wait(self, timeout_ns: int) -> bool:
        """Block up to ``timeout_ns`` (the GIL released); True when a command is waiting."""
        with self._sub.handle, self._context.handle:
            ws = self._ws
            ws.clear_entities()
            ws.add_subscription(self._sub.handle)
            ws.wait(max(0, int(timeout_ns)))
            return ws.is_ready("subscription", 0)

    def take(self):
        """The oldest waiting command as ``(msg, info)``, or None."""
        sub = self._sub
        with sub.handle:
            return sub.handle.take_message(sub.msg_type, False)

    def take_force(self):
        """The oldest waiting command as ``(force, info)`` (its ``data``, N), or None: its CDR
        read here rather than built into a message object (a third less CPU per take)."""
        sub = self._sub
        with sub.handle:
            taken = sub.handle.take_message(sub.msg_type, True)
        if taken is None:
            return None
        raw, info = taken
        # std_msgs/Float64: the encapsulation (its second byte odd: little endian), then the double
        return (_F64_LE if raw[1] & 1 else _F64_BE).unpack_from(raw, 4)[0], info
