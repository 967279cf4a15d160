"""Commands the transport dropped, counted from the publisher's sequence numbers.

Every DDS sample carries its writer's sequence number (rclpy's message info:
``publication_sequence_number``, 1, 2, 3, ... per publisher). A sample that was
published but never taken leaves a gap: the subscriber's keep-last queue overflowed
while the node was stalled, or a reliable writer's keep-last history overwrote it
before delivery. rmw_fastrtps's message-lost event does not report the first case
(measured on these wheels), so the node counts gaps.

Limits (also in ``docs/interface.md``):

* only gaps *between* two taken samples count: what was lost after the last sample a
  publisher got through is unseen until its next sample arrives;
* samples published before the subscription matched never count (volatile QoS: they
  are not the transport's loss);
* a sequence number that does not increase starts a new baseline (a restarted
  publisher); with more than one publisher the numbers of different writers
  interleave and cannot be told apart (rclpy gives no publisher id here), so the
  caller suspends counting while more than one publisher is matched.
"""
from __future__ import annotations

from typing import Callable, Optional

__all__ = ["SequenceGaps"]


class SequenceGaps:
    """Gap counter over one publisher's sequence numbers.

    Parameters
    ----------
    single_publisher : callable
        Asked only when a gap is seen: True when exactly one publisher is matched
        (a gap then is a loss); False suspends counting of that gap.
    """

    def __init__(self, single_publisher: Callable[[], bool] = lambda: True) -> None:
        self._single = single_publisher
        self._last: Optional[int] = None
        self.lost = 0
        self.suspended = 0  # gaps seen while more than one publisher was matched (not counted)

    def note(self, seq) -> None:
        """One taken sample's ``publication_sequence_number`` (None or <= 0: unknown, ignored)."""
        if not seq or seq <= 0:
            return
        last = self._last
        self._last = seq
        if last is None or seq <= last:
            return
        gap = seq - last - 1
        if gap:
            if self._single():
                self.lost += gap
            else:
                self.suspended += gap
