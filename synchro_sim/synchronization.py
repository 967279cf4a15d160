"""What "synchronized" means: the cone's stick-slip history.

Under driveline vibration the slip omega_s - omega_g can touch zero long
before the gear has reached sleeve speed, and a stuck cone can break loose
again when it must carry more torque than its static capacity. A run is
therefore synchronized from the start of its *final* stick: the instant from
which the cone stays stuck until the ring has passed the gear's blocker
chamfers, after which the ring no longer couples the gear to the sleeve (the
engaging teeth take over), provided the run then engages without a clash
(docs/model.md, section 4 and I-11). After the ring's passage the cone
carries only the ring's own inertia, under an axial load that is only what
accelerates the ring, so it may slip there without desynchronizing anything.

This module keeps that history; the stepper reports the cone's changes of
state to it.
"""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class ConeStickLog:
    """The cone's stick and slip intervals, as the stepper reports them.

    Attributes
    ----------
    first_zero_slip : float or None
        First instant the cone stuck (the slip reached zero in dry contact), s.
    stick_start : float or None
        Start of the stick in progress, s; None while the cone slips.
    transitions : int
        Changes between stuck and slipping after the first stick (a breakaway
        and a re-stick count one each).
    sticks : list of (start, end)
        Finished stick intervals, s.
    released : bool
        The ring has passed the gear's blocker chamfers.
    stick_at_release : float or None
        Start of the stick in progress when the ring passed (None: it passed
        with the cone slipping, or has not passed).
    t_released : float or None
        When the ring passed, s.
    """

    first_zero_slip: float | None = None
    stick_start: float | None = None
    transitions: int = 0
    sticks: list = field(default_factory=list)
    released: bool = False
    stick_at_release: float | None = None
    t_released: float | None = None

    @property
    def stuck(self) -> bool:
        return self.stick_start is not None

    def stick(self, t: float) -> None:
        """The cone sticks at ``t`` (its relative speed reached zero)."""
        if self.stick_start is not None:
            return
        if self.first_zero_slip is None:
            self.first_zero_slip = t
        else:
            self.transitions += 1
        self.stick_start = t

    def slip(self, t: float) -> None:
        """The cone starts to slip at ``t`` (breakaway, or the ring blocked again)."""
        if self.stick_start is None:
            return
        self.sticks.append((self.stick_start, t))
        self.stick_start = None
        self.transitions += 1


    def ring_passed(self, t: float) -> None:
        """The ring's chamfers have passed the gear's at ``t``: the stick in progress is final."""
        if not self.released:
            self.released = True
            self.t_released = t
            self.stick_at_release = self.stick_start


def final_sync_time(log: ConeStickLog, *, engaged: bool, clashed: bool) -> float | None:
    """t_sync: the start of the stick that lasted until the ring passed the blocker.

    None unless the run engaged without a clash, and the ring passed with the cone stuck.
    """
    if clashed or not engaged:
        return None
    return log.stick_at_release


def live_sync_time(log: ConeStickLog, *, clashed: bool) -> float | None:
    """While a run is in progress: the stick in progress, or the one at the ring's passage.

    None while the cone slips before the ring has passed, and after a clash.
    """
    if clashed:
        return None
    return log.stick_at_release if log.released else log.stick_start
