"""synchro-bag live against an independent Foxglove WebSocket client.

A lockstep simulation node, the bridge (``python -m synchro_bag live``) and a
test controller (plain rclpy, answering each state it is allowed to answer)
run on a private ROS_DOMAIN_ID. The client is the ``websockets`` package
speaking subprotocol ``foxglove.sdk.v1``; payloads are decoded with rosbags,
schemas parsed with rosbags, and the node's parameters read back with plain
rclpy.
"""
from __future__ import annotations

import asyncio
import json
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import websockets
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

sys.path.insert(0, __file__.rsplit("/", 1)[0])
from rosutil import (
    SIM_NODE_NAME,
    Domain,
    NodeProcess,
    RosClient,
    start_sim_node,
    wait_until,
)

from synchro_msgs_py import topics as ct
from synchro_msgs_py.internal import INTERNAL_INDEX
from synchro_msgs_py.qos import qos_profile
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, String
from synchro_msgs_py.qos import PHASE_QOS
from synchro_bag.live import float64_cdr, float64_from_cdr, trigger_response_cdr, LiveError, LiveOptions

SUBPROTOCOL = "foxglove.sdk.v1"
JS = ct.resolve(ct.JOINT_STATES)
CMD = ct.resolve(ct.SHIFT_FORCE)
INTERNAL = ct.resolve(ct.INTERNAL)
FORCE = 300.0  # what the test controller answers with, N
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def _live_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "synchro_bag", "live", *args]


class Controller:
    """Answers each joint_states message with FORCE while it has budget (``give``)."""

    def __init__(self, domain) -> None:

        self.ros = RosClient(domain, "test_controller")
        self.lock = threading.Lock()
        self.states: list[tuple[int, bytes]] = []  # (stamp ns, exact CDR)
        self.internal: list = []
        self.budget = 0
        self.pending = False
        self.sent = 0
        node = self.ros.node
        self._Float64 = Float64
        sub = node.create_subscription(JointState, JS, self._on_state, qos_profile(ct.JOINT_STATES), raw=True)
        node.create_subscription(Float64MultiArray, INTERNAL, self._on_internal, qos_profile(ct.INTERNAL))
        wait_until(lambda: sub.get_publisher_count() >= 1, 30, "the node's joint_states publisher")
        # publisher last: the lockstep node starts once it sees it, and our reader is matched by then
        self.pub = node.create_publisher(Float64, CMD, qos_profile(ct.SHIFT_FORCE))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.ros.spin_once(0.02)

    def _on_state(self, raw: bytes) -> None:
        msg = TYPESTORE.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        with self.lock:
            self.states.append((stamp, bytes(raw)))
            if self.budget > 0:
                self._answer()
            else:
                self.pending = True

    def _on_internal(self, msg) -> None:
        with self.lock:
            self.internal.append(msg)

    def _answer(self) -> None:
        self.budget -= 1
        self.sent += 1
        self.pub.publish(self._Float64(data=FORCE))

    def give(self, n: int) -> None:
        with self.lock:
            self.budget += n
            if self.pending:
                self.pending = False
                self._answer()

    def count(self) -> int:
        with self.lock:
            return len(self.states)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.ros.close()


@pytest.fixture(scope="module")
def rig():
    with Domain() as dom:
        node = start_sim_node(dom, mode="lockstep")
        bridge = NodeProcess(_live_argv("--port", "0", "--wait", "60"), dom.env())
        ctl = None
        try:
            m = wait_until(lambda: re.search(r"ws://127\.0\.0\.1:(\d+)", bridge.output()) or not bridge.alive(),
                           90, "the bridge's listening line")
            assert bridge.alive(), bridge.output()
            port = int(m.group(1))
            ctl = Controller(dom)
            wait_until(lambda: ctl.count() >= 1, 30, "tick 0")
            yield {"port": port, "bridge": bridge, "node": node, "ctl": ctl, "domain": dom}
        finally:
            if ctl is not None:
                ctl.close()
            bridge.close()
            node.close()


