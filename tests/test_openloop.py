"""The compiled open-loop path gives the per-tick path's results bit for bit."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from synchro_sim import Params, Stepper, assembled, kernel, openloop, profiles, simulate
from synchro_sim.constraints import row
from synchro_sim.dynamics import PhaseSystem
from synchro_sim.events import EventSpec
from synchro_sim.forces import detent_force, presync_torque, squeeze_film_coefficient
from synchro_sim.params import DEG, SPEC_BY_NAME
from synchro_sim.phases import PHASES
from synchro_sim.profiles import encode_open_loop


class PerTick:
    """The same profile, but not encodable: simulate() calls it from Python at every tick."""

    open_loop = True

    def __init__(self, inner):
        self.inner = inner

    def __call__(self, obs):
        return self.inner(obs)


def assert_identical(a, b):
    """Every field of the two results is equal: arrays bit for bit, everything else by ==."""
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.shape == y.shape and x.dtype == y.dtype, f.name
            assert x.flags.c_contiguous and y.flags.c_contiguous, f.name  # own memory, in C order
            # equal bits, NaN included (array_equal with equal_nan would accept -0.0 for 0.0)
            assert x.tobytes() == y.tobytes(), f.name
        else:
            assert x == y, f.name


def _paper_then(force_after_sync):
    """Paper commands until synchronization, then a constant force (a recorded command stream)."""
    prof = profiles.PaperProfile()

    def fn(obs):
        late = obs.phase in ("3a", "3b", "3c", "4")
        return force_after_sync if late else prof(obs)
    return fn


def _table(tmp_path):
    path = tmp_path / "f.csv"
    path.write_text("t,F\n0,0\n0.05,150\n0.08,420\n0.2,380\n0.25,100\n")
    return profiles.TableProfile.from_csv(path)


CASES = {
    "paper": (Params(), lambda tmp: profiles.PaperProfile(), {}),
    "paper-custom": (Params(), lambda tmp: profiles.parse_profile("paper:rate=4000,max=700,bump=200"), {}),
    "ramp": (Params(), lambda tmp: profiles.RampProfile(rate=3000.0, max=600.0), {}),
    "step": (Params(), lambda tmp: profiles.StepProfile(force=350.0), {}),
    "table": (Params(), _table, {}),
    "upshift": (Params(gear_speed_initial=130.0), lambda tmp: profiles.PaperProfile(), {}),
    "vibration": (Params(vibration_amplitude=38.0, vibration_phase=2.1), lambda tmp: profiles.PaperProfile(), {}),
    "vibration-20": (Params(vibration_amplitude=20.0, vibration_phase=1.3), lambda tmp: profiles.PaperProfile(), {}),
    "stop-at-sync": (Params(vibration_amplitude=5.0, vibration_phase=0.7), lambda tmp: profiles.PaperProfile(),
                     {"stop_at_sync": True}),
    # vibration: stick-slip, the ring separating from the cone, a reblock with the cone stuck (2 "stuck"),
    # t_sync later than the first zero slip
    "stick-slip": (Params(vibration_amplitude=5.0, vibration_phase=0.7), lambda tmp: profiles.PaperProfile(), {}),
    "static-friction": (Params(vibration_amplitude=10.0, vibration_phase=2.0, mu_cone_static=0.25),
                        lambda tmp: profiles.PaperProfile(), {}),
    "aligned-teeth": (Params(engaging_tooth_phase=0.5 * Params().engaging_pitch), lambda tmp: profiles.PaperProfile(),
                      {}),
    "no-presync": (Params(presync_force=0.0), lambda tmp: profiles.PaperProfile(), {}),
    "clash": (Params(mu_cone=0.02), lambda tmp: profiles.PaperProfile(), {}),
    "timeout": (Params(), lambda tmp: profiles.StepProfile(force=5.0), {"t_end": 0.05}),
    "rate-250hz": (Params(), lambda tmp: profiles.PaperProfile(), {"control_rate_hz": 250.0, "dt_max": 4e-4}),
    # the modified layout of Fig. 9: its own film phases (1b, 1d, 1e) and presynchronizer (1a), the strut
    # phases, the blocker release with ring and gear stuck, stick-slip and a blocker clash
    "modified-paper": (Params(layout="modified"), lambda tmp: profiles.PaperProfile(), {}),
    "modified-table": (Params(layout="modified"), _table, {}),
    "modified-upshift": (Params(layout="modified", gear_speed_initial=130.0), lambda tmp: profiles.PaperProfile(),
                         {}),
    "modified-stick-slip": (Params(layout="modified", vibration_amplitude=5.0, vibration_phase=0.7),
                            lambda tmp: profiles.PaperProfile(), {}),
    "modified-clash": (Params(layout="modified", chamfer_angle=20 * DEG), lambda tmp: profiles.PaperProfile(),
                       {}),
    "modified-no-presync": (Params(layout="modified", presync_force=0.0), lambda tmp: profiles.PaperProfile(), {}),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_compiled_equals_per_tick(case, tmp_path):
    params, make, kw = CASES[case]
    prof = make(tmp_path)
    assert encode_open_loop(prof) is not None
    compiled = simulate(params, prof, **kw)
    per_tick = simulate(params, PerTick(make(tmp_path)), **kw)
    assert_identical(compiled, per_tick)
    if case == "clash":
        assert compiled.clash is not None
    if case == "timeout":
        assert compiled.timed_out
    if case == "stick-slip":
        assert compiled.stick_slip_transitions > 0 and compiled.reblocks >= 1
        assert compiled.t_sync is not None and compiled.t_sync > compiled.t_first_zero_slip


@pytest.mark.parametrize("case", ["paper", "vibration-20", "clash", "upshift", "stick-slip", "aligned-teeth"])
def test_systems_shared_between_runs_change_no_bit(case, tmp_path):
    """A run on the systems a previous run assembled equals one that assembles its own (synchro_sim.assembled)."""
    params, make, kw = CASES[case]
    assembled.clear()
    own = simulate(params, make(tmp_path), **kw)
    built_set = assembled.shared(params)
    systems, specs = built_set.systems, built_set.specs
    built = (set(systems), set(specs))
    assert len(built[0]) >= 2 and len(built[1]) >= 2  # the start and each sub-phase entered left theirs
    simulate(params.replace(mu_cone=0.9 * params.mu_cone), make(tmp_path), **kw)  # another set in between
    shared = simulate(params, make(tmp_path), **kw)
    assert (set(systems), set(specs)) == built  # nothing new was assembled
    assert_identical(own, shared)
    assert_identical(own, simulate(params, PerTick(make(tmp_path)), **kw))


#: (parameter set, a change of fields in assembled.RUN_FIELDS only): the two share their assembled systems.
SHARING = {
    "vibration-study": (Params(vibration_amplitude=5.0, vibration_phase=0.7, engaging_tooth_phase=0.01),
                        {"vibration_phase": 2.9, "engaging_tooth_phase": 0.08}),
    "amplitude-frequency": (Params(vibration_amplitude=20.0, vibration_phase=1.3),
                            {"vibration_amplitude": 38.0, "vibration_frequency": 80.0, "vibration_phase": 2.1}),
    "losses": (Params(), {"gear_splash_loss": 1e-2, "sleeve_splash_loss": 2e-3, "ring_drag_loss": 1e-5,
                          "sleeve_sliding_friction": 0.05, "ring_sliding_friction": 0.01,
                          "sliding_velocity_scale": 2e-3, "presync_speed_scale": 0.5}),
    "start-state": (Params(), {"sleeve_speed": 115.0, "gear_speed_initial": 60.0, "ring_index_start": 0.0,
                               "ring_slip_fraction_initial": 0.2, "engagement_slip_max": 5.0,
                               "ring_thermal_mass": 0.3}),
    "modified": (Params(layout="modified", vibration_amplitude=10.0, vibration_phase=0.4),
                 {"vibration_phase": 3.0, "presync_speed_scale": 0.5, "gear_splash_loss": 1e-2}),
}


@pytest.mark.parametrize("case", sorted(SHARING))
def test_parameter_sets_differing_only_in_run_fields_share_systems(case):
    """Two sets that differ only in assembled.RUN_FIELDS use one set of assembled systems, and each run on
    them equals the same run on systems of its own, bit for bit."""
    a, change = SHARING[case]
    b = a.replace(**change)
    assert set(change) <= assembled.RUN_FIELDS
    assert assembled.system_key(a) == assembled.system_key(b) and assembled.params_key(a) != assembled.params_key(b)
    assembled.clear()
    fresh_b = simulate(b, profiles.PaperProfile())
    n_b = len(assembled.shared(b).systems)
    assembled.clear()
    fresh_a = simulate(a, profiles.PaperProfile())
    n_a = len(assembled.shared(a).systems)
    shared_b = simulate(b, profiles.PaperProfile())
    assert assembled.shared(a).systems is assembled.shared(b).systems
    assert len(assembled.shared(b).systems) < n_a + n_b  # b found systems a had assembled
    assert_identical(fresh_b, shared_b)
    assert_identical(fresh_a, simulate(a, profiles.PaperProfile()))
    assert_identical(shared_b, simulate(b, PerTick(profiles.PaperProfile())))
    assert fresh_a.qd.shape != fresh_b.qd.shape or fresh_a.qd.tobytes() != fresh_b.qd.tobytes()  # other runs


def test_the_shift_direction_is_part_of_the_system_key():
    """sleeve_speed and gear_speed_initial are run fields, but the direction they set enters every row."""
    p = Params()
    up = p.replace(gear_speed_initial=130.0)
    assert up.shift_direction != p.shift_direction
    assert assembled.system_key(up) != assembled.system_key(p)


def _other_value(base, name):
    """A valid value of field ``name`` other than ``base``'s, keeping the shift direction."""
    spec, value = SPEC_BY_NAME[name], getattr(base, name)
    span = spec.maximum - spec.minimum
    for v in (value * 1.1, value * 0.9, spec.minimum + 0.3 * span, value + 0.01 * span,
              value - 0.01 * span):
        if v != value and spec.minimum <= v <= spec.maximum:
            try:
                p = base.replace(**{name: v})
            except ValueError:
                continue
            if p.shift_direction == base.shift_direction:
                return v
    raise AssertionError(f"no other value for {name}")


