"""finger_control.ros_env: discovery stays on localhost unless the user chose."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from finger_control.ros_env import ensure_local_ros_env


def test_sets_localhost_when_unset(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE", raising=False)
    ensure_local_ros_env()
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"


def test_an_empty_value_counts_as_unset(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "")
    ensure_local_ros_env()
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"


def test_keeps_the_users_choice(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    ensure_local_ros_env()
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"


def test_restores_sigint_left_ignored_by_a_shell() -> None:
    code = (
        "import signal\n"
        "from finger_control.ros_env import ensure_local_ros_env\n"
        "assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN\n"
        "ensure_local_ros_env()\n"
        "print(signal.getsignal(signal.SIGINT) is signal.default_int_handler)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code],
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
        capture_output=True, text=True, check=True,
    )
    assert result.stdout.strip() == "True"


def test_test_session_uses_its_own_domain() -> None:
    assert os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert 0 <= int(os.environ["ROS_DOMAIN_ID"]) <= 101
