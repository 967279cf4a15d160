"""rosbag2 sqlite3 bags: one of our MCAP bags converted with ``rosbags-convert``, then
``info``, ``analyze``, ``plot`` and ``replay`` on it.

The conversion loses the run manifest, so ``replay`` must refuse in one line that asks
for ``--params``, and pass with the parameters the run was made with (``mu_cone=0.12``,
not the default). Expectations come from the MCAP original, read by the MCAP path,
and from rosbags' own deserializer.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from synchro_sim import Params, profiles
from synchro_sim.params import specs_yaml

from synchro_bag import cli, metrics, write
from synchro_bag.run import load_run
from synchro_msgs_py.bag.reader import BagError, open_bag
from synchro_msgs_py.joints import JOINT_NAMES

PROFILE = "ramp:rate=4000,max=400"


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("sqlite")
    rec = write.record_lockstep(Params(mu_cone=0.12), profiles.parse_profile(PROFILE), t_end=0.4,
                                profile_spec=PROFILE, run="mu012")
    src = root / "mu012"
    write.write_bag(src, rec.streams, rec.manifest, chunk_size=16 * 1024)
    dst = root / "mu012_sqlite"
    convert = Path(sys.executable).with_name("rosbags-convert")
    res = subprocess.run([str(convert), "--src", str(src), "--dst", str(dst), "--dst-storage", "sqlite3"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return src, dst


def _one_error(err: str, path) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1, err
    assert str(path) in lines[0]
    return lines[0]


def test_converted_bag_is_sqlite3_without_the_manifest(bags):
    _src, dst = bags
    assert list(dst.glob("*.db3")) and not list(dst.glob("*.mcap"))
    assert "storage_identifier: sqlite3" in (dst / "metadata.yaml").read_text()
    with open_bag(dst) as bag:
        assert bag.manifest() == ({}, {})


def test_topics_and_messages_match_the_original_and_rosbags(bags):
    src, dst = bags
    with open_bag(src) as a, open_bag(dst) as b:
        assert {t: (i.msgtype, i.count) for t, i in a.topics.items()} == \
               {t: (i.msgtype, i.count) for t, i in b.topics.items()}
        assert (a.start_ns, a.end_ns) == (b.start_ns, b.end_ns)
        assert a.topic_span("/synchro/joint_states") == b.topic_span("/synchro/joint_states")
        raw_a, raw_b = a.iter_raw(), b.iter_raw()
    assert [(m.topic, m.log_time, m.data) for m in raw_a] == [(m.topic, m.log_time, m.data) for m in raw_b]
    # rosbags' deserializer reading the sqlite3 bag agrees with our decoder on it
    run = load_run(dst)
    store = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([dst], default_typestore=store) as r:
        conns = [c for c in r.connections if c.topic == "/synchro/joint_states"]
        pos = [r.deserialize(raw, c.msgtype).position for c, _t, raw in r.messages(connections=conns)]
        names = None
        for c, _t, raw in r.messages(connections=conns):
            names = r.deserialize(raw, c.msgtype).name
            break
    order = [list(names).index(n) for n in JOINT_NAMES]
    np.testing.assert_array_equal(run.q, np.array(pos)[:, order])


def test_load_run_and_metrics_equal_the_mcap_original(bags):
    src, dst = bags
    a, b = load_run(src), load_run(dst)
    for key in ("t", "q", "qd", "effort", "t_cmd", "force_cmd"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    assert a.internal.keys() == b.internal.keys()
    for k in a.internal:
        np.testing.assert_array_equal(a.internal[k], b.internal[k], err_msg=k)
    assert a.phase == b.phase
    ma, mb = metrics.compute(a), metrics.compute(b)
    # the phase source may differ (the converted bag records no parameters to re-simulate
    # with); the run's own quantities do not
    for k in ("peak_force", "mean_force", "peak_force_applied", "friction_work", "max_slip", "t_sync",
              "t_engaged"):
        assert ma[k] == mb[k], k


def test_cli_info_analyze_plot(bags, tmp_path, capsys):
    src, dst = bags
    assert cli.main(["info", "--json", str(dst)]) == 0
    d = json.loads(capsys.readouterr().out)[0]
    with open_bag(src) as a:
        want = {t: i.count for t, i in a.topics.items()}
    assert {t["topic"]: t["count"] for t in d["topics"]} == want
    assert d["manifest"] == {}
    assert d["files"] == [str(f) for f in dst.glob("*.db3")]
    out = tmp_path / "m.json"
    assert cli.main(["analyze", str(dst), "--json", str(out), "-q"]) == 0, capsys.readouterr().err
    rows = json.loads(out.read_text())
    assert len(rows) == 1 and rows[0]["peak_force"] == pytest.approx(400.0)
    png = tmp_path / "fig.png"
    assert cli.main(["plot", str(dst), "-o", str(png)]) == 0, capsys.readouterr().err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_replay_without_manifest_is_refused_with_the_params_hint(bags, capsys):
    _src, dst = bags
    assert cli.main(["replay", str(dst)]) == 2
    cap = capsys.readouterr()
    line = _one_error(cap.err, dst)
    assert "no run manifest" in line and "--params FILE" in line
    assert "DEVIATES" not in cap.out and "ok" not in cap.out


def test_replay_with_params_uses_them(bags, tmp_path, capsys):
    _src, dst = bags
    good = tmp_path / "mu.yaml"
    good.write_text(Params(mu_cone=0.12).to_yaml())
    assert cli.main(["replay", str(dst), "--params", str(good)]) == 0
    out = capsys.readouterr().out
    assert "-> ok" in out
    # the defaults are not what this run was made with: the same replay with them deviates
    defaults = tmp_path / "defaults.yaml"
    defaults.write_text(Params().to_yaml())
    assert cli.main(["replay", str(dst), "--params", str(defaults)]) == 1
    assert "DEVIATES" in capsys.readouterr().out
    # the table `synchro-sim params` prints, with mu_cone's default edited
    table = tmp_path / "table.yaml"
    text = specs_yaml()
    i = text.index("mu_cone:")
    j = text.index("default:", i)
    k = text.index("\n", j)
    table.write_text(text[:j] + "default: 0.12" + text[k:])
    assert cli.main(["replay", str(dst), "--params", str(table)]) == 0
    assert "-> ok" in capsys.readouterr().out


def test_replay_with_a_bad_params_file_is_one_line(bags, tmp_path, capsys):
    _src, dst = bags
    bad = tmp_path / "bad.yaml"
    bad.write_text("mu_cone: [1\n")
    assert cli.main(["replay", str(dst), "--params", str(bad)]) == 2
    _one_error(capsys.readouterr().err, bad)
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text("mu_konus: 0.1\n")
    assert cli.main(["replay", str(dst), "--params", str(unknown)]) == 2
    _one_error(capsys.readouterr().err, unknown)


def test_replay_uses_recorded_node_parameters(tmp_path, capsys):
    """A manifest with the node's parameters (ROS form, with non-model keys) and no ``parameters``."""
    rec = write.record_lockstep(Params(mu_cone=0.12), profiles.parse_profile(PROFILE), t_end=0.3,
                                profile_spec=PROFILE, run="node")
    man = {k: v for k, v in rec.manifest.items() if k != "parameters"}
    man["node_parameters"] = {"ros__parameters": {"mode": "lockstep", "publish_rate": 1000.0,
                                                  **Params(mu_cone=0.12).to_dict()}}
    node = tmp_path / "node"
    write.write_bag(node, rec.streams, man)
    assert cli.main(["replay", str(node)]) == 0
    assert "-> ok" in capsys.readouterr().out
    # the same bag whose manifest records no parameters at all is refused
    bare = tmp_path / "bare"
    write.write_bag(bare, rec.streams, {k: v for k, v in rec.manifest.items() if k != "parameters"})
    assert cli.main(["replay", str(bare)]) == 2
    line = _one_error(capsys.readouterr().err, bare)
    assert "without the model parameters" in line and "--params" in line


def test_sqlite_bag_with_a_missing_db3_is_refused(bags, tmp_path):
    _src, dst = bags
    broken = tmp_path / "broken"
    shutil.copytree(dst, broken)
    for f in broken.glob("*.db3"):
        f.unlink()
    with pytest.raises(BagError, match="which does not exist"):
        open_bag(broken)


def test_a_bare_db3_file_names_its_directory(bags):
    _src, dst = bags
    db3 = next(dst.glob("*.db3"))
    with pytest.raises(BagError, match="name the directory") as exc:
        open_bag(db3)
    assert str(db3) in str(exc.value)