# ---------------------------------------------------------------------- client helpers
async def _connect(port: int):
    ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None)
    hello: dict = {}
    while not {"serverInfo", "advertise", "advertiseServices"} <= hello.keys():
        msg = await asyncio.wait_for(ws.recv(), 10)
        if isinstance(msg, str):
            obj = json.loads(msg)
            hello.setdefault(obj["op"], obj)
    return ws, hello


async def _until(ws, pred, timeout: float, what: str, keep=None):
    """Receive until ``pred(msg)`` is true for one message; return it (others go to ``keep``)."""
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError(f"no {what} within {timeout:g} s")
        try:
            raw = await asyncio.wait_for(ws.recv(), left)
        except TimeoutError:
            raise TimeoutError(f"no {what} within {timeout:g} s") from None
        msg = json.loads(raw) if isinstance(raw, str) else raw
        if pred(msg):
            return msg
        if keep is not None:
            keep.append(msg)


def _json_op(op: str, **match):
    return lambda m: isinstance(m, dict) and m.get("op") == op and all(m.get(k) == v for k, v in match.items())


async def _sync(ws, tag: str, keep=None) -> None:
    """Round trip through the server: every earlier request of this client has been handled."""
    await ws.send(json.dumps({"op": "getParameters", "parameterNames": ["no_such_parameter"], "id": tag}))
    await _until(ws, _json_op("parameterValues", id=tag), 10, f"answer to {tag}", keep)


def _channel_ids(hello) -> dict[str, dict]:
    return {c["topic"]: c for c in hello["advertise"]["channels"]}


def _message_data(frame: bytes) -> tuple[int, int, bytes]:
    assert frame[0] == 0x01
    sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
    return sub_id, log_time, frame[13:]


# ---------------------------------------------------------------------- tests
def _listening(port: int) -> list[str]:
    """Local addresses of the LISTEN sockets on ``port`` (from /proc/net/tcp and tcp6)."""
    found = []
    for name in ("tcp", "tcp6"):
        for line in Path(f"/proc/net/{name}").read_text().splitlines()[1:]:
            local, _remote, state = line.split()[1:4]
            addr, p = local.split(":")
            if state == "0A" and int(p, 16) == port:
                found.append(addr)
    return found


def test_listens_on_localhost_only(rig):
    addrs = _listening(rig["port"])
    assert addrs == ["0100007F"], addrs  # 127.0.0.1, little-endian hex; nothing on 0.0.0.0 or ::


def test_advertised_channels_encodings_and_schemas(rig):
    async def go():
        ws, hello = await _connect(rig["port"])
        await ws.close()
        return ws.subprotocol, hello

    subprotocol, hello = asyncio.run(go())
    assert subprotocol == SUBPROTOCOL
    info = hello["serverInfo"]
    assert {"clientPublish", "services", "parameters"} <= set(info["capabilities"])
    assert "cdr" in info["supportedEncodings"]
    chans = _channel_ids(hello)
    assert set(chans) == {spec.resolved() for spec in ct.TOPICS}
    assert {"/clock", "/diagnostics"} <= set(chans)
    for spec in ct.TOPICS:
        c = chans[spec.resolved()]
        assert c["encoding"] == "cdr" and c["schemaEncoding"] == "ros2msg"
        assert c["schemaName"] == spec.type
        # the installed .msg comes first, and rosbags reads the whole text as that type
        pkg, _kind, name = spec.type.split("/")
        msg_file = Path(sys.prefix, "share", pkg, "msg", f"{name}.msg").read_text()
        assert c["schema"].startswith(msg_file)
        parsed = get_types_from_msg(c["schema"], spec.type)
        assert [f[0] for f in parsed[spec.type][1]] == [f[0] for f in TYPESTORE.fielddefs[spec.type][1]]
    (svc,) = hello["advertiseServices"]["services"]
    assert svc["name"] == ct.resolve(ct.RESET) and svc["type"] == "std_srvs/srv/Trigger"
    assert svc["request"]["encoding"] == "cdr"
    assert "bool success" in svc["response"]["schema"] and "string message" in svc["response"]["schema"]


