"""synchro_bag's reader and decoders against independent readers, on every file layout it may meet."""
from __future__ import annotations

import json
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest
from mcap.writer import CompressionType, IndexType, Writer

from synchro_sim import Params, profiles

from synchro_bag import write
from synchro_msgs_py.bag import cdr
from synchro_msgs_py.bag.reader import BagError, open_bag
from synchro_bag.run import load_run
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from synchro_msgs_py.schemas import ros2msg_schema
from rosbags.serde import SerdeError
from synchro_bag import info


@pytest.fixture(scope="module")
def rec():
    return write.record_lockstep(Params(), profiles.parse_profile("paper"), t_end=1.0, profile_spec="paper",
                                 run="r")


@pytest.fixture(scope="module")
def bag(tmp_path_factory, rec):
    streams = rec.streams + [write.Stream(
        "/diagnostics", cdr.DIAGNOSTIC_ARRAY, np.array([rec.streams[0].log_ns[0] + 5], np.int64),
        [cdr.encode_diagnostic_array(0, [(0, "synchro_sim", "ok", "hw", {"mode": "lockstep", "rtf": "1.0"})])])]
    path = tmp_path_factory.mktemp("reader") / "run"
    write.write_bag(path, streams, rec.manifest)
    return path


def _rosbags_messages(path, topic):

    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        conns = [c for c in r.connections if c.topic == topic]
        return [(ts, r.deserialize(raw, c.msgtype)) for c, ts, raw in r.messages(connections=conns)]


def test_fast_decoding_equals_rosbags(bag):
    series = open_bag(bag).read()
    js = series["/synchro/joint_states"]
    ref = _rosbags_messages(bag, "/synchro/joint_states")
    assert len(ref) == len(js)
    assert np.array_equal(js.log_time, [ts for ts, _ in ref])
    assert js["name"] == tuple(ref[0][1].name)
    for key in ("position", "velocity", "effort"):
        assert np.array_equal(js[key], np.array([getattr(m, key) for _, m in ref]))
    assert np.array_equal(js["stamp_ns"], [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in ref])
    internal = series["/synchro/internal"]
    ref = _rosbags_messages(bag, "/synchro/internal")
    assert np.array_equal(internal["data"], np.array([m.data for _, m in ref]))
    assert internal["labels"] == (ref[0][1].layout.dim[0].label,)
    ref = _rosbags_messages(bag, "/synchro/shift_force")
    assert np.array_equal(series["/synchro/shift_force"]["data"], [m.data for _, m in ref])
    ref = _rosbags_messages(bag, "/synchro/phase")
    assert series["/synchro/phase"]["data"] == [m.data for _, m in ref]
    ref = _rosbags_messages(bag, "/clock")
    assert np.array_equal(series["/clock"]["clock_ns"], [m.clock.sec * 10**9 + m.clock.nanosec for _, m in ref])
    diag = series["/diagnostics"]["messages"]
    assert diag[0].status[0].values[1].key == "rtf"


def test_bare_mcap_and_directory_agree(bag):
    a = load_run(bag)
    b = load_run(next(bag.glob("*.mcap")))
    assert np.array_equal(a.q, b.q) and np.array_equal(a.force_cmd, b.force_cmd)
    assert a.manifest == b.manifest and a.manifest["mode"] == "lockstep"


def _write_raw_mcap(path, rec, **writer_kw):
    """The recording through mcap's own Writer with the given layout options."""

    with open(path, "wb") as fh:
        w = Writer(fh, **writer_kw)
        w.start(profile="ros2", library="test")
        ids = {}
        for s in rec.streams:
            sid = w.register_schema(s.msgtype, "ros2msg", ros2msg_schema(s.msgtype).encode())
            ids[s.topic] = w.register_channel(s.topic, "cdr", sid)
        which, index = write._merged_order(rec.streams)
        for si, i in zip(which.tolist(), index.tolist()):
            s = rec.streams[si]
            w.add_message(ids[s.topic], int(s.log_ns[i]), s.payload(i), int(s.log_ns[i]))
        w.finish()
    return path


