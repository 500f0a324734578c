"""Process environment every ROS entry point of the project sets up first.

The machine this stack is developed on has no network but loopback, and a
user's robot network should never see simulator traffic: DDS discovery is
kept on localhost unless the user chose otherwise.
"""

from __future__ import annotations

import os
import signal

LOCALHOST_ENV: dict[str, str] = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}


def ensure_local_ros_env() -> None:
    """Keep DDS discovery on localhost unless the user set a range, and make
    SIGINT stop the process even when a shell started it in the background
    (which leaves SIGINT ignored in the child).

    Call it at the top of every ``main()`` before ``rclpy.init``.
    """
    for key, value in LOCALHOST_ENV.items():
        if not os.environ.get(key):  # unset or empty (rmw reads an empty value as its default)
            os.environ[key] = value
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
