"""Stiffness synthesis and prestress with one actuator out (issue 14, actuator failure).

With actuator ``out`` failed (its torque fixed at 0, its joint passive) the
mechanism keeps its two degrees of freedom and its kinematics: the closed
loop joint 1 - 2 - 5 - 4 - 3 still fixes every joint from the tip position
u = (x, y), so the actuated Jacobian of the remaining three actuators is
simply the three rows of eq 30 (seed 000) that belong to them,

    G3 = d(phi_j)/du, (3, 2) [rad/m], j in ``remaining_actuators(out)``,

and their Hessian the three planes of eq 35, H3 (3, 2, 2) [rad/m^2]. Eq 34
summed over the three springs that remain,

    K_uu = G3^T diag(k3) G3 - sum_j tau_j H_j                   (eq 34 on three)

reads ``A3 k3 = K_u + h3(tau)`` with the (3, 3) map A3 of eq 37 built from
the rows (a_j, b_j) of G3: three joint stiffnesses for the three entries of
K, so eq 40 has no freedom left and ``k3 = A3^-1 (K_u + h3)`` is the only
solution. It is *realisable* when every k_j is inside ``[k_min, k_max]``
(positive joint stiffness: ``k_min > 0``); otherwise the nearest realisable
stiffness is the bounded least-squares fit of ``A3 k3`` to ``K_u + h3`` in
the Frobenius norm of K (k_xy counted twice), found exactly by enumerating
the 27 active sets of the box (3 variables, each free, at its lower or at its
upper bound): the problem is convex, so the best feasible candidate is the
optimum.

The one degree of redundancy that is left (three actuators, two degrees of
freedom, seed 001 section 6: rho = 3 - 2 = 1) is the prestress: the torques
with ``G3^T tau_0 = 0`` form the line ``tau_0 = t n`` with ``n = g_x x g_y``,
the cross product of the two columns of G3. Every actuator keeps its sign
and at least ``m`` (seed 001 eqs 14-16) with the smallest such prestress
``t = s m / min_j |n_j|``, as long as no n_j changes sign (the sign pattern is
that of ``n`` or of ``-n``, nothing else). As in :mod:`finger_control.prestress`
the result depends on G3 only through its column space, so the actuated rows
of the closure Jacobian (G = C J^-1) give the same prestress.

Units: rad, m, N/m, N*m/rad, N*m; actuator order joints 1, 3, 4, 5 (index
0..3); a result for four actuators holds 0 at ``out``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from finger_control.errors import StiffnessInfeasibleError
from finger_control.stiffness import _check_request

FloatArray = NDArray[np.float64]
Quad = tuple[float, float, float, float]
Triple = tuple[float, float, float]
Matrix2 = tuple[tuple[float, float], tuple[float, float]]

#: Joint numbers of the actuators, in actuator order.
ACTUATOR_JOINTS: tuple[int, int, int, int] = (1, 3, 4, 5)
#: Relative tolerance of the exact-realisation test.
REALISATION_RTOL = 1e-9
#: Below this |det A3| / ||A3||_F^3 the pose counts as singular for three actuators.
SINGULAR_RTOL = 1e-12
#: Weights of (k_xx, k_xy, k_yy) in the Frobenius norm of K.
_FROBENIUS = (1.0, math.sqrt(2.0), 1.0)


def remaining_actuators(out: int) -> tuple[int, int, int]:
    """The actuator indices (0..3) still in use when ``out`` is out.

    Raises:
        ValueError: ``out`` is not 0..3.
    """
    if isinstance(out, bool) or not isinstance(out, int) or not 0 <= out <= 3:
        raise ValueError(f"the actuator out must be an index 0..3 (joints 1, 3, 4, 5), got {out!r}")
    a, b, c = (i for i in range(4) if i != out)
    return a, b, c


def reduced_jacobian(G: ArrayLike, out: int) -> FloatArray:
    """G3: the rows of eq 30 of the three actuators left, (3, 2) [rad/m].

    Args:
        G: actuated Jacobian d(theta1, theta3, theta4, theta5)/d(x, y), (4, 2) [rad/m].
        out: the actuator out (0..3).

    Raises:
        ValueError: bad shape or index.
    """
    g = np.asarray(G, dtype=float)
    if g.shape != (4, 2):
        raise ValueError(f"G must have shape (4, 2), got {g.shape}")
    return np.asarray(g[list(remaining_actuators(out))], dtype=float)


def reduced_hessian(H: ArrayLike, out: int) -> FloatArray:
    """H3: the planes of eq 35 of the three actuators left, (3, 2, 2) [rad/m^2].

    Raises:
        ValueError: bad shape or index.
    """
    h = np.asarray(H, dtype=float)
    if h.shape != (4, 2, 2):
        raise ValueError(f"H must have shape (4, 2, 2), got {h.shape}")
    return np.asarray(h[list(remaining_actuators(out))], dtype=float)


def stiffness_map_three(G3: ArrayLike) -> FloatArray:
    """A3 of eq 37 for three actuators, (3, 3) [rad^2/m^2]: rows a^2, a b, b^2; column j actuator j.

    Raises:
        ValueError: G3 is not (3, 2).
    """
    g = np.asarray(G3, dtype=float)
    if g.shape != (3, 2):
        raise ValueError(f"G3 must have shape (3, 2), got {g.shape}")
    a, b = g[:, 0], g[:, 1]
    return np.vstack([a * a, a * b, b * b])


def operational_stiffness_three(G3: ArrayLike, H3: ArrayLike, k3: ArrayLike, tau3: ArrayLike) -> FloatArray:
    """Eq 34 over three springs: ``G3^T diag(k3) G3 - sum_j tau_j H_j``, (2, 2) [N/m].

    Args:
        G3: (3, 2) [rad/m]. H3: (3, 2, 2) [rad/m^2].
        k3: joint stiffnesses of the three (3,) [N*m/rad].
        tau3: torques they apply at the equilibrium (3,) [N*m] (the sign of
            :mod:`finger_control.stiffness`).

    Raises:
        ValueError: a shape is wrong.
    """
    g = np.asarray(G3, dtype=float)
    h = np.asarray(H3, dtype=float)
    k = np.asarray(k3, dtype=float)
    t = np.asarray(tau3, dtype=float)
    if g.shape != (3, 2) or h.shape != (3, 2, 2) or k.shape != (3,) or t.shape != (3,):
        raise ValueError(
            "need G3 (3, 2), H3 (3, 2, 2), k3 (3,), tau3 (3,); "
            f"got {g.shape}, {h.shape}, {k.shape}, {t.shape}"
        )
    m = g.T @ (k[:, None] * g) - np.einsum("j,jab->ab", t, h)
    return np.asarray(0.5 * (m + m.T), dtype=float)


def _solve3(A: Sequence[Sequence[float]], r: Sequence[float]) -> Triple | None:
    """A^-1 r for a 3x3 A by the adjugate; None when A is (near) singular."""
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = A
    i00 = a11 * a22 - a12 * a21
    i01 = a02 * a21 - a01 * a22
    i02 = a01 * a12 - a02 * a11
    i10 = a12 * a20 - a10 * a22
    i11 = a00 * a22 - a02 * a20
    i12 = a02 * a10 - a00 * a12
    i20 = a10 * a21 - a11 * a20
    i21 = a01 * a20 - a00 * a21
    i22 = a00 * a11 - a01 * a10
    det = a00 * i00 + a01 * i10 + a02 * i20
    norm = math.sqrt(sum(v * v for row in A for v in row))
    if not abs(det) > SINGULAR_RTOL * norm**3:
        return None
    r0, r1, r2 = r
    return (
        (i00 * r0 + i01 * r1 + i02 * r2) / det,
        (i10 * r0 + i11 * r1 + i12 * r2) / det,
        (i20 * r0 + i21 * r1 + i22 * r2) / det,
    )


def bounded_fit_three(A3: ArrayLike, rhs: ArrayLike, k_min: float, k_max: float) -> Triple:
    """argmin ||S (A3 k - rhs)|| over ``k_min <= k_j <= k_max`` (S weights k_xy by sqrt 2), exactly.

    Enumerates the 27 active sets (each variable free, at ``k_min`` or at
    ``k_max``; infinite bounds are skipped), solves the free part through the
    normal equations (floats only: cheap enough for a control cycle) and keeps
    the best feasible candidate.

    Args:
        A3: (3, 3) [rad^2/m^2]. rhs: (3,) [N/m]. k_min, k_max: bounds [N*m/rad].

    Raises:
        ValueError: ``k_min > k_max`` or no candidate is feasible (cannot
            happen with ``k_min <= k_max`` and a finite one among them).
    """
    if not k_min <= k_max:
        raise ValueError(f"k_min must not exceed k_max, got {k_min}, {k_max}")
    rows = [
        [float(v) * _FROBENIUS[r] for v in row] for r, row in enumerate(np.asarray(A3, dtype=float).tolist())
    ]
    b = [float(v) * _FROBENIUS[r] for r, v in enumerate(np.asarray(rhs, dtype=float).tolist())]
    M = [[sum(rows[r][i] * rows[r][j] for r in range(3)) for j in range(3)] for i in range(3)]
    v = [sum(rows[r][i] * b[r] for r in range(3)) for i in range(3)]
    return _box_quadratic(M, v, k_min, k_max)


def _box_quadratic(M: list[list[float]], v: list[float], lo: float, hi: float) -> Triple:
    """argmin k^T M k - 2 v^T k over lo <= k <= hi (M 3x3 symmetric positive semi-definite)."""
    slack = 1e-12 * max(1.0, abs(lo) if math.isfinite(lo) else 1.0, abs(hi) if math.isfinite(hi) else 1.0)
    best: Triple | None = None
    best_cost = math.inf
    levels = [c for c in (lo, hi) if math.isfinite(c)]
    for free_mask in range(8):
        free = [j for j in range(3) if free_mask >> j & 1]
        fixed = [j for j in range(3) if not free_mask >> j & 1]
        for values in itertools.product(levels, repeat=len(fixed)):
            k = [0.0, 0.0, 0.0]
            for j, c in zip(fixed, values, strict=True):
                k[j] = c
            if free:
                r = [v[i] - sum(M[i][j] * k[j] for j in fixed) for i in free]
                sub = [[M[i][j] for j in free] for i in free]
                sol = _solve_small(sub, r)
                if sol is None:
                    continue
                for j, x in zip(free, sol, strict=True):
                    k[j] = x
            if any(x < lo - slack or x > hi + slack for x in k):
                continue
            cost = sum(k[i] * M[i][j] * k[j] for i in range(3) for j in range(3)) - 2.0 * sum(
                v[i] * k[i] for i in range(3)
            )
            if cost < best_cost:
                best, best_cost = (
                    (min(max(k[0], lo), hi), min(max(k[1], lo), hi), min(max(k[2], lo), hi)),
                    cost,
                )
    if best is None:
        raise ValueError(f"no joint stiffness within [{lo}, {hi}] N*m/rad")
    return best


def _solve_small(M: list[list[float]], r: list[float]) -> list[float] | None:
    """M^-1 r for a 1x1, 2x2 or 3x3 M; None when singular."""
    n = len(r)
    if n == 1:
        return [r[0] / M[0][0]] if M[0][0] > 0.0 else None
    if n == 2:
        det = M[0][0] * M[1][1] - M[0][1] * M[1][0]
        scale = abs(M[0][0] * M[1][1]) + abs(M[0][1] * M[1][0])
        if not abs(det) > 1e-14 * scale:
            return None
        return [(M[1][1] * r[0] - M[0][1] * r[1]) / det, (M[0][0] * r[1] - M[1][0] * r[0]) / det]
    sol = _solve3(M, r)
    return None if sol is None else list(sol)


@dataclass(frozen=True)
class ThreeActuatorSynthesis:
    """Eq 34 solved on three actuators.

    Attributes:
        out: the actuator out (0..3).
        k: joint stiffnesses of joints 1, 3, 4, 5 [N*m/rad]; 0 at ``out``.
        realised: eq 34 of ``k`` with the torques given, ((xx, xy), (yx, yy)) [N/m].
        realisable: the desired K is realised exactly with every k in bounds.
        residual: Frobenius norm of ``realised - desired`` [N/m] (0 when realisable).
        k_exact: the unique unbounded solution ``A3^-1 (K_u + h3)`` [N*m/rad]
            (0 at ``out``), None at a pose where A3 is singular.
    """

    out: int
    k: Quad
    realised: Matrix2
    realisable: bool
    residual: float
    k_exact: Quad | None


def _quad_with(out: int, k3: Sequence[float]) -> Quad:
    vals = [0.0] * 4
    for j, v in zip(remaining_actuators(out), k3, strict=True):
        vals[j] = float(v)
    return vals[0], vals[1], vals[2], vals[3]


def synthesize_three(  # noqa: PLR0917 (the signature of synthesize_joint_stiffness, plus out)
    G: ArrayLike,
    H: ArrayLike,
    K_desired: ArrayLike,
    tau: ArrayLike,
    out: int,
    k_min: float = 0.0,
    k_max: float = math.inf,
) -> ThreeActuatorSynthesis:
    """Joint stiffnesses of the three actuators left that realise ``K_desired`` (eq 34 on three).

    Args:
        G: actuated Jacobian of all four (4, 2) [rad/m] (eq 30).
        H: actuated Hessian of all four (4, 2, 2) [rad/m^2] (eq 35).
        K_desired: desired tip stiffness (2, 2) [N/m], symmetric positive definite.
        tau: torques the actuators apply at the equilibrium (4,) [N*m]; the
            entry of ``out`` is ignored (a failed actuator applies none).
        out: the actuator out (0..3).
        k_min: lowest admissible joint stiffness [N*m/rad] (> 0 for positive stiffness).
        k_max: highest [N*m/rad].

    Returns:
        The synthesis; when not realisable, ``k`` is the nearest realisable one.

    Raises:
        StiffnessInfeasibleError: ``K_desired`` is malformed (non-finite,
            non-symmetric, not positive definite).
        ValueError: bad shapes, index or bounds.
    """
    kxx, kxy, kyy = _check_request(K_desired)
    t = np.asarray(tau, dtype=float)
    if t.shape != (4,) or not np.all(np.isfinite(t)):
        raise ValueError(f"tau must be four finite torques [N*m], got {t.tolist()}")
    if not k_min <= k_max:
        raise ValueError(f"k_min must not exceed k_max, got {k_min}, {k_max}")
    idx = list(remaining_actuators(out))
    G3 = reduced_jacobian(G, out)
    H3 = reduced_hessian(H, out)
    tau3 = t[idx]
    A3 = stiffness_map_three(G3)
    h3 = np.einsum("j,jab->ab", tau3, H3)
    rhs = (kxx + h3[0, 0], kxy + 0.5 * (h3[0, 1] + h3[1, 0]), kyy + h3[1, 1])
    exact = _solve3(A3.tolist(), rhs)
    Kd = np.array([[kxx, kxy], [kxy, kyy]])
    if exact is not None and all(k_min <= v <= k_max for v in exact):
        k3: Triple = exact
        realisable = True
    else:
        k3 = bounded_fit_three(A3, rhs, k_min, k_max)
        realisable = False
    realised = operational_stiffness_three(G3, H3, k3, tau3)
    residual = float(np.linalg.norm(realised - Kd))
    scale = max(abs(kxx), abs(kxy), abs(kyy), 1.0)
    if not realisable and residual <= REALISATION_RTOL * scale:
        realisable = True  # on a bound, yet exact
    if realisable:
        residual = 0.0 if residual <= REALISATION_RTOL * scale else residual
    r = realised.tolist()
    return ThreeActuatorSynthesis(
        out=out,
        k=_quad_with(out, k3),
        realised=((r[0][0], r[0][1]), (r[1][0], r[1][1])),
        realisable=realisable,
        residual=residual,
        k_exact=None if exact is None else _quad_with(out, exact),
    )


def require_three(  # noqa: PLR0917 (as synthesize_three)
    G: ArrayLike,
    H: ArrayLike,
    K_desired: ArrayLike,
    tau: ArrayLike,
    out: int,
    k_min: float = 0.0,
    k_max: float = math.inf,
) -> Quad:
    """:func:`synthesize_three` that raises when the desired K is not realisable.

    Raises:
        StiffnessInfeasibleError: not realisable on three (``nearest`` and
            ``residual`` those of the nearest realisable stiffness).
    """
    syn = synthesize_three(G, H, K_desired, tau, out, k_min, k_max)
    if not syn.realisable:
        raise StiffnessInfeasibleError(
            f"with actuator {out} (joint {ACTUATOR_JOINTS[out]}) out, no joint stiffness within "
            f"[{k_min}, {k_max}] N*m/rad realises the desired K",
            np.array(syn.realised),
            syn.residual,
        )
    return syn.k


# ------------------------------------------------------------------ prestress on three


def prestress_direction(rows: Sequence[Sequence[float]], out: int) -> Triple:
    """``n = g_x x g_y`` of the three rows left (3,): spans the null space of ``G3^T``.

    Args:
        rows: the four actuated rows, (4, 2): G [rad/m] or the closure
            Jacobian's actuated rows [rad/rad] (same column space).
        out: the actuator out.

    Returns:
        n in the order of :func:`remaining_actuators` (not normalised; zero
        when G3 has rank < 2).
    """
    i, j, k = remaining_actuators(out)
    ax, ay = float(rows[i][0]), float(rows[i][1])
    bx, by = float(rows[j][0]), float(rows[j][1])
    cx, cy = float(rows[k][0]), float(rows[k][1])
    # columns g_x = (ax, bx, cx), g_y = (ay, by, cy)
    return bx * cy - cx * by, cx * ay - ax * cy, ax * by - bx * ay


def choose_signs_three(rows: Sequence[Sequence[float]], out: int) -> Triple | None:
    """The sign pattern of the prestress on three at this pose (that of ``n``, first entry +1).

    Returns:
        (s_i, s_j, s_k), each +1 or -1, or None when an entry of n is zero
        (that actuator cannot be prestressed at this pose).
    """
    n = prestress_direction(rows, out)
    scale = max(abs(v) for v in n)
    if not scale > 0.0 or min(abs(v) for v in n) <= 1e-9 * scale:
        return None
    first = 1.0 if n[0] > 0.0 else -1.0
    s = tuple(1.0 if v * first > 0.0 else -1.0 for v in n)
    return s[0], s[1], s[2]


def prestress_three(
    rows: Sequence[Sequence[float]], out: int, signs: Triple, magnitude: float
) -> Quad | None:
    """The smallest prestress on three with ``signs[j] * tau_0[j] >= magnitude`` and ``G3^T tau_0 = 0``.

    Args:
        rows: the four actuated rows (4, 2) (G [rad/m] or the closure rows [rad/rad]).
        out: the actuator out; its entry of the result is 0.
        signs: the pattern (from :func:`choose_signs_three`).
        magnitude: least magnitude per actuator [N*m], > 0.

    Returns:
        tau_0 of joints 1, 3, 4, 5 [N*m], or None when ``n`` no longer has
        the pattern ``signs`` (up to its overall sign) at this pose.
    """
    n = prestress_direction(rows, out)
    s0, s1, s2 = signs
    n0, n1, n2 = n
    # t n must carry the signs: sigma = sign(t) with sigma * sign(n_j) = s_j for all j.
    if s0 * n0 > 0.0 and s1 * n1 > 0.0 and s2 * n2 > 0.0:
        sigma = 1.0
    elif s0 * n0 < 0.0 and s1 * n1 < 0.0 and s2 * n2 < 0.0:
        sigma = -1.0
    else:
        return None
    t = sigma * magnitude / min(abs(n0), abs(n1), abs(n2))
    return _quad_with(out, (t * n0, t * n1, t * n2))


# ------------------------------------------------------------------ the per-cycle form

G8 = tuple[float, float, float, float, float, float, float, float]
H12 = tuple[float, float, float, float, float, float, float, float, float, float, float, float]


def synthesize_three_flat(  # noqa: PLR0917 (closed-form scalar algebra, positional on purpose)
    g: G8,
    h: H12,
    K: Triple,
    tau: Quad,
    out: int,
    k_min: float,
    k_max: float,
) -> tuple[Quad, bool]:
    """:func:`synthesize_three` on the flat layouts of :mod:`finger_control.fivebar_scalar`, floats only.

    Args:
        g: ``G8`` (eq 30 rows flattened) [rad/m]; h: ``H12`` (eq 35 planes as
            (xx, xy, yy)) [rad/m^2]; K: desired (k_xx, k_xy, k_yy) [N/m] (validated
            by the caller); tau: torques at the equilibrium [N*m] (``out`` ignored);
            out: the actuator out; k_min, k_max: bounds [N*m/rad].

    Returns:
        (k of joints 1, 3, 4, 5 with 0 at ``out``, realisable). When not
        realisable, k is the nearest realisable one (the bounded fit).
    """
    idx = remaining_actuators(out)
    cols = [(g[2 * j] * g[2 * j], g[2 * j] * g[2 * j + 1], g[2 * j + 1] * g[2 * j + 1]) for j in idx]
    r0, r1, r2 = K
    for j in idx:
        t = tau[j]
        r0 += t * h[3 * j]
        r1 += t * h[3 * j + 1]
        r2 += t * h[3 * j + 2]
    A = [[cols[0][r], cols[1][r], cols[2][r]] for r in range(3)]
    exact = _solve3(A, (r0, r1, r2))
    if exact is not None and all(k_min <= v <= k_max for v in exact):
        return _quad_with(out, exact), True
    fit = bounded_fit_three(A, (r0, r1, r2), k_min, k_max)
    return _quad_with(out, fit), False


# ------------------------------------------------------------------ the total-torque bound on three


def hold_three(  # noqa: PLR0917 (one programme's inputs)
    rows: Sequence[Sequence[float]],
    out: int,
    tau: Sequence[float],
    sides: Sequence[int],
    bound: Sequence[float],
    flippable: Sequence[int] = (),
) -> tuple[Quad, tuple[int, int, int, int]] | None:
    """Seed 001 eq 14 on the total torques of the three left: the smallest ``t`` with
    ``s_j (tau_j + t n_j) >= bound_j`` (``t n`` the prestress line, ``G3^T n = 0``).

    The one degree of redundancy makes it an interval: each bound gives ``t >=`` or
    ``t <=`` a number (``s_j n_j`` > 0 or < 0); the smallest ``|t|`` in the
    intersection is its end nearer 0, or 0 itself. When the sides admit no ``t``,
    the other sides of the actuators in ``flippable`` are tried (the pattern whose
    ``|t|`` is smallest).

    Args:
        rows: the four actuated rows (4, 2) (G [rad/m] or the closure rows [rad/rad]).
        out: the actuator out; its entry is passed through (the caller gives it 0).
        tau: the total torques of joints 1, 3, 4, 5 [N*m].
        sides: the side (+1 / -1) each total keeps (``out``'s ignored).
        bound: the least magnitude per actuator [N*m], >= 0.
        flippable: actuators whose side may move when ``sides`` admit no push.

    Returns:
        (the held torques [N*m], the sides used), or None when no pattern admits one.
    """
    n = prestress_direction(rows, out)
    keep = remaining_actuators(out)
    flip = [j for j in flippable if j in keep]
    best: tuple[float, Quad, tuple[int, int, int, int]] | None = None
    for flips in itertools.product((1, -1), repeat=len(flip)):
        s = [int(v) for v in sides]
        for j, f in zip(flip, flips, strict=True):
            s[j] *= f
        lo, hi = -math.inf, math.inf
        ok = True
        for k, j in enumerate(keep):
            a = s[j] * n[k]
            r = bound[j] - s[j] * tau[j]
            if a > 0.0:
                lo = max(lo, r / a)
            elif a < 0.0:
                hi = min(hi, r / a)
            elif r > 0.0:
                ok = False
        if not ok or lo > hi:
            continue
        t = 0.0 if lo <= 0.0 <= hi else (lo if lo > 0.0 else hi)
        if best is None or abs(t) < best[0]:
            held = list(tau)
            for k, j in enumerate(keep):
                held[j] = tau[j] + t * n[k]
            best = abs(t), (held[0], held[1], held[2], held[3]), (s[0], s[1], s[2], s[3])
        if not any(f < 0 for f in flips):
            break  # the sides asked for admit a push: that one
    if best is None:
        return None
    return best[1], best[2]