def test_run_fields_enter_no_matrix_and_no_event_row(tmp_path):
    """Every sub-phase system and event row the test runs assemble, rebuilt with each field of
    assembled.RUN_FIELDS changed, has the same matrices, constants and event rows: only ``pa`` may differ."""
    runs = ["paper", "stick-slip", "static-friction", "aligned-teeth", "no-presync", "clash", "modified-paper",
            "modified-stick-slip", "modified-clash", "upshift"]
    assembled.clear()
    for case in runs:
        params, make, kw = CASES[case]
        simulate(params, make(tmp_path), **kw)
    simulate(Params(detent_spring_rate=5e4), profiles.SequenceProfile(
        [min(2.0 * k, 400.0) for k in range(39)] + [50.0] * 21 + [150.0] * 400), t_end=0.46)  # 1f override
    q = np.array([1.1e-3, 0.31, 2.3e-4, -0.052, 0.21])  # any state: the lock rows read it
    seen = set()
    for case in runs:
        base = CASES[case][0]
        built = assembled.shared(base)
        systems, specs = built.systems, built.specs
        if id(systems) in seen:
            continue
        seen.add(id(systems))
        keys = [k for k in systems if k != "start"]
        rules = list(built.film_rules)
        assert keys and specs and rules

        def build(p, key):
            phase, v, slip_sign, slide, cone, flank, detent_u = key
            return PhaseSystem(p, phase, q, variant=v, cone_slip_sign=slip_sign, slide_sign=slide,
                               cone_state=cone or "stuck", flank=flank, detent_travel=detent_u)

        def spec(p, key):
            phase, variant, names, slide, cone, slip_sign, flank, detent_u, open_row = key
            row = (np.frombuffer(open_row[0]), open_row[1]) if open_row is not None else None
            return EventSpec(p, phase, variant, names, row, slide, cone=cone, cone_slip_sign=slip_sign, flank=flank,
                             detent_travel=detent_u)

        for name in sorted(assembled.RUN_FIELDS):
            other = base.replace(**{name: _other_value(base, name)})
            assert assembled.system_key(other) == assembled.system_key(base), name
            for key in keys:
                s0, s1 = build(base, key), build(other, key)
                assert s1.pa_args == s0.pa_args, (name, key)
                assert s1.fbuf[kernel.N_PACKED:].tobytes() == s0.fbuf[kernel.N_PACKED:].tobytes(), (name, key)
                assert s1.ibuf.tobytes() == s0.ibuf.tobytes(), (name, key)
                assert s1.fbuf[:kernel.N_PACKED].tobytes() == kernel.pack_params(other, *s0.pa_args).tobytes()
            for key in (k for k in specs if k != "start"):
                e0, e1 = spec(base, key), spec(other, key)
                assert e1.ebuf.tobytes() == e0.ebuf.tobytes(), (name, key)
                assert (e1.force_dependent, e1.needs_lam) == (e0.force_dependent, e0.needs_lam)
            for phase, variant in rules:  # the substep rules shared by the runs (all but the presynchronizer's)
                r0, r1 = Stepper(base), Stepper(other)
                for st in (r0, r1):
                    st.phase, st._variant = phase, variant
                assert r1._shared_film_rule().tobytes() == r0._shared_film_rule().tobytes(), (name, phase)


