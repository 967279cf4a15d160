"""The shared assembly (synchro_sim.assembly) against the former one system at a time, bit for bit."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from assembly_reference import ReferenceEventSpec, ReferencePhaseSystem
from synchro_sim import Params, assembled, assembly, profiles
from synchro_sim.constraints import LAYOUT_PHASE_CONSTRAINTS, LAYOUT_VARIANTS
from synchro_sim.dynamics import PhaseSystem
from synchro_sim.events import CONE_EVENTS, EventSpec
from synchro_sim.explore.runs import final_outputs_of, outputs_of, run_one
from synchro_sim.params import PARAM_SPECS
from synchro_sim.simulate import simulate, simulate_final

_NUMBERS = [s for s in PARAM_SPECS if not s.is_choice and s.name not in ("engaging_teeth",)]


def random_params(rng, n_fields: int = 10) -> Params:
    """Defaults with ``n_fields`` fields drawn within +-25 % (or, for a zero default, a small part of the
    range), in either layout and shift direction; redrawn until the combination is valid."""
    while True:
        layout = "modified" if rng.random() < 0.3 else "generic"
        changes = {}
        for s in rng.choice(_NUMBERS, size=n_fields, replace=False):
            if s.default != 0.0:
                v = s.default * rng.uniform(0.75, 1.25)
            else:
                v = rng.uniform(0.0, min(s.maximum, 0.1 * (s.maximum - s.minimum)))
            changes[s.name] = float(min(max(v, s.minimum), s.maximum))
        if rng.random() < 0.3:  # an upshift
            changes["gear_speed_initial"] = 1300 * 2 * math.pi / 60
        try:
            return Params(layout=layout).replace(**changes)
        except ValueError:
            continue


def _same(a, b) -> bool:
    """Equal bit for bit: arrays by dtype, shape and bytes, floats by their bits (0.0 is not -0.0)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (type(a) is type(b) and a.dtype == b.dtype and a.shape == b.shape
                and a.tobytes() == b.tobytes())
    if isinstance(a, (tuple, list)):
        return type(a) is type(b) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return type(a) is type(b) and struct.pack("<d", a) == struct.pack("<d", b)
    return type(a) is type(b) and a == b


def _compare(new, ref, what) -> None:
    assert set(vars(new)) == set(vars(ref)), what
    for name, value in vars(ref).items():
        assert _same(getattr(new, name), value), (what, name)


def _structures(p: Params):
    """Every (phase, variant) of the parameters' layout."""
    out = [(phase, "") for phase in LAYOUT_PHASE_CONSTRAINTS[p.layout]]
    return out + list(LAYOUT_VARIANTS[p.layout])


def _build(cls, *args, **kwargs):
    """The object, or the type of the exception its construction raises."""
    try:
        return cls(*args, **kwargs)
    except (KeyError, ValueError, IndexError) as exc:
        return type(exc)


def test_systems_and_event_rows_equal_the_former_assembly():
    """50 random parameter sets, every sub-phase variant under random senses, cone states and detent
    travels: every attribute of PhaseSystem and EventSpec equals the former assembly's, bit for bit (also
    where a parameter set reuses the inverses and projectors another one left in the cache)."""
    rng = np.random.default_rng(11)
    systems = specs = 0
    for _ in range(50):
        p = random_params(rng)
        for phase, variant in _structures(p):
            for _ in range(3):
                q = rng.normal(size=5) * np.array([1e-3, 10.0, 1e-3, 10.0, 10.0])
                kw = dict(variant=variant, cone_slip_sign=float(rng.choice([-1.0, 1.0])),
                          slide_sign=float(rng.choice([-1.0, 1.0])),
                          cone_state=str(rng.choice(["stuck", "slipping", "open"])),
                          flank=float(rng.choice([-1.0, 1.0])),
                          detent_travel=float(rng.choice([0.0, p.detent_travel, rng.uniform(0.0, 1e-3)])))
                new, ref = _build(PhaseSystem, p, phase, q, **kw), _build(ReferencePhaseSystem, p, phase, q, **kw)
                if isinstance(ref, type):
                    assert new is ref, (phase, kw)
                    continue
                _compare(new, ref, (phase, kw))
                systems += 1
                cone = str(rng.choice(list(CONE_EVENTS)))
                chamfer_row = (rng.normal(size=5), float(rng.normal())) if variant == "open" else None
                ekw = dict(chamfer_row=chamfer_row, slide_sign=kw["slide_sign"], cone=cone,
                           cone_slip_sign=rng.choice([None, -1.0, 1.0]), flank=kw["flank"],
                           detent_travel=kw["detent_travel"])
                enew = _build(EventSpec, p, phase, variant, new.names, **ekw)
                eref = _build(ReferenceEventSpec, p, phase, variant, new.names, **ekw)
                if isinstance(eref, type):
                    assert enew is eref, (phase, variant, ekw)
                    continue
                _compare(enew, eref, (phase, variant, ekw))
                specs += 1
    assert systems > 1000 and specs > 300


