"""Parallel and distributed campaigns: ``--jobs N`` and ``--scheduler ADDRESS`` give the serial
campaign's summary and bags bit for bit; a worker that dies fails its run, the campaign goes
on, and ``--resume`` re-runs only what is missing.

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

import pytest
import yaml

from campaignutil import controller, last_run_states, stable, summary, write_campaign
from rosutil import Domain, wait_until
from distributed import Client
from synchro_controller.dask_cluster import LocalDaskCluster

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


def test_jobs_equal_serial(serial, tmp_path):
    out = tmp_path / "bags"
    rc, log = controller(dict(os.environ), serial[0], out, "--jobs", "3")
    assert rc == 0, log
    assert "6 done, 0 left (0 running, 0 failed)" in log
    lanes = list((out / "logs" / "par").glob("lane-*"))
    domains = {int(p.name.rsplit("-", 1)[1]) for p in lanes}
    assert 1 <= len(lanes) <= 3 and len(domains) == len(lanes) and all(1 <= d <= 101 for d in domains)
    same_as_serial(serial, out)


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


def test_sigint_ends_parallel_runs_as_interrupted_with_finished_bags(tmp_path):
    c = write_campaign(tmp_path / "long.yaml", """
        campaign: long
        mode: lockstep
        runs:
          - name: slow
            profile: 'step:force=1'
            repetitions: 3
            end: {timeout: 60.0}
    """)
    out = tmp_path / "bags"
    proc = subprocess.Popen([sys.executable, "-m", "synchro_controller", "--campaign", str(c), "--output", str(out),
                             "--no-progress", "--jobs", "2"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)
    try:
        wait_until(lambda: len([p for p in (out / "long").glob("slow_r0*") if list(p.glob("*.mcap"))]) == 2,
                   120, "two runs in progress")
        proc.send_signal(signal.SIGINT)
        log, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 128 + signal.SIGINT, log
    rows, _ = summary(out, "long")
    assert [r["status"] for r in rows] == ["interrupted", "interrupted"], log
    for r in rows:                                   # finished bags, marked interrupted
        meta = yaml.safe_load((out / "long" / r["run"] / "metadata.yaml").read_text())
        assert meta["rosbag2_bagfile_information"]["custom_data"]["synchro.status"] == "interrupted"
    assert not (out / "long" / "slow_r03").exists()   # never started
