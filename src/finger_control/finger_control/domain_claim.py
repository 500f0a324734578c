"""A ROS domain no other finger stack or test session on this machine is using.

Two stacks on one ROS domain hear each other: one's recorder records the other's
``/joint_states``, and in the separate-process layout one's driver takes the other's
``/finger/effort_command``. A domain drawn at random out of 100 collides once in a
hundred runs with one other stack, and that was seen here: a lock-step bench run's bag
held a test session's joint states.

So whoever picks a domain for itself (``finger-stack`` without ``ROS_DOMAIN_ID``, the
test session) claims it first: an exclusive ``flock`` on
``<claim_dir>/<domain>.lock``, held as long as the claim object lives and dropped by
the kernel when the process ends, however it ends. Processes that do not claim (a
``ros2 run`` with a domain the user chose) are not seen; a domain the user sets is
always respected.

Pure: no rclpy.
"""

from __future__ import annotations

import fcntl
import os
import random
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import IO

from finger_control.errors import FingerControlError

DOMAINS = range(1, 101)
"""ROS domains handed out (0 is every ROS install's default; Fast DDS's ports stay valid
up to 232, but 1..100 keep clear of the ephemeral port range)."""

CLAIM_DIR_ENV = "FINGER_DOMAIN_CLAIMS"
"""Environment variable naming the claim folder (default: the temp folder's
``finger_ros_domains``)."""


class DomainClaimError(FingerControlError, RuntimeError):
    """Every domain is claimed, or the claim folder is unusable."""


def claim_dir() -> Path:
    """The folder of the claim files (shared by every user of the machine)."""
    return Path(os.environ.get(CLAIM_DIR_ENV) or Path(tempfile.gettempdir()) / "finger_ros_domains")


class DomainClaim:
    """A claimed domain: the lock is held until :meth:`release` or the process ends.

    Attributes:
        domain: the ROS domain id.
    """

    def __init__(self, domain: int, handle: IO[bytes]) -> None:
        self.domain = domain
        self._handle: IO[bytes] | None = handle

    def release(self) -> None:
        """Give the domain back (idempotent)."""
        if self._handle is not None:
            self._handle.close()  # closing the file drops its flock
            self._handle = None

    def __enter__(self) -> DomainClaim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def _try_claim(folder: Path, domain: int) -> DomainClaim | None:
    path = folder / f"{domain}.lock"
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CREAT, 0o644)
    except OSError as err:
        raise DomainClaimError(f"cannot open the domain claim {path}: {err}") from err
    handle = os.fdopen(fd, "rb")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        return None
    except OSError as err:
        handle.close()
        raise DomainClaimError(f"cannot lock the domain claim {path}: {err}") from err
    return DomainClaim(domain, handle)


def claim_domain(
    candidates: Iterable[int] = DOMAINS, folder: Path | None = None, rng: random.Random | None = None
) -> DomainClaim:
    """Claim a domain among ``candidates`` that nobody else holds, tried in random order.

    Args:
        candidates: the domain ids to choose from.
        folder: the claim folder (default :func:`claim_dir`); made if missing, writable by
            every user.
        rng: the random order's generator (default: the module's).

    Raises:
        DomainClaimError: every candidate is held, or the folder cannot be made or used.
    """
    folder = claim_dir() if folder is None else folder
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if folder.stat().st_uid == os.getuid():
            folder.chmod(0o1777)  # every user's stacks claim here (sticky: each keeps its files)
    except OSError as err:
        raise DomainClaimError(f"cannot make the domain claim folder {folder}: {err}") from err
    order = list(candidates)
    (rng or random).shuffle(order)
    for domain in order:
        claim = _try_claim(folder, domain)
        if claim is not None:
            return claim
    raise DomainClaimError(f"every ROS domain of {len(order)} is claimed in {folder}")
