"""Resource limits, unwritable outputs, non-finite results, option ranges, short messages, sockets.

Every case runs a real entry point with a hostile or broken input and checks
the exit code, that stderr is exactly one line saying what is wrong (and
naming the file), and that no file is left behind: no output, no partial
output, no temporary file.
"""
from __future__ import annotations

import csv
import json
import math
import os
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosutil import Domain, NodeProcess, RosClient, start_sim_node, wait_until

from synchro_sim import Params, profiles
from synchro_sim import cli as sim_cli
from synchro_sim.outputs import OutputFiles, check_output, dumps_json
from synchro_sim.studies import StudyResult
from synchro_sim.yamlio import MAX_ALIASES, MAX_YAML_BYTES, load_yaml, parse_number
from synchro_bag.cli import main
from synchro_controller.campaign import CampaignError, load_campaign
import signal
from synchro_sim_node.params_ros import NODE_BY_NAME
from synchro_sim import simulate
from synchro_bag import write
from sensor_msgs.msg import JointState
from synchro_msgs_py.qos import qos_profile
from synchro_msgs_py.discovery import DISCOVERY_ENV, LOCALHOST_PROFILE, default_to_localhost


# --------------------------------------------------------------------------- helpers
def _one_error_line(stderr: str, prefix: str) -> str:
    assert "Traceback" not in stderr, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, stderr[:2000]
    assert lines[0].startswith(prefix), lines[0]
    return lines[0]


def _sim(argv, capsys) -> tuple[int, str, str]:
    rc = sim_cli.main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _bag(argv, capsys) -> tuple[int, str, str]:

    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _files(d: Path) -> list[str]:
    return sorted(str(p.relative_to(d)) for p in d.rglob("*"))


def _laughs(levels: int = 9, width: int = 9, indent: str = "") -> list[str]:
    """A billion-laughs alias tree: ``width ** levels`` leaves from a few hundred bytes."""
    lines = [f"{indent}l0: &l0 [" + ", ".join(["lol"] * width) + "]"]
    for i in range(1, levels):
        lines.append(f"{indent}l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * width) + "]")
    return lines


def bomb_params(path: Path) -> Path:
    """The reported file: the tree under a real key of a plain params file."""
    lines = _laughs()
    lines.append("sleeve_mass: [*l8, *l8]")
    path.write_text("\n".join(lines) + "\n")
    return path


# --------------------------------------------------------------------------- 1. YAML limits
def test_alias_bomb_params_file_refused_in_one_short_line(tmp_path, capsys):
    f = bomb_params(tmp_path / "bomb.yaml")
    assert f.stat().st_size < 1000
    rc, out, err = _sim(["run", "--params", f, "--json", tmp_path / "o.json"], capsys)
    assert rc == 2 and out == ""
    line = _one_error_line(err, "synchro-sim: error:")
    assert str(f) in line and "aliases" in line and len(line) < 300
    assert _files(tmp_path) == ["bomb.yaml"]


def test_alias_expansion_refused_even_with_few_aliases(tmp_path):
    # 2 aliases per level: far below the alias limit, but 2**40 nodes once expanded
    lines = ["a0: &a0 [x, x]"] + [f"a{i}: &a{i} [*a{i - 1}, *a{i - 1}]" for i in range(1, 40)]
    assert 2 * 39 <= MAX_ALIASES
    f = tmp_path / "doubling.yaml"
    f.write_text("\n".join(lines))
    with pytest.raises(ValueError, match="expands to more than"):
        load_yaml(f)


def test_recursive_alias_refused(tmp_path):
    f = tmp_path / "rec.yaml"
    f.write_text("sleeve_mass: &x [1, *x]\n")
    with pytest.raises(ValueError, match="recursive alias") as ei:
        Params.from_yaml(f)
    assert str(f) in str(ei.value)


def test_ordinary_anchors_still_load(tmp_path):
    f = tmp_path / "ok.yaml"
    f.write_text("base: &b {mu_cone: 0.15}\nother: {<<: *b, ring_mass: 0.4}\n")
    assert load_yaml(f) == {"base": {"mu_cone": 0.15}, "other": {"mu_cone": 0.15, "ring_mass": 0.4}}


