"""A full disk mid-campaign and mid-recording (a small tmpfs): one line naming the path and
the OS error, the documented exit code 3, the failed run listed with its status, its bag
recoverable, and no temp file left behind.
"""
from __future__ import annotations

import csv
import json
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from rosutil import Domain, NodeProcess, start_sim_node, wait_until

from synchro_msgs_py.bag.reader import open_bag

EXIT_WRITE_ERROR = 3


@pytest.fixture
def small_disk(tmp_path):
    """A tmpfs of 1 MiB (skipped where mounting is not permitted)."""
    d = tmp_path / "disk"
    d.mkdir()

    def mount(size: str) -> Path:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(d)],
                           capture_output=True, text=True)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip() or r.returncode}")
        return d

    yield mount
    subprocess.run(["umount", str(d)], capture_output=True)


def _leftovers(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.name.endswith(".tmp"))


def _error_lines(stderr: str) -> list[str]:
    return [ln for ln in stderr.splitlines() if ln.strip()]


def test_full_disk_ends_the_campaign_with_one_line_and_exit_3(tmp_path, small_disk):
    disk = small_disk("1m")
    runs = "\n".join(f"  - {{name: r{i}, profile: paper, end: {{stop_on: [engaged, clash], timeout: 1.0}}}}"
                     for i in range(1, 7))
    camp = tmp_path / "full.yaml"
    camp.write_text(f"campaign: full\nmode: lockstep\npublish_rate: 1000.0\nruns:\n{runs}\n")
    with Domain() as dom:
        r = subprocess.run([sys.executable, "-m", "synchro_controller", "--campaign", str(camp),
                            "--output", str(disk), "--no-progress"], env=dom.env(), capture_output=True,
                           text=True, timeout=600)
    assert r.returncode == EXIT_WRITE_ERROR, r.stdout + r.stderr
    lines = _error_lines(r.stderr)
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("synchro-controller: cannot write ") and "No space left on device" in lines[0]
    out = disk / "full"
    rows = list(csv.DictReader((out / "summary.csv").open()))
    failed = rows[-1]
    assert failed["status"] == "failed"
    detail = json.loads((out / "summary.json").read_text())["runs"][-1]
    assert detail["run"] == failed["run"] and "No space left on device" in detail["error"]
    assert all(row["status"] == "complete" for row in rows[:-1]) and len(rows) < 6  # it stopped there
    assert str(Path(failed["bag"])) in lines[0] or failed["run"] in lines[0]
    assert _leftovers(disk) == []
    # the runs before are finished bags; the failed one has no metadata.yaml but recovers
    for row in rows[:-1]:
        with open_bag(row["bag"]) as b:
            assert b.message_count > 0
    bad = Path(failed["bag"])
    assert not (bad / "metadata.yaml").exists()
    copy = tmp_path / "copy" / bad.name
    shutil.copytree(bad, copy)
    rr = subprocess.run([sys.executable, "-m", "synchro_bag", "recover", str(copy)], capture_output=True,
                        text=True, timeout=120)
    assert rr.returncode == 0, rr.stderr
    with open_bag(copy) as b:
        assert b.manifest()[0]["run"] == failed["run"]


def test_full_disk_stops_synchro_bag_record_with_one_line_and_exit_3(tmp_path, small_disk):
    disk = small_disk("512k")
    with Domain() as dom:
        node = start_sim_node(dom, mode="realtime", publish_rate=1000.0, wait_for_command=False)
        try:
            rec = NodeProcess([sys.executable, "-m", "synchro_bag", "record", "-o", str(disk / "bag")], dom.env())
            try:
                rc = rec.wait(120)
            finally:
                if rec.alive():
                    rec.stop(signal.SIGKILL)
            out = rec.output()
        finally:
            node.close()
    assert rc == EXIT_WRITE_ERROR, out
    lines = [ln for ln in out.splitlines() if ln.startswith("synchro-bag: error")]
    assert len(lines) == 1 and "cannot write " in lines[0] and "No space left on device" in lines[0], out
    assert str(disk / "bag") in lines[0]
    assert _leftovers(disk) == []
    assert not (disk / "bag" / "metadata.yaml").exists()
    wait_until(lambda: (disk / "bag" / "bag_0.mcap").exists(), 1, "the bag file")
