"""Operational stiffness of the four joint springs and its synthesis (seed 000, eqs 30-40).

Sign convention of ``tau``. ``tau[i]`` is the torque [N*m] the actuator of
joint ``ACTUATED_JOINTS[i]`` (joints 1, 3, 4, 5) applies to the mechanism at
the equilibrium, positive counter-clockwise about z. For joint springs of
stiffness ``k_i`` about rest angles ``phi0_i`` the actuators apply
``tau_i = -k_i (phi_i - phi0_i) = -dV/dphi_i`` with the potential
``V = sum_i k_i / 2 (phi_i - phi0_i)^2``, the fingertip then pushes on its
surroundings with ``F = G^T tau`` [N] (virtual work), and the operational
stiffness, the Hessian of V with respect to the tip position u = (x, y), is

    K_uu = G^T diag(k) G - sum_i tau_i H_i                       (eq 34)

with ``G = d phi/du`` (4, 2) [rad/m] (eq 30, :meth:`FiveBar.actuated_jacobian`)
and ``H_i = d^2 phi_i/du^2`` (4, 2, 2) [rad/m^2] (eq 35,
:meth:`FiveBar.actuated_hessian`): the minus sign of eq 34 holds for the torque
the actuators apply (the torque the mechanism applies to the actuators would
enter with a plus).

Writing K_u = (k_xx, k_xy, k_yy) (eq 38) and ``A`` (3, 4) as in eq 37,
eq 34 reads ``K_u = A k - h(tau)`` with ``h = (tau.H_xx, tau.H_xy, tau.H_yy)``,
so the joint stiffnesses realising a desired K solve ``A k = K_u + h(tau)``:
eq 40 gives the W-weighted minimum-norm solution and, A being 3 x 4, the
solutions form a line ``k = k40 + t n`` along the null vector ``n`` of A.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from finger_control.errors import StiffnessInfeasibleError

FloatArray = NDArray[np.float64]

#: Relative tolerance on the symmetry of a requested stiffness matrix.
SYMMETRY_RTOL = 1e-9
#: Relative tolerance on how exactly a solution must realise the request.
REALISATION_RTOL = 1e-9


def _matrix(value: ArrayLike, shape: tuple[int, ...], name: str) -> FloatArray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    return arr


def operational_stiffness(G: ArrayLike, H: ArrayLike, k: ArrayLike, tau: ArrayLike) -> FloatArray:
    """Tip stiffness of four joint springs, eq 34: ``G^T diag(k) G - tau . H``.

    Args:
        G: actuated Jacobian d(theta1, theta3, theta4, theta5)/d(x, y), (4, 2) [rad/m].
        H: actuated Hessian, (4, 2, 2) [rad/m^2], ``H[i, a, b] = d^2 phi_i/du_a du_b``.
        k: joint stiffnesses of joints 1, 3, 4, 5, (4,) [N*m/rad].
        tau: torques the actuators apply at the equilibrium, (4,) [N*m]
            (see the module docstring for the sign).

    Returns:
        K_uu, (2, 2) [N/m], base frame.

    Raises:
        ValueError: a shape is wrong or a value is not finite.
    """
    g = _matrix(G, (4, 2), "G")
    h = _matrix(H, (4, 2, 2), "H")
    kk = _matrix(k, (4,), "k")
    t = _matrix(tau, (4,), "tau")
    kxx = kxy = kyy = 0.0
    for i in range(4):
        a, b, ki, ti = g[i, 0], g[i, 1], kk[i], t[i]
        kxx += ki * a * a - ti * h[i, 0, 0]
        kxy += ki * a * b - ti * 0.5 * (h[i, 0, 1] + h[i, 1, 0])
        kyy += ki * b * b - ti * h[i, 1, 1]
    return np.array([[kxx, kxy], [kxy, kyy]])


def stiffness_map(G: ArrayLike) -> FloatArray:
    """The matrix A of eq 37, (3, 4) [rad^2/m^2]: K_u = A k without the tau term.

    Rows (a_i^2), (a_i b_i), (b_i^2) with (a_i, b_i) the rows of G (eq 30).

    Raises:
        ValueError: G is not a finite (4, 2) array.
    """
    g = _matrix(G, (4, 2), "G")
    a, b = g[:, 0], g[:, 1]
    return np.vstack([a * a, a * b, b * b])


def preload_term(H: ArrayLike, tau: ArrayLike) -> FloatArray:
    """``tau . H``, (2, 2) [N/m]: the stiffness the preload takes away in eq 34."""
    h = _matrix(H, (4, 2, 2), "H")
    t = _matrix(tau, (4,), "tau")
    m = np.einsum("i,iab->ab", t, h)
    return np.asarray(0.5 * (m + m.T), dtype=float)


def null_vector(A: ArrayLike) -> FloatArray:
    """A vector spanning the null space of a (3, 4) matrix (generalised cross product).

    ``n_j = (-1)^j det(A without column j)``; it is zero when rank A < 3.
    """
    a = np.asarray(A, dtype=float)
    cols = [0, 1, 2, 3]
    out = np.empty(4)
    for j in range(4):
        keep = [c for c in cols if c != j]
        out[j] = (-1.0) ** j * float(np.linalg.det(a[:, keep]))
    return out


def _bounds(value: ArrayLike | None, default: float, name: str) -> FloatArray:
    if value is None:
        return np.full(4, default)
    arr = np.asarray(value, dtype=float)
    if arr.shape == ():
        arr = np.full(4, float(arr))
    if arr.shape != (4,) or np.any(np.isnan(arr)):
        raise ValueError(f"{name} must be a number or four numbers [N*m/rad], got {value!r}")
    return arr


def _vec(K: FloatArray) -> FloatArray:
    return np.array([K[0, 0], 0.5 * (K[0, 1] + K[1, 0]), K[1, 1]])


def _check_request(K_desired: ArrayLike) -> FloatArray:
    K = np.asarray(K_desired, dtype=float)
    if K.shape != (2, 2):
        raise ValueError(f"K_desired must have shape (2, 2), got {K.shape}")
    if not np.all(np.isfinite(K)):
        nearest = np.where(np.isfinite(K), K, 0.0)
        raise StiffnessInfeasibleError(
            "K_desired is not finite (non-finite entries shown as 0)", nearest, math.inf
        )
    scale = float(np.abs(K).max())
    asym = abs(K[0, 1] - K[1, 0])
    if asym > SYMMETRY_RTOL * max(scale, 1.0):
        sym = 0.5 * (K + K.T)
        raise StiffnessInfeasibleError(
            f"K_desired is not symmetric (k_xy - k_yx = {K[0, 1] - K[1, 0]:.6g} N/m); "
            "eq 34 only realises its symmetric part",
            sym,
            float(np.linalg.norm(K - sym)),
        )
    sym = 0.5 * (K + K.T)
    eig, vecs = np.linalg.eigh(sym)
    if eig[0] <= 0.0:
        floor = max(1e-9 * float(np.abs(eig).max()), 1e-12)
        nearest = (vecs * np.maximum(eig, floor)) @ vecs.T
        raise StiffnessInfeasibleError(
            f"K_desired is not positive definite (eigenvalues {eig[0]:.6g}, {eig[1]:.6g} N/m)",
            nearest,
            float(np.linalg.norm(nearest - sym)),
        )
    return np.asarray(sym, dtype=float)


def synthesize_joint_stiffness(  # noqa: PLR0917 (the signature of the issue)
    G: ArrayLike,
    H: ArrayLike,
    K_desired: ArrayLike,
    tau: ArrayLike,
    weights: ArrayLike | None = None,
    k_min: ArrayLike | None = None,
    k_max: ArrayLike | None = None,
) -> FloatArray:
    """Joint stiffnesses that realise ``K_desired`` through eq 34, tau term included.

    Without bounds this is eq 40, ``k = W^-1 A^T (A W^-1 A^T)^-1 (K_u + h(tau))``
    with ``W = diag(weights)``. With bounds it is the point of the solution
    line ``k40 + t n`` (n the null vector of A) closest to ``k40`` in the
    W-norm with ``k_min <= k <= k_max``; since k40 is W-orthogonal to n, that
    is the admissible t of smallest magnitude.

    Args:
        G: actuated Jacobian (4, 2) [rad/m].
        H: actuated Hessian (4, 2, 2) [rad/m^2].
        K_desired: desired operational stiffness (2, 2) [N/m], symmetric positive definite.
        tau: torques the actuators apply at the equilibrium (4,) [N*m].
        weights: positive diagonal of W (4,); ``None`` means all ones.
        k_min: lower bound(s) [N*m/rad], a number or (4,); ``None`` means none.
        k_max: upper bound(s) [N*m/rad], a number or (4,); ``None`` means none.

    Returns:
        k, (4,) [N*m/rad], for joints 1, 3, 4, 5.

    Raises:
        StiffnessInfeasibleError: ``K_desired`` is non-finite, non-symmetric or
            not positive definite, or no admissible k realises it (its
            ``nearest`` is then the best admissible realisation in the
            Frobenius norm).
        ValueError: G, H, tau, weights or bounds are malformed.
    """
    g = _matrix(G, (4, 2), "G")
    h = _matrix(H, (4, 2, 2), "H")
    t = _matrix(tau, (4,), "tau")
    Kd = _check_request(K_desired)
    if weights is None:
        w = np.ones(4)
    else:
        w = _matrix(weights, (4,), "weights")
        if np.any(w <= 0.0):
            raise ValueError(f"weights must be positive, got {w.tolist()}")
    lo = _bounds(k_min, -math.inf, "k_min")
    hi = _bounds(k_max, math.inf, "k_max")
    if np.any(lo > hi):
        raise ValueError(f"k_min must not exceed k_max (k_min={lo.tolist()}, k_max={hi.tolist()})")
    A = stiffness_map(g)
    rhs = _vec(Kd) + _vec(preload_term(h, t))
    winv = 1.0 / w
    AW = A * winv  # A W^-1
    M = AW @ A.T
    scale = max(float(np.abs(rhs).max()), 1.0)
    n = null_vector(A)
    a_norm = float(np.linalg.norm(A))
    full_rank = float(np.linalg.norm(n)) > 1e-10 * a_norm**3 and abs(float(np.linalg.det(M))) > 0.0
    if full_rank:
        k40 = AW.T @ np.linalg.solve(M, rhs)
        if not np.all(np.isfinite(k40)):
            full_rank = False
    if full_rank and np.all(np.isinf(lo)) and np.all(np.isinf(hi)):
        return np.asarray(k40, dtype=float)
    if full_rank:
        n = n / np.linalg.norm(n)
        t_lo, t_hi = -math.inf, math.inf
        feasible = True
        for i in range(4):
            if abs(n[i]) < 1e-12:
                if not lo[i] <= k40[i] <= hi[i]:
                    feasible = False
                continue
            a_ = (lo[i] - k40[i]) / n[i]
            b_ = (hi[i] - k40[i]) / n[i]
            if a_ > b_:
                a_, b_ = b_, a_
            t_lo, t_hi = max(t_lo, a_), min(t_hi, b_)
        if feasible and t_lo <= t_hi:
            tt = min(max(0.0, t_lo), t_hi)
            k = k40 + tt * n
            return np.clip(k, lo, hi)
    # No exact admissible solution along a one-dimensional null space: best bounded fit.
    k_fit = _bounded_fit(A, rhs, lo, hi)
    resid_vec = A @ k_fit - rhs
    if float(np.linalg.norm(resid_vec)) <= REALISATION_RTOL * scale and full_rank is False:
        return k_fit
    nearest = operational_stiffness(g, h, k_fit, t)
    residual = float(np.linalg.norm(nearest - Kd))
    raise StiffnessInfeasibleError(
        f"no joint stiffness within k_min={lo.tolist()}, k_max={hi.tolist()} N*m/rad realises "
        f"K_desired={Kd.tolist()} N/m",
        nearest,
        residual,
    )


def _bounded_fit(A: FloatArray, rhs: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """argmin ||S (A k - rhs)|| over lo <= k <= hi, S weighting k_xy twice (Frobenius norm)."""
    from scipy.optimize import lsq_linear

    s = np.array([1.0, math.sqrt(2.0), 1.0])
    result = lsq_linear(A * s[:, None], rhs * s, bounds=(lo, hi), method="bvls")
    return np.asarray(result.x, dtype=float)