def test_oversized_params_file_refused(tmp_path, capsys):
    f = tmp_path / "big.yaml"
    f.write_text("# " + "x" * MAX_YAML_BYTES + "\nmu_cone: 0.1\n")
    rc, out, err = _sim(["run", "--params", f], capsys)
    assert rc == 2 and out == ""
    line = _one_error_line(err, "synchro-sim: error:")
    assert str(f) in line and "larger than the limit" in line


def test_huge_value_is_quoted_short(tmp_path, capsys):
    f = tmp_path / "long.yaml"
    f.write_text("sleeve_mass: " + "9" * 4000 + "x\n")
    rc, _out, err = _sim(["run", "--params", f], capsys)
    assert rc == 2
    line = _one_error_line(err, "synchro-sim: error:")
    assert "expected a number" in line and len(line) < len(str(f)) + 200


def test_alias_bomb_campaign_file_refused(tmp_path):

    f = tmp_path / "c.yaml"
    f.write_text("campaign: bomb\n" + "\n".join(_laughs(indent="")) + "\nruns: [*l8]\n")
    with pytest.raises(CampaignError) as ei:
        load_campaign(f)
    msg = str(ei.value)
    assert msg.startswith(f"{f}: ") and "aliases" in msg and "\n" not in msg and len(msg) < 300


def test_alias_bomb_node_params_file_refused_before_rcl(tmp_path):
    lines = ["/**:", "  ros__parameters:"] + _laughs(indent="    ") + ["    sleeve_mass: [*l8]"]
    f = tmp_path / "node.yaml"
    f.write_text("\n".join(lines) + "\n")
    with Domain() as d:
        proc = subprocess.run([sys.executable, "-m", "synchro_sim_node", "--ros-args", "--params-file", str(f)],
                              capture_output=True, text=True, timeout=60, env=d.env())
    assert proc.returncode == 2
    line = _one_error_line(proc.stderr, "synchro-node:")
    assert str(f) in line and "alias" in line


# --------------------------------------------------------------------------- 7. one-line messages
@pytest.mark.parametrize("text", [
    "mu_cone: 0.1\nring_mass: 0.4\n  cone_angle: 0.1\n",
    "mu_cone: [0.1, 0.2\nring_mass: 0.4\n",
    "mu_cone: 0.1\n\tring_mass: 0.4\n",
])
def test_yaml_syntax_error_is_one_line_with_file_line_column(tmp_path, capsys, text):
    f = tmp_path / "syntax.yaml"
    f.write_text(text)
    # expectation from PyYAML's pure-Python parser (the loader uses libyaml when present)
    with pytest.raises(yaml.MarkedYAMLError) as ei:
        yaml.load(text, Loader=yaml.SafeLoader)  # noqa: S506 - SafeLoader
    mark = ei.value.problem_mark
    rc, out, err = _sim(["run", "--params", f], capsys)
    assert rc == 2 and out == ""
    line = _one_error_line(err, "synchro-sim: error:")
    assert f"{f}:{mark.line + 1}:{mark.column + 1}: parameter file is not valid YAML" in line


def test_binary_params_file_names_the_file(tmp_path, capsys):
    f = tmp_path / "params.bin"
    f.write_bytes(bytes(range(256)) * 8)
    rc, out, err = _sim(["run", "--params", f], capsys)
    assert rc == 2 and out == ""
    line = _one_error_line(err, "synchro-sim: error:")
    assert str(f) in line and "binary" in line


def test_params_file_with_nul_bytes_names_the_file(tmp_path, capsys):
    f = tmp_path / "nul.yaml"
    f.write_bytes(b"mu_cone: 0.1\x00\n")
    rc, _out, err = _sim(["run", "--params", f], capsys)
    assert rc == 2
    assert str(f) in _one_error_line(err, "synchro-sim: error:")


def test_random_bytes_profile_table_names_the_file(tmp_path, capsys):
    f = tmp_path / "table.csv"
    f.write_bytes(np.random.default_rng(13).integers(0, 256, 4096, dtype=np.uint8).tobytes())
    rc, out, err = _sim(["run", "--profile", f"table:{f}"], capsys)
    assert rc == 2 and out == ""
    assert str(f) in _one_error_line(err, "synchro-sim: error:")


