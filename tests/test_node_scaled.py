"""Scaled mode, the shipped params file, and the generated parameter declarations."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from rosutil import SIM_NODE_NAME, Domain, RosClient, start_sim_node, wait_until

from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from synchro_msgs_py import conversions as conv
from synchro_msgs_py import qos as cqos
from synchro_sim import PARAM_SPECS
from synchro_sim_node import params_ros

CONFIG = Path(__file__).resolve().parents[1] / "ros_ws/src/synchro_sim_node/config/synchro_sim_node.yaml"


def test_shipped_config_is_the_generated_one():
    assert CONFIG.read_text() == params_ros.config_yaml()
    values = yaml.safe_load(CONFIG.read_text())["/**"]["ros__parameters"]
    for spec in PARAM_SPECS:
        assert values[spec.name] == spec.default
    for p in params_ros.NODE_PARAMS:
        assert values[p.name] == p.default


def test_descriptors_carry_unit_and_range():
    spec = next(s for s in PARAM_SPECS if s.name == "cone_angle")
    d = params_ros._model_descriptor(spec)
    assert d.description.endswith("[rad]")
    (r,) = d.floating_point_range
    assert (r.from_value, r.to_value) == (spec.minimum, spec.maximum)


def test_scaled_mode_with_params_file_publishes_clock(tmp_path):
    text = CONFIG.read_text().replace("publish_rate: 1000.0", "publish_rate: 200.0")
    text = text.replace("sleeve_mass: 1.5", "sleeve_mass: 1.7")
    cfg = tmp_path / "params.yaml"
    cfg.write_text(text)
    with Domain() as dom:
        proc = start_sim_node(dom, params_file=str(cfg), mode="scaled", real_time_factor=3.0)
        try:
            with RosClient(dom) as c:
                clocks = c.collect("/clock", Clock, cqos.CLOCK_QOS)
                js = c.collect("/synchro/joint_states", JointState, cqos.STATE_QOS)
                c.spin_until(lambda: len(clocks) >= 2, 20.0, "/clock")
                # waiting for the first command: /clock stays at 0
                assert {conv.time_to_ns(m.clock) for m in clocks} == {0}
                pub = c.node.create_publisher(Float64, "/synchro/shift_force", cqos.COMMAND_QOS)
                c.spin_until(lambda: pub.get_subscription_count(), 10.0, "command topic matched")
                pub.publish(Float64(data=50.0))
                c.spin_until(lambda: conv.time_to_ns(clocks[-1].clock) > 0, 10.0, "the run's time to start")
                n0 = len(clocks)
                c.spin_until(lambda: len(clocks) >= n0 + 200, 10.0, "1 s of /clock at 200 Hz")
                assert c.get_parameters(SIM_NODE_NAME, "publish_rate", "sleeve_mass", "mode") == [
                    200.0, 1.7, "scaled"]
                # simulated time runs at 3x wall time: 200 messages per wall second, 15 ms each
                stamps = [conv.time_to_ns(m.clock) for m in clocks[n0:]]
                steps = {b - a for a, b in zip(stamps, stamps[1:])}
                assert steps <= {15_000_000 * k for k in range(1, 200)}  # grid of 15 ms
                assert 15_000_000 in steps
                assert conv.time_to_ns(js[-1].header.stamp) % 15_000_000 == 0
            rc, seconds = proc.stop(signal.SIGINT)
            assert rc == 0, proc.output()
            assert seconds < 1.0
        finally:
            proc.close()


def test_invalid_parameter_at_start_exits_2_with_reason():
    with Domain() as dom:
        proc = start_sim_node(dom, sleeve_mass=-3.0)
        try:
            assert proc.wait(20.0) == 2
            assert "sleeve_mass" in proc.output()
        finally:
            proc.close()


def test_misspelt_parameter_at_start_exits_2_with_a_hint():
    with Domain() as dom:
        proc = start_sim_node(dom, sleeve_mas=9.0)
        try:
            assert proc.wait(20.0) == 2
            out = proc.output()
            assert "unknown parameter 'sleeve_mas'" in out
            assert "did you mean 'sleeve_mass'?" in out
        finally:
            proc.close()


PARENT = r"""
import os, subprocess, sys
from synchro_msgs_py.side_channels import PARENT_PID_ENV
env = dict(os.environ, **{PARENT_PID_ENV: str(os.getpid())})
node = subprocess.Popen([sys.executable, "-m", "synchro_sim_node", "--ros-args",
                         "-p", "mode:=lockstep"], env=env, start_new_session=True,
                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
print(node.pid, flush=True)
sys.stdin.read()
"""


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return "zombie" in f.read()   # exited; its new parent has not reaped it yet
    except FileNotFoundError:
        return True


def test_node_exits_when_its_parent_dies():
    with Domain() as dom:
        parent = subprocess.Popen([sys.executable, "-c", PARENT], env=dom.env(), text=True,
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        pid = int(parent.stdout.readline())
        try:
            with RosClient(dom) as c:
                c.spin_until(lambda: "simulation_node" in c.node.get_node_names(), 20.0,
                             "the node to join the graph")
            assert not _gone(pid)
            parent.kill()   # SIGKILL: the parent cannot stop the node itself
            parent.wait(5)
            t0 = time.monotonic()
            wait_until(lambda: _gone(pid), 5.0, f"node {pid} to exit after its parent")
            assert time.monotonic() - t0 < 2.0
        finally:
            if parent.poll() is None:
                parent.kill()
            if not _gone(pid):
                os.kill(pid, signal.SIGKILL)
