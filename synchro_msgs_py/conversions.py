"""Conversions between synchro_sim's state and the contract's messages.

The simulation node calls the ``*_from_outputs`` functions every tick (1 kHz),
so they avoid the generated setters' per-element checks: float arrays are
handed over as ``array.array('d')`` (the setters' fast path) and a message
object passed back in as ``msg`` is refilled instead of rebuilt. Times on the
wire are integer nanoseconds; ``builtin_interfaces/Time`` splits them with
floor division, as :meth:`rclpy.time.Time.to_msg` does.

Functions taking ``outputs`` accept any object with the attributes of
``synchro_sim.StepOutputs`` (``q``, ``qd``, ``effort``, ``cone_torque``, ...).
"""
from __future__ import annotations

import math
from array import array

import numpy as np
from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension, String
from synchro_sim.profiles import Observation

from .internal import (INTERNAL_FIELDS, INTERNAL_INDEX, INTERNAL_LABEL, INTERNAL_NAMED_FIELDS, LAMBDA_FIELDS,
                       NUM_INTERNAL)
from .joints import JOINT_NAMES, NUM_JOINTS
from .phases import PHASE_CODES, phase_code

_NS = 1_000_000_000
_JOINT_NAMES_LIST = list(JOINT_NAMES)
_ZEROS_LAMBDA = array("d", bytes(8 * len(LAMBDA_FIELDS)))
_IDX_CONE_TORQUE = INTERNAL_INDEX["cone_torque"]
_IDX_CHAMFER_FORCE = INTERNAL_INDEX["chamfer_force"]
_IDX_PHASE_START = INTERNAL_INDEX["phase_start"]


def ns_to_time(ns: int, msg: Time | None = None) -> Time:
    """Integer nanoseconds -> ``builtin_interfaces/Time`` (refills ``msg`` if given)."""
    if msg is None:
        msg = Time()
    sec, nanosec = divmod(int(ns), _NS)
    msg.sec = sec
    msg.nanosec = nanosec
    return msg


def time_to_ns(t: Time) -> int:
    """``builtin_interfaces/Time`` -> integer nanoseconds (exact)."""
    return t.sec * _NS + t.nanosec


def clock_from_ns(ns: int, msg: Clock | None = None) -> Clock:
    """``rosgraph_msgs/Clock`` carrying simulation time ``ns`` (refills ``msg`` if given)."""
    if msg is None:
        msg = Clock()
    ns_to_time(ns, msg.clock)
    return msg


def phase_msg(label: str) -> String:
    """``std_msgs/String`` for the phase topic; ValueError for an unknown label."""
    if label not in PHASE_CODES:
        phase_code(label)  # raises with the list of known labels
    msg = String()
    msg.data = label
    return msg


def force_msg(force_n: float) -> Float64:
    """``std_msgs/Float64`` shift-force command in N."""
    msg = Float64()
    msg.data = float(force_n)
    return msg


def _doubles(values) -> array:
    # numpy float64 arrays: one memcpy; anything else: element-wise.
    tobytes = getattr(values, "tobytes", None)
    if tobytes is not None and getattr(values, "dtype", None) is not None and values.dtype.char == "d":
        return array("d", tobytes())
    return array("d", map(float, values))


def joint_state_from_outputs(outputs, stamp_ns: int, msg: JointState | None = None) -> JointState:
    """``sensor_msgs/JointState`` of one tick.

    Parameters
    ----------
    outputs : synchro_sim.StepOutputs
        ``q``, ``qd`` and ``effort`` (5 each, COORDINATES order) are used.
    stamp_ns : int
        Simulation time of the sample in ns (goes to ``header.stamp``).
    msg : JointState, optional
        A message to refill (saves about half the cost); its names are
        (re)set only if they differ from :data:`JOINT_NAMES`.

    Returns
    -------
    JointState
        ``name`` = JOINT_NAMES, ``position`` = q, ``velocity`` = qd,
        ``effort`` = the applied generalized forces; ``header.frame_id`` empty.
    """
    if msg is None:
        msg = JointState()
        msg.name = list(_JOINT_NAMES_LIST)
    elif msg.name != _JOINT_NAMES_LIST:
        msg.name = list(_JOINT_NAMES_LIST)
    sec, nanosec = divmod(int(stamp_ns), _NS)
    stamp = msg.header.stamp
    stamp.sec = sec
    stamp.nanosec = nanosec
    msg.position = _doubles(outputs.q)
    msg.velocity = _doubles(outputs.qd)
    msg.effort = _doubles(outputs.effort)
    return msg


