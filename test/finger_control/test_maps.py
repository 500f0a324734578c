"""Workspace maps of issue 14 (finger_control.maps, the finger-maps command)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from finger_control.errors import StiffnessInfeasibleError
from finger_control.manipulability import manipulability
from finger_control.maps import Region, compute_maps, load_setup, main, workspace_box
from finger_control.stability import FeedbackScheme, check_stiffness

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "config"
SETUP = load_setup(CONFIG)
K_DEFAULT = SETUP.experiment.k_matrix


def small_grid(n: int = 9) -> tuple[np.ndarray, np.ndarray]:
    x0, x1, y0, y1 = workspace_box(SETUP.finger, samples=25)
    return np.linspace(x0, x1, n), np.linspace(y0, y1, n)


@pytest.fixture(scope="module")
def default_maps():  # type: ignore[no-untyped-def]
    xs, ys = small_grid()
    return compute_maps(SETUP.finger, SETUP.model, K_DEFAULT, bounds=SETUP.bounds, xs=xs, ys=ys)


def test_setup_reads_the_configured_loop() -> None:
    assert SETUP.model.rate == 1000.0  # can.cycle_rate
    assert SETUP.model.damping == (0.03, 0.03, 0.03, 0.03)
    assert SETUP.model.velocity_cutoff == 150.0
    assert SETUP.bounds.k_min == 0.1 and SETUP.bounds.k_max == 100.0
    assert load_setup(CONFIG, rate=500.0, droop=False).model.plant.speed_droop == (0.0,) * 4


def test_map_values_equal_direct_calls(default_maps) -> None:  # type: ignore[no-untyped-def]
    maps = default_maps
    finger = SETUP.finger
    reachable = np.argwhere(np.isfinite(maps.mu_prime_4))
    assert len(reachable) >= 10
    unreachable = np.argwhere(~np.isfinite(maps.mu_prime_4))
    assert len(unreachable) > 0
    for iy, ix in unreachable[:5]:
        assert maps.joint_based[iy, ix] == Region.UNREACHABLE == maps.operational[iy, ix]
        with pytest.raises(ValueError):
            finger.inverse((maps.xs[ix], maps.ys[iy]))
    for iy, ix in reachable[:: max(1, len(reachable) // 6)]:
        q = finger.inverse((maps.xs[ix], maps.ys[iy]))
        G = finger.actuated_jacobian(q)
        four = manipulability(G)
        assert maps.mu_prime_4[iy, ix] == pytest.approx(four.mu_prime, rel=1e-12)
        assert maps.mu_double_prime_4[iy, ix] == pytest.approx(four.mu_double_prime, rel=1e-12)
        # base pair alone: W = J_E^-T J_E^-1
        W2 = np.linalg.inv(finger.forward_jacobian(q)).T @ np.linalg.inv(finger.forward_jacobian(q))
        assert maps.mu_prime_2[iy, ix] == pytest.approx(np.linalg.det(W2), rel=1e-8)
        assert maps.mu_double_prime_2[iy, ix] == pytest.approx(1.0 / np.linalg.cond(W2), rel=1e-8)
        op = check_stiffness(SETUP.model, q, K_DEFAULT, FeedbackScheme.OPERATIONAL)
        assert maps.radius_operational[iy, ix] == pytest.approx(op.spectral_radius, rel=1e-12)
        assert maps.operational[iy, ix] == (Region.USABLE if op.stable else Region.UNSTABLE)
        try:
            jb = check_stiffness(SETUP.model, q, K_DEFAULT, FeedbackScheme.JOINT_BASED, bounds=SETUP.bounds)
        except StiffnessInfeasibleError:
            assert maps.joint_based[iy, ix] == Region.NOT_REALISABLE
            assert math.isnan(maps.radius_joint_based[iy, ix])
        else:
            assert maps.radius_joint_based[iy, ix] == pytest.approx(jb.spectral_radius, rel=1e-12)
            assert maps.joint_based[iy, ix] == (Region.USABLE if jb.stable else Region.UNSTABLE)


def test_redundancy_raises_manipulability(default_maps) -> None:  # type: ignore[no-untyped-def]
    """Four actuators transmit at least as much as the base pair (W4 = W2 + rows of joints 4, 5)."""
    maps = default_maps
    ok = np.isfinite(maps.mu_prime_4)
    assert np.all(maps.mu_prime_4[ok] >= maps.mu_prime_2[ok] * (1.0 - 1e-12))


def test_default_stiffness_region_is_not_empty_and_covers_the_slide(default_maps) -> None:  # type: ignore[no-untyped-def]
    assert default_maps.count("joint_based", Region.USABLE) > 0
    finger = SETUP.finger
    for x in SETUP.experiment.xs():
        q = finger.inverse((float(x), SETUP.experiment.wall_y))
        assert check_stiffness(SETUP.model, q, K_DEFAULT, "joint_based", bounds=SETUP.bounds).stable


def test_absurd_stiffness_region_is_empty() -> None:
    xs, ys = small_grid(7)
    absurd = np.diag([1.0e7, 1.0e7])
    maps = compute_maps(SETUP.finger, SETUP.model, absurd, bounds=SETUP.bounds, xs=xs, ys=ys)
    assert maps.count("joint_based", Region.USABLE) == 0
    assert maps.count("joint_based", Region.NOT_REALISABLE) > 0
    assert maps.count("operational", Region.USABLE) == 0  # always realisable, never stable


def test_command_writes_small_pngs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "figs"
    assert main(["--out", str(out), "--resolution", "8", "--config", str(CONFIG)]) == 0
    for name in ("manipulability.png", "stiffness_region.png"):
        path = out / name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert 1000 < path.stat().st_size < 200_000
    text = capsys.readouterr().out
    assert "joint_based: not_realisable" in text and "wrote" in text
    assert "slide, joint_based: stable" in text and "slide, operational: stable" in text


def test_command_rejects_a_non_positive_definite_k(tmp_path: Path) -> None:
    assert main(["--out", str(tmp_path), "--resolution", "4", "--k-xy", "3000"]) == 2
    assert not any(tmp_path.iterdir())
    with pytest.raises(SystemExit):
        main(["--resolution", "2"])
