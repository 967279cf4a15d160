"""Parallel and distributed campaigns: ``--jobs N``, ``--scheduler ADDRESS`` and a warm lane
pool give the serial campaign's summary and bags bit for bit; a worker that dies fails its
run, the campaign goes on, and ``--resume`` re-runs only what is missing; a pool's lanes
serve campaign after campaign without starting again, and leave no process behind.

The Dask test starts a real local ``dask scheduler`` and two ``dask worker`` processes
(``--no-nanny``, so a killed worker stays dead; ``allowed-failures`` 0, so its task fails
at once instead of being retried elsewhere).
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import xml.etree.ElementTree as ET

import pytest
import yaml

from campaignutil import controller, last_run_states, stable, summary, write_campaign
from rosutil import Domain, wait_until
from distributed import Client
from synchro_controller.dask_cluster import LocalDaskCluster
from synchro_controller.lane import lane_environment
from synchro_controller.pool import LanePool
from synchro_msgs_py.discovery import PROFILE_ENVS
from synchro_controller.sim_process import SIDE_DIR

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "tcu_controller.py"

CAMPAIGN = f"""
    campaign: par
    mode: lockstep
    defaults: {{end: {{timeout: 1.0}}}}
    runs:
      - name: paper
        profile: {{kind: paper}}
        sweep: {{profile.max: [300.0, 600.0], parameters.mu_cone: [0.12, 0.17]}}
      - name: tcu
        controller:
          command: [python, {json.dumps(str(EXAMPLE))}, --profile, "sleeve_pi:v_ref=0.3,base=(paper)"]
          ready_timeout: 30
      - name: short
        profile: slip_scheduled
        end: {{timeout: 0.1}}
