"""``synchro-bag record`` with an outside controller: a plain rclpy client (not the project's
runner or SimClient) drives the simulation node; the recorder runs as its own process.

Checked against independent references: the client's own list of the commands it sent,
``synchro_sim.simulate`` on the recorded commands, and rosbags (an independent rosbag2
reader) for the split files.
"""
from __future__ import annotations

import math
import os
import re
import signal
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from rosutil import Domain, NodeProcess, start_sim_node, wait_until

import synchro_sim
from synchro_bag import metrics
from synchro_bag.run import load_runs
from synchro_msgs_py.bag.reader import open_bag
from synchro_msgs_py.runs import run_of_frame_id
import rclpy
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger
import time
from rclpy.parameter import Parameter
from rosbags.highlevel import AnyReader
from synchro_bag.cli import main
from synchro_bag.record import RecordOptions
from synchro_msgs_py.bag import BagWriter, TopicMetadata, cdr
from synchro_msgs_py.joints import JOINT_NAMES
from synchro_msgs_py.runs import run_frame_id
from synchro_msgs_py.schemas import schema_and_hash
from synchro_bag import info
from synchro_bag.batch import analyze

RATE_N_S, FMAX_N = 2000.0, 400.0
PERIOD_NS = 1_000_000


def ramp(t_s: float) -> float:
    return min(RATE_N_S * t_s, FMAX_N)