def test_joint_states_are_the_nodes_own_bytes(rig):
    ctl: Controller = rig["ctl"]
    n = 40

    async def go():
        ws, hello = await _connect(rig["port"])
        cid = _channel_ids(hello)[JS]["id"]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 5, "channelId": cid}]}))
        await _sync(ws, "sync-js")
        t0 = time.time_ns()
        first = ctl.count()
        ctl.give(n)
        frames = []
        while len(frames) < n:
            m = await _until(ws, lambda m: isinstance(m, bytes) and m[0] == 1, 30, "joint_states frames")
            frames.append(_message_data(m))
        t1 = time.time_ns()
        await ws.close()
        return frames, first, t0, t1

    frames, first, t0, t1 = asyncio.run(go())
    wait_until(lambda: ctl.count() >= first + n, 30, "the controller's states")
    with ctl.lock:
        by_stamp = dict(ctl.states)
    new_stamps = [s for s, _raw in ctl.states[first:first + n]]
    got = {}
    for sub_id, log_time, payload in frames:
        assert sub_id == 5
        assert t0 <= log_time <= t1  # receive time on this host's wall clock
        msg = TYPESTORE.deserialize_cdr(payload, "sensor_msgs/msg/JointState")
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        assert payload == by_stamp[stamp]  # exact CDR, as the node published it
        theirs = TYPESTORE.deserialize_cdr(by_stamp[stamp], "sensor_msgs/msg/JointState")
        assert list(msg.position) == list(theirs.position) and list(msg.velocity) == list(theirs.velocity)
        assert len(msg.name) == 5
        got[stamp] = msg
    assert set(new_stamps) <= set(got)  # every state published after the subscription arrived


def test_a_new_subscriber_gets_the_latched_phase_history(rig):


    phase = ct.resolve(ct.PHASE)
    with RosClient(rig["domain"], "test_phase_reader") as ros:  # a late transient_local reader: the truth
        labels = ros.collect(phase, String, PHASE_QOS)
        ros.spin_until(lambda: labels, 20, "the phase history")
        ros.spin_for(0.3)  # the history arrives as one burst; take all of it
        truth = [m.data for m in labels]

    async def go():
        ws, hello = await _connect(rig["port"])
        cid = _channel_ids(hello)[phase]["id"]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 9, "channelId": cid}]}))
        first = await _until(ws, lambda m: isinstance(m, bytes) and m[0] == 1, 10, "the phase history")
        frames = [first]
        await _sync(ws, "sync-phase", frames)
        await ws.close()
        return [_message_data(f) for f in frames if isinstance(f, bytes) and f[0] == 1]

    got = [TYPESTORE.deserialize_cdr(p, "std_msgs/msg/String").data for sub, _t, p in asyncio.run(go())
           if sub == 9]
    assert got and got == truth[-len(got):]


def test_client_published_shift_force_reaches_the_node(rig):
    ctl: Controller = rig["ctl"]
    value = 1234.5
    payload = TYPESTORE.serialize_cdr(TYPESTORE.types["std_msgs/msg/Float64"](data=value), "std_msgs/msg/Float64")

    async def go():
        ws, _hello = await _connect(rig["port"])
        await ws.send(json.dumps({"op": "advertise", "channels": [
            {"id": 3, "topic": CMD, "encoding": "cdr", "schemaName": "std_msgs/msg/Float64"}]}))
        await _sync(ws, "sync-adv")
        before = ctl.count()
        sent_before = ctl.sent
        await ws.send(b"\x01" + struct.pack("<I", 3) + payload)
        await asyncio.get_running_loop().run_in_executor(
            None, lambda: wait_until(lambda: ctl.count() > before, 20, "the tick the client's command answers"))
        await ws.close()
        return before, sent_before

    # the controller has no budget left: the run waits for a command, which only the client sends
    wait_until(lambda: ctl.pending, 20, "the lockstep node waiting for a command")
    before, sent_before = asyncio.run(go())
    assert ctl.sent == sent_before
    wait_until(lambda: len(ctl.internal) >= before + 1, 10, "internal of the answered tick")
    with ctl.lock:
        applied = ctl.internal[before].data[INTERNAL_INDEX["shift_force_applied"]]
    assert applied == value
    assert "client" in rig["bridge"].output() and f"publishes on {CMD}" in rig["bridge"].output()


