"""finger_control.domain_claim: a ROS domain nobody else on the machine holds."""

from __future__ import annotations

import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

from finger_control.domain_claim import DomainClaimError, claim_domain
from finger_control.errors import FingerControlError


def test_two_claims_never_share_a_domain(tmp_path: Path) -> None:
    claims = [claim_domain(range(1, 6), tmp_path) for _ in range(5)]
    assert sorted(c.domain for c in claims) == [1, 2, 3, 4, 5]
    with pytest.raises(DomainClaimError, match="every ROS domain of 5 is claimed"):
        claim_domain(range(1, 6), tmp_path)
    claims[2].release()
    again = claim_domain(range(1, 6), tmp_path)
    assert again.domain == claims[2].domain
    for claim in claims:
        claim.release()  # idempotent: claims[2] twice
    again.release()


def test_a_claim_held_by_another_process_is_skipped(tmp_path: Path) -> None:
    """The lock is the kernel's: another process's claim stands, and it is gone when that
    process is."""
    src = Path(__file__).resolve().parents[2] / "src" / "finger_control"
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]);"
        "from pathlib import Path; from finger_control.domain_claim import claim_domain;"
        "c = claim_domain([7], Path(sys.argv[2])); print(c.domain, flush=True); sys.stdin.read()"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", code, str(src), str(tmp_path)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "7"
        with pytest.raises(DomainClaimError):
            claim_domain([7], tmp_path)
        with claim_domain([7, 8], tmp_path) as other:
            assert other.domain == 8
    finally:
        holder.communicate("")  # it exits: the kernel drops its lock
    with claim_domain([7], tmp_path) as mine:
        assert mine.domain == 7


def test_the_order_is_random_and_the_error_is_the_packages(tmp_path: Path) -> None:
    first = {claim_domain(range(1, 101), tmp_path / str(i), random.Random(i)).domain for i in range(6)}
    assert len(first) > 1  # not always the same domain first
    blocked = tmp_path / "file"
    blocked.write_text("")
    with pytest.raises(FingerControlError, match="claim folder"):
        claim_domain([1], blocked / "sub")


def test_the_test_session_holds_its_own_claim() -> None:
    if os.environ.get("FINGER_TEST_DOMAIN_ID"):
        pytest.skip("the domain was given by FINGER_TEST_DOMAIN_ID")
    with pytest.raises(DomainClaimError):
        claim_domain([int(os.environ["ROS_DOMAIN_ID"])])