def internal_values(outputs, *, phase_start_s: float | None = None) -> array:
    """The internal vector of one tick as ``array('d')`` in INTERNAL_FIELDS order.

    ``phase_start_s`` defaults to ``outputs.phase_start`` when the outputs
    carry it, NaN otherwise.
    """
    if phase_start_s is None:
        phase_start_s = getattr(outputs, "phase_start", math.nan)
    data = array("d", (
        outputs.cone_torque,
        outputs.cone_normal_force,
        outputs.chamfer_force,
        outputs.spline_torque,
        outputs.drive_torque,
        outputs.slip,
        outputs.friction_power,
        outputs.shift_force,
        PHASE_CODES[outputs.phase],
        phase_start_s,
        1.0 if outputs.synchronized else 0.0,
        1.0 if outputs.engaged else 0.0,
    ))
    lambdas = outputs.lambdas
    if lambdas is None or len(lambdas) == 0:
        data.extend(_ZEROS_LAMBDA)
    else:
        if len(lambdas) != len(LAMBDA_FIELDS):
            raise ValueError(
                f"outputs.lambdas has {len(lambdas)} entries, the contract has "
                f"{len(LAMBDA_FIELDS)} (synchro_sim.CONSTRAINTS)"
            )
        data.extend(_doubles(lambdas))
    data.append(getattr(outputs, "cone_friction_work", math.nan))
    data.append(getattr(outputs, "cone_temperature", math.nan))
    return data


def _new_internal_msg() -> Float64MultiArray:
    msg = Float64MultiArray()
    dim = MultiArrayDimension()
    dim.label = INTERNAL_LABEL
    dim.size = NUM_INTERNAL
    dim.stride = NUM_INTERNAL
    msg.layout.dim = [dim]
    msg.layout.data_offset = 0
    return msg


def internal_from_outputs(outputs, msg: Float64MultiArray | None = None, *,
                          phase_start_s: float | None = None) -> Float64MultiArray:
    """``std_msgs/Float64MultiArray`` for the internal topic (refills ``msg`` if given).

    ``layout.dim[0]`` is ``label`` = the comma-separated INTERNAL_FIELDS,
    ``size`` = ``stride`` = their number. See :func:`internal_values` for
    ``phase_start_s``.
    """
    if msg is None:
        msg = _new_internal_msg()
    msg.data = internal_values(outputs, phase_start_s=phase_start_s)
    return msg


def internal_fields_of(msg: Float64MultiArray) -> tuple[str, ...]:
    """Field names a received internal message declares (its ``layout.dim[0].label``).

    ValueError if the label is missing or does not match the data length.
    """
    dims = msg.layout.dim
    if not dims or not dims[0].label:
        raise ValueError("internal message has no field labels in layout.dim[0].label")
    names = tuple(dims[0].label.split(","))
    if len(names) != len(msg.data):
        raise ValueError(f"internal message labels {len(names)} fields but carries {len(msg.data)} values")
    return names


def internal_to_dict(msg: Float64MultiArray) -> dict[str, float]:
    """Field name -> value of a received internal message, by its own labels.

    Reading by label rather than position keeps old recordings readable if
    fields are ever added.
    """
    names = internal_fields_of(msg)
    return dict(zip(names, msg.data))


def internal_named_msg(stamp_ns: int, values, frame_id: str = "") -> JointState:
    """``sensor_msgs/JointState`` of the ``internal_named`` topic as a message object.

    ``values``: the INTERNAL_NAMED_FIELDS values (the internal vector of
    :func:`internal_values`, then the command as received). The node publishes the same
    message as bytes (:class:`synchro_msgs_py.wire.NamedValuesWire`); this is for clients
    and tests that want the object.
    """
    values = _doubles(values)
    if len(values) != len(INTERNAL_NAMED_FIELDS):
        raise ValueError(f"internal_named: {len(values)} values, the contract has {len(INTERNAL_NAMED_FIELDS)}")
    msg = JointState()
    msg.name = list(INTERNAL_NAMED_FIELDS)
    ns_to_time(stamp_ns, msg.header.stamp)
    msg.header.frame_id = frame_id
    msg.position = values
    return msg


