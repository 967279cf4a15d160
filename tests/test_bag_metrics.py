"""synchro_bag metrics, replay and diagrams on bags whose true values are known.

The bags are recorded from an offline lockstep run (synchro_bag.write.record_lockstep
drives synchro_sim's Stepper the way the lockstep node and controller do); the
truth is synchro_sim.simulate() of the same profile, computed here.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from synchro_sim import Params, Stepper, profiles, simulate, tick_period_ns

from synchro_bag import metrics, replay, write
from synchro_bag.run import load_run
from synchro_msgs_py.internal import INTERNAL_FIELDS
import synchro_sim
from synchro_sim.thermal import cone_thermal

PROFILE = "paper"


@pytest.fixture(scope="module")
def truth():
    return simulate(Params(), profiles.parse_profile(PROFILE), t_end=2.0)


@pytest.fixture(scope="module")
def wire():
    """What the lockstep node publishes at tick k: the outputs at t_k, before command k arrives."""
    st = Stepper(Params())
    prof = profiles.parse_profile(PROFILE)
    period_ns = tick_period_ns(1000.0)
    outs, k = [], 0
    while not st.done and k < 2000:
        outs.append(st.outputs())
        force = prof(st.observation(k))
        k += 1
        st.step_to(k * period_ns * 1e-9, force)
    outs.append(st.outputs())
    return {name: np.array([getattr(o, name) for o in outs]) for name in
            ("t", "cone_torque", "friction_power", "chamfer_force", "slip", "qd")} | {
        "phase": [o.phase for o in outs]}


@pytest.fixture(scope="module")
def recording():
    return write.record_lockstep(Params(), profiles.parse_profile(PROFILE), t_end=2.0, profile_spec=PROFILE,
                                 run="baseline")


@pytest.fixture(scope="module", params=["synchro", "rosbags"])
def bag(request, tmp_path_factory, recording):
    path = tmp_path_factory.mktemp(request.param) / "run_000"
    write.write_bag(path, recording.streams, recording.manifest, writer=request.param)
    return path


def test_recording_is_the_offline_run(recording, truth):
    # the offline loop reproduces simulate() bit for bit: the bags carry the true run
    assert np.array_equal(recording.q, truth.q)
    assert np.array_equal(recording.forces, truth.commands)


def test_metrics_match_the_simulation(bag, truth, wire):
    run = load_run(bag)
    m = metrics.compute(run)
    assert run.t0 == 0.0
    assert len(run.t) == len(truth.t) == len(wire["t"])
    # event times and the force: exactly the offline run's
    assert m["t_sync"] == pytest.approx(truth.t_sync, abs=1e-12)
    assert m["t_engaged"] == pytest.approx(truth.t_engaged, abs=1e-12)
    assert m["feasible"] is True and m["clash"] is False
    assert m["peak_force"] == pytest.approx(float(np.max(truth.shift_force)), abs=1e-9)
    assert m["max_slip"] == pytest.approx(float(np.max(np.abs(truth.qd[:, 1] - truth.qd[:, 4]))), rel=1e-12)
    # mean force over [first command, t_engaged]: the commands held tick by tick
    period = truth.t[1] - truth.t[0]
    n_full = int(truth.t_engaged // period)
    mean = (np.sum(truth.commands[:n_full]) * period
            + truth.commands[n_full] * (truth.t_engaged - n_full * period)) / truth.t_engaged
    assert m["mean_force"] == pytest.approx(mean, rel=1e-9)
    # contact quantities: exactly what went on the wire (sampled before each tick's command) ...
    w = wire
    assert m["peak_cone_torque"] == pytest.approx(float(np.max(np.abs(w["cone_torque"]))), rel=1e-12)
    assert m["peak_friction_power"] == pytest.approx(float(np.max(np.abs(w["friction_power"]))), rel=1e-12)
    # the cone pair is sleeve-ring: its slip is omega_s - omega_r
    p_cone = np.abs(w["cone_torque"] * (w["qd"][:, 1] - w["qd"][:, 3]))
    work = float(np.sum(0.5 * (p_cone[1:] + p_cone[:-1]) * np.diff(w["t"])))
    assert m["friction_work"] == pytest.approx(work, rel=1e-12)
    p = Params()
    area = 2 * math.pi * p.cone_radius * p.cone_length / math.sin(p.cone_angle)
    assert m["work_per_area"] == pytest.approx(work / area, rel=1e-12)
    # the two bumps of the chamfer force: blocking (phase 2) and the engaging teeth (phase 3b)
    ch = np.abs(w["chamfer_force"])
    in2 = np.array([ph == "2" for ph in w["phase"]])
    in3c = np.array([ph == "3b" for ph in w["phase"]])
    assert in2.sum() > 100 and in3c.sum() > 5
    assert m["first_bump_peak"] == float(np.max(ch[in2])) and m["first_bump_peak"] > 100.0
    assert m["double_bump_peak"] == float(np.max(ch[in3c])) and m["double_bump_peak"] > 10.0
    i3c = np.nonzero(in3c)[0][np.argmax(ch[in3c])]
    assert m["t_double_bump"] == pytest.approx(w["t"][i3c], abs=1e-12)
    # ... and within a tick's worth of the offline run's own samples (taken with the command applied)
    assert m["peak_friction_power"] == pytest.approx(float(np.max(np.abs(truth.friction_power))), rel=0.02)
    # the cone friction work equals the model's energy ledger (viscous, mixed and dry cone terms)
    e = truth.energy
    ledger = e["cone_friction_loss"] + e["viscous_torque_loss"] + e["mixed_friction_loss"]
    assert m["friction_work"] == pytest.approx(ledger, rel=0.02)


def _true_phases(truth):
    true = {}
    for s in truth.phases:
        true[s.name] = true.get(s.name, 0.0) + (s.t_end - s.t_start)
    return true


def test_phase_durations_match_the_spans(bag, truth):
    """Lockstep: the spans of the re-simulated recorded commands, exactly -- also 1d, which lasts an
    eighth of a tick and is never the phase of a published state."""
    m = metrics.compute(load_run(bag))
    assert m["phase_source"] == "resimulation"
    true = _true_phases(truth)
    period = truth.t[1] - truth.t[0]
    short = [lab for lab, d in true.items() if d < period]
    assert "1d" in short  # the case this is about (1d: 0.12 ms with the normal-gap squeeze film)
    assert m["phases"] == true
    assert sum(m["phases"].values()) == pytest.approx(truth.t_engaged, abs=1e-12)


def test_phase_durations_from_the_ticks(tmp_path, recording, truth):
    """Without a re-simulation (not a lockstep bag) a phase shorter than a tick, and the one before it,
    are unknown (None), not 0 and not folded into the predecessor; the others are exact."""
    path = tmp_path / "rt"
    write.write_bag(path, recording.streams, dict(recording.manifest, mode="realtime"))
    m = metrics.compute(load_run(path))
    assert m["phase_source"] == "ticks"
    true = _true_phases(truth)
    assert set(m["phases"]) == set(true)
    assert m["phases"]["1d"] is None and m["phases"]["1c"] is None
    for lab, d in m["phases"].items():
        if lab not in ("1c", "1d"):
            assert d == pytest.approx(true[lab], abs=1e-12), lab
    # the same without the phase topic: the jump 1c -> 1e still shows that 1d was passed
    streams = [s for s in recording.streams if not s.topic.endswith("/phase")]
    path = tmp_path / "rt_nophase"
    write.write_bag(path, streams, dict(recording.manifest, mode="realtime"))
    m2 = metrics.compute(load_run(path))
    assert m2["phases"] == m["phases"]
    # and a lockstep bag whose states the model no longer reproduces falls back to the ticks
    path = tmp_path / "changed"
    man = dict(recording.manifest)
    man["parameters"] = dict(man["parameters"], mu_cone=0.15)
    write.write_bag(path, recording.streams, man)
    m3 = metrics.compute(load_run(path))
    assert m3["phase_source"] == "ticks" and m3["phases"] == m["phases"]
    data = json.loads(json.dumps(metrics.json_safe(m3)))
    assert data["phases"]["1d"] is None and data["phase_source"] == "ticks"


def test_bag_cut_before_engagement(tmp_path, recording, truth):
    """A bag that ends after the 'engaged' phase message but before the state it belongs to
    (the node sends the phase first) has not seen the engagement."""
    js = next(s for s in recording.streams if s.topic.endswith("/joint_states"))
    cut = int(js.log_ns[-1])  # everything before the final state; its phase message is in
    streams = []
    for s in recording.streams:
        keep = np.nonzero(s.log_ns < cut)[0]
        streams.append(write.Stream(s.topic, s.msgtype, s.log_ns[keep], [s.payload(int(i)) for i in keep]))
    ph = next(s for s in streams if s.topic.endswith("/phase"))
    assert write.cdr.decode_string(ph.payload(len(ph) - 1)) == "engaged"
    path = tmp_path / "cut"
    write.write_bag(path, streams, recording.manifest)
    run = load_run(path)
    assert len(run.t) == len(truth.t) - 1 and run.phase[-1] == "4"
    m = metrics.compute(run)
    assert m["t_engaged"] is None and m["feasible"] is False
    assert all(lab != "engaged" for _t, lab in run.phase_events)
    assert m["t_sync"] == pytest.approx(truth.t_sync, abs=1e-12)
    assert m["phase_source"] == "resimulation"


def test_lockstep_replay_within_1e9(bag, recording):
    run = load_run(bag)
    # a bag from the rosbags writer carries no manifest: replay needs the parameters given
    given = None if run.manifest else Params.from_dict(recording.manifest["parameters"])
    r = replay.replay(run, params=given)
    assert r.tolerance == 1e-9
    assert r.ok, r.text()
    assert r.max_deviation <= 1e-9
    assert r.n_compared > 200


def test_replay_detects_a_model_change(tmp_path, recording):
    # the same commands through a model with another cone friction must not pass
    man = dict(recording.manifest)
    man["parameters"] = dict(man["parameters"], mu_cone=0.15)
    path = tmp_path / "changed"
    write.write_bag(path, recording.streams, man)
    r = replay.replay(path)
    assert not r.ok
    assert r.max_deviation > 1e-6


def test_cli_analyze_json_csv_plot_compare(bag, tmp_path, truth):
    js, cs = tmp_path / "m.json", tmp_path / "m.csv"
    res = subprocess.run([sys.executable, "-m", "synchro_bag", "analyze", str(bag), "--json", str(js),
                          "--csv", str(cs)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "t_sync" in res.stdout and "run" in res.stdout
    data = json.loads(js.read_text())
    assert isinstance(data, list) and len(data) == 1
    d = data[0]
    for key in ("bag", "t_sync", "t_engaged", "feasible", "phases", "peak_force", "friction_work"):
        assert key in d
    assert d["t_sync"] == pytest.approx(truth.t_sync, abs=1e-12)
    assert d["bag"] == str(bag)
    assert isinstance(d["phases"], dict) and d["phases"]["2"] > 0.1
    lines = cs.read_text().splitlines()
    assert len(lines) == 2 and lines[0].startswith("bag,run,mode,t_sync")
    png = tmp_path / "fig3.png"
    res = subprocess.run([sys.executable, "-m", "synchro_bag", "plot", str(bag), "-o", str(png)],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    cmp_png = tmp_path / "cmp.png"
    res = subprocess.run([sys.executable, "-m", "synchro_bag", "compare", str(bag), str(bag), "-o", str(cmp_png)],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert cmp_png.stat().st_size > 20_000


def test_realtime_bag_replays_through_simulate_commands(tmp_path, recording):
    man = dict(recording.manifest, mode="realtime")
    path = tmp_path / "rt"
    write.write_bag(path, recording.streams, man)
    r = replay.replay(path)
    assert r.mode == "realtime"
    assert r.tolerance is None and r.ok  # reported, not judged
    # the commands sit on the ticks here, so the timed replay lands on the same trajectory
    assert r.max_deviation < 1e-6, r.text()
    assert r.t_engaged_sim == pytest.approx(r.t_engaged_bag, abs=1e-9)


def test_lockstep_commands_pair_with_the_state_they_answer(tmp_path, recording, truth):
    """A command sent before the node's first state (which the node ignores) and a second command
    within one tick must not shift the forces: each state takes the first command logged after it."""
    streams = []
    k_dup = 40
    for s in recording.streams:
        if s.topic.endswith("/shift_force"):
            log = list(s.log_ns)
            rows = [s.payload(i) for i in range(len(s))]
            early = (int(recording.streams[0].log_ns[0]) - 5_000_000, write.cdr.encode_float64(4321.0))
            dup = (int(log[k_dup]) + 100_000, write.cdr.encode_float64(777.0))
            pairs = sorted([early, dup] + list(zip(log, rows)), key=lambda p: p[0])
            s = write.Stream(s.topic, s.msgtype, np.array([p[0] for p in pairs], np.int64), [p[1] for p in pairs])
        streams.append(s)
    path = tmp_path / "early_and_dup"
    write.write_bag(path, streams, recording.manifest)
    run = load_run(path)
    assert np.array_equal(run.force_cmd, recording.forces)
    assert np.array_equal(run.t_cmd, recording.t[:len(recording.forces)])
    assert run.commands_ignored == 2
    m = metrics.compute(run)
    assert m["peak_force"] == pytest.approx(float(np.max(truth.shift_force)), abs=1e-9)
    assert m["commands_ignored"] == 2
    r = replay.replay(run)
    assert r.ok and r.max_deviation == 0.0, r.text()
    assert r.commands_clamped == 0
    assert any("2 commands answer no state" in n for n in r.notes)


def _with_stream(recording, key, fn):
    """The recording's streams with the one whose topic ends in ``key`` replaced by ``fn(stream)``."""
    return [fn(s) if s.topic.endswith(key) else s for s in recording.streams]


