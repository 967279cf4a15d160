"""A study's run outcome, read from the final state without recording the run, is simulate()'s."""
from __future__ import annotations

import struct

import numpy as np
import pytest

from synchro_sim import Params, profiles, simulate
from synchro_sim.params import DEG
from synchro_sim.studies import OUTCOME_FIELDS, _outcome, vibration_draws, vibration_point


def _from_result(r) -> tuple:
    """OUTCOME_FIELDS from simulate()'s result, by their definitions."""
    nan = float("nan")
    return (nan if r.t_sync is None else r.t_sync, nan if r.t_first_zero_slip is None else r.t_first_zero_slip,
            float(r.t_engaged is not None and r.clash is None), float(r.clash is not None), float(r.butted),
            float(r.stick_slip_transitions))


def _bits(values) -> bytes:
    return struct.pack(f"<{len(values)}d", *values)  # NaN and -0.0 compared by their bits


def _closed_loop(obs):
    """Not encodable (reads the slip): simulate() calls it at every tick."""
    return 300.0 if obs.phase in ("1d", "1e", "2") and obs.qd[1] != obs.qd[3] else min(2000.0 * obs.t, 400.0)


CASES = {
    "paper": (Params(), profiles.PaperProfile()),
    "stick-slip": (Params(vibration_amplitude=5.0, vibration_phase=0.7), profiles.PaperProfile()),
    "clash": (Params(mu_cone=0.02), profiles.PaperProfile()),
    "aligned-teeth": (Params(engaging_tooth_phase=0.5 * Params().engaging_pitch), profiles.PaperProfile()),
    "modified-clash": (Params(layout="modified", chamfer_angle=20 * DEG), profiles.PaperProfile()),
    "ramp": (Params(vibration_amplitude=20.0, vibration_phase=1.3), profiles.RampProfile(rate=3000.0, max=600.0)),
    "closed-loop": (Params(vibration_amplitude=5.0, vibration_phase=0.7), _closed_loop),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_outcome_equals_the_result_of_simulate(case):
    params, profile = CASES[case]
    got = _outcome((params, profile))
    r = simulate(params, profile)
    assert len(got) == len(OUTCOME_FIELDS)
    assert _bits(got) == _bits(_from_result(r))
    if case in ("clash", "modified-clash"):
        assert got[OUTCOME_FIELDS.index("clash")] == 1.0
    if case == "stick-slip":
        assert got[OUTCOME_FIELDS.index("stick_slip_transitions")] > 0


def test_vibration_point_equals_its_runs_simulated_one_by_one():
    p = Params()
    phases, teeth = vibration_draws(6, 4, p.engaging_pitch)
    out = vibration_point(p, profiles.PaperProfile(), 100.0, 5.0, phases, teeth, progress=False)
    for i, (ph, tooth) in enumerate(zip(phases, teeth)):
        r = simulate(p.replace(vibration_frequency=100.0, vibration_amplitude=5.0, vibration_phase=float(ph),
                               engaging_tooth_phase=float(tooth)), profiles.PaperProfile())
        assert _bits([out[k][i] for k in OUTCOME_FIELDS]) == _bits(_from_result(r))
    assert np.isfinite(out["t_sync"]).any()
