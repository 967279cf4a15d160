"""The rosbag2 (Jazzy, MCAP) writer and recovery, checked with independent readers.

Bags are read back with ``rosbags`` (``AnyReader``: strict about CDR sizes, reads the
bag directory through metadata.yaml) and ``mcap-ros2-support``; the MCAP structure
itself with the ``mcap`` library's reader.
"""
from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from rosutil import exit_seconds
from synchro_msgs_py import bag as rb
from synchro_msgs_py.provenance import package_versions
from synchro_msgs_py.qos import qos_profile_dict
from synchro_msgs_py.schemas import ros2msg_schema, schema_and_hash, type_hash
from synchro_msgs_py import qos as cqos, topics as ct
from synchro_msgs_py.bag import recover as rb_recover

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
REPO = Path(__file__).resolve().parents[1]

TOPICS = {
    "/synchro/shift_force": "std_msgs/msg/Float64",
    "/synchro/joint_states": "sensor_msgs/msg/JointState",
    "/synchro/phase": "std_msgs/msg/String",
    "/synchro/internal": "std_msgs/msg/Float64MultiArray",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/clock": "rosgraph_msgs/msg/Clock",
}
QOS_KEY = {"/synchro/shift_force": "shift_force", "/synchro/joint_states": "joint_states",
           "/synchro/phase": "phase", "/synchro/internal": "internal",
           "/diagnostics": "/diagnostics", "/clock": "/clock"}


def qos_of(topic: str) -> rb.QosProfile:
    d = qos_profile_dict(QOS_KEY[topic])
    return rb.QosProfile(**{k: (v["sec"], v["nsec"]) if isinstance(v, dict) else v
                            for k, v in d.items()})


def specs():
    return [rb.TopicMetadata(n, t, (qos_of(n),), *schema_and_hash(t)) for n, t in TOPICS.items()]


def stamp(ns):
    return T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)


