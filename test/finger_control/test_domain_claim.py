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
        with pytest.raises(DomainClaimError, match="is claimed"):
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


def test_a_file_this_user_cannot_open_is_skipped_not_fatal(tmp_path: Path) -> None:
    """Another user's lock file the kernel will not open for us (protected_regular, a
    0600 file): that domain is not ours, the next one is."""
    (tmp_path / "3.lock").mkdir()  # opening it as a file fails (IsADirectoryError): unusable
    with claim_domain([3, 4], tmp_path) as claim:
        assert claim.domain == 4
    with pytest.raises(DomainClaimError, match="is claimed"):
        claim_domain([3], tmp_path)


def test_an_existing_folder_is_never_widened(tmp_path: Path) -> None:
    folder = tmp_path / "mine"
    folder.mkdir(mode=0o700)
    with claim_domain([5], folder):
        pass
    assert folder.stat().st_mode & 0o777 == 0o700
    assert (folder / "5.lock").stat().st_mode & 0o777 == 0o644  # others can test the lock


def test_a_domain_for_the_run_is_claimed_and_given_back(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    from finger_control.domain_claim import CLAIM_DIR_ENV, domain_for_run

    monkeypatch.setenv(CLAIM_DIR_ENV, str(tmp_path))
    monkeypatch.setenv("ROS_DOMAIN_ID", "17")
    with domain_for_run() as domain:
        assert domain is None and os.environ["ROS_DOMAIN_ID"] == "17"  # the user's stands
    monkeypatch.delenv("ROS_DOMAIN_ID")
    with domain_for_run() as domain:
        assert domain is not None and os.environ["ROS_DOMAIN_ID"] == str(domain)
        with pytest.raises(DomainClaimError, match="is claimed"):
            claim_domain([domain], tmp_path)  # held while the run lives
    assert "ROS_DOMAIN_ID" not in os.environ
    with claim_domain([domain], tmp_path):  # given back
        pass


def test_the_test_session_holds_its_own_claim() -> None:
    if os.environ.get("FINGER_TEST_DOMAIN_ID"):
        pytest.skip("the domain was given by FINGER_TEST_DOMAIN_ID")
    with pytest.raises(DomainClaimError, match="is claimed"):
        claim_domain([int(os.environ["ROS_DOMAIN_ID"])])


def test_an_entry_point_without_a_domain_says_why_and_exits_2(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from finger_control.domain_claim import CLAIM_DIR_ENV, run_on_own_domain

    blocked = tmp_path / "file"
    blocked.write_text("")
    monkeypatch.setenv(CLAIM_DIR_ENV, str(blocked / "sub"))  # the folder cannot be made
    monkeypatch.delenv("ROS_DOMAIN_ID")
    ran: list[str] = []
    assert run_on_own_domain("finger-stack", lambda: ran.append(os.environ["ROS_DOMAIN_ID"]) or 0) == 2
    assert ran == [] and "finger-stack: cannot make the domain claim folder" in capsys.readouterr().err
    monkeypatch.setenv(CLAIM_DIR_ENV, str(tmp_path / "ok"))
    assert run_on_own_domain("finger-stack", lambda: ran.append(os.environ["ROS_DOMAIN_ID"]) or 7) == 7
    assert len(ran) == 1 and "ROS_DOMAIN_ID" not in os.environ  # given back after the run
