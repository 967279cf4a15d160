"""Assembled sub-phase systems and event rows, shared by every stepper whose parameters give the same ones.

Building a sub-phase's CLF system (:class:`~synchro_sim.dynamics.PhaseSystem`:
its rows, the inverted augmented matrix, the projector) and its event rows
(:class:`~synchro_sim.events.EventSpec`) takes tens of microseconds each, as
long as many 1 kHz ticks of compiled integration. A run enters a dozen
sub-phase variants, and studies, benchmarks and the node's resets run the
same parameters again and again, so each (sub-phase, variant, senses) system
is built once and reused by every later
:class:`~synchro_sim.stepper.Stepper` whose parameters give the same one.

Many parameters never enter a system's matrices or event rows: the driveline
vibration and the mean sleeve speed (only the packed scalars ``pa`` at the
head of ``PhaseSystem.fbuf``, and the presynchronizer's substep rule in 1a),
the oil and sliding losses (only ``pa``), the initial state, the tooth phase at
the first engaging contact, the engagement slip limit and the thermal figures
(none of it). :data:`RUN_FIELDS` lists them. The assembled systems, event rows
and the other substep rules are keyed by the other fields (and the shift
direction, which the sleeve speed sets), so a vibration study, whose runs
differ only in the vibration's phase and the tooth phase, assembles them once;
each run then sees them through a :class:`RunSystems`, which gives every
system a copy with that run's ``pa`` (:meth:`PhaseSystem.for_run
<synchro_sim.dynamics.PhaseSystem.for_run>`) and keeps the run's own 1a rule.
tests/test_openloop.py checks both that the fields of :data:`RUN_FIELDS` leave
the matrices, constants, event rows and shared rules unchanged and that a run
on shared systems equals one on its own bit for bit.

The stepper keys the entries by its constructor arguments; both classes are
immutable after construction (``PhaseSystem.at`` returns a copy when the
lock-row constants differ), so sharing them cannot change a result.
"""
from __future__ import annotations

import dataclasses
import operator
import struct
from collections import OrderedDict
from typing import Callable

from . import assembly, kernel
from .dynamics import LockView
from .params import PARAM_SPECS, Params

#: Systems kept, by the parameters that enter them (most recently used last). A study cycles through
#: many sets; each set's systems take a few tens of kB.
MAX_PARAMETER_SETS = 64
#: Parameter sets whose per-run copies are kept for each set of systems (a vibration study's runs each
#: have their own; a repeated run finds its copies again).
MAX_RUNS_PER_SET = 4
#: Entries kept per set: a key may hold a continuous state (the detent's travel when it held), so
#: the runs of one set under ever other commands would otherwise add entries without end.
MAX_ENTRIES = 512

#: Parameters that enter no sub-phase's matrices, constraint constants or event rows: only the packed
#: scalars ``pa`` (kernel.pack_params: vibration, sleeve speed, losses), the film phases' substep rule
#: (vibration, presync_speed_scale), the stepper itself (initial state, tooth phase, slip limit) or the
#: outputs (thermal figures). The shift direction, which sleeve_speed and gear_speed_initial set, is part
#: of the key of its own.
RUN_FIELDS = frozenset({
    "vibration_amplitude", "vibration_frequency", "vibration_phase", "sleeve_speed",
    "gear_splash_loss", "sleeve_splash_loss", "ring_drag_loss", "sleeve_sliding_friction",
    "ring_sliding_friction", "sliding_velocity_scale", "presync_speed_scale",
    "gear_speed_initial", "ring_slip_fraction_initial", "ring_index_start", "ring_index_offset_initial",
    "engaging_tooth_phase", "engagement_slip_max", "spring_radius",
    "cone_heat_share_ring", "ring_thermal_mass", "ring_specific_heat", "gear_thermal_mass",
    "gear_specific_heat", "ring_thermal_effusivity", "cone_cooling_time_constant",
})

class _Bits:
    """The exact bits of some fields' numbers (0.0 and -0.0 differ; == would merge them), and their choices."""

    def __init__(self, names):
        # Params coerces every field but the choices to float (ParamSpec.coerce)
        numbers = [s.name for s in PARAM_SPECS if s.name in names and not s.is_choice]
        choices = [s.name for s in PARAM_SPECS if s.name in names and s.is_choice]
        self._numbers = operator.attrgetter(*numbers)
        self._choices = operator.attrgetter(*choices) if choices else (lambda p: ())
        self._format = struct.Struct(f"<{len(numbers)}d")

    def __call__(self, p: Params) -> tuple:
        choices = self._choices(p)
        return self._format.pack(*self._numbers(p)), choices if isinstance(choices, tuple) else (choices,)


_FIELDS = frozenset(f.name for f in dataclasses.fields(Params))
_ALL_BITS = _Bits(_FIELDS)
_SYSTEM_BITS = _Bits(_FIELDS - RUN_FIELDS)


def params_key(p: Params) -> tuple:
    """The whole parameter set."""
    return _ALL_BITS(p)


def system_key(p: Params) -> tuple:
    """What the assembled systems and event rows depend on: every field but :data:`RUN_FIELDS`, and the
    shift direction."""
    return (*_SYSTEM_BITS(p), p.shift_direction)


class SystemSet:
    """The systems, event rows and substep rules (but the presynchronizer's) of one :func:`system_key`, and the
    runs that view them."""

    __slots__ = ("systems", "specs", "entries", "film_rules", "runs")

    def __init__(self):
        self.systems: dict = {}
        self.specs: dict = {}
        self.entries: dict = {}  # the stepper's per-entry lookups that hold no per-run number (Stepper._entry)
        self.film_rules: dict = {}
        self.runs: OrderedDict[tuple, RunSystems] = OrderedDict()


