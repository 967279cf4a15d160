"""The controller end to end: ``synchro-controller --campaign`` starts the simulation node,
runs campaigns in lockstep and realtime, records every run, survives signals.

Every process runs on a private ROS_DOMAIN_ID with localhost discovery. Bags are read
with independent readers (rosbags ``AnyReader``, ``mcap-ros2-support``, ``mcap``) and
compared against ``synchro_sim`` run offline on the recorded command stream.
"""
from __future__ import annotations

import csv
import io
import json
import re
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap_ros2.reader import read_ros2_messages
import rclpy
from rclpy.context import Context
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, String

from rosutil import Domain, wait_until
from synchro_bag import compute_metrics, load_run
from synchro_bag.raw_wait import RawWait
from synchro_bag.recorder import Recorder
from synchro_controller.campaign import validate_campaign_dict
from synchro_controller.laws import make_profile
from synchro_controller.runner import CampaignRunner
from synchro_controller.sim_client import SimClient
from synchro_controller.state_decode import StateDecoder
from synchro_controller.summary import RunTrace
from synchro_msgs_py import conversions as conv
from synchro_msgs_py import qos as cqos
from synchro_msgs_py import bag as rb
from synchro_msgs_py.side_channels import (DIAGNOSTIC_NAME, ResetReply, parse_reset_reply,
                                           reset_reply_text)
from synchro_sim import Params, Stepper, simulate
from synchro_sim.profiles import SequenceProfile
from synchro_sim_node.tick_wire import TickWire

TS = get_typestore(Stores.ROS2_JAZZY)
JS, INT, CLK, CMD, PHASE = ("/synchro/joint_states", "/synchro/internal", "/clock",
                            "/synchro/shift_force", "/synchro/phase")
TOPICS = {JS, INT, CLK, CMD, PHASE, "/diagnostics", "/synchro/run", "/synchro/internal_named"}


@pytest.fixture(scope="module")
def domain():
    with Domain() as d:
        yield d


