"""Assembled sub-phase systems and event rows, shared by every stepper of one parameter set.

Building a sub-phase's CLF system (:class:`~synchro_sim.dynamics.PhaseSystem`:
its rows, the inverted augmented matrix, the projector) and its event rows
(:class:`~synchro_sim.events.EventSpec`) takes tens of microseconds each, as
long as many 1 kHz ticks of compiled integration. A run enters a dozen
sub-phase variants, and studies, benchmarks and the node's resets run the
same parameters again and again, so each (sub-phase, variant, senses) system
is built once per parameter set and reused by every later
:class:`~synchro_sim.stepper.Stepper` with those parameters.

The stepper keys the entries by its constructor arguments; both classes are
immutable after construction (``PhaseSystem.at`` returns a copy when the
lock-row constants differ), so sharing them cannot change a result.
"""
from __future__ import annotations

import dataclasses
import struct
from collections import OrderedDict

from .params import Params

#: Parameter sets whose systems are kept (most recently used last). A study cycles
#: through many sets; each set's systems take a few tens of kB.
MAX_PARAMETER_SETS = 64
#: Entries kept per set: a key may hold a continuous state (the detent's travel when it held), so
#: the runs of one set under ever other commands would otherwise add entries without end.
MAX_ENTRIES = 512

_FIELDS = tuple(f.name for f in dataclasses.fields(Params))
_CACHE: OrderedDict[tuple, tuple[dict, dict]] = OrderedDict()


def params_key(p: Params) -> tuple:
    """The parameter set: its numbers' exact bits (0.0 and -0.0 differ; == would merge them) and its choices."""
    values = [getattr(p, n) for n in _FIELDS]
    numbers = [v for v in values if isinstance(v, float)]
    return struct.pack(f"<{len(numbers)}d", *numbers), tuple(v for v in values if not isinstance(v, float))


def assembled(p: Params) -> tuple[dict, dict]:
    """(systems, event specs) of parameter set ``p``: dicts the stepper fills and reads by its own keys."""
    key = params_key(p)
    entry = _CACHE.get(key)
    if entry is None:
        entry = _CACHE[key] = ({}, {})
        if len(_CACHE) > MAX_PARAMETER_SETS:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
        if len(entry[0]) + len(entry[1]) > MAX_ENTRIES:
            entry[0].clear()
            entry[1].clear()
    return entry


def clear() -> None:
    """Forget every assembled system (the next stepper builds its own again)."""
    _CACHE.clear()
