"""Where DDS discovery looks: this host, unless the user says otherwise.

A simulator on a workstation should not announce itself to, or pick up
commands from, every ROS 2 graph on the office network. Every entry point
calls :func:`default_to_localhost` before ``rclpy.init``; a user opens the
graph up by setting ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` (or
``ROS_STATIC_PEERS``) in the environment, which is then left alone.
"""
from __future__ import annotations

import os

DISCOVERY_ENV = "ROS_AUTOMATIC_DISCOVERY_RANGE"


def default_to_localhost(environ=None) -> str:
    """Set ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless already set; return the value in force."""
    env = os.environ if environ is None else environ
    return env.setdefault(DISCOVERY_ENV, "LOCALHOST")