@pytest.mark.filterwarnings("ignore:invalid value encountered in inv:RuntimeWarning")
def test_inverse_is_numpys():
    rng = np.random.default_rng(2)
    for n in range(1, 12):
        a = rng.normal(size=(n, n)) * 10.0 ** rng.uniform(-3, 3, size=(n, n))
        assert assembly.inverse(a).tobytes() == np.linalg.inv(a).tobytes()
    with pytest.raises(np.linalg.LinAlgError):
        assembly.inverse(np.ones((3, 3)))


def _same_result(a, b) -> None:
    for name in ("t", "q", "qd", "lambdas", "shift_force", "cone_torque", "cone_normal_force", "chamfer_force",
                 "spline_torque", "drive_torque", "slip", "friction_power", "commands"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    assert a.phase == b.phase and a.events == b.events and a.energy == b.energy
    assert (a.t_sync, a.t_engaged, a.clash) == (b.t_sync, b.t_engaged, b.clash)


def test_a_run_on_cached_parts_equals_a_run_on_fresh_ones():
    """A parameter set whose systems find their inverses, projectors and recipes in the cache (left there by
    parameter sets that share them) gives the run it gives alone, for a study's neighbouring samples and
    for random parameter sets of both layouts."""
    p = Params(mu_cone=0.15, cone_angle=0.12)
    prof = profiles.PaperProfile()
    rng = np.random.default_rng(8)
    sets = [p, p.replace(mu_cone=0.16), p.replace(cone_angle=0.125), p.replace(mu_chamfer=0.1),
            *(random_params(rng, 5) for _ in range(6))]
    alone = []
    for q in sets:
        assembled.clear()
        alone.append(simulate(q.replace(), prof))
    assembled.clear()
    for q, ref in zip(sets, alone):
        _same_result(simulate(q.replace(), prof), ref)
    _same_result(simulate(p.replace(), prof), alone[0])


def test_run_one_without_peak_force_takes_the_final_state_with_the_same_outputs():
    """The verdict from simulate_final's stepper equals simulate()'s result's, bit for bit (NaN included),
    over random samples with clashes, and run_one gives it."""
    rng = np.random.default_rng(5)
    names = ("t_sync", "t_engaged", "cone_friction_work", "clash")
    prof = profiles.PaperProfile()
    clashes = 0
    for i in range(30):
        p = random_params(rng, 4).replace(mu_cone=float(rng.uniform(0.02, 0.25)))
        full = outputs_of(simulate(p, prof), names)
        final = final_outputs_of(simulate_final(p, prof), names)
        assert struct.pack("<4d", *final) == struct.pack("<4d", *full), (i, full, final)
        clashes += full[3] == 1.0
    assert 0 < clashes < 30
    base = Params()
    keys = ("mu_cone", "cone_angle")
    for row in ([0.17, 0.12], [0.03, 0.11]):
        got = run_one(base, "paper", keys, names, row)
        p = base.replace(mu_cone=row[0], cone_angle=row[1])
        assert struct.pack("<4d", *got) == struct.pack("<4d", *outputs_of(simulate(p, prof), names))
        with_peak = run_one(base, "paper", keys, names + ("peak_force",), row)
        assert struct.pack("<4d", *with_peak[:4]) == struct.pack("<4d", *got)
