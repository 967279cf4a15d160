"""Commands the transport dropped, counted from the publisher's sequence numbers.

Every DDS sample carries its writer's sequence number (rclpy's message info:
``publication_sequence_number``, 1, 2, 3, ... per publisher). A sample that was
published but never taken leaves a gap: the subscriber's keep-last queue overflowed
while the node was stalled, or a reliable writer's keep-last history overwrote it
before delivery. rmw_fastrtps's message-lost event does not report the first case
(measured on these wheels), so the node counts gaps.

The node takes samples in *batches* (everything waiting, until the queue is empty)
and tells the counter where each batch ends (:meth:`SequenceGaps.end_batch`). The
samples before a publisher's first taken one (numbers 1 .. s-1) are the one case a
gap cannot tell: published before the subscription matched (volatile QoS: never
meant for it, not a loss), or dropped by the queue before the node took anything.
The queue drops only when it is full, so they count as lost exactly when the batch
that brought the publisher's first sample was at least the queue's depth long.

Limits (also in ``docs/interface.md``):

* what was lost after the last sample a publisher got through is unseen until its
  next sample arrives;
* a publisher that published before matching *and* overflowed the queue before the
  node's first take has its pre-match samples counted as lost too;
* a sequence number that does not increase starts a new publisher (a restarted
  one: its numbers start again at 1); with more than one publisher the numbers of
  different writers interleave and cannot be told apart (rclpy gives no publisher
  id here), so the caller suspends counting while more than one publisher is
  matched.
"""
from __future__ import annotations

from typing import Callable, Optional

__all__ = ["SequenceGaps"]


class SequenceGaps:
    """Gap counter over one publisher's sequence numbers.

    Parameters
    ----------
    depth : int
        Depth of the subscription's keep-last queue.
    single_publisher : callable
        Asked only when a gap is seen: True when exactly one publisher is matched
        (a gap then is a loss); False suspends counting of that gap.
    """

    def __init__(self, depth: int, single_publisher: Callable[[], bool] = lambda: True) -> None:
        self.depth = int(depth)
        self._single = single_publisher
        self._last: Optional[int] = None
        self._first: Optional[int] = None  # a publisher's first number, in the batch being taken
        self._batch = 0
        self.lost = 0
        self.suspended = 0  # gaps seen while more than one publisher was matched (not counted)

    def note(self, seq) -> None:
        """One taken sample's ``publication_sequence_number`` (None or <= 0: unknown, ignored)."""
        self._batch += 1
        if not seq or seq <= 0:
            return
        last = self._last
        self._last = seq
        if last is None or seq <= last:  # the first sample of a publisher
            if seq > 1:
                self._first = seq
            return
        self._count(seq - last - 1)

    def end_batch(self) -> None:
        """The queue is empty: the samples noted since the last call were one batch."""
        if self._first is not None and self._batch >= self.depth:
            self._count(self._first - 1)
        self._first = None
        self._batch = 0

    def _count(self, gap: int) -> None:
        if gap:
            if self._single():
                self.lost += gap
            else:
                self.suspended += gap
