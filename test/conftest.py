"""Workspace-wide test set-up.

* Every ROS process a test starts keeps DDS discovery on localhost and uses
  this test session's own ROS domain (``FINGER_TEST_DOMAIN_ID``, else one claimed
  for the session with :func:`finger_control.domain_claim.claim_domain`, which
  ``finger-stack`` uses too), so parallel runs and other users never see each other.
* Subprocesses import the packages from this checkout's ``src/``.
* ``ros_context`` gives a test its own initialised rclpy context and shuts it
  down afterwards; ``spin_until`` spins an executor until a condition holds or
  a deadline passes (never sleep-and-hope).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parent.parent
SRC_PATHS = [str(REPO / "src" / pkg) for pkg in ("finger_control", "finger_driver", "finger_sim")]

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
if os.environ.get("FINGER_TEST_DOMAIN_ID"):
    os.environ["ROS_DOMAIN_ID"] = os.environ["FINGER_TEST_DOMAIN_ID"]
else:
    import sys

    from finger_control.domain_claim import DomainClaimError, claim_domain

    # Claimed for the whole session (the lock goes with the process): no finger-stack or
    # other test session on this machine picks it meanwhile. Never the user's own domain.
    _users = os.environ.get("ROS_DOMAIN_ID", "")
    try:
        # 20..89, the range the sessions always used (a stack's claims come from 1..100).
        _SESSION_DOMAIN = claim_domain([d for d in range(20, 90) if str(d) != _users])
        os.environ["ROS_DOMAIN_ID"] = str(_SESSION_DOMAIN.domain)
    except DomainClaimError as _err:
        _fallback = 20 + os.getpid() % 70
        _fallback += 1 if str(_fallback) == _users else 0
        print(f"conftest: {_err}; the tests use ROS domain {_fallback}, unclaimed", file=sys.stderr)
        os.environ["ROS_DOMAIN_ID"] = str(_fallback)
os.environ["PYTHONPATH"] = os.pathsep.join([*SRC_PATHS, os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)


@pytest.fixture
def repo_root() -> Path:
    """The checkout's top folder."""
    return REPO


@pytest.fixture
def config_dir() -> Path:
    """The checkout's ``config/`` folder."""
    return REPO / "config"


@pytest.fixture
def ros_context() -> Iterator[Any]:
    """A fresh, initialised rclpy context for one test."""
    rclpy = pytest.importorskip("rclpy")
    context = rclpy.context.Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


@pytest.fixture
def spin_until() -> Callable[..., bool]:
    """``spin_until(executor, predicate, timeout=5.0)``: spin until ``predicate()``
    is true (returns True) or ``timeout`` seconds pass (returns False)."""

    def _spin_until(executor: Any, predicate: Callable[[], bool], timeout: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            executor.spin_once(timeout_sec=0.01)
        return bool(predicate())

    return _spin_until