class OutsideController:
    """Plain rclpy on its own context: reset the node, then answer every state of the new
    run with F = min(rate t, max); stop answering once the node's phase says engaged."""

    def __init__(self, domain_id: int):

        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # read by rcl at init
        self.rclpy = rclpy
        self.Float64, self.Trigger, self.SetParameters = Float64, Trigger, SetParameters
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node("outside_controller", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        rel = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pub = self.node.create_publisher(Float64, "/synchro/shift_force", rel)
        self.node.create_subscription(JointState, "/synchro/joint_states", self._on_state, rel)
        self.node.create_subscription(String, "/synchro/phase", self._on_phase, latched)
        self.reset_client = self.node.create_client(Trigger, "/synchro/reset")
        self.param_client = self.node.create_client(SetParameters, "/synchro/simulation_node/set_parameters")
        self.run: int | None = None
        self.pending: list = []
        self.sent: list[float] = []
        self.stamps: list[int] = []
        self.phase = ""
        self.max_answers: int | None = None

    def _on_phase(self, m) -> None:
        self.phase = m.data

    def _on_state(self, m) -> None:
        self.pending.append(m)
        self._answer()

    def _answer(self) -> None:
        if self.run is None:
            return
        for m in self.pending:
            if run_of_frame_id(m.header.frame_id) != self.run or self.done():
                continue
            t_ns = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            f = ramp(t_ns * 1e-9)
            self.stamps.append(t_ns)
            self.sent.append(f)
            self.pub.publish(self.Float64(data=f))
        self.pending = []

    def done(self) -> bool:
        if self.max_answers is not None:
            return len(self.sent) >= self.max_answers
        return self.phase in ("engaged", "clash")

    def spin_until(self, pred, timeout: float, what: str) -> None:

        deadline = time.monotonic() + timeout
        while not pred():
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {timeout:g} s waiting for {what}")
            self.ex.spin_once(timeout_sec=0.02)

    def call(self, client, request, what: str):
        self.spin_until(client.service_is_ready, 30, f"the {what} service")
        fut = client.call_async(request)
        self.spin_until(fut.done, 30, f"the answer of {what}")
        return fut.result()

    def set_parameter(self, name: str, value: float) -> None:

        req = self.SetParameters.Request()
        req.parameters = [Parameter(name, value=float(value)).to_parameter_msg()]
        assert self.call(self.param_client, req, "set_parameters").results[0].successful

    def start_run(self, *, max_answers: int | None = None) -> int:
        """Reset; answer the new run's states from now on; the run number."""
        self.spin_until(lambda: self.pub.get_subscription_count() >= 2, 30,
                        "the node and the recorder on shift_force")
        self.run, self.sent, self.stamps, self.pending = None, [], [], []
        self.max_answers = max_answers
        res = self.call(self.reset_client, self.Trigger.Request(), "reset")
        assert res.success, res.message
        self.phase = ""
        self.run = int(re.search(r"#(\d+)", res.message).group(1))
        self._answer()
        return self.run

    def close(self) -> None:
        # a reliable publisher destroyed takes the samples a lagging reader (the recorder) has
        # not acknowledged with it
        assert self.pub.wait_for_all_acked(Duration(seconds=30)), "the recorder did not get every command"
        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


def start_recorder(dom: Domain, out: Path, *args: str, node: NodeProcess | None = None) -> NodeProcess:
    if node is not None:  # the node is up: the recorder reads its parameters at the start
        wait_until(lambda: re.search(r"mode \w+, ", node.output()) or not node.alive(), 120, "the node")
    rec = NodeProcess([sys.executable, "-m", "synchro_bag", "record", "-o", str(out), *args], dom.env())
    wait_until(lambda: "recording into" in rec.output() or not rec.alive(), 60, "the recorder to start")
    if node is not None:  # before a controller makes the node start its first run
        wait_until(lambda: "of the simulation node" in rec.output() or not rec.alive(), 60,
                   "the recorder to match the node's states and run topic")
    assert rec.alive(), rec.output()
    return rec


def stop_recorder(rec: NodeProcess) -> str:
    rc, _secs = rec.stop(signal.SIGINT, timeout=30)
    assert rc == 0, rec.output()
    return rec.output()


def recorded_run(bag: Path, number: int):
    runs = [r for r in load_runs(bag) if r.manifest.get("run_number") == number]
    assert len(runs) == 1, [r.name for r in load_runs(bag)]
    return runs[0]


def drive_recorded_run(bag, mode: str, *record_args: str):
    """One run of the outside controller against a node in ``mode``, recorded by ``synchro-bag record``.

    Returns the controller (its sent commands) and the run's number.
    """
    with Domain() as dom:
        node = start_sim_node(dom, mode=mode, publish_rate=1000.0)
        try:
            rec = start_recorder(dom, bag, *record_args)
            c = OutsideController(dom.id)
            try:
                number = c.start_run()
                c.spin_until(c.done, 120, "engagement")
            finally:
                c.close()
            stop_recorder(rec)
        finally:
            node.close()
    return c, number


def test_lockstep_outside_controller_bag_analyses_to_simulate_exactly(tmp_path):
    bag = tmp_path / "lockstep"
    c, number = drive_recorded_run(bag, "lockstep", "--max-bag-size", "0.1")
    run = recorded_run(bag, number)
    # the bag holds exactly the commands the client sent, and the run's states from tick 0
    np.testing.assert_array_equal(run.force_cmd, np.asarray(c.sent[:len(run.force_cmd)]))
    assert len(run.force_cmd) >= len(c.sent) - 1
    assert run.stamp_ns[0] == 0 and np.all(np.diff(run.stamp_ns) == PERIOD_NS)
    assert run.mode == "lockstep" and run.params["sleeve_mass"] == synchro_sim.Params().sleeve_mass
    sim = synchro_sim.simulate(synchro_sim.Params.from_dict(run.params),
                               synchro_sim.profiles.SequenceProfile(run.force_cmd), control_rate_hz=1000.0,
                               dt_max=float(run.manifest["dt_max"]), t_end=len(run.t) * 1e-3)
    n = min(len(run.t), len(sim.t))
    assert np.array_equal(run.q[:n], np.asarray(sim.q)[:n])
    got = metrics.compute(run)
    assert sim.t_sync is not None and got["t_sync"] == sim.t_sync
    # --max-bag-size: numbered files, all listed in metadata.yaml, all read by rosbags
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    files = meta["relative_file_paths"]
    assert len(files) >= 2 and files == [f"lockstep_{i}.mcap" for i in range(len(files))]
    assert sum(f["message_count"] for f in meta["files"]) == meta["message_count"]

    with AnyReader([bag]) as reader:
        n_read = sum(1 for _ in reader.messages())
    assert n_read == meta["message_count"]


def test_realtime_outside_controller_bag_analyses_to_simulate_within_one_tick(tmp_path):
    bag = tmp_path / "realtime"
    c, number = drive_recorded_run(bag, "realtime")
    run = recorded_run(bag, number)
    assert run.mode == "realtime"
    assert np.all(np.diff(run.stamp_ns) >= 0), "stamps went back within one run"
    # In realtime a command takes effect at the tick after it arrived, which only the node
    # knows: each state's internal shift_force_applied is the force held up to it. Every
    # applied force is one the client sent, and simulate() holding those same forces tick
    # by tick gives the bag's t_sync within one tick.
    k_all = run.stamp_ns // PERIOD_NS
    applied_all = run.internal["shift_force_applied"]
    assert set(np.unique(applied_all).tolist()) <= set(c.sent) | {0.0}
    # the waiting start repeats tick 0; a tick the node could not publish in time (a late
    # wake-up under load) holds the force of the next state published
    k, last = np.unique(k_all[::-1], return_index=True)
    applied = applied_all[::-1][last]
    ticks = np.arange(1, int(k[-1]) + 1)
    forces = applied[np.searchsorted(k, ticks)]  # held over tick j-1 -> j
    sim = synchro_sim.simulate(synchro_sim.Params.from_dict(run.params),
                               synchro_sim.profiles.SequenceProfile(forces.tolist()), control_rate_hz=1000.0,
                               dt_max=float(run.manifest["dt_max"]), t_end=float(k[-1]) * 1e-3)
    got = metrics.compute(run)
    assert sim.t_sync is not None and got["t_sync"] is not None
    # the bag resolves t_sync to its states (ticks): compare with the tick simulate() reaches it in
    sim_tick = math.ceil(sim.t_sync / (PERIOD_NS * 1e-9) - 1e-9) * PERIOD_NS * 1e-9
    assert abs((got["t_sync"] + run.t0) - sim_tick) <= PERIOD_NS * 1e-9 + 1e-12


def test_per_run_bags_over_three_resets(tmp_path):
    out = tmp_path / "runs"
    mass = 1.7  # set before the first reset: every run after it has it, the node start's not
    with Domain() as dom:
        node = start_sim_node(dom, mode="lockstep", publish_rate=1000.0)
        try:
            rec = start_recorder(dom, out, "--per-run", node=node)
            c = OutsideController(dom.id)
            numbers, sent = [], []
            try:
                c.set_parameter("sleeve_mass", mass)  # applied at the next reset
                # the node's first run begins once the node has matched our publisher (its
                # latched phase says so); a reset before that would begin run 1 without it
                c.spin_until(lambda: c.phase, 60, "the node's first run")
                for _ in range(3):
                    numbers.append(c.start_run(max_answers=30))
                    c.spin_until(c.done, 60, "30 answered states")
                    sent.append(list(c.sent))
            finally:
                c.close()
            stop_recorder(rec)
        finally:
            node.close()
    bags = sorted(p.name for p in out.iterdir())
    assert bags == [f"run_{i:03d}" for i in range(len(bags))] and len(bags) == 4  # node start + 3 resets
    with open_bag(out / "run_000") as bg:  # read when recording started
        assert bg.manifest()[0]["parameters"]["sleeve_mass"] == synchro_sim.Params().sleeve_mass
    for i, (number, forces) in enumerate(zip(numbers, sent), start=1):
        b = out / f"run_{i:03d}"
        with open_bag(b) as bg:
            js = bg.read(["/synchro/joint_states"])["/synchro/joint_states"]
            man, _status = bg.manifest()
            rec_name = f"synchro_parameters_run_{number:06d}"
            assert rec_name in bg.metadata
        assert set(js["run"].tolist()) == {number}, "a bag holds states of another run"
        assert js["stamp_ns"][0] == 0 and np.all(np.diff(js["stamp_ns"]) > 0)
        assert man["run_number"] == number
        (run,) = load_runs(b)
        assert run.params["sleeve_mass"] == mass  # the node's parameters at this run's reset
        np.testing.assert_array_equal(run.force_cmd, np.asarray(forces[:len(run.force_cmd)]))
        assert len(run.force_cmd) >= len(forces) - 1


def test_record_refuses_an_existing_output_and_bad_options(tmp_path, capsys):

    (tmp_path / "bag").mkdir()
    assert main(["record", "-o", str(tmp_path / "bag"), "--max-duration", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "refusing to overwrite" in err[0]
    for argv, word in ((["--regex", "("], "--regex"), (["--max-bag-size", "0"], "--max-bag-size"),
                       (["--max-duration", "-1"], "--max-duration")):
        assert main(["record", "-o", str(tmp_path / "new"), *argv]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and word in err[0]
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("name,ok", [("/other/x", True), ("/synchro/extra", True), ("/rosout", False)])
def test_topic_selection(name, ok):

    o = RecordOptions(topics=("other/x",), regex="^/synchro/", exclude="rosout")
    assert o.wants(name) is ok
    assert RecordOptions(all_topics=True, exclude="^/other").wants("/other/x") is False


def _two_run_bag(path: Path) -> list:
    """A lockstep bag holding two runs (offline physics, run markers 1 and 2, stamps
    restarting at 0), as a recording across a reset holds them; the SimResult of each."""

    results = []
    man = {"mode": "lockstep", "parameters": synchro_sim.Params().to_dict(), "period_ns": PERIOD_NS,
           "dt_max": synchro_sim.DEFAULT_DT_MAX}
    with BagWriter(path, manifest=man, schemas=schema_and_hash,
                   topics=[TopicMetadata("/synchro/joint_states", "sensor_msgs/msg/JointState"),
                           TopicMetadata("/synchro/shift_force", "std_msgs/msg/Float64"),
                           TopicMetadata("/synchro/phase", "std_msgs/msg/String"),
                           TopicMetadata("/synchro/run", "std_msgs/msg/UInt32")]) as w:
        t = 1_800_000_000_000_000_000
        for number, rate in ((1, 2000.0), (2, 3000.0)):
            res = synchro_sim.simulate(synchro_sim.Params(), synchro_sim.profiles.RampProfile(rate, 400.0),
                                       t_end=0.4)
            results.append(res)
            w.write("/synchro/run", b"\x00\x01\x00\x00" + number.to_bytes(4, "little"), t, t)
            label = None
            for k in range(len(res.t)):
                if res.phase[k] != label:  # a change goes out before the state of its tick
                    label = res.phase[k]
                    t += 10_000
                    w.write("/synchro/phase", cdr.encode_string(str(label)), t, t)
                t += 10_000
                js = cdr.encode_joint_state(k * PERIOD_NS, JOINT_NAMES, res.q[k], res.qd[k], [0.0] * 5,
                                            frame_id=run_frame_id(number))
                w.write("/synchro/joint_states", js, t, t)
                if k < len(res.t) - 1:  # the controller answers every state but the last
                    t += 10_000
                    w.write("/synchro/shift_force", cdr.encode_float64(float(res.commands[k])), t, t)
    return results


def test_a_bag_of_two_runs_is_analysed_run_by_run(tmp_path):

    bag = tmp_path / "two_runs"
    sims = _two_run_bag(bag)
    outs = analyze([bag])
    assert [o.error for o in outs] == [None, None]
    assert [o.metrics["run"] for o in outs] == ["two_runs#run_000001", "two_runs#run_000002"]
    for o, sim in zip(outs, sims):  # each run on its own: no metric mixes two
        # without the internal topic the bag resolves t_sync to the state (tick) that shows it
        tick = math.ceil(sim.t_sync / 1e-3 - 1e-9) * 1e-3
        assert abs(o.metrics["t_sync"] - tick) < 1e-12
        assert o.metrics["duration"] == pytest.approx(sim.t[-1])
    with open_bag(bag) as b:
        runs = info.runs_of(b)
    assert [(r["run"], r["states"], r["t_first_s"]) for r in runs] == [
        (1, len(sims[0].t), 0.0), (2, len(sims[1].t), 0.0)]
    for r in load_runs(bag):
        assert np.all(np.diff(r.stamp_ns) > 0)
