"""SIGINT/SIGTERM as a flag a recording loop polls, so its bags are finished, not torn."""
from __future__ import annotations

import signal
import threading
from typing import Any, Sequence


class StopFlag:
    """SIGINT/SIGTERM to a flag, so a recording loop can finish its bag cleanly.

    The handler only records the signal; the loop polls :meth:`is_set` (or waits on
    :attr:`event`) and closes its bags with ``interrupted=True``. A second signal (SIGINT
    or SIGTERM, while the first is being handled) ends the process at once with that
    signal's default action, so a stuck process can still be stopped.
    """

    def __init__(self, signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM)):
        self.event = threading.Event()
        self.signum: int | None = None
        self._signals = tuple(signals)
        self._previous: dict[int, Any] = {}

    def install(self) -> "StopFlag":
        for s in self._signals:
            self._previous[s] = signal.signal(s, self._handle)
        return self

    def restore(self) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)
        self._previous.clear()

    def _handle(self, signum, _frame) -> None:
        if self.event.is_set():
            signal.signal(signum, signal.SIG_DFL)
            signal.raise_signal(signum)  # the default action: terminate now
            return
        self.signum = signum
        self.event.set()

    def set(self, signum: int | None = None) -> None:
        self.signum = signum
        self.event.set()

    def is_set(self) -> bool:
        return self.event.is_set()

    @property
    def reason(self) -> str:
        if self.signum is None:
            return "stopped"
        try:
            return signal.Signals(self.signum).name
        except ValueError:
            return f"signal {self.signum}"

    def __enter__(self) -> "StopFlag":
        return self.install()

    def __exit__(self, *exc) -> None:
        self.restore()