@pytest.mark.parametrize("layout", [
    {"compression": CompressionType.LZ4},
    {"compression": CompressionType.NONE, "index_types": IndexType.NONE},
    {"compression": CompressionType.NONE, "use_chunking": False},
    {"compression": CompressionType.NONE, "use_summary_offsets": False, "use_statistics": False,
     "index_types": IndexType.NONE, "repeat_channels": False, "repeat_schemas": False},
], ids=["lz4", "no-message-index", "unchunked", "no-summary"])
def test_other_mcap_layouts(tmp_path, rec, bag, layout):
    path = _write_raw_mcap(tmp_path / "x.mcap", rec, chunk_size=8192, **layout)
    ref = load_run(bag)
    run = load_run(path)
    assert np.array_equal(run.q, ref.q) and np.array_equal(run.qd, ref.qd)
    assert np.array_equal(run.force_cmd, ref.force_cmd)
    assert run.phase == ref.phase
    assert {k: v for k, v in run.counts.items()} == {k: v for k, v in ref.counts.items() if k in run.counts}


def test_changing_joint_layout_falls_back_by_name(tmp_path):
    names = ("sleeve_axial", "sleeve_rotation", "ring_axial", "ring_rotation", "gear_rotation")
    msgs, q = [], []
    for i in range(40):
        qi = np.arange(5) + i * 10.0
        q.append(qi)
        if i % 3 == 0:  # reordered joints, and a frame id, in some messages
            order = [4, 0, 3, 1, 2]
            msgs.append(cdr.encode_joint_state(i * 10**6, [names[j] for j in order], qi[order], qi[order],
                                               qi[order], frame_id="base"))
        else:
            msgs.append(cdr.encode_joint_state(i * 10**6, names, qi, qi, qi))
    log = 10**18 + np.arange(40, dtype=np.int64) * 10**6
    streams = [write.Stream("/synchro/joint_states", cdr.JOINT_STATE, log, msgs),
               write.Stream("/synchro/shift_force", cdr.FLOAT64, log + 5, [cdr.encode_float64(i) for i in range(40)]),
               # a phase change goes out just before the state of its tick, as the node sends it
               write.Stream("/synchro/phase", cdr.STRING, log[[0, 7, 30]] - 7,
                            [cdr.encode_string(s) for s in ("1a", "2", "engaged")])]
    path = tmp_path / "mixed"
    write.write_bag(path, streams, writer="rosbags")
    run = load_run(path)
    assert np.array_equal(run.q, np.array(q))
    assert run.phase[0] == "1a" and run.phase[7] == "2" and run.phase[29] == "2" and run.phase[30] == "engaged"


def test_topics_in_another_namespace(tmp_path, rec):
    streams = [write.Stream(s.topic.replace("/synchro/", "/bench/synchro/"), s.msgtype, s.log_ns, s.payloads)
               for s in rec.streams]
    path = tmp_path / "ns"
    write.write_bag(path, streams, rec.manifest)
    run = load_run(path)
    assert run.topics["state"] == "/bench/synchro/joint_states"
    assert np.array_equal(run.q, rec.q)


