"""Bad input to synchro-bag: one clear line naming the file and the problem, exit code 2,
no traceback, and the other bags of a batch still analysed."""
from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys

import numpy as np
import pytest

from synchro_sim import Params, profiles

from synchro_bag import write
from synchro_msgs_py.bag import cdr
from synchro_msgs_py.bag.reader import BagError, open_bag
from synchro_bag.run import load_run
from synchro_bag import batch, cli, metrics, report
import warnings
from synchro_msgs_py.joints import JOINT_NAMES


def synchro_bag(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "synchro_bag", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    rec = write.record_lockstep(Params(), profiles.parse_profile("ramp:rate=4000,max=400"), t_end=0.5,
                                profile_spec="ramp", run="good")
    path = tmp_path_factory.mktemp("good") / "good"
    # small chunks so that a cut in the middle leaves complete chunks before it
    write.write_bag(path, rec.streams, rec.manifest, chunk_size=16 * 1024)
    return path


def _mcap(bag):
    return next(bag.glob("*.mcap"))


def _copy(good, tmp_path, name):
    dst = tmp_path / name
    shutil.copytree(good, dst)
    old = _mcap(dst)
    old.rename(dst / f"{name}_0.mcap")
    meta = dst / "metadata.yaml"
    meta.write_text(meta.read_text().replace(old.name, f"{name}_0.mcap"))
    return dst


def _check_one_error(res, path, words):
    assert res.returncode == 2, (res.stdout, res.stderr)
    assert "Traceback" not in res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("synchro-bag: error:")]
    assert len(lines) == 1, res.stderr
    assert str(path) in lines[0]
    for w in words:
        assert w in lines[0], lines[0]


def _single_topic_bag(path, topic, msgtype, payloads):
    stream = write.Stream(topic, msgtype, np.arange(len(payloads), dtype=np.int64) * 1_000_000 + 10**18, payloads)
    write.write_bag(path, [stream], writer="rosbags")
    return path


def test_missing_bag(tmp_path):
    p = tmp_path / "nope"
    _check_one_error(synchro_bag("analyze", p), p, ["no such file"])
    _check_one_error(synchro_bag("info", p), p, ["no such file"])


def test_not_an_mcap_file(tmp_path):
    p = tmp_path / "junk.mcap"
    p.write_bytes(b"this is not a bag\n" * 10)
    _check_one_error(synchro_bag("analyze", p), p, ["not an MCAP file"])


def test_empty_directory(tmp_path):
    d = tmp_path / "empty"
    d.mkdir()
    _check_one_error(synchro_bag("analyze", d), d, ["no bag"])


def test_truncated_bag_then_recover(good, tmp_path):
    bag = _copy(good, tmp_path, "cut")
    f = _mcap(bag)
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    (bag / "metadata.yaml").unlink()  # as a killed recorder leaves it
    _check_one_error(synchro_bag("analyze", bag), f, ["truncated", "recover"])
    res = synchro_bag("recover", bag)
    assert res.returncode == 0, res.stderr
    assert "recovered" in res.stdout
    res = synchro_bag("info", bag)
    assert res.returncode == 0, res.stderr
    run = load_run(bag)
    full = load_run(good)
    assert 0 < len(run.t) < len(full.t)
    n = len(run.t)
    assert np.array_equal(run.q, full.q[:n])  # what was kept is exact
    # recovering a complete bag is refused with a clear message
    _check_one_error(synchro_bag("recover", good), good, ["complete"])


def test_corrupt_chunk(good, tmp_path):
    bag = _copy(good, tmp_path, "flip")
    f = _mcap(bag)
    data = bytearray(f.read_bytes())
    mid = len(data) // 3
    data[mid:mid + 64] = bytes(64)  # zeros in the middle of a chunk's messages
    f.write_bytes(bytes(data))
    res = synchro_bag("analyze", bag)
    _check_one_error(res, f, ["corrupt"])


def test_bag_without_our_topics(tmp_path):
    p = _single_topic_bag(tmp_path / "chatter", "/chatter", cdr.STRING,
                          [cdr.encode_string(f"hello {i}") for i in range(5)])
    _check_one_error(synchro_bag("analyze", p), p, ["not a synchronizer run", "joint_states"])
    # info still works on any bag
    res = synchro_bag("info", p)
    assert res.returncode == 0 and "/chatter" in res.stdout


def test_topic_of_unexpected_type(tmp_path):
    p = tmp_path / "wrongtype"
    streams = [
        write.Stream("/synchro/joint_states", cdr.FLOAT64, np.array([1, 2], np.int64) + 10**18,
                     [cdr.encode_float64(1.0), cdr.encode_float64(2.0)]),
        write.Stream("/synchro/shift_force", cdr.FLOAT64, np.array([1, 2], np.int64) + 10**18,
                     [cdr.encode_float64(1.0), cdr.encode_float64(2.0)]),
    ]
    write.write_bag(p, streams, writer="rosbags")
    _check_one_error(synchro_bag("analyze", p), p,
                     ["/synchro/joint_states", "std_msgs/msg/Float64", "sensor_msgs/msg/JointState"])


