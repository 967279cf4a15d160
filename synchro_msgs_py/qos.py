"""Quality of service of every topic, and its rosbag2 (Jazzy) serialization.

Choices (a subscriber should use the same profile; see ``docs/interface.md``):

``command`` (``shift_force``): reliable, volatile, keep-last 10.
    Reliable because in lockstep a lost command stalls the simulation for a
    tick until the controller repeats it. Volatile because a stale set-point
    must never reach a simulation that starts or resets later. A short queue
    bounds the latency a burst can build up: the node consumes the newest
    command, so a deep queue would only delay it.
``state`` (``joint_states``, ``internal``): reliable, volatile, keep-last 1000.
    A test client and a recorder must see every 1 kHz sample. Best-effort
    drops samples under load, and the small shared machines this runs on
    stall a process for 15-165 ms at the tail, so the queue holds 1 s of
    samples (at about 250 bytes each). Keep-last keeps the publisher
    non-blocking: a subscriber that falls further behind loses the oldest
    samples rather than slowing the simulation down.
``phase``: reliable, transient_local, keep-last 13 (one per label).
    Latched: a late subscriber that also asks for transient_local gets the
    phase history of the run, the newest label last. The depth is the number
    of labels because several changes can fall in one tick (1d -> 1e -> 1f
    within 0.4 ms); with a history of 1 a reliable writer may overwrite a
    label before the reader has it, so a subscriber that needs every change
    asks for the same depth.
``diagnostics``: reliable, volatile, keep-last 10 (the ROS default, what
    diagnostic aggregators subscribe with).
``clock``: reliable, volatile, keep-last 1. Reliable offers match both
    rclpy's best-effort ``/clock`` subscription and reliable recorders.

``run``: reliable, transient_local, keep-last 1. Latched: a late subscriber
    that asks for transient_local gets the number of the current run.

Importing this module does not import rclpy; the :class:`rclpy.qos.QoSProfile`
objects (``COMMAND_QOS``, ``STATE_QOS``, ``PHASE_QOS``, ``DIAGNOSTICS_QOS``,
``CLOCK_QOS``, ``RUN_QOS``) are built on first access.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

from .bag.qos import DURATION_INFINITE, DURATION_UNSPECIFIED, QosProfile, dump_qos_profiles
from .topics import topic_spec


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile in rmw's string vocabulary (``rmw_qos_*_policy_to_str``).

    Attributes
    ----------
    reliability : str
        ``"reliable"`` or ``"best_effort"``.
    durability : str
        ``"volatile"`` or ``"transient_local"``.
    depth : int
        Keep-last depth.
    history : str
        ``"keep_last"`` (the only history used here).
    """

    reliability: str
    durability: str
    depth: int
    history: str = "keep_last"

    def to_profile(self):
        """The equivalent :class:`rclpy.qos.QoSProfile` (a new object each call)."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: PLC0415 - rclpy: 0.05-0.1 s; the bag tools read QoS without ROS

        return QoSProfile(
            history=HistoryPolicy[self.history.upper()],
            depth=self.depth,
            reliability=ReliabilityPolicy[self.reliability.upper()],
            durability=DurabilityPolicy[self.durability.upper()],
        )

    def describe(self) -> str:
        """Short human form, e.g. ``"reliable, volatile, keep_last 10"``."""
        return f"{self.reliability}, {self.durability}, {self.history} {self.depth}"


#: Profile key (the ``qos`` column of :data:`synchro_msgs_py.topics.TOPICS`) -> profile.
QOS_SPECS: dict[str, QosSpec] = {
    "command": QosSpec("reliable", "volatile", 10),
    "state": QosSpec("reliable", "volatile", 1000),
    "phase": QosSpec("reliable", "transient_local", 13),  # len(PHASES) + engaged/clash
    "diagnostics": QosSpec("reliable", "volatile", 10),
    "clock": QosSpec("reliable", "volatile", 1),
    "run": QosSpec("reliable", "transient_local", 1),
}

_CONSTANT_KEYS = {
    "COMMAND_QOS": "command",
    "STATE_QOS": "state",
    "PHASE_QOS": "phase",
    "DIAGNOSTICS_QOS": "diagnostics",
    "CLOCK_QOS": "clock",
    "RUN_QOS": "run",
}


@lru_cache(maxsize=None)
def _profile_for_key(key: str):
    return QOS_SPECS[key].to_profile()


def qos_spec(topic: str) -> QosSpec:
    """:class:`QosSpec` of a topic (relative name, absolute name, or resolved name)."""
    return QOS_SPECS[topic_spec(topic).qos]


def qos_profile(topic: str):
    """:class:`rclpy.qos.QoSProfile` of a topic, shared (do not mutate it)."""
    return _profile_for_key(topic_spec(topic).qos)


def __getattr__(name: str):
    key = _CONSTANT_KEYS.get(name)
    if key is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return _profile_for_key(key)


def offered_profile(topic: str, *, as_discovered: bool = True) -> QosProfile:
    """One entry of rosbag2's ``offered_qos_profiles`` for the node's publisher of ``topic``.

    Parameters
    ----------
    topic : str
        Topic name.
    as_discovered : bool
        True (default): what ``ros2 bag record`` stores for the node's
        publisher, i.e. the offer as DDS discovery reports it (Fast DDS on
        Jazzy, checked with ``get_publishers_info_by_topic``): history
        ``unknown``, depth 0, the offered reliability and durability, every
        duration infinite, liveliness ``automatic``. False: the profile as
        configured (``keep_last``, its depth, unspecified durations,
        liveliness ``system_default``).
    """
    spec = qos_spec(topic)
    if as_discovered:
        history, depth, dur, liveliness = "unknown", 0, DURATION_INFINITE, "automatic"
    else:
        history, depth, dur, liveliness = spec.history, spec.depth, DURATION_UNSPECIFIED, "system_default"
    return QosProfile(history=history, depth=depth, reliability=spec.reliability,
                      durability=spec.durability, deadline=dur, lifespan=dur, liveliness=liveliness,
                      liveliness_lease_duration=dur, avoid_ros_namespace_conventions=False)


def qos_profile_dict(topic: str, *, as_discovered: bool = True) -> dict:
    """:func:`offered_profile` as the mapping rosbag2 writes (metadata.yaml's nested form)."""
    return offered_profile(topic, as_discovered=as_discovered).to_dict()


@lru_cache(maxsize=64)
def offered_qos_profiles_yaml(topic: str, *, as_discovered: bool = True) -> str:
    """rosbag2 Jazzy's serialized ``offered_qos_profiles`` for one publisher of ``topic``.

    This is the text ``rosbag2_storage::serialize_rclcpp_qos_vector`` produces
    (``YAML::Dump`` of a one-element sequence, no trailing newline): the value
    of the ``offered_qos_profiles`` key of an MCAP channel's metadata, written by
    :func:`synchro_msgs_py.bag.qos.dump_qos_profiles`. In ``metadata.yaml``
    (version 9) the same sequence is nested under ``topic_metadata`` instead of
    being a string; use :func:`qos_profile_dict` to build it.

    Example (``as_discovered=True``, a phase publisher)::

        - history: unknown
          depth: 0
          reliability: reliable
          durability: transient_local
          deadline:
            sec: 9223372036
            nsec: 854775807
          ...
          avoid_ros_namespace_conventions: false
    """
    return dump_qos_profiles([offered_profile(topic, as_discovered=as_discovered)])