# --------------------------------------------------------------------------- 3. outputs
UNWRITABLE = {
    "missing directory": lambda tmp: tmp / "no" / "such" / "dir" / "x.{ext}",
    "kernel file system": lambda tmp: Path("/proc/x.{ext}"),
    "a directory": lambda tmp: tmp,
    "a device": lambda tmp: Path("/dev/full"),
}


@pytest.mark.parametrize("option,ext", [("--json", "json"), ("--csv", "csv"), ("--plot", "png")])
@pytest.mark.parametrize("where", sorted(UNWRITABLE))
def test_run_unwritable_output_refused_before_any_work(tmp_path, capsys, option, ext, where):
    target = str(UNWRITABLE[where](tmp_path)).format(ext=ext)
    ok = tmp_path / "ok.json"
    argv = ["run", option, target] + ([] if option == "--json" else ["--json", ok])
    rc, out, err = _sim(argv, capsys)
    assert rc == 2
    assert out == ""  # refused before simulating: no phase table
    line = _one_error_line(err, "synchro-sim: error:")
    assert option in line and target in line
    assert _files(tmp_path) == []  # no ok.json, no temp file
    assert Path("/dev/full").exists() and not Path("/dev/full").is_file()


def test_run_into_read_only_directory_refused(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        probe = ro / "probe"
        try:
            probe.write_text("")
        except PermissionError:
            pass
        else:
            probe.unlink()
            pytest.skip("this user can write into a mode-555 directory (root)")
        rc, out, err = _sim(["run", "--json", ro / "x.json"], capsys)
        assert rc == 2 and out == ""
        assert "Permission denied" in _one_error_line(err, "synchro-sim: error:")
        assert _files(ro) == []
    finally:
        ro.chmod(0o755)


def test_same_file_named_twice_refused(tmp_path, capsys):
    rc, out, err = _sim(["run", "--json", tmp_path / "a.out", "--csv", tmp_path / "a.out"], capsys)
    assert rc == 2 and out == ""
    assert "same file" in _one_error_line(err, "synchro-sim: error:")
    assert _files(tmp_path) == []


def test_unsupported_plot_format_refused(tmp_path, capsys):
    rc, out, err = _sim(["run", "--plot", tmp_path / "x.xyz"], capsys)
    assert rc == 2 and out == ""
    assert "unsupported file type" in _one_error_line(err, "synchro-sim: error:")


def _limited_fsize(limit: int):
    def preexec():

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # write() then fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return preexec


def test_write_error_mid_run_leaves_no_file(tmp_path):
    """A real write failure (file size limit) on the second output: nothing is left, not even the first."""
    j, c = tmp_path / "run.json", tmp_path / "run.csv"
    limit = 64 * 1024  # the JSON fits, the CSV (one row per tick) does not
    proc = subprocess.run([sys.executable, "-m", "synchro_sim.cli", "run", "--json", str(j), "--csv", str(c)],
                          capture_output=True, text=True, timeout=300, preexec_fn=_limited_fsize(limit))
    assert proc.returncode == 2, proc.stderr
    line = _one_error_line(proc.stderr, "synchro-sim: error:")
    assert str(c) in line and os.strerror(27) in line  # EFBIG
    assert _files(tmp_path) == []


def test_output_files_roll_back_on_any_exception(tmp_path):
    first, second = tmp_path / "new" / "a.txt", tmp_path / "new" / "b.txt"
    with pytest.raises(KeyboardInterrupt), OutputFiles() as out:
        out.write_text(first, "a")
        out.write_with(second, lambda p: p.write_text("partial"))
        raise KeyboardInterrupt
    assert _files(tmp_path) == []  # created directory removed too
    with OutputFiles() as out:
        out.write_text(first, "a")
    assert first.read_text() == "a" and _files(tmp_path) == ["new", "new/a.txt"]
    assert (first.stat().st_mode & 0o777) == 0o666 & ~_umask()


def _umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


def test_output_check_keeps_a_symlink_and_replaces_its_target(tmp_path):
    real = tmp_path / "real.json"
    real.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(real)
    target = check_output(link, "--json")
    with OutputFiles() as out:
        out.write_text(target, "new")
    assert link.is_symlink() and real.read_text() == "new"


@pytest.mark.parametrize("out_dir", ["/proc/x", "FILE"])
def test_sweep_unwritable_out_refused(tmp_path, capsys, out_dir):
    if out_dir == "FILE":
        out_dir = tmp_path / "a_file"
        out_dir.write_text("")
    rc, out, err = _sim(["sweep", "cone", "--out", out_dir], capsys)
    assert rc == 2 and out == ""
    assert "--out" in _one_error_line(err, "synchro-sim: error:")
    assert _files(tmp_path) == ([] if out_dir == "/proc/x" else ["a_file"])


# --------------------------------------------------------------------------- 5. option ranges
@pytest.mark.parametrize("option,value", [("--samples", -1), ("--samples", 0), ("--jobs", 0), ("--jobs", -5),
                                          ("--seed", -1)])
def test_sweep_option_ranges(tmp_path, capsys, option, value):
    out_dir = tmp_path / "studies"
    rc, out, err = _sim(["sweep", "frequency", "--out", out_dir, option, value], capsys)
    assert rc == 2 and out == ""
    line = _one_error_line(err, "synchro-sim: error:")
    assert f"{option} {value} is out of range" in line
    assert _files(tmp_path) == []


@pytest.mark.parametrize("argv,words", [
    (["--t-end", "-1"], "--t-end -1.0 s is out of range"),
    (["--t-end", "nan"], "--t-end nan s is out of range"),
    (["--t-end", "1e300"], "out of range"),
    (["--t-end", "500", "--rate", "1e5"], "ticks; the limit is"),
])
def test_run_time_and_tick_limits(tmp_path, capsys, argv, words):
    rc, out, err = _sim(["run", *argv, "--json", tmp_path / "x.json"], capsys)
    assert rc == 2 and out == ""
    assert words in _one_error_line(err, "synchro-sim: error:")
    assert _files(tmp_path) == []
    assert 500 * 1e5 > sim_cli.MAX_TICKS


# --------------------------------------------------------------------------- 6. number syntax
@pytest.mark.parametrize("text,value", [
    ("2e0", 2.0), ("2E0", 2.0), ("2.", 2.0), ("2.0", 2.0), ("+2", 2.0), (" 2 ", 2.0), (".5e1", 5.0),
    ("1_5e-1", 1.5), ("2.5e+0", 2.5), ("0x2", 2.0), ("0o2", 2.0), ("0b10", 2.0), ("1:30", 90.0),
    ("3", 3.0),
])
def test_set_accepts_every_python_and_yaml_float_syntax(text, value):
    p = sim_cli._load_params(sim_cli.build_parser().parse_args(["run", "--set", f"sleeve_mass={text}"]))
    assert p.sleeve_mass == value


@pytest.mark.parametrize("text", ["abc", "true", "yes", "1e", "0x", "2e0e0", "1,5", "[2]", ""])
def test_set_refuses_non_numbers(capsys, text):
    rc, out, err = _sim(["run", "--set", f"sleeve_mass={text}"], capsys)
    assert rc == 2 and out == ""
    assert "expected a number" in _one_error_line(err, "synchro-sim: error:")


@pytest.mark.parametrize("text", ["nan", ".nan", "inf", "-.inf", "1e999"])
def test_set_refuses_non_finite_numbers_as_out_of_range(capsys, text):
    assert math.isnan(parse_number(text)) or math.isinf(parse_number(text))
    rc, _out, err = _sim(["run", "--set", f"sleeve_mass={text}"], capsys)
    assert rc == 2
    assert "out of range" in _one_error_line(err, "synchro-sim: error:")


# --------------------------------------------------------------------------- 4. bounded, finite outputs
@pytest.mark.parametrize("spec", ["step:force=1e300", "ramp:rate=1e300,max=1e300", "paper:max=1e6",
                                  f"step:force={profiles.SHIFT_FORCE_MAX * (1 + 1e-12)!r}"])
def test_offline_force_above_the_node_limit_is_refused(tmp_path, capsys, spec):
    rc, out, err = _sim(["run", "--profile", spec, "--json", tmp_path / "x.json"], capsys)
    assert rc == 2 and out == ""
    assert "shift-force limit" in _one_error_line(err, "synchro-sim: error:")
    assert _files(tmp_path) == []


def test_table_profile_above_the_limit_is_refused(tmp_path):
    f = tmp_path / "t.csv"
    f.write_text(f"t,F\n0,0\n0.1,{profiles.SHIFT_FORCE_MAX * 2}\n")
    with pytest.raises(ValueError, match="shift-force limit"):
        profiles.parse_profile(f"table:{f}")


def test_node_and_offline_share_the_force_limit():

    assert NODE_BY_NAME["shift_force_max"].default == profiles.SHIFT_FORCE_MAX
    assert profiles.parse_profile(f"step:force={profiles.SHIFT_FORCE_MAX!r}").force == profiles.SHIFT_FORCE_MAX


def _strict_json(text: str):
    def refuse(token):
        raise AssertionError(f"non-finite JSON token {token}")
    return json.loads(text, parse_constant=refuse)


def test_run_json_is_strict_with_null_for_undefined(tmp_path, capsys):
    # stopped before phase 3: the cone stick ratio is undefined (NaN) in the result
    j = tmp_path / "short.json"
    rc, _out, _err = _sim(["run", "--t-end", "0.001", "--json", j], capsys)
    assert rc == 1
    doc = _strict_json(j.read_text())

    res = simulate(Params(), profiles.PaperProfile(), t_end=0.001)
    assert math.isnan(res.cone_stick_ratio) and doc["cone_stick_ratio"] is None


def test_json_and_csv_writers_never_emit_non_finite_tokens(tmp_path):
    text = dumps_json({"a": float("nan"), "b": [float("inf"), -np.inf, np.float64(2.5)], "c": np.arange(2)})
    assert _strict_json(text) == {"a": None, "b": [None, None, 2.5], "c": [0, 1]}
    path = StudyResult("x", {"v": np.array([1.5, np.nan, np.inf, -np.inf]),
                             "w": np.arange(4.0)}).to_csv(tmp_path / "s.csv")
    with open(path, newline="") as fh:
        assert list(csv.reader(fh)) == [["v", "w"], ["1.5", "0.0"], ["", "1.0"], ["", "2.0"], ["", "3.0"]]


# --------------------------------------------------------------------------- 3. synchro-bag outputs
@pytest.fixture(scope="module")
def good_bag(tmp_path_factory):

    rec = write.record_lockstep(Params(), profiles.parse_profile("ramp:rate=4000,max=400"), t_end=0.3,
                                profile_spec="ramp", run="good")
    path = tmp_path_factory.mktemp("bags") / "campaign" / "good"
    write.write_bag(path, rec.streams, rec.manifest)
    return path


def test_bag_analyze_json_is_strict(tmp_path, capsys, good_bag):
    rc, _out, _err = _bag(["analyze", good_bag, "--json", tmp_path / "m.json", "-q"], capsys)
    assert rc == 0
    assert _strict_json((tmp_path / "m.json").read_text())[0]


# plot, compare and report create missing parent directories (documented), the others do not
BAG_CASES = [(cmd, where) for cmd in ("plot", "compare", "report", "analyze-json", "analyze-csv", "replay-json")
             for where in sorted(UNWRITABLE)
             if not (where == "missing directory" and cmd in ("plot", "compare", "report"))]


@pytest.mark.parametrize("cmd,where", BAG_CASES)
def test_bag_unwritable_output_refused_before_reading(tmp_path, capsys, good_bag, cmd, where):
    ext = {"report": "html", "plot": "png", "compare": "png"}.get(cmd, cmd.rsplit("-", 1)[-1])
    target = str(UNWRITABLE[where](tmp_path)).format(ext=ext)
    argv = {"plot": ["plot", good_bag, "-o", target], "compare": ["compare", good_bag, good_bag, "-o", target],
            "report": ["report", good_bag.parent, "-o", target],
            "analyze-json": ["analyze", good_bag, "-q", "--json", target],
            "analyze-csv": ["analyze", good_bag, "-q", "--csv", target],
            "replay-json": ["replay", good_bag, "--json", target]}[cmd]
    rc, out, err = _bag(argv, capsys)
    assert rc == 2 and out == ""
    line = _one_error_line(err, "synchro-bag: error:")
    assert target in line
    assert _files(tmp_path) == []


def test_bag_compare_with_a_bad_bag_writes_nothing(tmp_path, capsys, good_bag):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(np.random.default_rng(1).integers(0, 256, 2048, dtype=np.uint8).tobytes())
    png = tmp_path / "out" / "overlay.png"
    rc, _out, err = _bag(["compare", good_bag, bad, "-o", png], capsys)
    assert rc == 2
    assert str(bad) in _one_error_line(err, "synchro-bag: error:")
    assert _files(tmp_path) == ["bad.mcap"]


def test_bag_plot_creates_its_directory_atomically(tmp_path, capsys, good_bag):
    png = tmp_path / "new" / "fig.png"
    rc, _out, _err = _bag(["plot", good_bag, "-o", png], capsys)
    assert rc == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and _files(tmp_path) == ["new", "new/fig.png"]


# --------------------------------------------------------------------------- 9. sockets
def _udp_sockets(pid: int) -> list[tuple[str, int]]:
    """(address, port) of every IPv4 UDP socket the process holds, from /proc."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            link = os.readlink(fd)
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    for row in Path("/proc/net/udp").read_text().splitlines()[1:]:
        cols = row.split()
        if cols[9] in inodes:
            hexaddr, hexport = cols[1].split(":")
            addr = ".".join(str(b) for b in reversed(bytes.fromhex(hexaddr)))
            out.append((addr, int(hexport, 16)))
    return out


def _dds_ports(domain_id: int) -> range:
    """The well-known RTPS ports of a domain (PB 7400, DG 250): discovery and user traffic."""
    base = 7400 + 250 * domain_id
    return range(base, base + 250)


def _node_dds_sockets(domain, env) -> list[tuple[str, int]]:
    argv = [sys.executable, "-m", "synchro_sim_node", "--ros-args", "-p", "publish_rate:=100.0"]
    with NodeProcess(argv, env) as node:
        ports = _dds_ports(domain.id)
        wait_until(lambda: sum(p in ports for _a, p in _udp_sockets(node.pid)) >= 2, 30,
                   "the node's DDS sockets")
        return [(a, p) for a, p in _udp_sockets(node.pid) if p in ports]


@pytest.mark.skipif(not Path("/proc/net/udp").exists(), reason="needs Linux /proc")
def test_localhost_discovery_binds_dds_ports_to_loopback_only(tmp_path):
    with Domain() as d:
        env = d.env()
        for k in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE", "RMW_IMPLEMENTATION"):
            env.pop(k, None)
        # before: a user profile of their own (one that changes nothing) disables the helper's
        user = tmp_path / "user.xml"
        user.write_text('<?xml version="1.0" encoding="UTF-8"?>\n'
                        '<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"><profiles>'
                        '<participant profile_name="unused"><rtps/></participant></profiles></dds>\n')
        before = _node_dds_sockets(d, {**env, "FASTRTPS_DEFAULT_PROFILES_FILE": str(user)})
        after = _node_dds_sockets(d, env)
    assert any(a == "0.0.0.0" for a, _p in before), before
    assert after and all(a == "127.0.0.1" for a, _p in after), after


def test_loopback_profiled_node_reaches_a_plain_client():


    with Domain() as d:
        with start_sim_node(d, publish_rate=200.0) as _node:
            client = RosClient(d)  # plain rclpy: no profile of ours
            try:
                got = client.collect("/synchro/joint_states", JointState, qos_profile("joint_states"))
                client.spin_until(lambda: len(got) >= 5, 30, "joint_states from the node")
            finally:
                client.close()


def test_discovery_helper_installs_the_profile_only_without_user_choices(tmp_path, monkeypatch):

    monkeypatch.chdir(tmp_path)
    assert LOCALHOST_PROFILE.is_file() and "127.0.0.1" in LOCALHOST_PROFILE.read_text()
    env = {}
    assert default_to_localhost(env) == "LOCALHOST"
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(LOCALHOST_PROFILE)
    for extra in ({DISCOVERY_ENV: "SUBNET"}, {"FASTRTPS_DEFAULT_PROFILES_FILE": "/u.xml"},
                  {"FASTDDS_DEFAULT_PROFILES_FILE": "/u.xml"}, {"ROS_STATIC_PEERS": "192.0.2.10"},
                  {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}):
        env = dict(extra)
        default_to_localhost(env)
        assert env.get("FASTRTPS_DEFAULT_PROFILES_FILE") == extra.get("FASTRTPS_DEFAULT_PROFILES_FILE"), extra
    (tmp_path / "DEFAULT_FASTRTPS_PROFILES.xml").write_text("<dds/>")
    env = {}
    default_to_localhost(env)
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in env