@pytest.mark.parametrize("layout", ["generic", "modified"])
def test_lock_row_constants_are_the_rows_constants(layout):
    """PhaseSystem.at takes the lock rows' constants a . q at the entry state as constraints.row does, bit for bit
    (it sums only the nonzero terms), and puts them where the compiled code reads them."""
    p = Params(layout=layout)
    rng = np.random.default_rng(5)
    states = [np.zeros(5), -np.zeros(5)] + list(rng.normal(size=(40, 5)) * [1e-3, 30.0, 1e-3, 30.0, 30.0])
    for phase, variant, travel in [("2", "", 2e-4), ("2", "stuck", 0.0), ("3a", "", 0.0), ("3b", "", 0.0),
                                   ("3c", "", 3e-4), ("4", "", 0.0)]:
        for flank in (1.0, -1.0):
            s = PhaseSystem(p, phase, states[2], variant=variant, flank=flank, detent_travel=travel)
            for q in states:
                expect = np.array([row(n, p, q, flank)[1] + (travel if n == "cone_contact" else 0.0)
                                   for n in s.names])
                at = s.at(q)
                assert at.c.tobytes() == expect.tobytes(), (phase, variant, q)
                assert at.fbuf[s._c_offset:s._c_offset + s.m].tobytes() == expect.tobytes()
                assert at.fbuf[:s._c_offset].tobytes() == s.fbuf[:s._c_offset].tobytes()


