"""synchro-bag info: rates over sim time and over wall time, labelled.

A lockstep run is recorded as if it had taken STRETCH seconds of wall time per
simulated second (log times stretched about the start): the sim rates stay
the tick rate, the wall rates fall by STRETCH, and the text says which is which.
"""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from synchro_sim import Params, profiles

from synchro_bag import write

STRETCH = 2.5
RATE_HZ = 1000.0


@pytest.fixture(scope="module")
def recording():
    return write.record_lockstep(Params(), profiles.parse_profile("paper"), t_end=1.0,
                                 control_rate_hz=RATE_HZ, profile_spec="paper")


def _slow(streams, start_ns):
    return [dataclasses.replace(s, log_ns=start_ns + ((np.asarray(s.log_ns) - start_ns) * STRETCH).astype(np.int64))
            for s in streams]


def _info(path):
    res = subprocess.run([sys.executable, "-m", "synchro_bag", "info", str(path)], capture_output=True, text=True,
                         timeout=60)
    js = subprocess.run([sys.executable, "-m", "synchro_bag", "info", "--json", str(path)], capture_output=True,
                        text=True, timeout=60)
    assert res.returncode == 0 and js.returncode == 0, res.stderr + js.stderr
    return res.stdout, {t["topic"]: t for t in json.loads(js.stdout)[0]["topics"]}, json.loads(js.stdout)[0]


@pytest.mark.parametrize("with_clock", [True, False])
def test_sim_and_wall_rates(recording, tmp_path, with_clock):
    start = min(int(s.log_ns[0]) for s in recording.streams)
    streams = [s for s in _slow(recording.streams, start) if with_clock or s.topic != "/clock"]
    write.write_bag(tmp_path / "run", streams, recording.manifest)
    text, topics, whole = _info(tmp_path / "run")
    js = next(s for s in streams if s.topic == "/synchro/joint_states")
    n = len(js.log_ns)
    sim_span = (len(recording.t) - 1) / RATE_HZ  # states every tick
    wall_span = (js.log_ns[-1] - js.log_ns[0]) * 1e-9
    t = topics["/synchro/joint_states"]
    assert t["rate_sim_hz"] == pytest.approx((n - 1) / sim_span, rel=1e-6)
    assert t["rate_sim_hz"] == pytest.approx(RATE_HZ, rel=1e-6)
    assert t["rate_wall_hz"] == pytest.approx((n - 1) / wall_span, rel=1e-6)
    assert t["rate_wall_hz"] == pytest.approx(RATE_HZ / STRETCH, rel=1e-3)
    # commands, one per tick: the same on both clocks as the states
    assert topics["/synchro/shift_force"]["rate_sim_hz"] == pytest.approx(RATE_HZ, rel=1e-2)
    assert whole["sim_time_source"] == ("/clock" if with_clock else "/synchro/joint_states")
    assert whole["sim_duration_s"] == pytest.approx(whole["duration_s"] / STRETCH, rel=1e-3)
    assert "Hz (sim)" in text and "Hz (wall)" in text and "sim time" in text and "wall time" in text
    row = next(ln for ln in text.splitlines() if ln.startswith("/synchro/joint_states"))
    assert row.split()[-2:] == [f"{t['rate_sim_hz']:.1f}", f"{t['rate_wall_hz']:.1f}"]


def test_without_any_sim_clock(recording, tmp_path):
    streams = [s for s in recording.streams if s.topic in ("/synchro/shift_force", "/synchro/phase")]
    write.write_bag(tmp_path / "run", streams, {})
    text, topics, whole = _info(tmp_path / "run")
    assert whole["sim_time_source"] is None
    assert topics["/synchro/shift_force"]["rate_sim_hz"] is None
    assert topics["/synchro/shift_force"]["rate_wall_hz"] == pytest.approx(RATE_HZ, rel=1e-2)
    assert "no sim clock" in text
