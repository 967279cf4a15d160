"""Joint names of ``sensor_msgs/JointState``, in synchro_sim's coordinate order.

``JointState.position[i]`` is ``q[i]`` of ``synchro_sim.COORDINATES[i]``; the
names are the ones a ROS tool shows, the coordinates the ones the model uses.
"""
from __future__ import annotations

#: Joint names, index i <-> synchro_sim.COORDINATES[i].
JOINT_NAMES: tuple[str, ...] = (
    "sleeve_axial",
    "sleeve_rotation",
    "ring_axial",
    "ring_rotation",
    "gear_rotation",
)

#: The model's coordinate names in the same order: a copy of synchro_sim.COORDINATES, so that
#: importing the contract's names does not load the model (tests/test_contract_names.py
#: checks the two are equal).
COORDINATE_NAMES: tuple[str, ...] = ("x_s", "theta_s", "x_r", "theta_r", "theta_g")

#: Units of JointState.position per joint.
JOINT_UNITS: tuple[str, ...] = ("m", "rad", "m", "rad", "rad")
#: Units of JointState.velocity per joint.
JOINT_VELOCITY_UNITS: tuple[str, ...] = ("m/s", "rad/s", "m/s", "rad/s", "rad/s")
#: Units of JointState.effort per joint (generalized applied force).
JOINT_EFFORT_UNITS: tuple[str, ...] = ("N", "N m", "N", "N m", "N m")

#: Joint name -> index into q.
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(JOINT_NAMES)}
#: synchro_sim coordinate name -> joint name.
JOINT_OF_COORDINATE: dict[str, str] = dict(zip(COORDINATE_NAMES, JOINT_NAMES))

NUM_JOINTS = len(JOINT_NAMES)
