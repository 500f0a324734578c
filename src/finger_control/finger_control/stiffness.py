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
Vec3 = tuple[float, float, float]

#: Relative tolerance on the symmetry of a requested stiffness matrix.
SYMMETRY_RTOL = 1e-9
#: Relative tolerance on how exactly a solution must realise the request.
REALISATION_RTOL = 1e-9


def _flat(value: ArrayLike, shape: tuple[int, ...], name: str) -> list[float]:
    """``value`` as a flat list of floats after checking its shape and finiteness (cheap for small arrays)."""
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    flat: list[float] = arr.ravel().tolist()
    if not all(map(math.isfinite, flat)):
        raise ValueError(f"{name} must be finite")
    return flat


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
    g = _flat(G, (4, 2), "G")
    h = _flat(H, (4, 2, 2), "H")
    kk = _flat(k, (4,), "k")
    t = _flat(tau, (4,), "tau")
    kxx = kxy = kyy = 0.0
    for i in range(4):
        a, b, ki, ti = g[2 * i], g[2 * i + 1], kk[i], t[i]
        h00, h01, h10, h11 = h[4 * i : 4 * i + 4]
        kxx += ki * a * a - ti * h00
        kxy += ki * a * b - ti * 0.5 * (h01 + h10)
        kyy += ki * b * b - ti * h11
    return np.array([[kxx, kxy], [kxy, kyy]])


def stiffness_map(G: ArrayLike) -> FloatArray:
    """The matrix A of eq 37, (3, 4) [rad^2/m^2]: K_u = A k without the tau term.

    Rows (a_i^2), (a_i b_i), (b_i^2) with (a_i, b_i) the rows of G (eq 30).

    Raises:
        ValueError: G is not a finite (4, 2) array.
    """
    _flat(G, (4, 2), "G")
    g = np.asarray(G, dtype=float)
    a, b = g[:, 0], g[:, 1]
    return np.vstack([a * a, a * b, b * b])


def preload_term(H: ArrayLike, tau: ArrayLike) -> FloatArray:
    """``tau . H``, (2, 2) [N/m]: the stiffness the preload takes away in eq 34."""
    _flat(H, (4, 2, 2), "H")
    _flat(tau, (4,), "tau")
    m = np.einsum("i,iab->ab", np.asarray(tau, dtype=float), np.asarray(H, dtype=float))
    return np.asarray(0.5 * (m + m.T), dtype=float)


def _det3(p: Vec3, q: Vec3, r: Vec3) -> float:
    return (
        p[0] * (q[1] * r[2] - q[2] * r[1])
        - p[1] * (q[0] * r[2] - q[2] * r[0])
        + p[2] * (q[0] * r[1] - q[1] * r[0])
    )


def _null4(c: list[Vec3]) -> list[float]:
    """Generalised cross product of the four columns of a 3 x 4 matrix."""
    return [
        _det3(c[1], c[2], c[3]),
        -_det3(c[0], c[2], c[3]),
        _det3(c[0], c[1], c[3]),
        -_det3(c[0], c[1], c[2]),
    ]


def null_vector(A: ArrayLike) -> FloatArray:
    """A vector spanning the null space of a (3, 4) matrix (generalised cross product).

    ``n_j = (-1)^j det(A without column j)``; it is zero when rank A < 3.

    Raises:
        ValueError: A is not a finite (3, 4) array.
    """
    flat = _flat(A, (3, 4), "A")
    cols: list[Vec3] = [(flat[j], flat[4 + j], flat[8 + j]) for j in range(4)]
    return np.array(_null4(cols))


def _bounds(value: ArrayLike | None, default: float, name: str) -> list[float]:
    if value is None:
        return [default] * 4
    if isinstance(value, (int, float)) and not isinstance(value, bool) and not math.isnan(value):
        return [float(value)] * 4
    arr = np.asarray(value, dtype=float)
    if arr.shape == ():
        arr = np.full(4, float(arr))
    if arr.shape != (4,) or np.any(np.isnan(arr)):
        raise ValueError(f"{name} must be a number or four numbers [N*m/rad], got {value!r}")
    out: list[float] = arr.tolist()
    return out