def sample(topic: str, i: int, t_ns: int):
    """A message of tick i on topic (rosbags objects; serialized exactly by rosbags)."""
    if topic == "/synchro/shift_force":
        return T["std_msgs/msg/Float64"](data=100.0 * i)
    if topic == "/synchro/joint_states":
        return T["sensor_msgs/msg/JointState"](
            header=T["std_msgs/msg/Header"](stamp=stamp(t_ns), frame_id=""),
            name=["x_s", "theta_s", "x_r", "theta_r", "theta_g"],
            position=np.arange(5.0) + i, velocity=np.full(5, 0.5 * i), effort=np.zeros(5))
    if topic == "/synchro/phase":
        return T["std_msgs/msg/String"](data=["1a", "1b", "2", "4"][i % 4])
    if topic == "/synchro/internal":
        dim = T["std_msgs/msg/MultiArrayDimension"](label="a,b,c", size=3, stride=3)
        return T["std_msgs/msg/Float64MultiArray"](
            layout=T["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=0),
            data=np.array([i, 2.0 * i, -1.0]))
    if topic == "/diagnostics":
        kv = T["diagnostic_msgs/msg/KeyValue"](key="mode", value="lockstep")
        st = T["diagnostic_msgs/msg/DiagnosticStatus"](level=b"\x00"[0], name="synchro",
                                                       message="ok", hardware_id="sim",
                                                       values=[kv])
        return T["diagnostic_msgs/msg/DiagnosticArray"](
            header=T["std_msgs/msg/Header"](stamp=stamp(t_ns), frame_id=""), status=[st])
    return T["rosgraph_msgs/msg/Clock"](clock=stamp(t_ns))


def write_bag(bag_dir: Path, n: int, **kw):
    expected = []   # (topic, log_time, publish_time, bytes)
    with rb.BagWriter(bag_dir, topics=specs(), manifest={"campaign": "unit", "run": bag_dir.name,
                                                        "profile": "paper",
                                                        "parameters": {"sleeve_mass": 1.5},
                                                        "package_versions": package_versions()},
                      custom_data={"synchro.campaign": "unit"}, **kw) as w:
        for i in range(n):
            t = 1_700_000_000_000_000_000 + i * 1_000_000
            for j, topic in enumerate(TOPICS):
                if topic == "/synchro/phase" and i % 50:
                    continue
                if topic == "/diagnostics" and i % 100:
                    continue
                data = TS.serialize_cdr(sample(topic, i, t), TOPICS[topic])
                log_t = t + 1000 * j + 10_000
                w.write(topic, data, log_t, t, sequence=i + 1)
                expected.append((topic, log_t, t, bytes(data)))
    return w, expected


def test_bag_is_rosbag2_jazzy_and_opens_with_independent_readers(tmp_path):
    bag = tmp_path / "bags" / "unit" / "run_a"
    w, expected = write_bag(bag, 400, chunk_size=16 * 1024)
    files = sorted(p.name for p in bag.iterdir())
    assert files == ["metadata.yaml", "run_a_0.mcap"]

    # rosbags: strict CDR reader going through metadata.yaml
    with AnyReader([bag], default_typestore=TS) as reader:
        got = [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]
        assert {c.topic: c.msgcount for c in reader.connections} == {
            t: sum(1 for e in expected if e[0] == t) for t in TOPICS}
        for c in reader.connections:
            assert c.msgtype == TOPICS[c.topic]
            assert c.ext.serialization_format == "cdr"
            assert c.ext.offered_qos_profiles[0].reliability.name == qos_of(c.topic).reliability.upper()
        decoded = [reader.deserialize(raw, TOPICS[topic]) for topic, _t, raw in got]
    assert len(got) == len(expected)
    assert sorted(got, key=lambda x: x[1]) == [(e[0], e[1], e[3]) for e in expected]
    js = [m for (topic, _, _), m in zip(got, decoded) if topic == "/synchro/joint_states"]
    assert np.array_equal(js[7].position, np.arange(5.0) + 7)

    # mcap-ros2-support: decodes from the schema text in the file
    n = 0
    for m in read_ros2_messages(str(bag / "run_a_0.mcap")):
        if m.channel.topic == "/synchro/shift_force":
            assert m.ros_msg.data == pytest.approx(100.0 * (m.sequence_count - 1))
            assert m.publish_time_ns == m.log_time_ns - 10_000
        n += 1
    assert n == len(expected)

    # the MCAP structure rosbag2 writes
    with open(bag / "run_a_0.mcap", "rb") as f:
        r = make_reader(f)
        header = r.get_header()
        summary = r.get_summary()
        metas = {m.name: m.metadata for m in r.iter_metadata()}
    assert header.profile == "ros2"
    assert summary.statistics.message_count == len(expected)
    assert summary.statistics.chunk_count > 3          # chunked
    assert sorted(s.name for s in summary.schemas.values()) == sorted(set(TOPICS.values()))
    for s in summary.schemas.values():
        assert s.encoding == "ros2msg"
        assert s.data.decode() == ros2msg_schema(s.name)
    for ch in summary.channels.values():
        assert ch.message_encoding == "cdr"
        assert set(ch.metadata) == {"offered_qos_profiles", "topic_type_hash"}
        assert ch.metadata["topic_type_hash"] == type_hash(TOPICS[ch.topic])
        assert yaml.safe_load(ch.metadata["offered_qos_profiles"]) == [qos_of(ch.topic).to_dict()]
    inner = yaml.safe_load(metas["rosbag2"]["serialized_metadata"])
    outer = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert inner == outer
    assert outer["version"] == 9 and outer["storage_identifier"] == "mcap"
    assert outer["ros_distro"] == "jazzy"
    assert outer["message_count"] == len(expected)
    assert outer["relative_file_paths"] == ["run_a_0.mcap"]
    assert outer["starting_time"]["nanoseconds_since_epoch"] == min(e[1] for e in expected)
    assert outer["duration"]["nanoseconds"] == max(e[1] for e in expected) - min(e[1] for e in expected)
    assert outer["custom_data"] == {"synchro.campaign": "unit", "synchro.status": "complete"}
    man = json.loads(metas[rb.MANIFEST_RECORD]["parameters"])
    assert man == {"sleeve_mass": 1.5}
    # provenance is the caller's, stored as given
    assert json.loads(metas[rb.MANIFEST_RECORD]["package_versions"]) == package_versions()
    assert "mcap" in package_versions()
    assert metas[rb.STATUS_RECORD]["status"] == "complete"
    assert rb.read_manifest(bag)["run_status"]["message_count"] == len(expected)


def test_refuses_to_overwrite_an_existing_bag(tmp_path):
    bag = tmp_path / "run"
    write_bag(bag, 5)
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    with pytest.raises(rb.BagExistsError, match="refusing to overwrite"):
        rb.BagWriter(bag, topics=specs())
    empty = tmp_path / "empty_dir"
    empty.mkdir()
    with pytest.raises(rb.BagExistsError):
        rb.BagWriter(empty)
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before
    assert list(empty.iterdir()) == []


def test_exception_inside_with_block_leaves_a_valid_interrupted_bag(tmp_path):
    bag = tmp_path / "run"
    with pytest.raises(RuntimeError):
        with rb.BagWriter(bag, topics=specs()[:1]) as w:
            for i in range(10):
                w.write("/synchro/shift_force", TS.serialize_cdr(T["std_msgs/msg/Float64"](data=i),
                                                               "std_msgs/msg/Float64"), 10 + i)
            raise RuntimeError("boom")
    with AnyReader([bag], default_typestore=TS) as reader:
        assert sum(1 for _ in reader.messages()) == 10
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"]["synchro.status"] == "interrupted"
    assert rb.read_manifest(bag)["run_status"]["status"] == "interrupted"


def _float64_cdr(v: float) -> bytes:
    return b"\x00\x01\x00\x00" + struct.pack("<d", v)


def test_truncated_file_is_recovered_up_to_its_last_complete_chunk(tmp_path):
    bag = tmp_path / "run"
    w = rb.BagWriter(bag, topics=specs()[:1], manifest={"campaign": "unit"},
                     custom_data={"synchro.campaign": "unit"})
    sizes = []
    for i in range(350):
        w.write("/synchro/shift_force", _float64_cdr(i), 1000 + i, 500 + i, sequence=i)
        if (i + 1) % 100 == 0 or i == 349:
            w.flush()
            sizes.append(w.mcap_path.stat().st_size)
    # the process "dies" here: cut the file inside the last chunk
    with open(w.mcap_path, "r+b") as f:
        f.truncate(sizes[2] + (sizes[3] - sizes[2]) // 2)
    assert not (bag / "metadata.yaml").exists()
    rep = rb.recover_bag(bag)
    assert rep.message_count == 300 and rep.bytes_discarded > 0 and "torn" in rep.problem
    assert (bag / "run_0.mcap.orig").exists()
    with AnyReader([bag], default_typestore=TS) as reader:
        msgs = [(t, reader.deserialize(raw, "std_msgs/msg/Float64").data)
                for _c, t, raw in reader.messages()]
    assert msgs == [(1000 + i, float(i)) for i in range(300)]
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"] == {"synchro.campaign": "unit", "synchro.status": "recovered",
                                   "synchro.recovered": "true"}
    assert meta["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"] == [
        qos_of("/synchro/shift_force").to_dict()]
    assert rb.read_manifest(bag)["campaign"] == "unit"
    assert rb.read_manifest(bag)["run_status"]["status"] == "recovered"
    with pytest.raises(ValueError, match="nothing to recover"):
        rb.recover_bag(bag)


def test_corrupt_chunk_is_not_recovered(tmp_path):
    bag = tmp_path / "run"
    w = rb.BagWriter(bag, topics=specs()[:1])
    sizes = []
    for i in range(200):
        w.write("/synchro/shift_force", _float64_cdr(i), 1000 + i)
        if (i + 1) % 100 == 0:
            w.flush()
            sizes.append(w.mcap_path.stat().st_size)
    with open(w.mcap_path, "r+b") as f:   # flip a byte of the second chunk's payload
        f.seek(sizes[0] + 200)
        b = f.read(1)
        f.seek(sizes[0] + 200)
        f.write(bytes([b[0] ^ 0xFF]))
    rep = rb.recover_bag(bag, keep_original=False)
    assert rep.message_count == 100 and "corrupt" in rep.problem
    assert not (bag / "run_0.mcap.orig").exists()
    with AnyReader([bag], default_typestore=TS) as reader:
        assert sum(1 for _ in reader.messages()) == 100


WRITER_SCRIPT = r"""
import struct, sys, time
from synchro_controller.stop_flag import StopFlag
from synchro_msgs_py import bag as rb
from synchro_msgs_py.schemas import schema_and_hash
bag, chunk = sys.argv[1], int(sys.argv[2])
flag = StopFlag().install()
w = rb.BagWriter(bag, schemas=schema_and_hash,
                 topics=[rb.TopicMetadata("/synchro/shift_force", "std_msgs/msg/Float64", (rb.QosProfile(),))],
                 manifest={"campaign": "sig"}, chunk_size=chunk)
i = 0
while not flag.is_set():
    w.write("/synchro/shift_force", b"\x00\x01\x00\x00" + struct.pack("<d", float(i)),
            10**18 + i * 10**6, sequence=i)
    i += 1
    if i % 200 == 0:
        w.flush()
        print("flushed", i, flush=True)
    if i % 50 == 0:
        time.sleep(0.001)
s = w.close(interrupted=True, reason=flag.reason)
print("closed", s.message_count, flush=True)
"""


def _start_writer(bag: Path, chunk: int):
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen([sys.executable, "-c", WRITER_SCRIPT, str(bag), str(chunk)],
                            stdout=subprocess.PIPE, text=True, env=env, cwd=REPO)


def _wait_flushed(proc, at_least: int, timeout: float = 30.0) -> int:
    deadline = time.monotonic() + timeout
    n = 0
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if line.startswith("flushed"):
            n = int(line.split()[1])
            if n >= at_least:
                return n
    raise AssertionError(f"writer did not flush {at_least} messages in time (last {n})")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_mid_recording_leaves_a_finished_bag_marked_interrupted(tmp_path, sig):
    bag = tmp_path / "run"
    proc = _start_writer(bag, 1 << 20)
    try:
        _wait_flushed(proc, 1000)
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0
    closed = int([ln for ln in out.splitlines() if ln.startswith("closed")][0].split()[1])
    with AnyReader([bag], default_typestore=TS) as reader:
        vals = [reader.deserialize(raw, "std_msgs/msg/Float64").data
                for _c, _t, raw in reader.messages()]
    assert vals == [float(i) for i in range(closed)]
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    name = signal.Signals(sig).name
    assert meta["custom_data"]["synchro.status"] == "interrupted"
    assert meta["custom_data"]["synchro.interrupt_reason"] == name
    assert meta["message_count"] == closed
    status = rb.read_manifest(bag)["run_status"]
    assert status["status"] == "interrupted" and status["reason"] == name


def test_sigkill_then_recover_command_rebuilds_every_complete_chunk(tmp_path):
    bag = tmp_path / "run"
    proc = _start_writer(bag, 4096)   # ~200 messages per chunk
    try:
        flushed = _wait_flushed(proc, 2000)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not (bag / "metadata.yaml").exists()
    res = subprocess.run([sys.executable, "-m", "synchro_bag", "recover", str(bag)],
                         capture_output=True, text=True, cwd=REPO, timeout=60)
    assert res.returncode == 0, res.stderr
    assert "recovered" in res.stdout
    with AnyReader([bag], default_typestore=TS) as reader:
        vals = [reader.deserialize(raw, "std_msgs/msg/Float64").data
                for _c, _t, raw in reader.messages()]
    # everything flushed before the kill, in order, nothing invented
    assert len(vals) >= flushed
    assert vals == [float(i) for i in range(len(vals))]
    n = sum(1 for _ in read_ros2_messages(str(bag / "run_0.mcap")))
    assert n == len(vals)
    assert rb.read_manifest(bag)["campaign"] == "sig"
    again = subprocess.run([sys.executable, "-m", "synchro_bag", "recover", str(bag)],
                           capture_output=True, text=True, cwd=REPO, timeout=60)
    assert again.returncode == 2 and "nothing to recover" in again.stderr


def test_offered_qos_text_is_the_contracts_and_an_empty_offer_is_an_empty_sequence(tmp_path):

    for t in ct.TOPICS:
        for discovered in (True, False):
            d = qos_profile_dict(t.name, as_discovered=discovered)
            p = rb.QosProfile(**{k: (v["sec"], v["nsec"]) if isinstance(v, dict) else v
                                 for k, v in d.items()})
            assert rb.dump_qos_profiles([p]) == cqos.offered_qos_profiles_yaml(
                t.name, as_discovered=discovered)
    two = [qos_of("/synchro/shift_force"), rb.QosProfile(reliability="best_effort", depth=5)]
    text = rb.dump_qos_profiles(two)
    assert yaml.safe_load(text) == [p.to_dict() for p in two] and not text.endswith("\n")
    assert rb.dump_qos_profiles([]) == "[]"   # YAML::Dump of an empty sequence
    # a topic nobody offered: "[]" in the channel, an empty list in metadata.yaml
    bag = tmp_path / "run"
    with rb.BagWriter(bag, schemas=schema_and_hash,
                      topics=[rb.TopicMetadata("/clock", TOPICS["/clock"], ()),
                              rb.TopicMetadata("/synchro/shift_force", TOPICS["/synchro/shift_force"],
                                               (qos_of("/synchro/shift_force"),))]) as w:
        w.write("/synchro/shift_force", _float64_cdr(1.0), 10)
    with open(bag / "run_0.mcap", "rb") as f:
        chans = {c.topic: c for c in make_reader(f).get_summary().channels.values()}
    assert chans["/clock"].metadata["offered_qos_profiles"] == "[]"
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    by_name = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert by_name["/clock"]["topic_metadata"]["offered_qos_profiles"] == []
    assert "offered_qos_profiles: []" in (bag / "metadata.yaml").read_text()
    with AnyReader([bag], default_typestore=TS) as reader:
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        assert qos["/clock"] == [] and len(qos["/synchro/shift_force"]) == 1
        assert sum(1 for _ in reader.messages()) == 1
    assert sum(1 for _ in read_ros2_messages(str(bag / "run_0.mcap"))) == 1


def test_an_explicit_status_marks_the_bag(tmp_path):
    bag = tmp_path / "run"
    w = rb.BagWriter(bag, topics=specs()[:1])
    w.write("/synchro/shift_force", _float64_cdr(1.0), 10)
    s = w.close(interrupted=True, reason="recorder: 2 writes failed", status={"status": "failed"})
    assert s.status == "failed"
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["custom_data"]["synchro.status"] == "failed"
    st = rb.read_manifest(bag)["run_status"]
    assert st["status"] == "failed" and st["reason"] == "recorder: 2 writes failed"


def _torn_bag(tmp_path) -> tuple[Path, bytes]:
    bag = tmp_path / "run"
    w = rb.BagWriter(bag, topics=specs()[:1], manifest={"campaign": "unit"})
    for i in range(250):
        w.write("/synchro/shift_force", _float64_cdr(i), 1000 + i)
        if (i + 1) % 100 == 0:
            w.flush()
    w._file.close()   # killed: no summary, no footer, no metadata.yaml
    return bag, (bag / "run_0.mcap").read_bytes()


def test_recovery_killed_before_its_swap_loses_nothing_and_can_run_again(tmp_path, monkeypatch):
    bag, original = _torn_bag(tmp_path)
    src = bag / "run_0.mcap"
    real_replace = os.replace

    def dies_at_the_swap(a, b):
        if Path(b) == src:
            raise KeyboardInterrupt("killed")   # stands for the process dying here
        return real_replace(a, b)

    monkeypatch.setattr(os, "replace", dies_at_the_swap)
    with pytest.raises(KeyboardInterrupt):
        rb.recover_bag(bag)
    monkeypatch.undo()
    assert src.read_bytes() == original               # the recording is still where it was
    assert (bag / "run_0.mcap.orig").read_bytes() == original
    rep = rb.recover_bag(bag)                          # and recovery simply runs again
    assert rep.message_count == 200 and rep.original_kept_as == bag / "run_0.mcap.orig"
    assert (bag / "run_0.mcap.orig").read_bytes() == original
    assert not os.path.samefile(src, bag / "run_0.mcap.orig")
    with AnyReader([bag], default_typestore=TS) as reader:
        assert sum(1 for _ in reader.messages()) == 200


def test_recovery_killed_after_its_swap_finishes_on_the_next_run(tmp_path, monkeypatch):
    bag, original = _torn_bag(tmp_path)

    monkeypatch.setattr(rb_recover, "write_metadata_yaml", lambda *_a: (_ for _ in ()).throw(
        KeyboardInterrupt("killed")))
    with pytest.raises(KeyboardInterrupt):
        rb.recover_bag(bag)
    monkeypatch.undo()
    assert not (bag / "metadata.yaml").exists()
    rep = rb.recover_bag(bag)
    assert rep.message_count == 200
    assert (bag / "run_0.mcap.orig").read_bytes() == original   # the first run's copy, kept
    with AnyReader([bag], default_typestore=TS) as reader:
        assert sum(1 for _ in reader.messages()) == 200


STUCK_SCRIPT = r"""
import time
from synchro_controller.stop_flag import StopFlag
flag = StopFlag().install()
print("ready", flush=True)
while not flag.is_set():
    time.sleep(0.01)
print("stopping", flush=True)
time.sleep(60)   # stuck while shutting down
"""


@pytest.mark.parametrize("second", [signal.SIGINT, signal.SIGTERM])
def test_a_second_signal_ends_a_stuck_process_at_once(second):
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", STUCK_SCRIPT], stdout=subprocess.PIPE,
                            text=True, env=env, cwd=REPO)
    try:
        assert proc.stdout.readline().strip() == "ready"
        proc.send_signal(signal.SIGINT)
        assert proc.stdout.readline().strip() == "stopping"   # the first one only sets the flag
        assert proc.poll() is None
        seconds = exit_seconds(proc, second, 5.0)   # its own time, not the machine's load
        rc = proc.wait(timeout=5)
        assert seconds is not None and seconds < 1.0
        assert rc == -second
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.stdout.close()
