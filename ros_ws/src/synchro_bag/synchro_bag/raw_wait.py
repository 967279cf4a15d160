"""Taking raw messages off a set of subscriptions without an executor.

rclpy's executors rebuild a wait set of every entity of their nodes on every
``spin_once`` and then run one callback; in a lockstep campaign, with five messages a
tick, that machinery cost more CPU than everything the runner and the recorder do with
the messages. :class:`RawWait` keeps one wait set over the subscriptions it is given,
sleeps in it (the GIL released) until a message arrives, and then, one call at a time,
takes one message of each subscription that was ready and hands it to that
subscription's own callback: messages are taken in the order an executor takes them, so
a caller that checks a condition after every call stops where it stopped before. It duck-types the
``spin_once(timeout_sec=...)`` of an executor, so code that spins until a condition
holds can use either.

Only subscriptions: timers, services and clients of the same nodes need an executor
of their own (the campaign runner keeps its service clients on one).
"""
from __future__ import annotations

from typing import Callable, Sequence

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.subscription import Subscription

__all__ = ["RawWait"]

_MESSAGE_ONLY = Subscription.CallbackType.MessageOnly


class RawWait:
    """A wait set over ``subscriptions()`` (called before every wait: a subscription made
    later is waited on from then on) in ``context``.

    Only one thread may call :meth:`spin_once`.
    """

    def __init__(self, context, subscriptions: Callable[[], Sequence]) -> None:
        self._context = context
        self._subscriptions = subscriptions
        self._ws = None
        self._size = -1
        self._ready: list = []   # subscriptions the last wait found ready, not yet taken from
        self._timeout: float | None = None

    def spin_once(self, timeout_sec: float | None = None) -> int:
        """Take one message and run its subscription's callback with ``(message,
        message_info)``; 1, or 0 when none came within ``timeout_sec`` (None: no limit).

        As rclpy's executors do: a wait marks the subscriptions that have a message, and
        the calls after it with the same timeout take one message from each of them in
        turn before the next wait (a call with another timeout waits again).
        """
        if timeout_sec != self._timeout:  # as an executor: another timeout, another wait
            self._ready, self._timeout = [], timeout_sec
        if not self._ready:
            self._wait(timeout_sec)
        while self._ready:
            s = self._ready.pop()
            with s.handle:
                got = s.handle.take_message(s.msg_type, s.raw)
            if got is None:
                continue
            if s._callback_type is _MESSAGE_ONLY:
                s.callback(got[0])
            else:
                s.callback(*got)
            return 1
        return 0

    def _wait(self, timeout_sec: float | None) -> None:
        subs = list(self._subscriptions())
        if not subs:
            return
        if len(subs) != self._size:
            self._ws = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, self._context.handle)
            self._size = len(subs)
        ws = self._ws
        timeout_ns = -1 if timeout_sec is None else max(0, int(timeout_sec * 1e9))
        # hold every handle (as rclpy's executors do): none can be destroyed during the wait
        handles = [self._context.handle] + [s.handle for s in subs]
        entered = 0
        try:
            for h in handles:
                h.__enter__()
                entered += 1
            ws.clear_entities()
            for h in handles[1:]:
                ws.add_subscription(h)
            ws.wait(timeout_ns)
            # popped from the end: the first subscription first, as an executor takes them
            self._ready = [s for i, s in enumerate(subs) if ws.is_ready("subscription", i)][::-1]
        finally:
            for h in reversed(handles[:entered]):
                h.__exit__(None, None, None)
