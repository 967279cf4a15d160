"""A minimal outside shift controller in plain rclpy: reset, then push until engaged.

    python examples/my_controller.py [FORCE_N] [TIMEOUT_S] [SUBSCRIBERS]

It answers every joint_states message with one shift_force command, a ramp of 2 kN/s
(the paper's force rate) on the state's sim time up to FORCE_N, so it drives a
lockstep node tick by tick, and a realtime one at its publish rate (a step to the full
force before the ring is indexed can push the sleeve past it: a clash). It stops when the
node's phase topic says 'engaged' or 'clash'. It first waits for SUBSCRIBERS (default 1:
the node; 2 with a recorder running) on its command topic, so none of its commands is lost.
"""
import sys

import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

FORCE_N = float(sys.argv[1]) if len(sys.argv) > 1 else 300.0
TIMEOUT_S = float(sys.argv[2]) if len(sys.argv) > 2 else 30.0
SUBSCRIBERS = int(sys.argv[3]) if len(sys.argv) > 3 else 1
reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)

rclpy.init()
node = rclpy.create_node("my_controller")
pub = node.create_publisher(Float64, "/synchro/shift_force", reliable)
phase = {"now": ""}
node.create_subscription(String, "/synchro/phase", lambda m: phase.update(now=m.data), latched)
RATE_N_S = 2000.0


def answer(m: JointState) -> None:
    t = m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec  # sim time of this state
    pub.publish(Float64(data=min(FORCE_N, RATE_N_S * t)))


node.create_subscription(JointState, "/synchro/joint_states", answer, reliable)
reset = node.create_client(Trigger, "/synchro/reset")
if not reset.wait_for_service(timeout_sec=TIMEOUT_S):
    sys.exit("my_controller: no /synchro/reset service")
while pub.get_subscription_count() < SUBSCRIBERS:  # all must hear our first command
    rclpy.spin_once(node, timeout_sec=0.05)
done = reset.call_async(Trigger.Request())
rclpy.spin_until_future_complete(node, done, timeout_sec=TIMEOUT_S)
phase["now"] = ""
deadline = node.get_clock().now().nanoseconds + int(TIMEOUT_S * 1e9)
while phase["now"] not in ("engaged", "clash") and node.get_clock().now().nanoseconds < deadline:
    rclpy.spin_once(node, timeout_sec=0.05)
print(f"my_controller: {phase['now'] or 'timeout'} ({done.result().message})")
node.destroy_node()
rclpy.try_shutdown()