def _count_compiled_samples(monkeypatch):
    """Wraps kernel.drive_ticks: counts the samples the compiled loop records."""
    counted = [0]
    drive = kernel.drive_ticks

    def counting(fs, ist, *rest):
        n0 = int(ist[kernel.IS_NREC])
        status = drive(fs, ist, *rest)
        counted[0] += int(ist[kernel.IS_NREC]) - n0
        return status
    monkeypatch.setattr(kernel, "drive_ticks", counting)
    return counted


def test_drive_ticks_returns_the_state_it_leaves_and_keeps_its_settings(monkeypatch):
    """The numbers drive_ticks returns are those it leaves in fs and ist (openloop keeps them instead of
    reading the arrays back), and the stretch's settings passed as arguments are stored where the loop
    reads them; every stretch of a run with events inside ticks, force events and stick-slip."""
    drive = kernel.drive_ticks
    seen = []

    def checking(fs, ist, *rest):
        phase_start, n_max, force_dep, phase_class, _ = rest[-5:]
        k0 = int(ist[kernel.IS_K])
        status, t, force, t_target, k, nrec, fired, valid = out = drive(fs, ist, *rest)
        assert (fs[kernel.FS_PHASE_START], ist[kernel.IS_N_MAX], ist[kernel.IS_FORCE_DEP],
                ist[kernel.IS_PHASE_CLASS]) == (phase_start, n_max, int(force_dep), phase_class)
        assert (t, force, t_target) == (fs[kernel.FS_T], fs[kernel.FS_FORCE], fs[kernel.FS_T_TARGET])
        assert (k, nrec, valid) == (ist[kernel.IS_K], ist[kernel.IS_NREC], ist[kernel.IS_VALID])
        assert all(type(x) is int for x in (status, k, nrec, fired, valid))
        assert all(type(x) is float for x in (t, force, t_target))
        assert k0 <= k <= n_max or (k == k0 and n_max < k0)
        if status == kernel.DRIVE_EVENT:
            assert fired == ist[kernel.IS_FIRED] and (fired == -2 or fired >= 0)
        seen.append(status)
        return out
    monkeypatch.setattr(kernel, "drive_ticks", checking)
    p = Params(vibration_amplitude=5.0, vibration_phase=0.7)
    compiled = simulate(p, profiles.PaperProfile())
    assert set(seen) == {kernel.DRIVE_EVENT}  # it runs to engagement: every stretch ends at an event
    monkeypatch.setattr(kernel, "drive_ticks", drive)
    assert_identical(compiled, simulate(p, PerTick(profiles.PaperProfile())))


