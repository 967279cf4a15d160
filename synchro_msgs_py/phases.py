"""Phase labels, wire codes and names: synchro_sim's, re-exported for the contract.

``/synchro/phase`` carries the label (``"1a"`` .. ``"4"``, ``"engaged"``,
``"clash"``); the internal vector carries the code (:data:`PHASE_CODES`).
"""
from __future__ import annotations

from synchro_sim.phases import CLASH, ENGAGED, PHASE_CODES, PHASE_LABELS, PHASE_NAMES, PHASES, TERMINAL

#: Every label that can appear on the phase topic, in visiting order.
ALL_PHASES: tuple[str, ...] = PHASES + TERMINAL
#: First sub-phase after synchronization (blocker release): the slip has reached zero.
RELEASE = "3a"
#: Sub-phases after synchronization, in visiting order (3a .. 4).
POST_SYNC: tuple[str, ...] = PHASES[PHASES.index(RELEASE):]


def phase_code(label: str) -> int:
    """Wire code of a label; ValueError naming the known labels otherwise."""
    try:
        return PHASE_CODES[label]
    except KeyError:
        raise ValueError(f"unknown phase label {label!r}; known: {', '.join(ALL_PHASES)}") from None


def phase_label(code: int | float) -> str:
    """Label of a wire code (a float from the internal vector is accepted if integral).

    ValueError for anything else, NaN and infinities included.
    """
    try:
        icode = int(code)
    except (ValueError, OverflowError, TypeError):  # NaN, +/-inf, not a number
        icode = None
    if icode is None or icode != code or icode not in PHASE_LABELS:
        raise ValueError(f"unknown phase code {code!r}; known: {sorted(PHASE_LABELS)}")
    return PHASE_LABELS[icode]


__all__ = ["PHASES", "PHASE_CODES", "PHASE_NAMES", "PHASE_LABELS", "ENGAGED", "CLASH", "TERMINAL",
           "ALL_PHASES", "RELEASE", "POST_SYNC", "phase_code", "phase_label"]