class RunSystems:
    """One parameter set's view of the shared systems: each with the set's own ``pa``.

    ``specs`` is the shared dict of event rows (they hold no per-run number);
    :meth:`system` returns a sub-phase system for these parameters, building
    the shared one if nobody has; ``film_rules`` is the stepper's per-run
    cache of its substep rules (kernel.film_step; the presynchronizer's reads
    the vibration), ``shared_film_rules`` the rules without that part.
    """

    __slots__ = ("params", "specs", "shared_entries", "entries", "film_rules", "shared_film_rules", "views",
                 "_shared", "_pa")

    def __init__(self, params: Params, shared: SystemSet):
        self.params = params
        self.specs = shared.specs
        self.shared_entries = shared.entries
        self.entries: dict = {}  # the stepper's per-entry lookups with this run's systems (Stepper._entry)
        self.film_rules: dict = {}
        self.shared_film_rules = shared.film_rules
        self._shared = shared.systems
        self.views: dict = {}  # this run's copies by the stepper's key
        self._pa: dict = {}  # pack_params and its bytes by its per-system arguments (PhaseSystem.pa_args)

    def system(self, key, build: Callable):
        """The system under ``key`` with this run's ``pa``; ``build()`` assembles it if it is new."""
        view = self.views.get(key)
        if view is None:
            base = self._shared.get(key)
            if base is None:
                base = self._shared[key] = build()
            view = self.views[key] = self.view(base)
        return view

    def view(self, base):
        """The shared system ``base`` with this run's ``pa`` (``base`` itself if it was built for these very
        parameters)."""
        if base.p is self.params:
            return base
        return base.for_run(self.params, *self._packed(base))

    def entry_view(self, base):
        """:meth:`view`, but a system with lock rows as a LockView: entering it copies it anyway."""
        if not base.lock_rows.shape[0]:
            return self.view(base)
        if base.p is self.params:  # built for these very parameters: their pa is its own
            return LockView(base, self.params, base.pa, base._pa_bytes)
        return LockView(base, self.params, *self._packed(base))

    def share_entry(self, key, spec, *chamfer) -> tuple:
        """Keep the stepper's lookups of ``key`` (its system's, ``spec``, the chamfer row) for later runs."""
        found = self.shared_entries[key] = (self._shared[key], spec, *chamfer)
        return found

    def _packed(self, base) -> tuple:
        """(pa, its bytes) of this run for ``base``: kernel.pack_params with the system's own arguments."""
        args = base.pa_args
        pa = self._pa.get(args)
        if pa is None:
            packed = kernel.pack_params(self.params, *args)
            pa = self._pa[args] = (packed, packed.tobytes())
        return pa

    def trim(self) -> None:
        """Forget this run's copies when they have grown beyond MAX_ENTRIES (a long run of many states)."""
        if len(self.views) > MAX_ENTRIES or len(self.entries) > MAX_ENTRIES:
            self.views.clear()
            self.entries.clear()


_CACHE: OrderedDict[tuple, SystemSet] = OrderedDict()
#: The keys of the parameter sets given lately, by the object's id: ``id(p) -> (p, system_key, params_key)``
#: (a set given again, by a study's repeated runs or a node's resets, skips packing its fields; Params is
#: frozen). The entry holds the object, so that its id cannot come back for another; emptied when full.
_KEYS: dict[int, tuple] = {}
_MAX_KEYS = MAX_PARAMETER_SETS * MAX_RUNS_PER_SET


def _keys(p: Params) -> tuple:
    """(:func:`system_key`, :func:`params_key`) of ``p``, packed once per object."""
    found = _KEYS.get(id(p))
    if found is not None and found[0] is p:
        return found[1:]
    if len(_KEYS) >= _MAX_KEYS:
        _KEYS.clear()
    found = _KEYS[id(p)] = (p, system_key(p), params_key(p))
    return found[1:]


def assembled(p: Params) -> RunSystems:
    """The systems and event rows for parameter set ``p`` (the stepper fills and reads them by its own keys)."""
    key, run_key = _keys(p)
    entry = _CACHE.get(key)
    if entry is None:
        entry = _CACHE[key] = SystemSet()
        if len(_CACHE) > MAX_PARAMETER_SETS:
            _CACHE.popitem(last=False)
    else:
        _CACHE.move_to_end(key)
        if len(entry.systems) + len(entry.specs) > MAX_ENTRIES:
            entry.systems.clear()
            entry.specs.clear()
            entry.entries.clear()
            entry.film_rules.clear()
            entry.runs.clear()
    run = entry.runs.get(run_key)
    if run is None:
        run = entry.runs[run_key] = RunSystems(p, entry)
        if len(entry.runs) > MAX_RUNS_PER_SET:
            entry.runs.popitem(last=False)
    else:
        entry.runs.move_to_end(run_key)
        run.trim()
    return run


def shared(p: Params) -> SystemSet:
    """What has been assembled so far for ``p``'s :func:`system_key` (an empty set if nothing)."""
    entry = _CACHE.get(system_key(p))
    return entry if entry is not None else SystemSet()


def clear() -> None:
    """Forget every assembled system and the parts they share (the next stepper builds its own again)."""
    _CACHE.clear()
    assembly.clear()