def test_info_text_and_json(bag):
    res = subprocess.run([sys.executable, "-m", "synchro_bag", "info", str(bag)], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr
    assert "/synchro/joint_states" in res.stdout and "sensor_msgs/msg/JointState" in res.stdout
    assert "manifest:" in res.stdout and "lockstep" in res.stdout
    res = subprocess.run([sys.executable, "-m", "synchro_bag", "info", "--json", str(bag)], capture_output=True,
                         text=True, timeout=60)
    d = json.loads(res.stdout)[0]
    counts = {t["topic"]: t["count"] for t in d["topics"]}
    b = open_bag(bag)
    assert counts == {t: i.count for t, i in b.topics.items()}
    js = next(t for t in d["topics"] if t["topic"] == "/synchro/joint_states")
    assert js["rate_hz"] == pytest.approx(1000, rel=0.01)
    assert "reliability: reliable" in js["offered_qos_profiles"]
    assert d["manifest"]["profile"] == "paper"


@pytest.mark.parametrize("labels", [(), ("a",), ("x", "longer_label_7")], ids=["no-dims", "one-dim", "two-dims"])
@pytest.mark.parametrize("pad", [0, 1, 2, 3, 4, 7])
def test_multi_array_with_trailing_padding_against_rosbags(tmp_path, labels, pad):
    """Up to 3 bytes after the last value are padding (rosbags accepts them too); the values are
    read where the data field starts, not counted back from the end of the payload."""

    rng = np.random.default_rng(pad)
    n, m = 30, 7
    values = rng.normal(size=(n, m))
    values[:, 0] = 0.0  # a field that stays put (as most of the internal vector does)
    payloads = [cdr.encode_float64_multi_array(v, labels) + bytes(range(1, pad + 1)) for v in values]
    log = 10**18 + np.arange(n, dtype=np.int64) * 10**6
    path = tmp_path / "ma"
    write.write_bag(path, [write.Stream("/synchro/internal", cdr.FLOAT64_MULTI_ARRAY, log, payloads)],
                    writer="rosbags")
    store = get_typestore(Stores.ROS2_JAZZY)
    if pad <= 3:
        ref = np.array([store.deserialize_cdr(p, "std_msgs/msg/Float64MultiArray").data for p in payloads])
        got = open_bag(path).read()["/synchro/internal"]
        assert np.array_equal(got["data"], ref) and np.array_equal(ref, values)
        assert got["labels"] == labels
        assert np.array_equal(cdr.decode_float64_multi_array(payloads[0])["data"], values[0])
    else:

        with pytest.raises(SerdeError):
            store.deserialize_cdr(payloads[0], "std_msgs/msg/Float64MultiArray")
        with pytest.raises(BagError, match="does not decode"):
            open_bag(path).read()


def _js_against_rosbags(path, topic="/synchro/joint_states"):
    """Our JointState columns against rosbags' messages: same values, NaN where a message's array is empty."""
    got = open_bag(path).read([topic])[topic]
    ref = _rosbags_messages(path, topic)
    assert len(ref) == len(got) and np.array_equal(got.log_time, [ts for ts, _ in ref])
    assert np.array_equal(got["stamp_ns"], [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in ref])
    names = got["name"]
    for key in ("position", "velocity", "effort"):
        want = np.full((len(ref), len(names)), np.nan)
        for i, (_, m) in enumerate(ref):
            vals = getattr(m, key)
            if len(vals):
                want[i] = [vals[list(m.name).index(n)] for n in names]
        assert np.array_equal(got[key], want, equal_nan=True), key
    return got


def _js_bag(path, msgs, chunk_size):
    log = 10**18 + np.arange(len(msgs), dtype=np.int64) * 10**6
    write.write_bag(path, [write.Stream("/synchro/joint_states", cdr.JOINT_STATE, log, msgs)],
                    chunk_size=chunk_size)
    return path


@pytest.mark.parametrize("names", [
    ("sleeve_axial", "sleeve_rotation", "ring_axial", "ring_rotation", "gear_rotation"),
    ("a", "bb", "ccc", "dddd", "eeeee"),              # every alignment of the string ends
    ("j1234567",),                                    # one joint, a name of 8 characters (+ NUL: 9)
], ids=["contract", "short-names", "one-joint"])
@pytest.mark.parametrize("frame_id", ["", "b", "base_li", "base_lin", "a_frame_of_13"])
@pytest.mark.parametrize("arrays", ["pve", "p", "pv", "pe"])
@pytest.mark.parametrize("chunk_size", [1 << 20, 2048], ids=["one-chunk", "many-chunks"])
def test_joint_state_layouts_against_rosbags(tmp_path, names, frame_id, arrays, chunk_size):
    rng = np.random.default_rng(len(names) + len(frame_id))
    k = len(names)
    msgs = []
    for i in range(120):
        q = rng.normal(size=(3, k))
        msgs.append(cdr.encode_joint_state(i * 10**6 + 7, names, q[0], q[1] if "v" in arrays else (),
                                           q[2] if "e" in arrays else (), frame_id=frame_id))
    got = _js_against_rosbags(_js_bag(tmp_path / "js", msgs, chunk_size))
    assert got["name"] == names


def test_joint_state_batches_of_equal_length_and_other_layouts(tmp_path):
    """Chunks whose messages have the same names and length as an earlier chunk's but another
    layout after the positions (no velocity, a longer effort array) are decoded with their own
    layout, not one remembered from the earlier chunk."""
    names = ("sleeve_axial", "sleeve_rotation", "ring_axial", "ring_rotation", "gear_rotation")
    rng = np.random.default_rng(1)
    a = [cdr.encode_joint_state(i, names, rng.normal(size=5), rng.normal(size=5), rng.normal(size=5))
         for i in range(200)]
    b = []
    for i in range(200):
        eff = rng.normal(size=11)
        eff[5] = 2.5  # where the first layout had its effort count: the same in every message
        b.append(cdr.encode_joint_state(200 + i, names, rng.normal(size=5), (), eff))
    assert len(a[0]) == len(b[0])
    got = _js_against_rosbags(_js_bag(tmp_path / "swap", a + b, 4096))
    assert np.isnan(got["velocity"][200:]).all() and not np.isnan(got["velocity"][:200]).any()
    # and the decoder on its own, one batch after the other
    dec = cdr.JointStateDecoder()
    ra, rb = (np.array([np.frombuffer(m, np.uint8) for m in x]) for x in (a, b))
    out_a = dec.decode(ra)
    assert np.array_equal(out_a["velocity"], [cdr.decode_joint_state(m)["velocity"] for m in a])
    out_b = dec.decode(rb)
    assert out_b is None or np.isnan(out_b["velocity"]).all()


@pytest.mark.parametrize("layout", ["indexed", "no-message-index"])
def test_info_rate_over_each_topics_own_span(tmp_path, layout):
    """1 kHz states over 2 s, diagnostics every 0.5 s from 0.5 s to 1.5 s, commands at 500 Hz in the
    first 0.2 s: each rate from the topic's own first and last message."""

    base = 10**18
    ms = 1_000_000
    js_log = base + np.arange(2001, dtype=np.int64) * ms
    streams = [
        write.Stream("/synchro/joint_states", cdr.JOINT_STATE, js_log,
                     cdr.encode_joint_states(js_log - base, ("a",), np.zeros((2001, 1)), np.zeros((2001, 1)),
                                             np.zeros((2001, 1)))),
        write.Stream("/diagnostics", cdr.DIAGNOSTIC_ARRAY, base + np.array([500, 1000, 1500], np.int64) * ms,
                     [cdr.encode_diagnostic_array(0, [(0, "x", "ok", "", {})])] * 3),
        write.Stream("/synchro/shift_force", cdr.FLOAT64, base + np.arange(101, dtype=np.int64) * 2 * ms,
                     cdr.encode_float64s(np.zeros(101))),
    ]

    if layout == "indexed":
        path = write.write_bag(tmp_path / "b", streams, chunk_size=4096)
    else:
        path = _write_raw_mcap(tmp_path / "b.mcap", SimpleNamespace(streams=streams), chunk_size=4096,
                               index_types=IndexType.NONE)
    d = info.describe(open_bag(path))
    rates = {t["topic"]: t["rate_hz"] for t in d["topics"]}
    assert d["duration_s"] == pytest.approx(2.0)
    assert rates["/synchro/joint_states"] == pytest.approx(1000.0)
    assert rates["/diagnostics"] == pytest.approx(2 / 1.0)
    assert rates["/synchro/shift_force"] == pytest.approx(500.0)