def internal_named_to_dict(msg) -> dict[str, float]:
    """Field name -> value of a received ``internal_named`` message, by its own names.

    ValueError when ``name`` and ``position`` differ in length.
    """
    if len(msg.name) != len(msg.position):
        raise ValueError(f"internal_named message names {len(msg.name)} fields but carries "
                         f"{len(msg.position)} values")
    return dict(zip(msg.name, msg.position))


def _field(msg: Float64MultiArray, name: str, index: int) -> float:
    dims = msg.layout.dim
    if dims and dims[0].label == INTERNAL_LABEL:
        return msg.data[index]
    return internal_to_dict(msg)[name]


def joint_arrays(joint_state: JointState):
    """(q, qd, effort) as numpy arrays in COORDINATES order, matched by joint name.

    Missing velocity or effort arrays come back as NaN; a missing joint name
    is a ValueError.
    """

    names = joint_state.name
    n = len(names)
    out = []
    if list(names) == _JOINT_NAMES_LIST:
        for field in (joint_state.position, joint_state.velocity, joint_state.effort):
            out.append(np.array(field, dtype=float) if len(field) == NUM_JOINTS else np.full(NUM_JOINTS, np.nan))
        return tuple(out)
    try:
        order = [list(names).index(j) for j in JOINT_NAMES]
    except ValueError:
        missing = [j for j in JOINT_NAMES if j not in names]
        raise ValueError(f"joint state lacks joints {missing}; has {list(names)}") from None
    for field in (joint_state.position, joint_state.velocity, joint_state.effort):
        if len(field) == n:
            arr = np.asarray(field, dtype=float)
            out.append(arr[order])
        else:
            out.append(np.full(NUM_JOINTS, np.nan))
    return tuple(out)


def observation_from_messages(k: int, joint_state: JointState, phase_label: str,
                              phase_start_s: float | None = None,
                              internal: Float64MultiArray | None = None):
    """A ``synchro_sim.profiles.Observation`` rebuilt from received messages.

    What a closed-loop controller hands its profile: the same observation
    ``Stepper.observation(k)`` gives offline, so a lockstep run reproduces
    ``simulate()``.

    Parameters
    ----------
    k : int
        Tick index.
    joint_state : JointState
        State of tick k; ``t`` is its stamp in s (``stamp_ns * 1e-9``).
    phase_label : str
        Current phase (the latched phase topic).
    phase_start_s : float, optional
        Start of the current phase in s; taken from ``internal``'s
        ``phase_start`` when omitted.
    internal : Float64MultiArray, optional
        Internal vector of tick k; supplies ``cone_torque`` and
        ``chamfer_force`` (0.0 without it).
    """

    if phase_label not in PHASE_CODES:
        phase_code(phase_label)
    q, qd, _effort = joint_arrays(joint_state)
    cone_torque = chamfer_force = 0.0
    if internal is not None:
        cone_torque = _field(internal, "cone_torque", _IDX_CONE_TORQUE)
        chamfer_force = _field(internal, "chamfer_force", _IDX_CHAMFER_FORCE)
        if phase_start_s is None:
            phase_start_s = _field(internal, "phase_start", _IDX_PHASE_START)
    if phase_start_s is None:
        raise ValueError("phase_start_s is needed when no internal message is given")
    if math.isnan(phase_start_s):
        raise ValueError("the internal message carries no phase_start (NaN); pass phase_start_s")
    t = time_to_ns(joint_state.header.stamp) * 1e-9
    # Tuples of Python floats, as Stepper.observation builds them.
    return Observation(k, t, phase_label, float(phase_start_s), tuple(q.tolist()), tuple(qd.tolist()),
                       cone_torque=float(cone_torque), chamfer_force=float(chamfer_force))


__all__ = [
    "ns_to_time", "time_to_ns", "clock_from_ns", "phase_msg", "force_msg",
    "joint_state_from_outputs", "internal_values", "internal_from_outputs",
    "internal_fields_of", "internal_to_dict", "joint_arrays", "observation_from_messages",
    "internal_named_msg", "internal_named_to_dict", "INTERNAL_FIELDS",
]