def test_message_that_does_not_decode(good, tmp_path):
    rec = write.record_lockstep(Params(), profiles.parse_profile("step:force=300"), t_end=0.05)
    streams = []
    for s in rec.streams:
        if s.topic.endswith("joint_states"):
            rows = [r.tobytes() for r in s.payloads]
            rows[3] = rows[3][:30]  # cut inside the name sequence
            s = write.Stream(s.topic, s.msgtype, s.log_ns, rows)
        streams.append(s)
    p = tmp_path / "badmsg"
    write.write_bag(p, streams, rec.manifest)
    with pytest.raises(BagError, match="does not decode"):
        load_run(p)
    _check_one_error(synchro_bag("analyze", p), p, ["joint_states", "does not decode"])


def test_batch_keeps_going(good, tmp_path):
    missing = tmp_path / "missing"
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 50)
    js = tmp_path / "out.json"
    res = synchro_bag("analyze", missing, good, junk, "--json", js)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("synchro-bag: error:")]
    assert len(errors) == 2
    assert any(str(missing) in e for e in errors) and any(str(junk) in e for e in errors)
    data = json.loads(js.read_text())
    assert [d["bag"] for d in data] == [str(good)]
    assert "good" in res.stdout  # the table has the good run


def test_python_api_raises_bag_error(tmp_path):
    with pytest.raises(BagError) as ei:
        open_bag(tmp_path / "none")
    assert str(tmp_path / "none") in str(ei.value)


def _single_mcap(tmp_path, name, spec, t_end=0.3):
    rec = write.record_lockstep(Params(), profiles.parse_profile(spec), t_end=t_end, profile_spec=spec, run=name)
    d = write.write_bag(tmp_path / f"w_{name}", rec.streams, rec.manifest)
    return _mcap(d), rec


def test_bare_mcap_files_in_one_folder_are_separate_runs(tmp_path):

    a, rec_a = _single_mcap(tmp_path, "a", "step:force=300", 0.2)
    b, rec_b = _single_mcap(tmp_path, "b", "ramp:rate=4000,max=400", 0.3)
    folder = tmp_path / "loose"
    folder.mkdir()
    shutil.copy(a, folder / "run_a.mcap")
    shutil.copy(b, folder / "run_b.mcap")
    assert not batch.is_bag(folder)
    assert batch.expand([folder]) == [folder / "run_a.mcap", folder / "run_b.mcap"]
    outs = batch.analyze([folder])
    assert [o.error for o in outs] == [None, None]
    assert [o.metrics["run"] for o in outs] == ["a", "b"]
    assert [o.metrics["messages"]["state"] for o in outs] == [len(rec_a.t), len(rec_b.t)]
    # the folder itself is not one bag
    with pytest.raises(BagError, match="2 .mcap files and no metadata.yaml"):
        open_bag(folder)
    # a folder with one bare .mcap (a killed recorder's) is one bag
    single = tmp_path / "single"
    single.mkdir()
    shutil.copy(a, single / "x.mcap")
    assert batch.is_bag(single) and batch.expand([single]) == [single]


def _split_bag(tmp_path, rec, cut):
    """The recording as a rosbag2 bag split over two files at log time ``cut``."""
    parts = []
    for i, keep in enumerate((lambda t: t < cut, lambda t: t >= cut)):
        streams = []
        for s in rec.streams:
            sel = np.nonzero(keep(s.log_ns))[0]
            rows = [s.payload(int(j)) for j in sel]
            streams.append(write.Stream(s.topic, s.msgtype, s.log_ns[sel], rows))
        parts.append(_mcap(write.write_bag(tmp_path / f"part{i}", streams, rec.manifest)))
    bag = tmp_path / "split"
    bag.mkdir()
    names = []
    for i, f in enumerate(parts):
        names.append(f"split_{i}.mcap")
        shutil.copy(f, bag / names[-1])
    meta = (parts[0].parent / "metadata.yaml").read_text().replace(
        f"relative_file_paths:\n    - {parts[0].name}", "relative_file_paths:\n" + "".join(f"    - {n}\n" for n in names).rstrip("\n"))
    assert names[1] in meta
    (bag / "metadata.yaml").write_text(meta)
    return bag