"""
NAMES = ["paper_max300_mu_cone0.12", "paper_max300_mu_cone0.17", "paper_max600_mu_cone0.12",
         "paper_max600_mu_cone0.17", "tcu", "short"]


def states(out: Path, run: str) -> list[tuple]:
    """Every state of the run in its bag (what the node published, in order)."""
    return last_run_states(out / "par" / run)


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("serial")
    c = write_campaign(tmp / "par.yaml", CAMPAIGN)
    with Domain() as d:
        rc, log = controller(d.env(), c, tmp / "bags")
    assert rc == 0, log
    rows, _ = summary(tmp / "bags", "par")
    assert [r["run"] for r in rows] == NAMES and all(r["status"] == "complete" for r in rows)
    return c, tmp / "bags", rows


def same_as_serial(serial, out: Path) -> None:
    """Rows (but for the wall-clock fields and the bag's folder) and every bag's states equal."""
    _c, ref_out, ref_rows = serial
    rows, csv_rows = summary(out, "par")
    ref_csv = summary(ref_out, "par")[1]
    for got, ref in ((rows, ref_rows), (csv_rows, ref_csv)):
        assert [r["bag"] for r in got] == [str(out / "par" / n) for n in NAMES]
        assert [stable(r) | {"bag": ""} for r in got] == [stable(r) | {"bag": ""} for r in ref]
    for name in NAMES:
        assert states(out, name) == states(ref_out, name), name          # bit for bit


@pytest.mark.parametrize("jobs, no_fork", [("3", ""), ("2", "1")], ids=["forked", "interpreters"])
def test_jobs_equal_serial(serial, tmp_path, jobs, no_fork):
    """Lanes forked from the campaign's process (and nodes from their lanes) or started as
    fresh interpreters (SYNCHRO_NO_FORK=1): the serial campaign's rows and states either way."""
    out = tmp_path / "bags"
    rc, log = controller(dict(os.environ, SYNCHRO_NO_FORK=no_fork), serial[0], out, "--jobs", jobs)
    assert rc == 0, log
    assert "6 done, 0 left (0 running, 0 failed)" in log
    lanes = list((out / "logs" / "par").glob("lane-*"))
    domains = {int(p.name.rsplit("-", 1)[1]) for p in lanes}
    assert 1 <= len(lanes) <= int(jobs) and len(domains) == len(lanes) and all(1 <= d <= 101 for d in domains)
    for lane in lanes:
        assert ("starting the simulation node (forked)" in (lane / "lane.log").read_text()) == (not no_fork)
    same_as_serial(serial, out)


FORK_SCRIPT = r"""
import os, signal, subprocess, sys, time
from synchro_controller.forked import ForkedProcess, can_fork

def echo(argv):
    print(os.environ["WHO"], argv[1:], flush=True)
    for line in sys.stdin:
        print(line.strip().upper(), flush=True)
    return 7

def sleeper(argv):
    time.sleep(60)

assert can_fork()
a = ForkedProcess(echo, ["echo", "x"], env={"WHO": "a"}, stdin=subprocess.PIPE, stdout=subprocess.PIPE)
b = ForkedProcess(sleeper, ["sleeper"], env={}, stdin=subprocess.PIPE, stdout=subprocess.PIPE)
assert a.stdout.readline() == "a ['x']\n"
a.stdin.write("hello\n")
assert a.stdout.readline() == "HELLO\n"
a.stdin.close()             # b, forked after a, holds no copy of a's pipes: a sees the end
assert a.wait(20) == 7 and a.stdout.read() == ""
assert b.poll() is None and os.getsid(b.pid) == b.pid      # its own session
b.send_signal(signal.SIGKILL)
assert b.wait(20) == -signal.SIGKILL
print("ok")
"""


def test_forked_processes_keep_their_own_pipes_and_report_exit_codes(tmp_path):
    p = subprocess.run([sys.executable, "-c", FORK_SCRIPT], capture_output=True, text=True, timeout=120,
                       env=dict(os.environ, SYNCHRO_NO_FORK=""))
    assert p.returncode == 0 and p.stdout.strip().endswith("ok"), p.stdout + p.stderr


def test_dask_scheduler_equals_serial_survives_a_dying_worker_and_resumes(serial, tmp_path):
    out = tmp_path / "bags"
    with LocalDaskCluster(2, allowed_failures=0) as cluster:
        cmd = [sys.executable, "-m", "synchro_controller", "--campaign", str(serial[0]), "--output", str(out),
               "--no-progress", "--scheduler", cluster.address]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            with Client(cluster.address) as client:
                def w0_busy():
                    info = client.scheduler_info()["workers"]
                    return any(info[a]["name"] == "w0" and keys for a, keys in client.processing().items()
                               if a in info)
                wait_until(w0_busy, 120, "a run on worker w0")
            cluster.kill_worker(0)
            log, _ = proc.communicate(timeout=300)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 1, log                           # a run failed ...
        rows, _ = summary(out, "par")
        assert [r["run"] for r in rows] == NAMES                   # ... and the campaign went on
        # the run on the dead worker failed (and one Dask had just handed it, if any)
        failed = [r for r in rows if r["status"] == "failed"]
        assert 1 <= len(failed) <= 2 and all("KilledWorker" in r["error"] for r in failed), log
        assert all(r["status"] == "complete" for r in rows if r not in failed)
        assert f"6 done, 0 left (0 running, {len(failed)} failed)" in log
        # --resume re-runs only the failed runs (on the worker left)
        rc, log2 = controller(dict(os.environ), serial[0], out, "--scheduler", cluster.address, "--resume")
        assert rc == 0, log2
        assert f"resume: {6 - len(failed)} run(s) complete, {len(failed)} to run" in log2
        assert log2.count("] ") == len(failed)
    same_as_serial(serial, out)


#: three runs that would take a minute each: an interrupt ends them, not their timeout
LONG_CAMPAIGN = """
    campaign: long
    mode: lockstep
    runs:
      - name: slow
        profile: 'step:force=1'
        repetitions: 3
        end: {timeout: 60.0}
"""


def _bags_in_progress(out: Path) -> int:
    return len([p for p in (out / "long").glob("slow_r0*") if list(p.glob("*.mcap"))])


def _interrupted_rows(proc, out: Path, log: str) -> list:
    """The summary rows of an interrupted LONG_CAMPAIGN: both runs in progress say so."""
    assert proc.returncode == 128 + signal.SIGINT, log
    rows, _ = summary(out, "long")
    assert [r["status"] for r in rows] == ["interrupted", "interrupted"], log
    return rows


def test_sigint_ends_parallel_runs_as_interrupted_with_finished_bags(tmp_path):
    c = write_campaign(tmp_path / "long.yaml", LONG_CAMPAIGN)
    out = tmp_path / "bags"
    proc = subprocess.Popen([sys.executable, "-m", "synchro_controller", "--campaign", str(c), "--output", str(out),
                             "--no-progress", "--jobs", "2"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        wait_until(lambda: _bags_in_progress(out) == 2, 120, "two runs in progress")
        proc.send_signal(signal.SIGINT)
        log, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    rows = _interrupted_rows(proc, out, log)
    for r in rows:                                   # finished bags, marked interrupted
        meta = yaml.safe_load((out / "long" / r["run"] / "metadata.yaml").read_text())
        assert meta["rosbag2_bagfile_information"]["custom_data"]["synchro.status"] == "interrupted"
    assert not (out / "long" / "slow_r03").exists()   # never started


def _gone(pid: int) -> bool:
    """No such process, or only its zombie (it has exited)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except (OSError, IndexError):
        return True


def _node_pid(lane) -> int:
    return int((lane.log_dir / SIDE_DIR / "simulation_node.pid").read_text().split()[1])


def test_warm_pool_serves_campaigns_without_restart_equal_to_serial(serial, tmp_path):
    other = write_campaign(tmp_path / "other.yaml", """
        campaign: other
        mode: lockstep
        defaults: {end: {timeout: 0.2}}
        runs:
          - name: hot
            profile: {kind: paper}
            parameters: {mu_cone: 0.2, gear_inertia: 0.3}
            repetitions: 2
    """)
    out = tmp_path / "bags"
    quiet = lambda s: None  # noqa: E731
    with LanePool(2, log_root=tmp_path / "lanes") as pool:
        pool.up(serial[0])
        pids = pool.lane_pids()
        nodes = [_node_pid(lane) for lane in pool.lanes]
        assert all(pids) and len(set(pids)) == 2
        assert pool.run_campaign(serial[0], out / "a", log=quiet) == 0
        assert pool.lane_pids() == pids                       # no lane started for it
        same_as_serial(serial, out / "a")
        # another campaign's parameter overrides on the same nodes ...
        assert pool.run_campaign(other, out / "o", log=quiet) == 0
        rows, _ = summary(out / "o", "other")
        assert [r["status"] for r in rows] == ["complete"] * 2
        # ... and the first campaign again: still the serial campaign's, bit for bit
        assert pool.run_campaign(serial[0], out / "b", log=quiet) == 0
        assert pool.lane_pids() == pids and [_node_pid(lane) for lane in pool.lanes] == nodes
        same_as_serial(serial, out / "b")
        with pytest.raises(FileExistsError):                  # an output is never overwritten
            pool.run_campaign(serial[0], out / "b", log=quiet)
        # a lane killed between campaigns takes its node along; the next campaign replaces it
        # (a campaign without an outside controller: a lane starting beside a controller
        # command on a loaded machine can make the recorder lose /clock samples, keep-last 1)
        os.kill(pids[0], signal.SIGKILL)
        wait_until(lambda: _gone(nodes[0]), 30, "the killed lane's simulation node to exit")
        assert pool.run_campaign(other, out / "c", log=quiet) == 0
        now = pool.lane_pids()
        assert now[1] == pids[1] and now[0] not in pids
        again, _ = summary(out / "c", "other")
        assert [stable(r) | {"bag": ""} for r in again] == [stable(r) | {"bag": ""} for r in rows]
        for r in rows:
            assert last_run_states(out / "c" / "other" / r["run"]) == last_run_states(Path(r["bag"]))
        left = [p for p in now if p] + [_node_pid(lane) for lane in pool.lanes]
    # down: no lane and no node outlives the pool
    wait_until(lambda: all(_gone(p) for p in left), 30, "the pool's lanes and nodes to exit")


def test_lane_profile_stays_on_loopback_and_leaves_a_users_transport_alone(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for k in (*PROFILE_ENVS, "ROS_STATIC_PEERS", "RMW_IMPLEMENTATION", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        monkeypatch.delenv(k, raising=False)
    env = lane_environment(7, tmp_path)
    assert env["ROS_DOMAIN_ID"] == "7" and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    ns = {"d": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ET.parse(env[PROFILE_ENVS[0]]).getroot()
    assert [a.text for a in root.iterfind(".//d:interfaceWhiteList/d:address", ns)] == ["127.0.0.1"]
    assert root.find(".//d:useBuiltinTransports", ns).text == "false"
    disc = root.find(".//d:participant/d:rtps/d:builtin/d:discovery_config", ns)
    assert int(disc.find("d:initialAnnouncements/d:count", ns).text) > 5   # Fast DDS's default is 5
    assert int(disc.find("d:leaseAnnouncement/d:sec", ns).text) < 3         # ... and every 3 s
    mine = str(tmp_path / "mine.xml")
    monkeypatch.setenv(PROFILE_ENVS[0], mine)
    assert lane_environment(7, tmp_path)[PROFILE_ENVS[0]] == mine
    monkeypatch.delenv(PROFILE_ENVS[0])
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    assert PROFILE_ENVS[0] not in lane_environment(7, tmp_path)


POOL_SCRIPT = """
import json, sys
from synchro_controller.pool import LanePool

campaign, output, lanes = sys.argv[1:4]
with LanePool(2, log_root=lanes) as pool:
    pool.up(campaign)
    print(json.dumps(pool.lane_pids()), flush=True)
    rc = pool.run_campaign(campaign, output, log=lambda s: print(s, flush=True))
sys.exit(rc)
"""


def test_sigint_to_a_pools_caller_interrupts_its_runs_and_leaves_no_process(tmp_path):
    c = write_campaign(tmp_path / "long.yaml", LONG_CAMPAIGN)
    script = tmp_path / "pool_caller.py"
    script.write_text(POOL_SCRIPT)
    out, lanes = tmp_path / "bags", tmp_path / "lanes"
    proc = subprocess.Popen([sys.executable, str(script), str(c), str(out), str(lanes)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lane_pids = json.loads(proc.stdout.readline())
        wait_until(lambda: _bags_in_progress(out) == 2, 120, "two runs in progress")
        node_pids = [int(f.read_text().split()[1]) for f in lanes.glob(f"lane-*/{SIDE_DIR}/simulation_node.pid")]
        proc.send_signal(signal.SIGINT)
        log, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    _interrupted_rows(proc, out, log)
    assert len(lane_pids) == 2 and len(node_pids) == 2
    wait_until(lambda: all(_gone(p) for p in lane_pids + node_pids), 30, "the lanes and nodes to exit")