def _check_request(K_desired: ArrayLike) -> tuple[float, float, float]:
    """(k_xx, k_xy, k_yy) of a valid request [N/m], else the error with its nearest stiffness."""
    K = np.asarray(K_desired, dtype=float)
    if K.shape != (2, 2):
        raise ValueError(f"K_desired must have shape (2, 2), got {K.shape}")
    kxx, kxy, kyx, kyy = K.ravel().tolist()
    if not all(map(math.isfinite, (kxx, kxy, kyx, kyy))):
        nearest = np.where(np.isfinite(K), K, 0.0)
        raise StiffnessInfeasibleError(
            "K_desired is not finite (non-finite entries shown as 0)", nearest, math.inf
        )
    scale = max(abs(kxx), abs(kxy), abs(kyx), abs(kyy))
    if abs(kxy - kyx) > SYMMETRY_RTOL * max(scale, 1.0):
        sym = 0.5 * (K + K.T)
        raise StiffnessInfeasibleError(
            f"K_desired is not symmetric (k_xy - k_yx = {kxy - kyx:.6g} N/m); "
            "eq 34 only realises its symmetric part",
            sym,
            float(np.linalg.norm(K - sym)),
        )
    off = 0.5 * (kxy + kyx)
    if not (kxx > 0.0 and kxx * kyy - off * off > 0.0):
        sym = 0.5 * (K + K.T)
        eig, vecs = np.linalg.eigh(sym)
        floor = max(1e-9 * float(np.abs(eig).max()), 1e-12)
        nearest = (vecs * np.maximum(eig, floor)) @ vecs.T
        raise StiffnessInfeasibleError(
            f"K_desired is not positive definite (eigenvalues {eig[0]:.6g}, {eig[1]:.6g} N/m)",
            nearest,
            float(np.linalg.norm(nearest - sym)),
        )
    return kxx, off, kyy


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
    is the admissible t of smallest magnitude. At a pose where A has rank < 3
    (no solution line) a bounded least-squares fit (scipy ``lsq_linear``) is
    returned if it realises the request exactly.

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
    g = _flat(G, (4, 2), "G")
    h = _flat(H, (4, 2, 2), "H")
    t = _flat(tau, (4,), "tau")
    kxx, kxy, kyy = _check_request(K_desired)
    if weights is None:
        winv = [1.0] * 4
    else:
        w = _flat(weights, (4,), "weights")
        if min(w) <= 0.0:
            raise ValueError(f"weights must be positive, got {w}")
        winv = [1.0 / v for v in w]
    lo = _bounds(k_min, -math.inf, "k_min")
    hi = _bounds(k_max, math.inf, "k_max")
    if any(a > b for a, b in zip(lo, hi, strict=True)):
        raise ValueError(f"k_min must not exceed k_max (k_min={lo}, k_max={hi})")
    # Columns of A (eq 37) and the right-hand side K_u + h(tau).
    cols: list[Vec3] = [(g[2 * i] ** 2, g[2 * i] * g[2 * i + 1], g[2 * i + 1] ** 2) for i in range(4)]
    r0, r1, r2 = kxx, kxy, kyy
    for i in range(4):
        r0 += t[i] * h[4 * i]
        r1 += t[i] * 0.5 * (h[4 * i + 1] + h[4 * i + 2])
        r2 += t[i] * h[4 * i + 3]
    rhs = (r0, r1, r2)
    n = _null4(cols)
    n_norm = math.sqrt(sum(v * v for v in n))
    a_norm = math.sqrt(sum(v * v for c in cols for v in c))
    k40 = _eq40(cols, winv, rhs) if n_norm > 1e-10 * a_norm**3 else None
    if k40 is not None:
        if all(math.isinf(v) for v in lo) and all(math.isinf(v) for v in hi):
            return np.array(k40)
        k_line = _on_line(k40, [v / n_norm for v in n], lo, hi)
        if k_line is not None:
            return np.array(k_line)
    # No exact admissible solution on a one-dimensional solution line: best bounded fit.
    A = np.array(cols).T
    rhs_arr = np.array(rhs)
    lo_arr, hi_arr = np.array(lo), np.array(hi)
    k_fit = _bounded_fit(A, rhs_arr, lo_arr, hi_arr)
    scale = max(abs(rhs[0]), abs(rhs[1]), abs(rhs[2]), 1.0)
    if k40 is None and float(np.linalg.norm(A @ k_fit - rhs_arr)) <= REALISATION_RTOL * scale:
        return k_fit
    Kd = np.array([[kxx, kxy], [kxy, kyy]])
    nearest = operational_stiffness(G, H, k_fit, tau)
    residual = float(np.linalg.norm(nearest - Kd))
    raise StiffnessInfeasibleError(
        f"no joint stiffness within k_min={lo}, k_max={hi} N*m/rad realises K_desired={Kd.tolist()} N/m",
        nearest,
        residual,
    )