def test_json_shift_force_reaches_the_node_and_a_malformed_one_does_not(rig):
    ctl: Controller = rig["ctl"]
    value = 250.25

    async def go():
        ws, _hello = await _connect(rig["port"])
        await ws.send(json.dumps({"op": "advertise", "channels": [
            {"id": 8, "topic": CMD, "encoding": "json", "schemaName": "std_msgs/msg/Float64"},
            {"id": 9, "topic": CMD, "encoding": "cdr", "schemaName": "std_msgs/Float64"}]}))
        await _sync(ws, "sync-json")
        before = ctl.count()
        statuses = []
        await ws.send(b"\x01" + struct.pack("<I", 9) + b"\x00\x01\x00\x00\x01\x02")  # 6 bytes: not a Float64
        await ws.send(b"\x01" + struct.pack("<I", 8) + b'{"data": "fast"}')
        await _until(ws, lambda m: _json_op("status")(m) and "expected" in m["message"], 10,
                     "the refusal of the malformed json", statuses)
        await _sync(ws, "sync-bad")
        assert ctl.count() == before  # neither advanced the stalled run
        await ws.send(b"\x01" + struct.pack("<I", 8) + json.dumps({"data": value}).encode())
        await asyncio.get_running_loop().run_in_executor(
            None, lambda: wait_until(lambda: ctl.count() > before, 20, "the tick the json command answers"))
        await ws.close()
        return before, statuses

    wait_until(lambda: ctl.pending, 20, "the lockstep node waiting for a command")
    before, statuses = asyncio.run(go())
    assert any("12 bytes" in s["message"] for s in statuses if isinstance(s, dict)), statuses
    wait_until(lambda: len(ctl.internal) >= before + 1, 10, "internal of the answered tick")
    with ctl.lock:
        assert ctl.internal[before].data[INTERNAL_INDEX["shift_force_applied"]] == value


def test_publishing_to_another_topic_is_refused(rig):
    phase = ct.resolve(ct.PHASE)

    async def go():
        ws, _hello = await _connect(rig["port"])
        await ws.send(json.dumps({"op": "advertise", "channels": [
            {"id": 4, "topic": phase, "encoding": "cdr", "schemaName": "std_msgs/msg/String"},
            {"id": 6, "topic": CMD, "encoding": "cdr", "schemaName": "std_msgs/msg/String"}]}))
        status = await _until(ws, lambda m: _json_op("status")(m) and phase in m["message"], 10,
                              "a refusal status")
        wrong_type = await _until(ws, lambda m: _json_op("status")(m) and CMD in m["message"], 10,
                                  "a refusal of the wrong type")
        text = TYPESTORE.serialize_cdr(TYPESTORE.types["std_msgs/msg/String"](data="1e"), "std_msgs/msg/String")
        await ws.send(b"\x01" + struct.pack("<I", 4) + text)
        await _sync(ws, "sync-refused")
        await ws.close()
        return status, wrong_type

    status, wrong_type = asyncio.run(go())
    assert "refused" in status["message"] and status["level"] == 1
    assert "std_msgs/msg/Float64" in wrong_type["message"]
    out = rig["bridge"].output()
    assert re.search(rf"refused client \d+'s channel on {re.escape(phase)}", out), out
    assert "refused a message from client" in out
    pubs = rig["ctl"].ros.node.get_publishers_info_by_topic(phase)
    assert [p.node_name for p in pubs] == ["simulation_node"]


def _trigger_response_type():
    types = get_types_from_msg("bool success\nstring message", "test_live/msg/TriggerResponse")
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(types)
    return store


