"""The outcome of a run from its phase spans: one definition for the model, the controller and the bag tools.

A span is ``(label, t_start, t_end)`` in s (a :class:`synchro_sim.result.PhaseSpan` or
any object with ``name``, ``t_start``, ``t_end``, or a plain tuple); a bound that is not
known is None (a sub-phase that began and ended between two published ticks). Terminal
states (``engaged``, ``clash``) may be given as spans too; only their start counts.

Definitions
-----------
t_sync
    Start of the first span at or after blocker release (3a, 3b, 3c, 4 or ``engaged``):
    the time the slip reached zero. A caller that knows it better (the stepper's located
    event, the node's diagnostics) passes it in.
t_engaged
    Start of ``engaged``.
t_clash
    Start of ``clash``.
feasible
    Synchronized without a clash, and engaged (or the run was stopped at
    synchronization on purpose).
durations
    Sub-phase label -> time spent in it (sum over its visits, in visiting order of
    :data:`synchro_sim.phases.PHASES`); None when a visit's bounds are not known.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterable

from .phases import CLASH, ENGAGED, PHASES

__all__ = ["Outcome", "run_outcome", "as_span"]

#: Sub-phases after synchronization (blocker release 3a .. engagement 4).
_POST_SYNC = PHASES[PHASES.index("3a"):]
_UNSET: Any = object()


def as_span(span: Any) -> tuple[str, float | None, float | None]:
    """``(label, t_start, t_end)`` of a PhaseSpan-like object or a tuple."""
    if isinstance(span, tuple):
        label, start, end = span
    else:
        label, start, end = span.name, span.t_start, span.t_end
    return (str(label), None if start is None else float(start), None if end is None else float(end))


@dataclass(frozen=True)
class Outcome:
    """What a run came to (see the module text for the definitions)."""

    t_sync: float | None
    t_engaged: float | None
    t_clash: float | None      # None also for a clash whose time the spans do not give
    clash: bool
    feasible: bool
    durations: dict[str, float | None] = field(default_factory=dict)


def run_outcome(spans: Iterable[Any], *, t_sync: float | None = _UNSET,
                t_engaged: float | None = _UNSET, clash: bool | None = None,
                stopped_at_sync: bool = False) -> Outcome:
    """The :class:`Outcome` of a run from its phase spans.

    Parameters
    ----------
    spans : iterable
        The visited phases in order (see the module text).
    t_sync, t_engaged : float or None, optional
        Known values that take precedence over the spans' (None: not reached).
    clash : bool, optional
        Whether the run ended in a clash when the spans do not say (a clash with no
        ``clash`` span); the spans' ``clash`` start is used otherwise.
    stopped_at_sync : bool
        The run was ended at synchronization on purpose (it counts as feasible).
    """
    seq = [as_span(s) for s in spans]
    first: dict[str, float | None] = {}
    for label, start, _end in seq:
        first.setdefault(label, start)
    if t_sync is _UNSET:
        t_sync = next((start for label, start, _e in seq if label in _POST_SYNC or label == ENGAGED), None)
    if t_engaged is _UNSET:
        t_engaged = first.get(ENGAGED)
    t_clash = first.get(CLASH)
    clashed = t_clash is not None if clash is None else bool(clash)
    total: dict[str, float | None] = {}
    for label, start, end in seq:
        if label not in PHASES:
            continue
        prev = total.get(label, 0.0)
        if prev is None or start is None or end is None:
            total[label] = None
        else:
            total[label] = prev + max(0.0, end - start)
    durations = {lab: total[lab] for lab in PHASES if lab in total}
    feasible = (not clashed and t_sync is not None
                and (t_engaged is not None or stopped_at_sync))
    return Outcome(t_sync, t_engaged, t_clash if clashed else None, clashed, feasible, durations)