def _eq40(cols: list[Vec3], winv: list[float], rhs: Vec3) -> list[float] | None:
    """Eq 40, k = W^-1 A^T (A W^-1 A^T)^-1 rhs, with the 3 x 3 solve by the adjugate; None if singular."""
    m00 = m01 = m02 = m11 = m12 = m22 = 0.0
    for c, wi in zip(cols, winv, strict=True):
        m00 += wi * c[0] * c[0]
        m01 += wi * c[0] * c[1]
        m02 += wi * c[0] * c[2]
        m11 += wi * c[1] * c[1]
        m12 += wi * c[1] * c[2]
        m22 += wi * c[2] * c[2]
    i00 = m11 * m22 - m12 * m12
    i01 = m02 * m12 - m01 * m22
    i02 = m01 * m12 - m02 * m11
    i11 = m00 * m22 - m02 * m02
    i12 = m01 * m02 - m00 * m12
    i22 = m00 * m11 - m01 * m01
    det = m00 * i00 + m01 * i01 + m02 * i02
    if not det > 0.0:  # M is positive definite when A has full rank
        return None
    r0, r1, r2 = rhs
    l0 = (i00 * r0 + i01 * r1 + i02 * r2) / det
    l1 = (i01 * r0 + i11 * r1 + i12 * r2) / det
    l2 = (i02 * r0 + i12 * r1 + i22 * r2) / det
    k = [wi * (c[0] * l0 + c[1] * l1 + c[2] * l2) for c, wi in zip(cols, winv, strict=True)]
    return k if all(map(math.isfinite, k)) else None


def _on_line(k40: list[float], n: list[float], lo: list[float], hi: list[float]) -> list[float] | None:
    """The point of k40 + t n inside [lo, hi] with the smallest |t|, or None when there is none."""
    t_lo, t_hi = -math.inf, math.inf
    for i in range(4):
        if abs(n[i]) < 1e-12:
            if not lo[i] <= k40[i] <= hi[i]:
                return None
            continue
        a = (lo[i] - k40[i]) / n[i]
        b = (hi[i] - k40[i]) / n[i]
        if a > b:
            a, b = b, a
        t_lo, t_hi = max(t_lo, a), min(t_hi, b)
    if t_lo > t_hi:
        return None
    tt = min(max(0.0, t_lo), t_hi)
    return [min(max(k40[i] + tt * n[i], lo[i]), hi[i]) for i in range(4)]


def _bounded_fit(A: FloatArray, rhs: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """argmin ||S (A k - rhs)|| over lo <= k <= hi, S weighting k_xy twice (Frobenius norm)."""
    from scipy.optimize import lsq_linear

    s = np.array([1.0, math.sqrt(2.0), 1.0])
    result = lsq_linear(A * s[:, None], rhs * s, bounds=(lo, hi), method="bvls")
    return np.asarray(result.x, dtype=float)
