"""Sub-phases of the synchronization process (paper §2.2, Table 1).

The labels are the paper's. Codes are stable small integers for the wire
(``0`` is reserved for "not started"), and two terminal states follow the
last sub-phase: ``engaged`` (the run completed) and ``clash`` (the blocker
could not hold while there was slip: an infeasible synchronization).
"""
from __future__ import annotations

from dataclasses import dataclass

#: Sub-phase labels in the order a feasible run visits them.
PHASES: tuple[str, ...] = ("1a", "1b", "1c", "1d", "1e", "1f", "2", "3a", "3b", "3c", "4")

#: Sub-phase labels in the order a feasible run visits them, by layout. The modified layout of
#: Fig. 9 (paper section 5): axial indexing before angular indexing, the spring (detent) before the
#: viscous friction, and the sleeve's free flight to the ring chamfers once the detent has given.
LAYOUT_PHASES: dict[str, tuple[str, ...]] = {
    "generic": PHASES,
    "modified": ("1c", "1a", "1f", "1b", "1d", "1e", "2", "3a", "3b", "3c", "4"),
}

#: Terminal states (not sub-phases: no dynamics are integrated in them).
ENGAGED = "engaged"
CLASH = "clash"
TERMINAL: tuple[str, ...] = (ENGAGED, CLASH)

#: Label -> human-readable name.
PHASE_NAMES: dict[str, str] = {
    "1a": "angular indexing of the ring",
    "1b": "free flight",
    "1c": "axial indexing of the ring",
    "1d": "viscous friction",
    "1e": "mixed friction",
    "1f": "force build-up",
    "2": "main synchronization",
    "3a": "engaging-teeth clearance closes (the ring's chamfers pass on the way)",
    "3b": "engaging-teeth chamfers turn the gear (second bump)",
    "3c": "engaging-teeth chamfers out of contact, teeth enter the gaps",
    "4": "engagement",
    ENGAGED: "fully engaged",
    CLASH: "clash (infeasible synchronization)",
}

#: Label -> name where the modified layout's sub-phase is another physical step.
MODIFIED_PHASE_NAMES: dict[str, str] = {
    **PHASE_NAMES,
    "1c": "axial indexing of the ring (the struts carry it onto the film)",
    "1a": "angular indexing of the ring (to its lug stop in the hub)",
    "1f": "spring (detent) force build-up",
    "1b": "free flight of the sleeve to the ring chamfers",
    "3a": "blocker release and engaging-teeth clearance (the sleeve passes the ring chamfers)",
}



def phase_name(label: str, layout: str = "generic") -> str:
    """Human-readable name of a sub-phase (or terminal state) in a layout; "" if unknown."""
    return (MODIFIED_PHASE_NAMES if layout == "modified" else PHASE_NAMES).get(label, "")


#: Label -> wire code. 1..11 for the sub-phases, 20 engaged, 21 clash.
PHASE_CODES: dict[str, int] = {label: i + 1 for i, label in enumerate(PHASES)}
PHASE_CODES[ENGAGED] = 20
PHASE_CODES[CLASH] = 21

#: Wire code -> label.
PHASE_LABELS: dict[int, str] = {code: label for label, code in PHASE_CODES.items()}

#: Version of the phase table. 2: phase 3 as the paper names it (3a: the engaging-teeth
#: clearance closes, with the ring's passage in it; 3b: the engaging chamfers turn the
#: gear; 3c: out of chamfer contact). 1 (before): 3a blocker release, 3b free flight,
#: 3c engaging chamfers. Bags record it in their manifest as ``phase_table_version``.
PHASE_TABLE_VERSION = 2

#: Labels of an older phase table -> today's label (the codes are the labels' positions, so
#: the same map applies to codes through PHASE_CODES / PHASE_LABELS).
LEGACY_PHASE_LABELS: dict[int, dict[str, str]] = {1: {"3a": "3a", "3b": "3a", "3c": "3b"}}


def current_label(label: str, version: int) -> str:
    """Today's label for ``label`` as recorded under phase table ``version``."""
    if version >= PHASE_TABLE_VERSION:
        return label
    return LEGACY_PHASE_LABELS.get(version, {}).get(label, label)


@dataclass(frozen=True)
class PhaseEvent:
    """One phase change, located to the event tolerance.

    Attributes
    ----------
    t : float
        Simulated time of the change in s.
    before, after : str
        Phase labels.
    reason : str
        The event condition that fired, e.g. ``"slip = 0"``.
    """

    t: float
    before: str
    after: str
    reason: str


def phase_event(t: float, before: str, after: str, reason: str) -> PhaseEvent:
    """``PhaseEvent(t, before, after, reason)``, the same object, without the frozen dataclass's
    ``object.__setattr__`` per field (the stepper makes one at every phase change)."""
    event = object.__new__(PhaseEvent)
    event.__dict__.update(t=t, before=before, after=after, reason=reason)
    return event
