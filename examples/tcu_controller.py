"""A small outside shift controller ("TCU") for campaign runs.

It answers every state of the simulation node with the force of a shift-force law, named
by the same spec strings as campaigns and ``synchro-sim run`` (``--profile``), scaled by
``--gain``. Run by a campaign::

    runs:
      - name: tcu
        controller:
          command: [python, ../../../../examples/tcu_controller.py, --profile, "slip_scheduled:max=450"]

The runner sets ``ROS_DOMAIN_ID`` and ``SYNCHRO_NAMESPACE`` (the node's namespace) and
stops it with SIGINT when the run ends. Alone: ``python examples/tcu_controller.py`` next
to a running ``synchro-node``.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from std_msgs.msg import Float64

from synchro_controller.sim_client import SimClient
from synchro_msgs_py import conversions as conv
from synchro_msgs_py import qos as cqos
from synchro_msgs_py import topics as ct
from synchro_msgs_py.phases import TERMINAL
from synchro_sim.laws import make_profile

#: Set by the campaign runner: how many readers of shift_force to wait for (node and recorder).
READERS_ENV = "SYNCHRO_COMMAND_READERS"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="slip_scheduled", help="shift-force law (spec string)")
    ap.add_argument("--gain", type=float, default=1.0, help="factor on the law's force")
    ap.add_argument("--rate", type=float, default=1000.0, help="the node's publish_rate, Hz")
    args = ap.parse_args(argv)
    try:
        law = make_profile(args.profile)
    except ValueError as exc:
        print(f"tcu_controller: {exc}", file=sys.stderr)
        return 2
    namespace = os.environ.get("SYNCHRO_NAMESPACE", "/synchro")
    period_ns = int(round(1e9 / args.rate))
    # our own SIGINT/SIGTERM: rclpy's would shut the context down under a running spin, which
    # then fails (exit code 1) if the signal comes while it builds its wait set
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda _n, _f: stop.set())
    node = rclpy.create_node("tcu_controller", namespace=namespace, start_parameter_services=False)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    sim = SimClient(node, namespace=namespace, executor=executor, command_publisher=False)
    # the contract's reliability and durability, with a deep history: a campaign's recorder
    # on a busy machine may ack later than the node, and keep-last 10 would drop its samples
    qos = cqos.qos_profile(ct.SHIFT_FORCE)
    qos.depth = 1000
    sim.force_pub = node.create_publisher(Float64, sim.topics[ct.SHIFT_FORCE], qos)
    # subscribe to the states only once our commands reach every reader the runner counts on
    # (the node and its recorder): the runner starts the run when it sees our subscriptions
    readers = int(os.environ.get(READERS_ENV, "1"))
    deadline = time.monotonic() + 30.0
    while sim.force_pub.get_subscription_count() < readers and time.monotonic() < deadline and not stop.is_set():
        executor.spin_once(timeout_sec=0.05)
    sim.subscribe_states()

    def answer(tick) -> None:
        if tick.phase in TERMINAL:
            return  # nothing left to control
        obs = conv.observation_from_messages(tick.t_ns // period_ns, tick.joint_states, tick.phase,
                                             internal=tick.internal)
        sim.send_force(args.gain * law(obs))

    sim.on_tick(answer)
    print(f"tcu_controller: {args.profile} x {args.gain:g} on {namespace}, "
          f"ROS_DOMAIN_ID {os.environ.get('ROS_DOMAIN_ID', '0')}", flush=True)
    try:
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    print("tcu_controller: stopped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