def test_reset_service(rig):
    ctl: Controller = rig["ctl"]
    store = _trigger_response_type()

    async def go():
        ws, hello = await _connect(rig["port"])
        (svc,) = hello["advertiseServices"]["services"]
        enc = b"cdr"
        before = ctl.count()
        # Trigger's request is an empty structure: one padding byte after the header
        await ws.send(b"\x02" + struct.pack("<III", svc["id"], 77, len(enc)) + enc + b"\x00\x01\x00\x00\x00")
        resp = await _until(ws, lambda m: isinstance(m, bytes) and m[0] == 3, 20, "the reset's response")
        await ws.close()
        return svc["id"], resp, before

    sid, resp, before = asyncio.run(go())
    service_id, call_id, enc_len = struct.unpack_from("<III", resp, 1)
    assert (service_id, call_id) == (sid, 77)
    assert resp[13:13 + enc_len] == b"cdr"
    answer = store.deserialize_cdr(resp[13 + enc_len:], "test_live/msg/TriggerResponse")
    assert answer.success is True and "reset #1" in answer.message
    # the lockstep node starts again at tick 0
    wait_until(lambda: any(s == 0 for s, _r in ctl.states[before:]), 20, "tick 0 after the reset")


def test_parameters_get_and_set(rig):
    name = f"{SIM_NODE_NAME}.shift_force_max"

    async def go():
        ws, _hello = await _connect(rig["port"])
        await ws.send(json.dumps({"op": "getParameters", "parameterNames": [], "id": "all"}))
        everything = await _until(ws, _json_op("parameterValues", id="all"), 20, "all parameters")
        await ws.send(json.dumps({"op": "setParameters", "id": "ok",
                                  "parameters": [{"name": name, "value": 4000}]}))
        ok = await _until(ws, _json_op("parameterValues", id="ok"), 20, "the set's answer")
        await ws.send(json.dumps({"op": "setParameters", "id": "bad",
                                  "parameters": [{"name": name, "value": -1.0}]}))
        statuses = []
        bad = await _until(ws, _json_op("parameterValues", id="bad"), 20, "the refused set's answer", statuses)
        await ws.send(json.dumps({"op": "setParameters", "id": "ro",
                                  "parameters": [{"name": f"{SIM_NODE_NAME}.mode", "value": "realtime"}]}))
        ro = await _until(ws, _json_op("parameterValues", id="ro"), 20, "the read-only set's answer", statuses)
        await ws.close()
        return everything, ok, bad, ro, statuses

    everything, ok, bad, ro, statuses = asyncio.run(go())
    values = {p["name"]: p["value"] for p in everything["parameters"]}
    assert values[name] == 5000.0 and values[f"{SIM_NODE_NAME}.mode"] == "lockstep"
    assert f"{SIM_NODE_NAME}.sleeve_mass" in values or len(values) > 20
    assert [(p["name"], p["value"]) for p in ok["parameters"]] == [(name, 4000.0)]
    assert [(p["name"], p["value"]) for p in bad["parameters"]] == [(name, 4000.0)]
    assert [p["value"] for p in ro["parameters"]] == ["lockstep"]
    reasons = [s["message"] for s in statuses if isinstance(s, dict) and s.get("op") == "status"]
    assert any("out of range" in r and "shift_force_max" in r for r in reasons), reasons
    assert any("mode" in r and "read-only" in r.lower() for r in reasons), reasons
    (now,) = rig["ctl"].ros.get_parameters(SIM_NODE_NAME, "shift_force_max")
    assert now == 4000.0


def test_sigint_closes_and_prints_the_counts(rig):
    rc, seconds = rig["bridge"].stop(signal.SIGINT)
    out = rig["bridge"].output()
    assert rc == 0, out
    assert seconds < 1.0
    m = re.search(rf"  {re.escape(JS)}: received (\d+), forwarded (\d+)", out)
    assert m, out
    assert int(m.group(1)) >= int(m.group(2)) >= 40
    assert re.search(r"client publishes: 2 accepted, [1-9]\d* refused", out), out


