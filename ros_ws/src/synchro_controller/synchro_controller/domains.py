"""ROS domain ids for parallel campaign runs: one per simulation node, reserved on this host.

A reservation is an ``flock`` on ``synchro-ros-domain-<id>.lock`` in the temp directory
(the same files the test suite's ``Domain`` uses), so parallel campaigns, Dask workers on
one machine and tests never share a domain. Ids 1..101 only: higher ones map onto
ephemeral ports on Linux (see docs/interface.md).
"""
from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path

__all__ = ["DomainLease", "reserve_domain", "DOMAIN_IDS"]

#: Domain ids a campaign may take (0 is left to whoever runs without one).
DOMAIN_IDS = range(1, 102)


class DomainLease:
    """A reserved ``ROS_DOMAIN_ID``; :meth:`release` (or process exit) frees it."""

    def __init__(self, domain_id: int, fh):
        self.id = domain_id
        self._fh = fh

    def fileno(self) -> int:
        """The locked file: pass it to a child process (``pass_fds``) and the reservation
        holds until the child is gone too, even if this process is killed first."""
        return self._fh.fileno()

    def release(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def reserve_domain() -> DomainLease:
    """The first free domain id, counting from one that depends on the pid (fewer collisions)."""
    ids = list(DOMAIN_IDS)
    start = os.getpid() % len(ids)
    for i in ids[start:] + ids[:start]:
        fh = open(Path(tempfile.gettempdir()) / f"synchro-ros-domain-{i}.lock", "w")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            fh.close()
            continue
        return DomainLease(i, fh)
    raise RuntimeError(f"no free ROS_DOMAIN_ID in {DOMAIN_IDS.start}..{DOMAIN_IDS.stop - 1}")
