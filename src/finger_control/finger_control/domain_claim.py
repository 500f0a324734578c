"""A ROS domain no other finger stack or test session on this machine is using.

Two stacks on one ROS domain hear each other: one's recorder records the other's
``/joint_states``, and in the separate-process layout one's driver takes the other's
``/finger/effort_command``. A domain drawn at random out of 100 collides once in a
hundred runs with one other stack, and that was seen here: a lock-step bench run's bag
held a test session's joint states.

So whoever picks a domain for itself (``finger-stack`` without ``ROS_DOMAIN_ID``, the
test session) claims it first: an exclusive ``flock`` on
``<claim_dir>/<domain>.lock``, held as long as the claim object lives and dropped by
the kernel when the process ends, however it ends (its children started meanwhile do not
hold it). Processes that do not claim (a
``ros2 run`` with a domain the user chose) are not seen; a domain the user sets is
always respected.

Pure: no rclpy.
"""

from __future__ import annotations

import fcntl
import os
import random
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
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
    """The claim of ``domain``, or ``None`` when someone holds it or its file cannot be
    opened (another user's file the kernel will not let this user open: not ours to use)."""
    path = folder / f"{domain}.lock"
    try:
        fd = os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        try:
            fd = os.open(path, os.O_RDONLY | os.O_CREAT | os.O_EXCL, 0o644)
            os.fchmod(fd, 0o644)  # whatever the umask: other users open it to test the lock
        except FileExistsError:  # made by another process just now
            return _try_claim(folder, domain)
        except OSError:
            return None
    except OSError:
        return None
    try:
        handle = os.fdopen(fd, "rb")
    except OSError:  # not a regular file (a folder in its place)
        os.close(fd)
        return None
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:  # BlockingIOError: held; anything else: not usable either
        handle.close()
        return None
    return DomainClaim(domain, handle)


def _claim_folder(folder: Path | None) -> Path:
    """The claim folder, made if missing; the shared default is made world-writable
    (sticky) by whoever makes it, a folder that exists is never widened."""
    shared = folder is None
    folder = claim_dir() if folder is None else folder
    try:
        folder.mkdir(parents=True)
    except FileExistsError:
        pass
    except OSError as err:
        raise DomainClaimError(f"cannot make the domain claim folder {folder}: {err}") from err
    else:
        if shared:
            try:
                folder.chmod(0o1777)  # every user's stacks claim here (sticky: each keeps its files)
            except OSError as err:
                raise DomainClaimError(f"cannot open the domain claim folder {folder} to all: {err}") from err
    if not folder.is_dir():
        raise DomainClaimError(f"the domain claim folder {folder} is not a folder")
    return folder


def claim_domain(
    candidates: Iterable[int] = DOMAINS, folder: Path | None = None, rng: random.Random | None = None
) -> DomainClaim:
    """Claim a domain among ``candidates`` that nobody else holds, tried in random order.

    Args:
        candidates: the domain ids to choose from.
        folder: the claim folder (default :func:`claim_dir`, made world-writable when this
            call makes it); made if missing.
        rng: the random order's generator (default: the module's).

    Raises:
        DomainClaimError: no candidate could be claimed (all held, or their files not
            usable by this user), or the folder cannot be made.
    """
    folder = _claim_folder(folder)
    order = list(candidates)
    (rng or random).shuffle(order)
    for domain in order:
        claim = _try_claim(folder, domain)
        if claim is not None:
            return claim
    raise DomainClaimError(f"every ROS domain of {len(order)} is claimed (or not usable) in {folder}")


@contextmanager
def domain_for_run() -> Iterator[int | None]:
    """For the block: ``ROS_DOMAIN_ID`` as the environment has it (the user's choice stands;
    yields ``None``), else a domain claimed and put in the environment, for this process
    and the children it starts (yields it; the variable is removed and the claim released
    after). Only this process holds the lock: children left running after it was killed
    are no longer protected.

    Raises:
        DomainClaimError: as :func:`claim_domain`.
    """
    if os.environ.get("ROS_DOMAIN_ID"):
        yield None
        return
    claim = claim_domain()
    os.environ["ROS_DOMAIN_ID"] = str(claim.domain)
    try:
        yield claim.domain
    finally:
        os.environ.pop("ROS_DOMAIN_ID", None)
        claim.release()


def run_on_own_domain(label: str, run: Callable[[], int]) -> int:
    """``run()`` inside :func:`domain_for_run`, for an entry point's ``main``: its exit
    status, or 2 with one line on stderr (``label: reason; set ROS_DOMAIN_ID``) when no
    domain can be claimed."""
    try:
        with domain_for_run():
            return run()
    except DomainClaimError as err:
        print(f"{label}: {err}; set ROS_DOMAIN_ID", file=sys.stderr)
        return 2