@pytest.mark.parametrize("params", [Params(), Params(vibration_amplitude=5.0, vibration_phase=0.7),
                                    Params(gear_speed_initial=130.0), Params(layout="modified")],
                         ids=["paper", "vibration", "upshift", "modified"])
def test_the_compiled_loop_records_every_tick(params, monkeypatch):
    """Every sample but the last (terminal) one is recorded by the compiled loop, the film phases' included."""
    counted = _count_compiled_samples(monkeypatch)
    res = simulate(params, profiles.PaperProfile())
    assert res.phase[-1] == "engaged"
    assert {"1a", "1c", "1d", "1e"} <= {e.before for e in res.events}  # the state-dependent substeps
    assert counted[0] == len(res.phase) - 1


@pytest.mark.parametrize("phase", ["1a", "1c", "1d", "1e"])
def test_the_film_phases_take_their_short_substeps(phase):
    """Where Stepper.step_to shortens its substeps, one tick holds more than one substep (it would fail if
    kernel.film_step always returned inf, which would still keep the two paths equal)."""
    st = Stepper(Params())
    while not (st.phase == phase and st._film_step() < st.dt_max) and not st.done:
        st.step_to(st.t + 1e-5, min(2000.0 * st.t, 400.0))
    assert st.phase == phase
    h_film = st._film_step()
    # the rule in Python, as docs/model.md states it: the gap closes by at most 10 % of itself per substep,
    # and a substep is at most a quarter of the film's damping time constant (1a: the presynchronizer's speed)
    p = st.params
    if phase == "1a":
        dw = abs(st.qd[1] - st.qd[3])
        expect = 0.1 * max(dw, p.presync_speed_scale) / (presync_torque(p) / p.ring_inertia)
    else:
        gap = max(p.cone_clearance - (st.q[0] - st.q[2]), p.mixed_clearance)
        closing = abs(st.qd[0] - st.qd[2])
        m = p.sleeve_axial_mass if phase in ("1d", "1e") else (
            p.sleeve_axial_mass * p.ring_mass / (p.sleeve_axial_mass + p.ring_mass))
        expect = min(0.1 * gap / closing if closing > 0 else math.inf,
                     0.25 * m / squeeze_film_coefficient(p, gap))
    assert h_film == pytest.approx(max(expect, 1e-7), rel=1e-12)


def test_a_compiled_sample_that_differs_from_the_stepper_stops_the_run(monkeypatch):
    """The first compiled sample of each stretch is checked against Stepper.sample_row."""
    recipe = kernel.pack_output_recipe

    def skewed(system, sin_alpha):  # a recipe that no longer follows PhaseSystem.derived
        return recipe(system, np.nextafter(sin_alpha, 1.0))
    monkeypatch.setattr(kernel, "pack_output_recipe", skewed)
    assembled.clear()  # the recipe is packed with each assembled system
    try:
        with pytest.raises(RuntimeError, match="differs from Stepper.sample_row"):
            simulate(Params(), profiles.PaperProfile())
    finally:
        assembled.clear()