def _js_layout(recording):
    js = recording.streams[0]
    return write.cdr.JointStateLayout.from_template(js.payload(0))


def test_replay_fails_on_nan_on_one_side(tmp_path, recording):
    lay = _js_layout(recording)

    def poison(s):
        rows = s.payloads.copy()
        o = lay.velocity + 8 * 4  # gear speed of state 60
        rows[60, o:o + 8] = np.frombuffer(np.float64(np.nan).tobytes(), np.uint8)
        return write.Stream(s.topic, s.msgtype, s.log_ns, rows)

    path = tmp_path / "nan"
    write.write_bag(path, _with_stream(recording, "/joint_states", poison), recording.manifest)
    r = replay.replay(path)
    assert np.isnan(load_run(path).qd[60, 4])
    assert r.max_dqd[4] == math.inf and r.max_deviation == math.inf
    assert not r.ok


def test_replay_fails_on_extra_states_off_grid_stamps_and_event_times(tmp_path, recording):
    lay = _js_layout(recording)
    period_ns = tick_period_ns(1000.0)

    def more_states(extra):
        def fn(s):
            rows = np.vstack([s.payloads] + [s.payloads[-1:]] * extra)
            log = np.concatenate([s.log_ns, s.log_ns[-1] + period_ns * np.arange(1, extra + 1)])
            if s.topic.endswith("/joint_states"):
                n = len(s)
                write.cdr._put_stamps(rows[n:], lay.stamp, (n - 1 + np.arange(1, extra + 1)) * period_ns)
            return write.Stream(s.topic, s.msgtype, log, rows)
        return fn

    def streams_with(extra):
        out = []
        for s in recording.streams:
            out.append(more_states(extra)(s) if s.topic.endswith(("/joint_states", "/internal")) else s)
        return out

    # the frozen final state published once more (next tick's stamp) is fine; three times is not
    for extra, ok in ((1, True), (3, False)):
        path = tmp_path / f"extra{extra}"
        write.write_bag(path, streams_with(extra), recording.manifest)
        r = replay.replay(path)
        assert r.max_deviation == 0.0
        assert r.ok is ok, r.text()
        assert ok or any("recorded states" in f for f in r.failures)

    def off_grid(s):
        rows = s.payloads.copy()
        write.cdr._put_stamps(rows[50:51], lay.stamp, [50 * period_ns + 1])
        return write.Stream(s.topic, s.msgtype, s.log_ns, rows)

    path = tmp_path / "offgrid"
    write.write_bag(path, _with_stream(recording, "/joint_states", off_grid), recording.manifest)
    r = replay.replay(path)
    assert r.max_deviation == 0.0 and not r.ok
    assert any("not on the tick grid" in f and "state 50" in f for f in r.failures), r.failures

    # t_sync of the bag moved by 0.1 us (within its tick), the states untouched

    run = load_run(tmp_path / "extra1")
    i3a = run.phase.index("3a")
    m = len(INTERNAL_FIELDS)
    col = INTERNAL_FIELDS.index("phase_start")

    def shift_sync(s):
        rows = s.payloads.copy()
        o = rows.shape[1] - 8 * m + 8 * col
        v = rows[i3a, o:o + 8].copy().view("<f8")[0]
        rows[i3a, o:o + 8] = np.frombuffer(np.float64(v + 1e-7).tobytes(), np.uint8)
        return write.Stream(s.topic, s.msgtype, s.log_ns, rows)

    path = tmp_path / "tsync"
    write.write_bag(path, _with_stream(recording, "/internal", shift_sync), recording.manifest)
    r = replay.replay(path)
    assert r.max_deviation == 0.0 and not r.ok
    assert r.t_sync_bag == pytest.approx(r.t_sync_sim + 1e-7, abs=1e-12)
    assert any(f.startswith("t_sync of the bag") for f in r.failures), r.failures


