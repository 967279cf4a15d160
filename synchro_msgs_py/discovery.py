"""Where DDS discovery looks, and which interfaces it binds: this host, unless the user says otherwise.

A simulator on a workstation should not announce itself to, or pick up
commands from, every ROS 2 graph on the office network. Every entry point
calls :func:`default_to_localhost` before ``rclpy.init``:

* ``ROS_AUTOMATIC_DISCOVERY_RANGE`` is set to ``LOCALHOST`` when unset; a
  user opens the graph up by setting it to ``SUBNET`` (or by listing
  ``ROS_STATIC_PEERS``), which is then left alone.
* ``LOCALHOST`` keeps discovery on this host but Fast DDS still binds its
  receiving sockets to every interface (``0.0.0.0``), so a packet from the
  network would be read. Under ``LOCALHOST``, and only when the user has set
  no Fast DDS profile (``FASTRTPS_DEFAULT_PROFILES_FILE``,
  ``FASTDDS_DEFAULT_PROFILES_FILE``, ``DEFAULT_FASTRTPS_PROFILES.xml`` in the
  working directory), no ``ROS_STATIC_PEERS`` and no other RMW than Fast DDS,
  the helper also points ``FASTRTPS_DEFAULT_PROFILES_FILE`` at
  :data:`LOCALHOST_PROFILE`: UDPv4 restricted to ``127.0.0.1`` plus shared
  memory. Every socket Fast DDS reads is then bound to the loopback address
  (docs/interface.md, "Discovery stays on this host", lists what stays open).
"""
from __future__ import annotations

import os
from pathlib import Path

DISCOVERY_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"
#: Fast DDS 2.x (ROS 2 Jazzy) reads the first, Fast DDS 3.x the second.
PROFILE_ENVS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
#: The loopback-only Fast DDS profile shipped with this package.
LOCALHOST_PROFILE = Path(__file__).with_name("fastdds_localhost.xml")
_FASTDDS_RMWS = ("", "rmw_fastrtps_cpp", "rmw_fastrtps_dynamic_cpp")


def default_to_localhost(environ=None) -> str:
    """Set ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless already set; return the value in force.

    Under ``LOCALHOST`` also install :data:`LOCALHOST_PROFILE` when the user
    has chosen no transport setup of their own (see the module docstring).
    """
    env = os.environ if environ is None else environ
    value = env.setdefault(DISCOVERY_ENV, "LOCALHOST")
    if value.strip().upper() == "LOCALHOST" and _no_user_transport(env):
        env[PROFILE_ENVS[0]] = str(LOCALHOST_PROFILE)
    return value


def _no_user_transport(env) -> bool:
    if any(env.get(k) for k in PROFILE_ENVS) or env.get("ROS_STATIC_PEERS", "").strip():
        return False
    if env.get("RMW_IMPLEMENTATION", "").strip() not in _FASTDDS_RMWS:
        return False
    # Fast DDS also loads this file from the working directory by itself
    return not Path("DEFAULT_FASTRTPS_PROFILES.xml").exists()
