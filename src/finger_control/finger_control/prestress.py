"""Backlash-avoiding internal prestress of the redundant actuators (seed 001, section 7, eqs 12, 14-16).

Four actuators drive two degrees of freedom, so the torques ``tau_0`` with
``G^T tau_0 = 0`` (the null space of the force map of eq 28, two-dimensional)
load the mechanism internally without any force at the fingertip. Keeping
every actuator's torque at one sign and at least ``m`` in magnitude keeps its
gear mesh on one flank (no backlash crossing) and its ultrasonic drive out of
its command dead zone.

Chosen at every pose: the smallest such prestress,

    min ||tau_0||  subject to  G^T tau_0 = 0,  s_i tau_0,i >= m,

for a sign pattern ``s`` fixed when the law starts (the pattern of the
smallest solution at that pose). It is a quadratic programme in a
two-dimensional space; the optimum has one or two active bounds, so it is
found in closed form among the ten candidates with ``P = I - G (G^T G)^-1 G^T``
the projector on the null space: one active bound ``i``:
``tau_0 = s_i m P e_i / P_ii``; two, ``i, j``: ``tau_0 = P[:, ij]
P[ij, ij]^-1 (s_i m, s_j m)``. The solution varies continuously with the
pose while the pattern stays feasible.

Per cycle (:class:`PrestressTracker`): the active bounds of the optimum
rarely change from one cycle to the next, so the candidate of the last
active set is computed alone (one or two columns of ``P``, no 4x4 matrix)
and accepted when it satisfies the Karush-Kuhn-Tucker conditions: every
bound holds and the multipliers of the active ones are >= 0 (one active
bound ``i``: ``m / P_ii > 0`` always; two: ``s_i x >= 0`` and ``s_j y >=
0`` for ``tau_0 = x P e_i + y P e_j``). The problem is strictly convex on
the null space, so such a point *is* the optimum the enumeration finds; only
when the test fails (the active set changed) does the cycle enumerate the
ten candidates, and remember the new active set.

Everything here depends on ``G`` only through ``P``, i.e. through the
column space of ``G``: any 4x2 matrix with the same columns gives the same
prestress. The controller passes the actuated rows ``C`` of the closure
Jacobian (``G = C J^-1`` with the invertible forward Jacobian ``J``, eqs
18-30), which the pose estimate has already computed.

Because ``G(u)^T tau_0(u) = 0`` at *every* pose, the prestress adds no tip
force anywhere, hence no tip stiffness: eq 34 is applied to the spring
torques only.

The controller no longer adds this prestress to the spring torques: a
pattern fixed at the unloaded start pose (on the wall slide (+, +, +, +))
opposes a load of another pattern (there (-, -, -, +)) and, as it grows,
drives the loaded gears through zero (``bench/bench_prestress.py``). It bounds
the *total* torque instead (eq 14 on ``c``, not on ``tau_0``:
:meth:`finger_control.dead_zone.DeadZoneGuard.hold`), whose sides follow the
load; :func:`choose_signs` gives its sides at the first cycle and
:func:`prestress` is what it gives with no load. :class:`PrestressTracker`
stays the per-cycle form of :func:`prestress`.

Units: N*m (torques), rad/m (G); actuator order joints 1, 3, 4, 5.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

Quad = tuple[float, float, float, float]
Signs = tuple[int, int, int, int]

#: Relative slack on the bounds when testing a candidate.
_SLACK = 1e-9
#: The pairs of active bounds, and the sign patterns with a positive first entry.
_PAIRS = tuple(itertools.combinations(range(4), 2))
_PATTERNS: tuple[Signs, ...] = tuple((1, a, b, c) for a, b, c in itertools.product((1, -1), repeat=3))


def null_projector(G: Sequence[Sequence[float]]) -> list[list[float]] | None:
    """``I - G (G^T G)^-1 G^T`` (4x4) for G (4x2) [rad/m]; None when G^T G is singular."""
    s00 = s01 = s11 = 0.0
    for a, b in G:
        s00 += a * a
        s01 += a * b
        s11 += b * b
    det = s00 * s11 - s01 * s01
    if not det > 0.0:
        return None
    i00, i01, i11 = s11 / det, -s01 / det, s00 / det
    P = []
    for i in range(4):
        ai, bi = G[i]
        ui, vi = i00 * ai + i01 * bi, i01 * ai + i11 * bi
        P.append([(1.0 if i == j else 0.0) - (ui * G[j][0] + vi * G[j][1]) for j in range(4)])
    return P


def _enumerate(P: list[list[float]], signs: Signs, m: float) -> tuple[Quad | None, tuple[int, ...]]:
    """The smallest admissible candidate among the ten and its active set (``()`` when none)."""
    best: Quad | None = None
    best_norm = float("inf")
    active: tuple[int, ...] = ()
    lo = m - _SLACK * m
    s0, s1, s2, s3 = signs
    P0, P1, P2, P3 = P
    for i in range(4):
        pii = P[i][i]
        if pii <= 1e-12:
            continue
        c = signs[i] * m / pii
        c0, c1, c2, c3 = c * P0[i], c * P1[i], c * P2[i], c * P3[i]
        if s0 * c0 >= lo and s1 * c1 >= lo and s2 * c2 >= lo and s3 * c3 >= lo:
            norm = c0 * c0 + c1 * c1 + c2 * c2 + c3 * c3
            if norm < best_norm:
                best, best_norm, active = (c0, c1, c2, c3), norm, (i,)
    for i, j in _PAIRS:
        a, b, d = P[i][i], P[i][j], P[j][j]
        det = a * d - b * b
        if det <= 1e-12:
            continue
        ri, rj = signs[i] * m, signs[j] * m
        x = (d * ri - b * rj) / det
        y = (a * rj - b * ri) / det
        c0 = x * P0[i] + y * P0[j]
        c1 = x * P1[i] + y * P1[j]
        c2 = x * P2[i] + y * P2[j]
        c3 = x * P3[i] + y * P3[j]
        if s0 * c0 >= lo and s1 * c1 >= lo and s2 * c2 >= lo and s3 * c3 >= lo:
            norm = c0 * c0 + c1 * c1 + c2 * c2 + c3 * c3
            if norm < best_norm:
                best, best_norm, active = (c0, c1, c2, c3), norm, (i, j)
    return best, active


def prestress(G: Sequence[Sequence[float]], signs: Signs, magnitude: float) -> Quad | None:
    """The smallest null-space prestress with ``signs[i] * tau_0[i] >= magnitude``.

    Args:
        G: actuated Jacobian rows (4 x 2) [rad/m].
        signs: the sign each actuator's prestress keeps (+1 or -1).
        magnitude: the least magnitude per actuator [N*m], > 0.

    Returns:
        ``tau_0`` (4) [N*m] with ``G^T tau_0 = 0``, or None when no prestress
        with this sign pattern exists at this pose.
    """
    P = null_projector(G)
    if P is None:
        return None
    return _enumerate(P, signs, magnitude)[0]


def choose_signs(G: Sequence[Sequence[float]], magnitude: float) -> Signs | None:
    """The sign pattern whose prestress is smallest at this pose (None: none exists).

    Patterns and their negatives give the same norm; the one with a positive
    first entry is returned.
    """
    P = null_projector(G)
    if P is None:
        return None
    best: Signs | None = None
    best_norm = float("inf")
    for signs in _PATTERNS:
        tau = _enumerate(P, signs, magnitude)[0]
        if tau is None:
            continue
        norm = tau[0] * tau[0] + tau[1] * tau[1] + tau[2] * tau[2] + tau[3] * tau[3]
        if norm < best_norm:
            best, best_norm = signs, norm
    return best


class PrestressTracker:
    """:func:`prestress` for a fixed sign pattern, cycle after cycle, by its last active set.

    Args:
        signs: the sign pattern (from :func:`choose_signs`).
        magnitude: the least magnitude per actuator [N*m], > 0.
    """

    __slots__ = ("_active", "magnitude", "signs")

    def __init__(self, signs: Signs, magnitude: float) -> None:
        self.signs = signs
        self.magnitude = magnitude
        self._active: tuple[int, ...] = ()

    def solve(self, g: tuple[float, float, float, float, float, float, float, float]) -> Quad | None:
        """The prestress at the pose whose actuated Jacobian is ``g`` (flat ``G8``, [rad/m]).

        Returns:
            The same as ``prestress(G, signs, magnitude)`` (see the module docstring).
        """
        a0, b0, a1, b1, a2, b2, a3, b3 = g
        s00 = a0 * a0 + a1 * a1 + a2 * a2 + a3 * a3
        s01 = a0 * b0 + a1 * b1 + a2 * b2 + a3 * b3
        s11 = b0 * b0 + b1 * b1 + b2 * b2 + b3 * b3
        det = s00 * s11 - s01 * s01
        if not det > 0.0:
            return None
        active = self._active
        if active:
            cand = self._candidate(g, s11 / det, -s01 / det, s00 / det, active)
            if cand is not None:
                return cand
        P = null_projector([[a0, b0], [a1, b1], [a2, b2], [a3, b3]])
        if P is None:
            return None
        best, self._active = _enumerate(P, self.signs, self.magnitude)
        return best

    def _candidate(
        self,
        g: tuple[float, float, float, float, float, float, float, float],
        i00: float,
        i01: float,
        i11: float,
        active: tuple[int, ...],
    ) -> Quad | None:
        """The candidate of ``active`` if it passes the optimality test, else None.

        ``(i00, i01, i11)`` is ``(G^T G)^-1``; column ``i`` of ``P`` is
        ``e_i - G (G^T G)^-1 g_i``.
        """
        signs, m = self.signs, self.magnitude
        a0, b0, a1, b1, a2, b2, a3, b3 = g
        i = active[0]
        gx, gy = g[2 * i], g[2 * i + 1]
        vx, vy = i00 * gx + i01 * gy, i01 * gx + i11 * gy
        ci = [-(a0 * vx + b0 * vy), -(a1 * vx + b1 * vy), -(a2 * vx + b2 * vy), -(a3 * vx + b3 * vy)]
        ci[i] += 1.0
        if len(active) == 1:
            pii = ci[i]
            if pii <= 1e-12:
                return None
            c = signs[i] * m / pii
            cand = (c * ci[0], c * ci[1], c * ci[2], c * ci[3])
        else:
            j = active[1]
            gx, gy = g[2 * j], g[2 * j + 1]
            vx, vy = i00 * gx + i01 * gy, i01 * gx + i11 * gy
            cj = [-(a0 * vx + b0 * vy), -(a1 * vx + b1 * vy), -(a2 * vx + b2 * vy), -(a3 * vx + b3 * vy)]
            cj[j] += 1.0
            a, b, d = ci[i], cj[i], cj[j]
            det = a * d - b * b
            if det <= 1e-12:
                return None
            ri, rj = signs[i] * m, signs[j] * m
            x = (d * ri - b * rj) / det
            y = (a * rj - b * ri) / det
            if signs[i] * x < 0.0 or signs[j] * y < 0.0:
                return None  # a multiplier < 0: the active set changed
            cand = (
                x * ci[0] + y * cj[0],
                x * ci[1] + y * cj[1],
                x * ci[2] + y * cj[2],
                x * ci[3] + y * cj[3],
            )
        lo = m - _SLACK * m
        if (
            signs[0] * cand[0] >= lo
            and signs[1] * cand[1] >= lo
            and signs[2] * cand[2] >= lo
            and signs[3] * cand[3] >= lo
        ):
            return cand
        return None