def test_split_bag_is_one_run_and_a_missing_part_is_an_error(tmp_path):

    rec = write.record_lockstep(Params(), profiles.parse_profile("ramp:rate=4000,max=400"), t_end=0.3)
    js = rec.streams[0]
    bag = _split_bag(tmp_path, rec, int(js.log_ns[len(js) // 2]))
    assert batch.expand([tmp_path / "split"]) == [bag]
    run = load_run(bag)
    assert len(run.t) == len(rec.t) and np.array_equal(run.q, rec.q)
    assert np.array_equal(run.force_cmd, rec.forces)
    (bag / "split_1.mcap").unlink()
    with pytest.raises(BagError, match="split_1.mcap, which does not exist"):
        open_bag(bag)
    _check_one_error(synchro_bag("analyze", bag), bag, ["split_1.mcap", "does not exist"])


def test_internal_vector_that_changes_size_is_bad_input(tmp_path, good):

    rec = write.record_lockstep(Params(), profiles.parse_profile("ramp:rate=4000,max=400"), t_end=0.1)
    streams = []
    half = len(rec.t) // 2
    for s in rec.streams:
        if s.topic.endswith("/internal"):
            vals = [cdr.decode_float64_multi_array(s.payload(i))["data"] for i in range(len(s))]
            # one more value from the middle on: the two files of the split bag differ in size
            payloads = [cdr.encode_float64_multi_array(v if i < half else np.append(v, 0.0))
                        for i, v in enumerate(vals)]
            s = write.Stream(s.topic, s.msgtype, s.log_ns, payloads)
        streams.append(s)
    rec.streams = streams
    internal = next(s for s in streams if s.topic.endswith("/internal"))
    bag = _split_bag(tmp_path, rec, int(internal.log_ns[half]))  # each file holds one size only
    with pytest.raises(BagError, match="internal: field data changes size between messages"):
        load_run(bag)
    # the decoder itself says so, rather than numpy
    dec = cdr.MultiArrayDecoder()
    parts = [dec.decode(np.frombuffer(cdr.encode_float64_multi_array(np.zeros(k)), np.uint8)[None, :])
             for k in (3, 4)]
    with pytest.raises(cdr.CdrError, match="changes size"):
        dec.finish(parts)
    res = synchro_bag("analyze", bag, good)
    _check_one_error(res, bag, ["changes size"])
    assert "good" in res.stdout
    assert [o.error is None for o in batch.analyze([bag, good])] == [False, True]


def test_unexpected_exception_is_one_line_per_bag(tmp_path, good, monkeypatch, capsys):
    """A failure that is not a BagError (a bug, or input nobody foresaw) names the bag, says
    'internal error' and lets the batch go on; the exit code is 2."""

    other = tmp_path / "other"
    shutil.copytree(good, other)
    real = metrics.compute

    def compute(run, *a, **kw):
        if run.bag == str(other):
            raise ValueError("all the input arrays must have same number of dimensions")
        return real(run, *a, **kw)

    monkeypatch.setattr(metrics, "compute", compute)
    outs = batch.analyze([good, other])
    assert outs[0].error is None and outs[0].metrics["run"] == "good"
    assert outs[1].error == f"{other}: internal error: ValueError: all the input arrays must have same number " \
                            f"of dimensions"
    assert cli.main(["analyze", str(good), str(other), "--json", str(tmp_path / "m.json")]) == 2
    err = capsys.readouterr().err
    assert f"synchro-bag: error: {other}: internal error: ValueError" in err and "Traceback" not in err
    assert [d["bag"] for d in json.loads((tmp_path / "m.json").read_text())] == [str(good)]
    camp = tmp_path / "camp"
    camp.mkdir()
    shutil.copytree(good, camp / "good")
    shutil.copytree(good, camp / "bad")
    bad = camp / "bad"

    def compute2(run, *a, **kw):
        if run.bag == str(bad):
            raise IndexError("index 5 is out of bounds")
        return real(run, *a, **kw)

    monkeypatch.setattr(metrics, "compute", compute2)
    res = report.build(camp, tmp_path / "r.html")
    assert res.runs == [str(camp / "good")]
    assert res.errors == [f"{bad}: internal error: IndexError: index 5 is out of bounds"]
    assert "internal error" in (tmp_path / "r.html").read_text()
    assert cli.main(["report", str(camp), "-o", str(tmp_path / "r2.html")]) == 2


def test_analyze_without_speeds_or_internal_warns_nothing(tmp_path):
    """Positions only (no velocity, no effort) and no internal topic: the speed metrics are
    unknown (None in the JSON), and numpy's 'All-NaN slice' warning does not reach the user."""


    n = 50
    log = 10**18 + np.arange(n, dtype=np.int64) * 10**6
    msgs = [cdr.encode_joint_state(i * 10**6, JOINT_NAMES, np.full(5, i * 1e-4)) for i in range(n)]
    streams = [write.Stream("/synchro/joint_states", cdr.JOINT_STATE, log, msgs),
               write.Stream("/synchro/shift_force", cdr.FLOAT64, log + 5, [cdr.encode_float64(100.0)] * n)]
    p = tmp_path / "bare"
    write.write_bag(p, streams, writer="rosbags")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        m = metrics.compute(load_run(p))
    assert math.isnan(m["max_slip"]) and m["peak_force"] == 100.0
    js = tmp_path / "m.json"
    res = synchro_bag("analyze", p, "--json", js)
    assert res.returncode == 0, res.stderr
    assert "Warning" not in res.stderr and "All-NaN" not in res.stderr
    assert json.loads(js.read_text())[0]["max_slip"] is None