def test_replay_says_when_dt_max_was_assumed(tmp_path, recording):

    man = {k: v for k, v in recording.manifest.items() if k != "dt_max"}
    path = tmp_path / "no_dt"
    write.write_bag(path, recording.streams, man)
    r = replay.replay(path)
    assert r.ok
    assert any(n.startswith("the manifest has no dt_max") and f"{synchro_sim.DEFAULT_DT_MAX:g}" in n
               for n in r.notes), r.notes
    assert "note: the manifest has no dt_max" in r.text()
    r = replay.replay(path, dt_max=synchro_sim.DEFAULT_DT_MAX)  # given: nothing assumed
    assert not any("dt_max" in n for n in r.notes)


def test_thermal_metrics_match_the_model(bag, truth, wire):
    m = metrics.compute(load_run(bag))
    # from the wire's friction power with the model's formulas ...
    th = cone_thermal(Params(), wire["t"], wire["friction_power"])
    for key, value in (("cone_friction_work_per_area", th.friction_work_per_area),
                       ("cone_peak_power_per_area", th.peak_power_per_area),
                       ("cone_temperature_rise", th.temperature_rise),
                       ("cone_flash_temperature_max", th.flash_temperature_max)):
        assert m[key] == pytest.approx(value, rel=1e-12), key
    # ... and within a tick's worth of the offline run's (whose work is the exact energy ledger)
    assert m["cone_friction_work_per_area"] == pytest.approx(truth.cone_friction_work_per_area, rel=0.02)
    assert m["cone_temperature_rise"] == pytest.approx(truth.cone_temperature_rise, rel=0.02)
    assert m["cone_lining_limits_exceeded"] == truth.thermal.limits_exceeded()
    row = metrics.to_row(m)
    assert row["cone_temperature_rise"] == m["cone_temperature_rise"]