# ---------------------------------------------------------------------- bad input
def _run_live(args, env, timeout=60):
    return subprocess.run(_live_argv(*args), check=False, env=env, capture_output=True, text=True, timeout=timeout)


def test_bad_input_gives_one_line_and_exit_2():
    with Domain() as dom:
        env = dom.env()
        busy = socket.socket()
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        try:
            cases = {
                "port": (["--port", str(busy.getsockname()[1]), "--wait", "0.2"], "Address already in use"),
                "namespace": (["--namespace", "bad ns", "--port", "0"], "bad namespace"),
                "node": (["--port", "0", "--wait", "0.3"], "no simulation node"),
                "topic": (["--topics", "nothing", "--port", "0"], "not in the contract"),
            }
            for what, (args, text) in cases.items():
                res = _run_live(args, env)
                assert res.returncode == 2, (what, res.stdout, res.stderr)
                lines = res.stderr.strip().splitlines()
                assert len(lines) == 1 and text in lines[0], (what, res.stderr)
        finally:
            busy.close()


# ---------------------------------------------------------------------- wire encoders
def test_cdr_encoders_against_rosbags():

    for v in (0.0, -1.5, 1234.5, float("inf")):
        ref = TYPESTORE.serialize_cdr(TYPESTORE.types["std_msgs/msg/Float64"](data=v), "std_msgs/msg/Float64")
        assert float64_cdr(v) == bytes(ref)
        assert float64_from_cdr(ref) == v
    with pytest.raises(ValueError):
        float64_from_cdr(b"\x00\x01\x00\x00\x00")
    with pytest.raises(ValueError):
        float64_from_cdr(b"\x07\x07\x00\x00" + bytes(8))
    store = _trigger_response_type()
    cls = store.types["test_live/msg/TriggerResponse"]
    for ok, text in ((True, "reset #3"), (False, ""), (True, "Größe")):
        ref = store.serialize_cdr(cls(success=ok, message=text), "test_live/msg/TriggerResponse")
        assert trigger_response_cdr(ok, text) == bytes(ref)


def test_another_namespace_and_a_topic_subset():
    ns = "bench/synchro"
    with Domain() as dom:
        node = start_sim_node(dom, mode="lockstep", ros_args=("-r", f"__ns:=/{ns}"))
        bridge = NodeProcess(_live_argv("--port", "0", "--wait", "60", "--namespace", ns,
                                        "--topics", "joint_states", "/diagnostics"), dom.env())
        try:
            m = wait_until(lambda: re.search(r"ws://127\.0\.0\.1:(\d+)", bridge.output()) or not bridge.alive(),
                           90, "the bridge's listening line")
            assert bridge.alive(), bridge.output()

            async def go():
                ws, hello = await _connect(int(m.group(1)))
                await ws.send(json.dumps({"op": "getParameters", "parameterNames": [], "id": "all"}))
                values = await _until(ws, _json_op("parameterValues", id="all"), 20, "the parameters")
                await ws.close()
                return hello, values

            hello, values = asyncio.run(go())
        finally:
            bridge.close()
            node.close()
    assert set(_channel_ids(hello)) == {f"/{ns}/joint_states", "/diagnostics"}
    assert hello["advertiseServices"]["services"][0]["name"] == f"/{ns}/reset"
    names = {p["name"] for p in values["parameters"]}
    assert f"/{ns}/simulation_node.shift_force_max" in names


def test_options_are_validated_with_the_field_named():

    assert LiveOptions().validate().specs() == ct.TOPICS
    assert [s.name for s in LiveOptions(topics=("/clock", "/synchro/phase")).validate().specs()] == [
        ct.PHASE, ct.CLOCK]
    for bad, word in (({"port": 70000}, "port"), ({"wait_s": -1.0}, "--wait"),
                      ({"wait_s": float("nan")}, "--wait"), ({"backlog": 0}, "--backlog"),
                      ({"namespace": "9lives"}, "namespace"), ({"topics": ("odom",)}, "odom")):
        with pytest.raises(LiveError, match=word):
            LiveOptions(**bad).validate()
