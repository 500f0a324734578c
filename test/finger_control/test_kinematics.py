"""Five-bar kinematics: round trips, loop closure, Jacobians and Hessian against finite differences."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from finger_control.errors import FingerKinematicsError, ParamsFileError
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry, wrap_angle
from finger_control.params_file import load_params

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "config" / "finger.yaml"


@pytest.fixture(scope="module")
def geometry() -> FiveBarGeometry:
    return FiveBarGeometry.from_params_file(CONFIG)


@pytest.fixture(scope="module")
def finger(geometry: FiveBarGeometry) -> FiveBar:
    return FiveBar(geometry)


def angle_diff(a: np.ndarray, b: np.ndarray) -> float:
    """Largest difference between two joint vectors, modulo 2 pi [rad]."""
    return max(abs(math.remainder(x - y, 2 * math.pi)) for x, y in zip(a, b, strict=True))


def workspace_grid(finger: FiveBar, step: float = 0.004) -> list[np.ndarray]:
    """Every grid tip position (step [m]) that the working mode reaches, over the links' reach."""
    g = finger.geometry
    reach = g.l1 + g.l2
    points = []
    for x in np.arange(-reach, reach, step):
        for y in np.arange(-reach, reach, step):
            try:
                finger.inverse((x, y))
            except FingerKinematicsError:
                continue
            points.append(np.array([x, y]))
    return points


@pytest.fixture(scope="module")
def grid(finger: FiveBar) -> list[np.ndarray]:
    points = workspace_grid(finger)
    assert len(points) > 200, "the default working mode must cover a sizeable workspace"
    return points


# ---------------------------------------------------------------- geometry


def test_geometry_from_config_matches_file(geometry: FiveBarGeometry) -> None:
    params = load_params(CONFIG)
    assert geometry.l1 == params["geometry.l1"]
    assert geometry.l5 == params["geometry.l5"]
    assert geometry.base3 == (params["geometry.base3_x"], params["geometry.base3_y"])
    assert geometry.left_elbow == params["geometry.left_elbow"]
    assert geometry.right_elbow == params["geometry.right_elbow"]
    assert geometry.coupler == params["geometry.coupler"]
    assert geometry.max_condition == params["geometry.max_condition"]
    for name in ("l1", "l2", "l3", "l4", "l5"):
        assert 0.020 <= getattr(geometry, name) <= 0.100, "finger proportions: links 20-100 mm"


def test_geometry_is_frozen(geometry: FiveBarGeometry) -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        geometry.l1 = 1.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"l1": 0.0}, "positive"),
        ({"l3": -0.01}, "positive"),
        ({"l4": math.nan}, "positive"),
        ({"l2": "long"}, "number"),
        ({"l5": 0.2}, "l2 must exceed l5"),
        ({"left_elbow": 0}, r"\+1 or -1"),
        ({"right_elbow": True}, r"\+1 or -1"),
        ({"coupler": 2}, r"\+1 or -1"),
        ({"base3": (0.0, math.inf)}, "finite"),
        ({"base3": (0.0,)}, r"\(x, y\)"),
        ({"max_condition": 1.0}, "max_condition"),
        ({"max_condition": math.inf}, "max_condition"),
    ],
)
def test_invalid_geometry_raises(geometry: FiveBarGeometry, change: dict[str, object], match: str) -> None:
    fields = dataclasses.asdict(geometry)
    fields.update(change)
    with pytest.raises(FingerKinematicsError, match=match):
        FiveBarGeometry(**fields)  # type: ignore[arg-type]


def test_from_params_missing_key_raises() -> None:
    params = load_params(CONFIG)
    del params["geometry.l3"]
    with pytest.raises(FingerKinematicsError, match=r"geometry\.l3"):
        FiveBarGeometry.from_params(params)


