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
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
from mcap_ros2.reader import read_ros2_messages
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from rosutil import Domain, wait_until
from synchro_controller.laws import make_profile
from synchro_msgs_py import rosbag2 as rb
from synchro_sim import Params, simulate
from synchro_sim.profiles import SequenceProfile

TS = get_typestore(Stores.ROS2_JAZZY)
JS, INT, CLK, CMD, PHASE = ("/synchro/joint_states", "/synchro/internal", "/clock",
                            "/synchro/shift_force", "/synchro/phase")
TOPICS = {JS, INT, CLK, CMD, PHASE, "/diagnostics"}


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
        for schema, channel, message in reader.iter_messages(log_time_order=False):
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
        assert row["recorder_dropped"] == 0 and row["recorder_gaps"] == 0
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
        time.sleep(0.3)  # let some ticks go by after the manifest (not a synchronisation)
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
    res = subprocess.run([sys.executable, "-m", "synchro_msgs_py.rosbag2", "recover", str(bag)],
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
    # the node the controller started went with it (parent-death signal)
    log = (out / "long" / "simulation_node.log")
    pid = int(re.search(r"pid (\d+)", (out / "long" / "simulation_node.pid").read_text()).group(1))

    def gone():
        try:
            with open(f"/proc/{pid}/status") as f:
                return "zombie" in f.read() or False
        except FileNotFoundError:
            return True
    wait_until(gone, 15, f"simulation node {pid} to exit")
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
    assert row["recorder_dropped"] == 0 and row["recorder_gaps"] == 0
