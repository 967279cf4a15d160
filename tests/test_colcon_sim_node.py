"""colcon builds the synchro_sim_node package and its installed executable runs.

``ros2 run synchro_sim_node simulation_node`` runs
``<install>/synchro_sim_node/lib/synchro_sim_node/simulation_node`` in the
environment of ``<install>/setup.sh``; there is no ``ros2`` CLI on PyPI, so the
test does exactly that by hand.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from rosutil import Domain

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "ros_ws" / "src" / "synchro_sim_node"
COLCON = Path(sys.executable).with_name("colcon")


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    if not COLCON.exists():
        pytest.fail(f"colcon is not installed next to {sys.executable} (scripts/setup.sh installs it)")
    base = tmp_path_factory.mktemp("colcon")
    cmd = [str(COLCON), "--log-base", str(base / "log"), "build", "--base-paths", str(PKG),
           "--build-base", str(base / "build"), "--install-base", str(base / "install")]
    out = subprocess.run(cmd, cwd=base, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr
    yield base / "install"
    shutil.rmtree(base, ignore_errors=True)


def test_install_layout(installed):
    prefix = installed / "synchro_sim_node"
    assert (prefix / "share/ament_index/resource_index/packages/synchro_sim_node").is_file()
    assert (prefix / "share/synchro_sim_node/package.xml").is_file()
    assert (prefix / "share/synchro_sim_node/config/synchro_sim_node.yaml").is_file()
    exe = prefix / "lib/synchro_sim_node/simulation_node"
    assert exe.is_file() and os.access(exe, os.X_OK)


def test_installed_entry_point_runs(installed):
    prefix = installed / "synchro_sim_node"
    config = prefix / "share/synchro_sim_node/config/synchro_sim_node.yaml"
    exe = prefix / "lib/synchro_sim_node/simulation_node"
    script = (f'. "{installed}/setup.sh" && exec "{exe}" --ros-args --params-file "{config}" '
              "-p max_wall_time:=1.0 -p layout:=modified")
    with Domain() as dom:
        out = subprocess.run(["bash", "-c", script], env=dom.env(), capture_output=True, text=True,
                             timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "mode realtime" in out.stdout + out.stderr
    assert "layout modified" in out.stdout + out.stderr  # the start-up line names the layout


def test_installed_package_shadows_the_source_tree(installed):
    script = (f'. "{installed}/setup.sh" && exec "{sys.executable}" -c '
              '"import synchro_sim_node; print(synchro_sim_node.__file__)"')
    out = subprocess.run(["bash", "-c", script], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().startswith(str(installed)), out.stdout


def test_console_script_help():
    exe = Path(sys.executable).with_name("synchro-node")
    out = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "lockstep" in out.stdout and "shift_force_max" in out.stdout