def test_from_params_file_errors(tmp_path: Path) -> None:
    with pytest.raises(ParamsFileError):
        FiveBarGeometry.from_params_file(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    geometry:\n      l1: 0.05\n", encoding="utf-8")
    with pytest.raises(FingerKinematicsError, match=r"bad\.yaml"):
        FiveBarGeometry.from_params_file(bad)


def test_wrap_angle_range() -> None:
    for angle in (-7.0, -math.pi, -1.0, 0.0, 1.0, math.pi, 3 * math.pi, 10.0):
        wrapped = wrap_angle(angle)
        assert -math.pi < wrapped <= math.pi
        assert math.isclose(math.cos(wrapped), math.cos(angle), abs_tol=1e-12)
        assert math.isclose(math.sin(wrapped), math.sin(angle), abs_tol=1e-12)
    assert wrap_angle(-math.pi) == math.pi


# ------------------------------------------------------- round trips, closure


def test_round_trip_and_closure_over_workspace(finger: FiveBar, grid: list[np.ndarray]) -> None:
    g = finger.geometry
    for tip in grid:
        q = finger.inverse(tip)
        assert np.all(q > -math.pi) and np.all(q <= math.pi)
        assert np.allclose(finger.tip(q), tip, atol=1e-12)
        assert finger.closure_residual(q) < 1e-12
        # the working mode: signs of sin(theta2), sin(theta4), sin(theta5)
        assert np.sign(math.sin(q[1])) == g.left_elbow
        assert np.sign(math.sin(q[3])) == g.right_elbow
        assert np.sign(math.sin(q[4])) == g.coupler
        assert math.isclose(q[0] + q[1], q[2] + q[3] + q[4], abs_tol=1e-9) or math.isclose(
            math.remainder(q[0] + q[1] - q[2] - q[3] - q[4], 2 * math.pi), 0.0, abs_tol=1e-9
        )
        q_forward = finger.forward((q[0], q[2]))
        assert np.allclose(q_forward, q, atol=1e-10)


def test_joint_points_close_both_chains(finger: FiveBar, grid: list[np.ndarray]) -> None:
    g = finger.geometry
    for tip in grid[::7]:
        q = finger.inverse(tip)
        p1, p2, p5, p_tip, p4, p3 = finger.joint_points(q)
        assert np.allclose(p1, 0.0)
        assert np.allclose(p3, g.base3)
        assert np.allclose(p_tip, tip, atol=1e-12)
        assert math.isclose(np.linalg.norm(p2 - p1), g.l1, rel_tol=1e-12)
        assert math.isclose(np.linalg.norm(p_tip - p2), g.l2, rel_tol=1e-12)
        assert math.isclose(np.linalg.norm(p_tip - p5), g.l5, rel_tol=1e-12)
        assert math.isclose(np.linalg.norm(p4 - p3), g.l3, rel_tol=1e-12)
        # the right chain reaches joint 5 and, through link 5, the tip
        assert math.isclose(np.linalg.norm(p5 - p4), g.l4, rel_tol=1e-10)
        psi = q[2] + q[3]
        assert np.allclose(p4 + g.l4 * np.array([math.cos(psi), math.sin(psi)]), p5, atol=1e-12)
        phi_r = psi + q[4]
        assert np.allclose(p5 + g.l5 * np.array([math.cos(phi_r), math.sin(phi_r)]), p_tip, atol=1e-12)


def test_closure_residual_detects_open_loop(finger: FiveBar, grid: list[np.ndarray]) -> None:
    q = finger.inverse(grid[len(grid) // 2])
    bent = q.copy()
    bent[3] += 1e-3
    assert finger.closure_residual(bent) > 1e-3 * finger.geometry.l4 * 0.5


def test_forward_then_inverse_round_trip(finger: FiveBar) -> None:
    """Over a grid of (theta1, theta3): every pose forward finds closes and inverts back to itself."""
    solved = 0
    for theta1 in np.linspace(-math.pi, math.pi, 91):
        for theta3 in np.linspace(-math.pi, math.pi, 91):
            try:
                q = finger.forward((theta1, theta3))
            except FingerKinematicsError:
                continue
            solved += 1
            assert math.isclose(q[0], wrap_angle(theta1), abs_tol=1e-12)
            assert math.isclose(q[2], wrap_angle(theta3), abs_tol=1e-12)
            assert finger.closure_residual(q) < 1e-12
            # the same pose (equal modulo 2 pi: a wrapped angle may land on either side of +-pi)
            assert angle_diff(finger.inverse(finger.tip(q)), q) < 1e-9
    assert solved > 300


# ------------------------------------------------------------------ errors


@pytest.mark.parametrize("target", [(0.5, 0.0), (0.0, 0.0), (-0.3, -0.3)])
def test_unreachable_targets_raise(finger: FiveBar, target: tuple[float, float]) -> None:
    with pytest.raises(FingerKinematicsError, match=r"out of reach|mode|singular"):
        finger.inverse(target)


def test_bad_inputs_raise(finger: FiveBar) -> None:
    with pytest.raises(FingerKinematicsError, match="finite"):
        finger.inverse((math.nan, 0.05))
    with pytest.raises(FingerKinematicsError, match="two elements"):
        finger.inverse((0.0, 0.05, 0.0))
    with pytest.raises(FingerKinematicsError, match="five joint angles"):
        finger.tip([0.0, 1.0])
    with pytest.raises(FingerKinematicsError, match="finite"):
        finger.actuated_jacobian([0.0, 1.0, math.inf, 0.0, 0.0])


def test_forward_loop_cannot_close_raises(finger: FiveBar) -> None:
    g = finger.geometry
    # point link 1 and link 3 away from each other: joints 2 and 4 too far apart
    bx, by = g.base3
    away = math.atan2(by, bx) + math.pi
    with pytest.raises(FingerKinematicsError, match="cannot close"):
        finger.forward((away, math.atan2(by, bx)))


def test_other_mode_is_refused(finger: FiveBar, grid: list[np.ndarray]) -> None:
    g = finger.geometry
    tip = grid[len(grid) // 2]
    q = finger.inverse(tip)
    other = FiveBar(dataclasses.replace(g, coupler=-g.coupler))
    with pytest.raises(FingerKinematicsError, match="working mode"):
        other.inverse(tip)
    # the same (theta1, theta3) in the other assembly mode gives another pose, or none
    try:
        q_other = other.forward((q[0], q[2]))
    except FingerKinematicsError:
        return
    assert not np.allclose(q_other, q)


def test_near_singular_poses_raise_never_nan(finger: FiveBar) -> None:
    g = finger.geometry
    # left chain stretched: sin(theta2) -> 0, the forward Jacobian loses rank
    hits = 0
    for angle in np.linspace(-math.pi, math.pi, 73):
        for reach in (g.l1 + g.l2 - 1e-9, g.l1 + g.l2 - 1e-5):
            tip = reach * np.array([math.cos(angle), math.sin(angle)])
            try:
                q = finger.inverse(tip)
            except FingerKinematicsError as err:
                hits += 1
                assert "singular" in str(err) or "out of reach" in str(err) or "mode" in str(err)
                continue
            assert np.all(np.isfinite(q))
    assert hits > 0
    # exactly stretched joint vector handed to the Jacobians
    q = finger.inverse(workspace_grid(finger, 0.01)[0])
    stretched = q.copy()
    stretched[1] = 0.0
    for method in (
        finger.forward_jacobian,
        finger.actuated_jacobian,
        finger.actuated_hessian,
        finger.closure_jacobian,
    ):
        with pytest.raises(FingerKinematicsError, match="singular"):
            method(stretched)
    assert finger.condition_number(stretched) == math.inf
    coupler_flat = q.copy()
    coupler_flat[4] = 0.0
    assert finger.condition_number(coupler_flat) == math.inf
    with pytest.raises(FingerKinematicsError, match="singular"):
        finger.forward_jacobian(coupler_flat)


def test_condition_bound_is_enforced(finger: FiveBar, grid: list[np.ndarray]) -> None:
    conds = [finger.condition_number(finger.inverse(t)) for t in grid]
    assert max(conds) <= finger.geometry.max_condition
    tight = FiveBar(dataclasses.replace(finger.geometry, max_condition=float(np.median(conds))))
    refused = 0
    for tip, cond in zip(grid, conds, strict=True):
        if cond > tight.geometry.max_condition:
            with pytest.raises(FingerKinematicsError, match="singular"):
                tight.inverse(tip)
            refused += 1
    assert refused > 0


def test_condition_number_matches_svd(finger: FiveBar, grid: list[np.ndarray]) -> None:
    for tip in grid[::11]:
        q = finger.inverse(tip)
        s = np.linalg.svd(finger.forward_jacobian(q), compute_uv=False)
        assert math.isclose(finger.condition_number(q), s[0] / s[1], rel_tol=1e-9)


def test_tangent_closure_circles_raise(finger: FiveBar) -> None:
    """Joints 2, 5, 4 collinear (closure circles tangent): cond(J) is infinite, forward refuses."""
    g = finger.geometry
    d = g.l2 - g.l5
    bx, by = g.base3
    found = 0
    for theta1 in np.linspace(-math.pi, math.pi, 181):
        p2 = g.l1 * np.array([math.cos(theta1), math.sin(theta1)])
        # choose theta3 so that |p4 - p2| = d + l4 (outer tangency), if possible
        dist = math.hypot(p2[0] - bx, p2[1] - by)
        target = d + g.l4
        c = (dist**2 + g.l3**2 - target**2) / (2 * dist * g.l3)
        if not -1.0 < c < 1.0:
            continue
        theta3 = math.atan2(p2[1] - by, p2[0] - bx) + math.acos(c)
        for eps in (0.0, 1e-7):
            with pytest.raises(FingerKinematicsError):
                finger.forward((theta1, theta3 + eps))
        found += 1
    assert found > 0


# ------------------------------------------------ Jacobians vs finite diffs


def fd_actuated(finger: FiveBar, tip: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Central differences of the actuated angles and of G with respect to the tip."""
    G = np.zeros((4, 2))
    H = np.zeros((4, 2, 2))
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        qp, qm = finger.inverse(tip + e), finger.inverse(tip - e)
        dq = np.array([math.remainder(a - b, 2 * math.pi) for a, b in zip(qp, qm, strict=True)])
        G[:, j] = dq[list(ACTUATED_JOINTS)] / (2 * h)
        H[:, :, j] = (finger.actuated_jacobian(qp) - finger.actuated_jacobian(qm)) / (2 * h)
    return G, H


def interior(finger: FiveBar, grid: list[np.ndarray], h: float) -> list[np.ndarray]:
    """Grid points whose finite-difference stencil stays in the working mode."""
    out = []
    for tip in grid:
        try:
            for e in ((h, 0.0), (-h, 0.0), (0.0, h), (0.0, -h)):
                finger.inverse(tip + np.array(e))
        except FingerKinematicsError:
            continue
        out.append(tip)
    return out


def test_actuated_jacobian_and_hessian_match_finite_differences(
    finger: FiveBar, grid: list[np.ndarray]
) -> None:
    h = 1e-6
    points = interior(finger, grid, h)
    assert len(points) > 0.9 * len(grid)
    for tip in points:
        q = finger.inverse(tip)
        G = finger.actuated_jacobian(q)
        H = finger.actuated_hessian(q)
        G_fd, H_fd = fd_actuated(finger, tip, h)
        assert np.allclose(G, G_fd, rtol=1e-5, atol=1e-6 * np.abs(G).max()), tip
        assert np.allclose(H, H_fd, rtol=1e-4, atol=1e-5 * np.abs(H).max()), tip
        assert np.allclose(H, np.swapaxes(H, 1, 2), rtol=1e-12, atol=1e-12 * np.abs(H).max())


def test_forward_and_closure_jacobians_match_finite_differences(
    finger: FiveBar, grid: list[np.ndarray]
) -> None:
    h = 1e-7
    for tip in grid[::3]:
        q = finger.inverse(tip)
        qa = np.array([q[0], q[2]])
        J_fd = np.zeros((2, 2))
        C_fd = np.zeros((5, 2))
        try:
            for j in range(2):
                e = np.zeros(2)
                e[j] = h
                qp, qm = finger.forward(qa + e), finger.forward(qa - e)
                J_fd[:, j] = (finger.tip(qp) - finger.tip(qm)) / (2 * h)
                C_fd[:, j] = [
                    math.remainder(a - b, 2 * math.pi) / (2 * h) for a, b in zip(qp, qm, strict=True)
                ]
        except FingerKinematicsError:
            continue
        J = finger.forward_jacobian(q)
        C = finger.closure_jacobian(q)
        assert np.allclose(J, J_fd, rtol=1e-5, atol=1e-7 * np.abs(J).max()), tip
        assert np.allclose(C, C_fd, rtol=1e-5, atol=1e-7 * np.abs(C).max()), tip


def test_jacobians_are_consistent(finger: FiveBar, grid: list[np.ndarray]) -> None:
    """G = A J^-1 (eq 29): the actuated Jacobian is the closure Jacobian through the inverse forward one."""
    for tip in grid[::5]:
        q = finger.inverse(tip)
        J = finger.forward_jacobian(q)
        A = finger.closure_jacobian(q)[list(ACTUATED_JOINTS)]
        G = finger.actuated_jacobian(q)
        assert np.allclose(G @ J, A, rtol=1e-9, atol=1e-9)
        # the closure Jacobian keeps eq 7: d(theta1 + theta2) = d(theta3 + theta4 + theta5)
        C = finger.closure_jacobian(q)
        assert np.allclose(C[0] + C[1], C[2] + C[3] + C[4], atol=1e-9)