def test_a_later_sub_phase_whose_compiled_sample_differs_stops_the_run(monkeypatch):
    """Every system is checked, also one first entered inside a tick (after an event), not only the run's first."""
    recipe = kernel.pack_output_recipe

    def skewed(system, sin_alpha):  # only 3b's recipe no longer follows PhaseSystem.derived
        r = recipe(system, sin_alpha)
        if system.phase == "3b":
            r[kernel._OR_SIN] = np.nextafter(sin_alpha, 1.0)
        return r
    monkeypatch.setattr(kernel, "pack_output_recipe", skewed)
    assembled.clear()
    try:
        with pytest.raises(RuntimeError, match="differs from Stepper.sample_row in phase '3b'"):
            simulate(Params(), profiles.PaperProfile())
    finally:
        assembled.clear()


def test_each_system_is_checked_once_per_process(monkeypatch):
    """The first run on freshly assembled systems compares the sample of every system it drives; a second
    run on the same systems compares none (and the results are the same)."""
    checked, driven = [], set()
    check = openloop._check_sample
    drive = kernel.drive_ticks

    def counting_check(st, system):
        checked.append(id(system.orec))
        check(st, system)

    def recording(fs, ist, q, v, e, g, out, fbuf, ibuf, ebuf, orec, *rest):
        driven.add(id(orec))
        return drive(fs, ist, q, v, e, g, out, fbuf, ibuf, ebuf, orec, *rest)
    monkeypatch.setattr(openloop, "_check_sample", counting_check)
    monkeypatch.setattr(kernel, "drive_ticks", recording)
    p = Params(vibration_amplitude=5.0, vibration_phase=0.7)
    assembled.clear()
    first = simulate(p, profiles.PaperProfile())
    assert len(checked) == len(set(checked)) and set(checked) == driven
    assert len(driven) > len({e.before for e in first.events})  # stick-slip: several systems per sub-phase
    checked.clear()
    again = simulate(p, profiles.PaperProfile())
    assert checked == []
    assert_identical(first, again)


def test_the_compiled_path_finishes_an_event_tick_itself(monkeypatch):
    """The rest of the tick an event fired in is the compiled loop's, not Stepper.step_to's, and the run still
    equals the per-tick one (which takes it with step_to), with events inside ticks of every sub-phase."""
    p = Params(vibration_amplitude=5.0, vibration_phase=0.7)
    per_tick = simulate(p, PerTick(profiles.PaperProfile()))

    def refuse(*a, **k):
        raise AssertionError("the compiled path called Stepper.step_to")
    monkeypatch.setattr(Stepper, "step_to", refuse)
    compiled = simulate(p, profiles.PaperProfile())
    inside = {e.before for e in compiled.events if round(e.t * 1e3) != e.t * 1e3}  # not on a 1 ms tick boundary
    assert inside == set(PHASES)
    assert_identical(compiled, per_tick)


def test_the_driver_scratch_grows_for_sub_phases_with_more_event_rows(monkeypatch):
    """drive_ticks allocates nothing: a run that starts with room for one event row grows it as it goes."""
    monkeypatch.setattr(openloop, "_NE", 1)
    grown = []
    grow = openloop._OpenLoopRun._grow

    def recording(self, ne):
        grown.append(ne)
        grow(self, ne)
    monkeypatch.setattr(openloop._OpenLoopRun, "_grow", recording)
    p = Params(vibration_amplitude=5.0, vibration_phase=0.7)
    for t_end in (2.0, 0.15):  # to engagement, and timed out after the growth
        grown.clear()
        compiled = simulate(p, profiles.PaperProfile(), t_end=t_end)
        assert grown and grown == sorted(grown) and grown[0] > 1
        assert compiled.timed_out == (t_end < 0.2)
        assert_identical(compiled, simulate(p, PerTick(profiles.PaperProfile()), t_end=t_end))