def campaign_file(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "campaign.yaml"
    p.write_text(textwrap.dedent(text))
    return p


def start(domain, campaign: Path, out: Path, *extra):
    return subprocess.Popen([sys.executable, "-m", "synchro_controller", "--campaign", str(campaign),
                             "--output", str(out), "--no-progress", *extra],
                            env=domain.env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def read_bag(bag: Path):
    """Per topic: list of (log_time, publish_time, sequence, decoded) in file order."""
    out: dict[str, list] = {}
    with open(next(bag.glob("*.mcap")), "rb") as f:
        reader = make_reader(f)
        log_times = []
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            log_times.append(message.log_time)
            out.setdefault(channel.topic, []).append(
                (message.log_time, message.publish_time, message.sequence, message.data))
    with AnyReader([bag], default_typestore=TS) as r:       # strict CDR sizes
        decoded = {}
        for c, _t, raw in r.messages():
            decoded.setdefault(c.topic, []).append(r.deserialize(raw, c.msgtype))
        counts = {c.topic: c.msgcount for c in r.connections}
    for topic, rows in out.items():
        out[topic] = [(lt, pt, seq, d) for (lt, pt, seq, _), d in zip(rows, decoded[topic])]
    return out, counts, log_times


def offered_qos(bag: Path) -> dict[str, str]:
    """``offered_qos_profiles`` of each channel, as written in the file."""
    with open(next(bag.glob("*.mcap")), "rb") as f:
        return {c.topic: c.metadata["offered_qos_profiles"]
                for c in make_reader(f).get_summary().channels.values()}


def complete_messages(data: bytes) -> int:
    """Messages in the complete records of a (possibly torn) MCAP file, read with ``mcap``."""
    n = 0
    try:
        for rec in StreamReader(io.BytesIO(data), validate_crcs=True).records:
            n += isinstance(rec, Message)
    except Exception:  # the torn end of a file still being written
        pass
    return n


def summary_rows(out: Path, name: str):
    with open(out / name / "summary.csv", newline="") as f:
        rows = {r["run"]: r for r in csv.DictReader(f)}
    js = json.loads((out / name / "summary.json").read_text())
    return rows, {r["run"]: r for r in js["runs"]}


def test_lockstep_campaign_end_to_end(domain, tmp_path):
    c = campaign_file(tmp_path, """
        campaign: e2e
        mode: lockstep
        defaults: {end: {timeout: 0.6}}
        runs:
          - name: paper
            profile: paper
          - name: slip
            profile: {kind: slip_scheduled, max: 450.0}
            parameters: {mu_cone: 0.14}
          - name: short
            profile: 'ramp:rate=2000,max=300'
            end: {timeout: 0.05}
    """)
    out = tmp_path / "bags"
    t0 = time.monotonic()
    p = start(domain, c, out)
    stdout, _ = p.communicate(timeout=120)
    wall = time.monotonic() - t0
    assert p.returncode == 0, stdout
    assert "3 done, 0 left" in stdout
    csv_rows, rows = summary_rows(out, "e2e")
    assert list(csv_rows) == ["paper", "slip", "short"]
    expected_end = {"paper": "engaged", "slip": "engaged", "short": "timeout"}
    for name, row in rows.items():
        assert row["status"] == "complete" and row["end_reason"] == expected_end[name]
        bag = out / "e2e" / name
        msgs, counts, log_times = read_bag(bag)
        n = row["ticks"]
        # counts: one state, internal vector and clock per tick, one command per tick but the last
        assert counts[JS] == counts[INT] == counts[CLK] == n
        assert counts[CMD] == row["commands"] == n - 1
        assert set(counts) == TOPICS
        assert row["recorder_dropped"] == 0 and row["recorder_errors"] == 0
        assert row["recorder_gaps"] == {t: 0 for t in TOPICS}   # one publisher each: known
        # offered QoS as the graph reported it: the contract's profile, as discovered
        for topic, qos in offered_qos(bag).items():
            assert qos == cqos.offered_qos_profiles_yaml(topic), topic
        assert row["bag_messages"] == sum(counts.values())
        # log_time = receive time: monotonic in file order; publisher sequences contiguous
        assert all(b >= a for a, b in zip(log_times, log_times[1:]))
        for topic in (JS, INT, CLK, CMD):
            seqs = [m[2] for m in msgs[topic]]
            assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), topic
            assert all(m[1] <= m[0] for m in msgs[topic])        # published before received
        # contents: stamps of tick k, commands as the summary saw them
        stamps = [m[3].header.stamp.sec * 10**9 + m[3].header.stamp.nanosec for m in msgs[JS]]
        assert stamps == [k * 1_000_000 for k in range(n)]
        forces = [m[3].data for m in msgs[CMD]]
        # offline: the same command stream through synchro_sim gives the same run
        params = Params.from_dict(row["parameters"])
        timeout = 0.05 if name == "short" else 0.6
        off = simulate(params, SequenceProfile(forces), t_end=timeout)
        assert row["t_sync"] == off.t_sync
        assert row["t_engaged"] == off.t_engaged
        assert row["feasible"] == bool(off.feasible)
        pos = np.array([m[3].position for m in msgs[JS]])
        q_off = np.asarray(off.q)                                   # one row per tick
        assert len(q_off) == n and len(off.commands) == n - 1
        assert np.array_equal(pos, q_off)                           # bit for bit
        if name == "slip":   # the closed-loop law in the loop = the same law offline
            law = simulate(params, make_profile({"kind": "slip_scheduled", "max": 450.0}),
                           t_end=timeout)
            assert forces == list(law.commands)
            assert row["peak_force"] == max(forces)
        # independent ROS 2 MCAP reader
        assert sum(1 for _ in read_ros2_messages(str(next(bag.glob("*.mcap"))))) == sum(counts.values())
        man = rb.read_manifest(bag)
        assert man["campaign"] == "e2e" and man["run"] == name and man["mode"] == "lockstep"
        assert man["parameters"]["mu_cone"] == (0.14 if name == "slip" else Params().mu_cone)
        assert "ros-jazzy-rclpy" in man["package_versions"]
        meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert meta["custom_data"]["synchro.status"] == "complete"
        assert meta["custom_data"]["synchro.run"] == name
        # summary.csv and `synchro-bag analyze` agree on every phase duration, the phases
        # shorter than a tick included; both equal the offline run's
        m = compute_metrics(load_run(bag))
        assert m["phase_source"] == "resimulation" and row["phase_source"] == "resimulation"
        durs = {k[4:]: float(v) for k, v in csv_rows[name].items() if k.startswith("dur_") and v != ""}
        assert durs == pytest.approx(m["phases"], rel=0, abs=1e-12)
        assert durs == pytest.approx(off.outcome.durations, rel=0, abs=1e-12)
        if name != "short":
            assert durs["1d"] > 0 and durs["1e"] > 0 and m["feasible"] == row["feasible"]
    assert rows["paper"]["t_sync"] == simulate(Params(), make_profile("paper"), t_end=0.6).t_sync
    assert csv_rows["slip"]["t_sync"] == repr(rows["slip"]["t_sync"])
    print(f"lockstep campaign: 3 runs in {wall:.1f} s wall, "
          f"{rows['paper']['sim_per_wall']:.2f}x real time (paper run)")


LONG = """
    campaign: long
    mode: {mode}
    runs:
      - name: slow
        profile: 'step:force=1'
        end: {{timeout: 60.0}}
"""


def _wait_for_data(bag: Path, proc, min_bytes: int, timeout: float = 60.0):
    def ready():
        if proc.poll() is not None:
            raise AssertionError(f"controller exited early: {proc.stdout.read()}")
        files = list(bag.glob("*.mcap")) if bag.exists() else []
        return files and files[0].stat().st_size >= min_bytes
    wait_until(ready, timeout, f"{bag} to hold {min_bytes} bytes")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_mid_run_leaves_a_finished_bag_marked_interrupted(domain, tmp_path, sig):
    c = campaign_file(tmp_path, LONG.format(mode="lockstep"))
    out = tmp_path / "bags"
    p = start(domain, c, out)
    bag = out / "long" / "slow"
    try:
        _wait_for_data(bag, p, 4096)

        def ticks_recorded():   # a chunk of this run's messages is on disk
            if p.poll() is not None:
                raise AssertionError(f"controller exited early: {p.stdout.read()}")
            return complete_messages(next(bag.glob("*.mcap")).read_bytes()) > 100
        wait_until(ticks_recorded, 30, "ticks recorded after the manifest", interval=0.05)
        t0 = time.monotonic()
        p.send_signal(sig)
        stdout, _ = p.communicate(timeout=30)
        took = time.monotonic() - t0
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 128 + sig, stdout
    assert took < 10
    name = signal.Signals(sig).name
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"]["synchro.status"] == "interrupted"
    assert meta["custom_data"]["synchro.interrupt_reason"] == name
    msgs, counts, _ = read_bag(bag)
    assert counts[JS] > 10 and counts[JS] == counts[INT] == counts[CLK]
    assert counts[CMD] in (counts[JS] - 1, counts[JS])
    assert rb.read_manifest(bag)["run_status"]["status"] == "interrupted"
    _csv, rows = summary_rows(out, "long")
    assert rows["slow"]["status"] == "interrupted" and rows["slow"]["ticks"] == counts[JS]
    assert "interrupted" in stdout


def test_sigkill_then_recover_rebuilds_the_bag(domain, tmp_path):
    c = campaign_file(tmp_path, LONG.format(mode="lockstep"))
    out = tmp_path / "bags"
    p = start(domain, c, out)
    bag = out / "long" / "slow"
    try:
        # a chunk reaches the disk at least once a second: wait until one is complete
        def grown():
            if p.poll() is not None:
                raise AssertionError(p.stdout.read())
            f = list(bag.glob("*.mcap")) if bag.exists() else []
            return f and complete_messages(f[0].read_bytes()) > 100
        wait_until(grown, 60, "a chunk in the bag")
        p.send_signal(signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            p.kill()
        p.stdout.close()
    assert not (bag / "metadata.yaml").exists()
    res = subprocess.run([sys.executable, "-m", "synchro_bag", "recover", str(bag)],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    msgs, counts, _ = read_bag(bag)
    n = counts[JS]
    assert n > 0
    stamps = [m[3].header.stamp.sec * 10**9 + m[3].header.stamp.nanosec for m in msgs[JS]]
    assert stamps == [k * 1_000_000 for k in range(n)]        # a prefix of the run, in order
    assert abs(counts[INT] - n) <= 1 and abs(counts[CMD] - n) <= 1
    man = rb.read_manifest(bag)
    assert man["campaign"] == "long" and man["run_status"]["status"] == "recovered"
    # the node the controller started went with it (it watches its parent: SYNCHRO_PARENT_PID)
    log = (out / "long" / ".simulation_node" / "simulation_node.log")
    pid = int(re.search(r"pid (\d+)", (out / "long" / ".simulation_node" / "simulation_node.pid").read_text()).group(1))

    def gone():
        try:
            with open(f"/proc/{pid}/status") as f:
                return "zombie" in f.read() or False
        except FileNotFoundError:
            return True
    wait_until(gone, 5, f"simulation node {pid} to exit")
    assert log.exists()


def test_realtime_run_records_every_message(domain, tmp_path):
    c = campaign_file(tmp_path, """
        campaign: rt
        mode: realtime
        runs:
          - name: paper
            profile: paper
            end: {timeout: 0.6}
    """)
    out = tmp_path / "bags"
    p = start(domain, c, out)
    stdout, _ = p.communicate(timeout=120)
    assert p.returncode == 0, stdout
    _csv, rows = summary_rows(out, "rt")
    row = rows["paper"]
    assert row["status"] == "complete" and row["end_reason"] == "engaged"
    msgs, counts, log_times = read_bag(out / "rt" / "paper")
    assert counts[JS] == counts[INT] >= row["ticks"]
    assert counts[CMD] == row["commands"]
    for topic in (JS, INT, CMD):   # contiguous publisher sequence numbers: nothing lost
        seqs = [m[2] for m in msgs[topic]]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), topic
    assert all(b >= a for a, b in zip(log_times, log_times[1:]))
    off = simulate(Params(), make_profile("paper"), t_end=0.6)
    assert abs(row["t_sync"] - off.t_sync) < 0.05   # the wall clock paces it: close, not equal
    assert row["recorder_dropped"] == 0 and row["recorder_errors"] == 0
    assert row["recorder_gaps"] == {t: 0 for t in TOPICS}
    qos = offered_qos(out / "rt" / "paper")
    assert qos[CLK] == "[]"              # realtime: nobody publishes /clock, nothing offered
    assert qos[JS] == cqos.offered_qos_profiles_yaml(JS)


# --------------------------------------------------------------------------- no DDS below
# The runner's tick handling and the recorder, fed directly (no node, no graph): each
# case is forced, not waited for.


def _float64_cdr(v: float) -> bytes:
    return b"\x00\x01\x00\x00" + struct.pack("<d", v)


class _FakePub:
    def __init__(self):
        self.sent = []

    def publish(self, msg):
        # the runner publishes commands as CDR bytes: read them as a subscriber would
        self.sent.append(deserialize_message(msg, Float64).data if isinstance(msg, bytes) else msg.data)


class _FakeClientNode:
    """Just what a SimClient asks of a node when nothing is sent over DDS."""

    def __init__(self):
        self.pub = _FakePub()

    def create_publisher(self, *_a, **_kw):
        return self.pub

    def create_client(self, _srv, name):
        return SimpleNamespace(srv_name=name)


def _runner(tmp_path, mode="lockstep"):
    c = validate_campaign_dict({"campaign": "unit", "mode": mode,
                                "runs": [{"name": "a", "profile": "paper"}]})
    r = CampaignRunner(c, output=tmp_path, progress=False, log=lambda _s: None)
    node = _FakeClientNode()
    r.sim = SimClient(node)
    r.pub = node.pub
    run = r._new_run(c.runs[0], RunTrace(r.period_ns), n_max=1000)
    run.reset_wall_ns = 5_000_000_000
    r._run = run
    r.sim.on_tick(r._on_tick)
    return r, run


def _tick_bytes(t_ns: int):
    st = Stepper(Params())
    if t_ns:
        st.step_to(t_ns * 1e-9, 10.0)
    out = st.outputs()
    return (serialize_message(conv.joint_state_from_outputs(out, t_ns)),
            serialize_message(conv.internal_from_outputs(out, phase_start_s=st.phase_start)))


def _feed(r, seq, t_ns, src_ns, internal_first=False):
    js, im = _tick_bytes(t_ns)
    info = {"publication_sequence_number": seq, "source_timestamp": src_ns}
    calls = [(r.sim.feed_joint_states, js), (r.sim.feed_internal, im)]
    for fn, raw in (reversed(calls) if internal_first else calls):
        fn(raw, info)


def test_a_tick_0_from_before_the_reset_is_never_answered(tmp_path):
    r, run = _runner(tmp_path)
    t_reset = run.reset_wall_ns
    _feed(r, 7, 0, t_reset - 1_000)          # the arming tick 0, delivered late
    assert r.pub.sent == [] and not run.started
    _feed(r, 8, 0, t_reset + 1_000)          # the reset's tick 0
    _feed(r, 9, 1_000_000, t_reset + 2_000, internal_first=True)
    _feed(r, 10, 2_000_000, t_reset + 3_000)
    assert run.started and run.trace.ticks == 3
    assert len(r.pub.sent) == 3              # one command per tick of this run, no more
    assert not run.error


def test_simulated_time_going_back_fails_the_run(tmp_path):
    r, run = _runner(tmp_path)
    t_reset = run.reset_wall_ns
    _feed(r, 1, 0, t_reset + 1)
    _feed(r, 2, 1_000_000, t_reset + 2)
    _feed(r, 3, 0, t_reset + 3)              # someone else reset the node
    assert run.done and "went back" in run.error
    assert len(r.pub.sent) == 2


def test_phase_labels_and_diagnostics_of_the_previous_run_are_ignored(tmp_path):
    assert parse_reset_reply(reset_reply_text(3, 1700000000123456789)) == ResetReply(3, 1700000000123456789)
    assert parse_reset_reply("reset refused: no") is None
    r, run = _runner(tmp_path)
    trace = run.trace
    trace.resets = 3
    t_reset = run.reset_wall_ns
    _feed(r, 1, 0, t_reset + 1)

    def diag(resets, t_sync):
        st = DiagnosticStatus(name=DIAGNOSTIC_NAME, values=[
            KeyValue(key="resets", value=str(resets)), KeyValue(key="t_sync", value=t_sync)])
        return serialize_message(DiagnosticArray(status=[st]))

    r._on_diag(diag(2, "0.123"), {})        # queued before the reset: the previous run's
    assert trace.diag_t_sync is None
    r._on_diag(diag(3, "0.25"), {})
    assert trace.diag_t_sync == 0.25
    r._on_phase(serialize_message(String(data="engaged")), {"source_timestamp": t_reset - 5})
    r._on_phase(serialize_message(String(data="1b")), {"source_timestamp": t_reset + 5})
    assert trace.phase_seq == ["1a", "1b"]
    trace.resets = None                      # a node that does not say: diagnostics unused
    r._on_diag(diag(3, "0.5"), {})
    assert trace.diag_t_sync == 0.25


class _FakeSub:
    def __init__(self, callback):
        self.callback = callback
        self.publishers = 1

    def get_publisher_count(self):
        return self.publishers


class _FakeNode:
    """Just what the recorder asks of a node: subscriptions and the graph's offers."""

    def __init__(self):
        self.subs, self.offers = {}, {}

    def create_subscription(self, _cls, name, callback, _qos, raw, event_callbacks):
        assert raw
        self.subs[name] = _FakeSub(callback)
        return self.subs[name]

    def get_publishers_info_by_topic(self, topic):
        return [SimpleNamespace(qos_profile=q) for q in self.offers.get(topic, [])]


def test_recorder_channels_gaps_and_write_failures(tmp_path, monkeypatch):
    node = _FakeNode()
    rec = Recorder(node, namespace="synchro", flush_interval=60.0)
    js_qos = cqos.qos_spec(JS).to_profile()
    node.offers = {JS: [js_qos], INT: [cqos.qos_spec(INT).to_profile()],
                   CMD: [cqos.qos_spec(CMD).to_profile(),
                         QoSProfile(depth=3, reliability=ReliabilityPolicy.BEST_EFFORT)]}
    node.subs[CMD].publishers = 2               # a second publisher of commands
    node.subs[CLK].publishers = 0               # nobody publishes /clock
    real_write = rb.BagWriter.write

    def write(self, topic, data, *a, **kw):
        if data == _float64_cdr(-1.0):
            raise OSError(28, "No space left on device")
        return real_write(self, topic, data, *a, **kw)

    monkeypatch.setattr(rb.BagWriter, "write", write)
    bag = tmp_path / "bag"
    rec.start_bag(bag, manifest={"campaign": "unit"})
    js, im = _tick_bytes(0)

    def send(topic, raw, seq):
        node.subs[topic].callback(raw, {"publication_sequence_number": seq,
                                        "source_timestamp": 10**18 + seq})

    for seq in (1, 2, 3, 5):                   # one publisher, seq 4 never arrived
        send(JS, js, seq)
        node.offers[JS] = []                   # what was offered at the first message counts
    for seq in (1, 1, 2, 2, 3):                # two publishers interleaved
        send(CMD, _float64_cdr(float(seq)), seq)
    send(CMD, _float64_cdr(-1.0), 4)           # this write fails
    for seq in (1, 2, 3):
        send(INT, im, seq)
    node.subs[INT].publishers = 2              # a second publisher came during the bag
    summary = rec.stop_bag(status={"status": "complete"})
    gaps = {t: v["gaps"] for t, v in rec.counts().items()}
    assert gaps[JS] == 1 and gaps[CMD] is None and gaps[INT] is None
    assert gaps[CLK] == 0 and gaps[PHASE] == 0  # nothing recorded: nothing missing
    assert (rec.dropped, rec.errors) == (1, 1)
    assert "write /synchro/shift_force" in rec.error_messages[0] and "No space" in rec.error_messages[0]
    assert summary.message_count == 4 + 5 + 3 and summary.status == "failed"
    status = rb.read_manifest(bag)["run_status"]
    assert status["status"] == "failed"
    assert status["recorder_dropped"] == 1 and status["recorder_errors"] == 1
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"]["synchro.status"] == "failed"
    # every contract topic has its channel; offers as the graph reported them
    qos = offered_qos(bag)
    assert set(qos) == TOPICS
    assert qos[CLK] == "[]" and qos[PHASE] == "[]" and qos["/diagnostics"] == "[]"
    assert qos[JS] == rb.dump_qos_profiles([rb.QosProfile.from_rclpy(js_qos)])
    assert len(yaml.safe_load(qos[CMD])) == 2
    with AnyReader([bag], default_typestore=TS) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert sum(1 for _ in reader.messages()) == 12
    assert counts[JS] == 4 and counts[CMD] == 5 and counts[CLK] == 0
    assert sum(1 for _ in read_ros2_messages(str(next(bag.glob("*.mcap"))))) == 12
    # the next bag starts clean
    monkeypatch.undo()
    rec.start_bag(tmp_path / "bag2")
    send(JS, js, 6)
    rec.stop_bag()
    assert (rec.dropped, rec.errors) == (0, 0)
    assert rb.read_manifest(tmp_path / "bag2")["run_status"]["status"] == "complete"
    rec.close()


def test_a_bag_the_recorder_could_not_write_fails_the_run(tmp_path, monkeypatch):
    r, run = _runner(tmp_path)
    r.recorder = rec = Recorder(_FakeNode(), namespace="synchro", flush_interval=60.0)
    try:
        rec.start_bag(tmp_path / "bag")
        monkeypatch.setattr(rb.BagWriter, "flush", lambda self: (_ for _ in ()).throw(
            OSError(5, "Input/output error")))
        rec.flush_interval = 0.0
        rec._subs[CMD].callback(_float64_cdr(1.0), {"publication_sequence_number": 1})
        wait_until(lambda: rec.errors, 5.0, "the failed flush")
        row = run.trace.summary(status="complete", end_reason="engaged", error="")
        row = r._close_bag(row, interrupted=False, reason="engaged")
        assert row["status"] == "failed" and row["recorder_errors"] >= 1
        assert "could not write the bag" in row["error"] and "Input/output error" in row["error"]
        assert rb.read_manifest(tmp_path / "bag")["run_status"]["status"] == "failed"
    finally:
        monkeypatch.undo()
        rec.close()


# --------------------------------------------------------------------------- the tick loop's parts
def test_state_views_read_the_bytes_as_rclpy_does():
    """StateDecoder against rclpy's own deserialization: the node's wire bytes over a run and a
    run marker of another length (another layout), and padded serialize_message output (not
    the node's layout: read by rclpy)."""
    dec = StateDecoder()
    for frame in ("run_000003", "run_12"):
        st = Stepper(Params())
        wire = TickWire(frame)
        for k in range(1, 60):
            st.step_to(k * 1e-3, 250.0)
            tb = wire.fill(st, k * 1_000_000, 250.0)
            got, ref = dec.joint_state(tb.joint_states), deserialize_message(tb.joint_states, JointState)
            assert got.header.frame_id == ref.header.frame_id == frame
            assert (got.header.stamp.sec, got.header.stamp.nanosec) == (ref.header.stamp.sec, ref.header.stamp.nanosec)
            assert list(got.name) == list(ref.name)
            for f in ("position", "velocity", "effort"):
                assert np.array_equal(np.array(getattr(got, f)), np.array(getattr(ref, f)))  # bit for bit
            gi, ri = dec.internal(tb.internal), deserialize_message(tb.internal, Float64MultiArray)
            assert np.array_equal(np.array(gi.data), np.array(ri.data))
            assert [(d.label, d.size, d.stride) for d in gi.layout.dim] == \
                [(d.label, d.size, d.stride) for d in ri.layout.dim]
            # what the runner builds from them is the same observation
            assert conv.observation_from_messages(k, got, "1a", internal=gi) == \
                conv.observation_from_messages(k, ref, "1a", internal=ri)
    padded = serialize_message(conv.joint_state_from_outputs(st.outputs(), 5_000_000))
    assert list(dec.joint_state(padded).position) == list(deserialize_message(padded, JointState).position)


def test_raw_wait_takes_every_message_in_order_one_per_ready_subscription():
    """RawWait over two raw subscriptions on a real graph: every message's exact bytes reach its
    subscription's callback, in order; between two waits a subscription gives one message."""
    with Domain() as d:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=d.id)
        try:
            node = rclpy.create_node("raw_wait_test", context=ctx, start_parameter_services=False)
            qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
            got: dict[str, list] = {"a": [], "b": []}
            subs = [node.create_subscription(Float64, f"/raw_wait/{k}", lambda m, info, k=k: got[k].append(m),
                                             qos, raw=True) for k in "ab"]
            pubs = {k: node.create_publisher(Float64, f"/raw_wait/{k}", qos) for k in "ab"}
            wait_until(lambda: all(s.get_publisher_count() == 1 for s in subs), 20, "the publishers to match")
            waiter = RawWait(ctx, lambda: subs)
            assert waiter.spin_once(timeout_sec=0.05) == 0                    # nothing sent yet
            sent = {k: [_float64_cdr(i + (10 if k == "b" else 0)) for i in range(5)] for k in "ab"}
            for i in range(5):
                for k in "ab":
                    pubs[k].publish(sent[k][i])
            deadline = time.monotonic() + 20
            while sum(map(len, got.values())) < 10 and time.monotonic() < deadline:
                before = {k: len(v) for k, v in got.items()}
                assert waiter.spin_once(timeout_sec=0.5) in (0, 1)
                assert sum(len(v) - before[k] for k, v in got.items()) <= 1   # one message a call
            assert got == sent                                                # exact bytes, in order
            node.destroy_node()
        finally:
            rclpy.try_shutdown(context=ctx)
