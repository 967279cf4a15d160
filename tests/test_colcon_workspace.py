"""colcon builds the whole ros_ws and every installed executable starts.

The sim node's own colcon test (test_colcon_sim_node.py) runs it; here the
controller and the bag tools are checked the way ``ros2 run`` would start
them: ``<install>/<pkg>/lib/<pkg>/<exe>`` in the environment of setup.sh.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from rosutil import Domain

ROOT = Path(__file__).resolve().parents[1]
COLCON = Path(sys.executable).with_name("colcon")
PACKAGES = ("synchro_sim_node", "synchro_controller", "synchro_bag")


@pytest.fixture(scope="module")
def install(tmp_path_factory):
    base = tmp_path_factory.mktemp("ws")
    cmd = [str(COLCON), "--log-base", str(base / "log"), "build", "--base-paths", str(ROOT / "ros_ws" / "src"),
           "--build-base", str(base / "build"), "--install-base", str(base / "install")]
    out = subprocess.run(cmd, cwd=base, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    for pkg in PACKAGES:
        assert f"Finished <<< {pkg}" in out.stdout, out.stdout
    yield base / "install"
    shutil.rmtree(base, ignore_errors=True)


def run_installed(install, pkg, exe, *args):
    path = install / pkg / "lib" / pkg / exe
    assert path.is_file(), f"{path} missing"
    quoted = " ".join(f'"{a}"' for a in args)
    with Domain() as dom:
        return subprocess.run(["bash", "-c", f'. "{install}/setup.sh" && exec "{path}" {quoted}'],
                              env=dom.env(), capture_output=True, text=True, timeout=120)


def test_controller_validates_its_installed_campaign(install):
    config = install / "synchro_controller" / "share" / "synchro_controller" / "config" / "paper_baseline.yaml"
    assert config.is_file()
    out = run_installed(install, "synchro_controller", "controller", "--campaign", str(config), "--validate")
    assert out.returncode == 0, out.stdout + out.stderr
    assert "baseline" in out.stdout


def test_bag_tool_reports_a_missing_bag(install, tmp_path):
    out = run_installed(install, "synchro_bag", "synchro_bag", "info", str(tmp_path / "nothing"))
    assert out.returncode == 2
    assert "nothing" in out.stderr and "Traceback" not in out.stderr