@pytest.mark.parametrize("after", [2.0, 150.0])
def test_sequence_replay_equals_per_tick(after):
    """A recorded stream replayed as a sequence: reblocking at 2 N, force-driven events at a jump."""
    p = Params()
    recorded = simulate(p, _paper_then(after))
    forces = list(recorded.commands) + [after] * 50
    compiled = simulate(p, profiles.SequenceProfile(forces), t_end=len(forces) * 1e-3)
    per_tick = simulate(p, PerTick(profiles.SequenceProfile(forces)), t_end=len(forces) * 1e-3)
    assert_identical(compiled, per_tick)
    if after == 2.0:
        assert compiled.reblocks >= 1


def test_force_jump_in_force_dependent_phase():
    """A jump of the command inside 1f starts the detent's override at the start of the tick."""
    p = Params()
    base = simulate(p, profiles.RampProfile(rate=500.0, max=400.0))
    k_1f = next(k for k, ph in enumerate(base.phase) if ph == "1f")
    forces = [float(f) for f in base.commands[:k_1f + 2]] + [400.0] * 400
    compiled = simulate(p, profiles.SequenceProfile(forces), t_end=len(forces) * 1e-3)
    per_tick = simulate(p, PerTick(profiles.SequenceProfile(forces)), t_end=len(forces) * 1e-3)
    assert_identical(compiled, per_tick)
    # the sleeve leaves its detent seat at the jump: one tick later it has advanced by a h^2 / 2 against the
    # detent's override force (the sleeve's sliding friction, at most 0.02 N, is within the tolerance)
    k = k_1f + 2
    u = [compiled.x_s[i] - compiled.x_r[i] - p.cone_clearance for i in (k, k + 1)]
    a = (400.0 - detent_force(p)) / p.sleeve_axial_mass
    assert compiled.phase[k + 1] == "1f" and u[0] == pytest.approx(0.0, abs=1e-15)
    assert u[1] == pytest.approx(0.5 * a * 1e-6, rel=1e-3)


def test_paper_profile_remembers_bump_start_like_per_tick():
    a, b = profiles.PaperProfile(), profiles.PaperProfile()
    simulate(Params(), a)
    simulate(Params(), PerTick(b))
    assert a._bump_start == b._bump_start and a._bump_start is not None


def test_what_is_not_encoded_keeps_the_per_tick_path():
    class Custom(profiles.PaperProfile):
        def __call__(self, obs):
            return 0.5 * super().__call__(obs)

    assert encode_open_loop(lambda obs: 100.0) is None  # a function of the observation
    assert encode_open_loop(Custom()) is None
    assert encode_open_loop(profiles.SequenceProfile([1.0, -1.0])) is None
    assert encode_open_loop(lambda obs: obs.slip) is None
    # a negative recorded force still fails as the stepper says
    with pytest.raises(ValueError, match=">= 0 N"):
        simulate(Params(), profiles.SequenceProfile([10.0, -1.0]))
    half = simulate(Params(), Custom())
    assert np.array_equal(half.commands[:50], 0.5 * np.minimum(2000.0 * half.t[:50], 400.0))


def test_detent_override_held_again_and_seated_equals_per_tick():
    """The detent gives way, the force drops so the sleeve stops on the flank and is held, then it gives way
    again and seats: the transitions of 1f land inside compiled stretches and must keep the paths equal."""
    p = Params(detent_spring_rate=5e4)
    forces = [min(2.0 * k, 400.0) for k in range(39)] + [50.0] * 21 + [150.0] * 400
    compiled = simulate(p, profiles.SequenceProfile(forces), t_end=len(forces) * 1e-3)
    per_tick = simulate(p, PerTick(profiles.SequenceProfile(forces)), t_end=len(forces) * 1e-3)
    assert_identical(compiled, per_tick)
    u = compiled.x_s - compiled.x_r - p.cone_clearance
    in_1f = np.array([ph == "1f" for ph in compiled.phase])
    held = u[in_1f & (np.arange(u.size) > 45) & (np.arange(u.size) < 60)]
    assert held.size and np.all(held > 0.0) and np.ptp(held) == 0.0  # held part-way on the flank
    assert compiled.energy["detent_work"] > 0.0 and compiled.t_engaged is not None
