"""Keep every actuator's total torque out of the drives' dead zone, along the null space (seed 001 eq 14).

An ultrasonic drive ignores a command inside its dead zone ``|c| < db``;
the controller pre-compensates it (``c + db sign(c)``), which is exact only
while ``|c|`` is clear of zero (``ComplianceController`` makes it linear in
a small zone around zero). A total torque (spring + prestress - damping)
that sits near zero is therefore lost (issue 10: 0.9 mN*m on joint 3, 13 mN
of tip force). The four actuators drive two degrees of freedom, so a
torque ``delta`` with ``G^T delta = 0`` (the null space of the force map of
eq 28) changes no tip force; the smallest such ``delta`` that puts every
total torque at least ``db_i`` away from zero on a chosen side ``s_i`` is

    min ||delta||  subject to  C^T delta = 0,  s_i (tau_i + delta_i) >= db_i,

(``C`` the actuated rows of the closure Jacobian, which span the columns
of ``G``: the same null space, see :mod:`finger_control.prestress`): seed
001's backlash condition (eq 14) on the total torques, for the joints that
need it. It is a quadratic programme on the two-dimensional null space; with
``P`` the projector on it and ``b_i = db_i - s_i tau_i`` (> 0 for a torque
inside its zone), the optimum has one active bound ``i``, ``delta = s_i b_i
P e_i / P_ii``, or two, ``i, j``, ``delta = P[:, ij] P[ij, ij]^-1 (s_i b_i,
s_j b_j)``; it is the smallest admissible one of the ten candidates.

Because ``G(u)^T delta(u) = 0`` at every pose (it is solved again every
cycle), the push adds no tip force anywhere, hence no tip stiffness: eq 34
and ``tip_force`` stay those of the spring torques.

Sides: a torque outside its zone keeps its sign; one inside keeps the sign
it had the cycle before (so a torque crossing zero is held on the side it
came from until it leaves the zone on the other side: no chattering between
the two sides while it sits near zero), else the prestress sign. When that
pattern is infeasible the other sides of the joints inside are tried.

Per cycle (:class:`DeadZoneGuard`, only when a torque is inside its zone:
on the noisy pots of ``bench/bench_controller_cycle.py`` in about 40 % of
the cycles, measured with the controller's ``velocity_cutoff`` at 1000 Hz, since
the damping of the differentiated pots alone moves the torques by several dead
zones; at 150 Hz, the default since, the torque's cycle-to-cycle jitter is about
half as large, ``bench/bench_velocity_cutoff.py``): the problem is strictly convex
on the null space, so the first candidate that satisfies the Karush-Kuhn-Tucker
conditions (every bound holds, the multipliers of the active ones are >= 0)
is the optimum; the last cycle's active set is tried first, then the single
bounds of the joints inside, then the pairs with one of them (an optimum
whose active bounds are all already satisfied by ``tau`` would be 0).
:func:`smallest_push`, the plain enumeration of all ten, is the reference.

The prestress (:meth:`DeadZoneGuard.hold`, what the controller runs with
``prestress`` m > 0): seed 001's eq 14 on the *total* torques (springs after
the load distribution, minus the damping), the dead zone and the prestress in
one programme with the bound ``max(db_i, m)``,

    min ||delta||  subject to  C^T delta = 0,  s_i (tau_i + delta_i) >= max(db_i, m),

with the sides ``s`` taken from the *load*, the springs' torques (without the
damping): a load at least the bound from zero gives its own sign; one inside
the band keeps the side of the cycle before (hysteresis: a load crossing zero
changes side once, when it leaves the band on the other side), at the first
cycle the pattern of the smallest pure prestress
(:func:`finger_control.prestress.choose_signs`). When those sides admit no
push, the pattern of other sides of the joints short of their bound *with their
load inside the band* whose push is smallest (remembered, so the hysteresis
holds it; a load outside the band always keeps its sign); when none admits
one, nothing is pushed that cycle. The bound holds the total with its damping: the
damping of the differentiated pots carries +-0.1 N*m of noise on the
simulator (at a 1000 Hz ``velocity_cutoff``), and a bound on the load alone (damping added after, tried) left
the commanded torques crossing zero with it and joint 3's gear 6 % of the
wall task inside its backlash gap (``bench/bench_prestress.py``); the price is
the null-space torque that cancels that noise on the joints near zero.

A fixed pattern of the prestress *itself* (``s_i tau0_i >= m``, the former
law, :mod:`finger_control.prestress`) fights a load of another pattern (on
the wall slide (+, +, +, +) against (-, -, -, +)); this bound adds only what
each total lacks, on the load's side. Zero load gives the pure prestress of
:func:`finger_control.prestress.prestress` (for ``db_i <= m``).

Units: N*m (torques), rad/rad (C); actuator order joints 1, 3, 4, 5.
"""

from __future__ import annotations

import itertools

Quad = tuple[float, float, float, float]
Signs = tuple[int, int, int, int]
G8 = tuple[float, float, float, float, float, float, float, float]

#: Slack on the bounds when testing a candidate, relative to the dead zone.
_SLACK = 1e-9
_PAIRS = tuple(itertools.combinations(range(4), 2))


def _bounds(tau: Quad, zone: Quad, sides: Signs) -> tuple[Quad, Quad]:
    """``b_i = db_i - s_i tau_i`` (what ``s_i delta_i`` must reach) and the bounds with the slack."""
    b = (
        zone[0] - sides[0] * tau[0],
        zone[1] - sides[1] * tau[1],
        zone[2] - sides[2] * tau[2],
        zone[3] - sides[3] * tau[3],
    )
    lo = (
        b[0] - _SLACK * zone[0],
        b[1] - _SLACK * zone[1],
        b[2] - _SLACK * zone[2],
        b[3] - _SLACK * zone[3],
    )
    return b, lo


def _admissible(d: Quad, sides: Signs, lo: Quad) -> bool:
    return (
        sides[0] * d[0] >= lo[0]
        and sides[1] * d[1] >= lo[1]
        and sides[2] * d[2] >= lo[2]
        and sides[3] * d[3] >= lo[3]
    )


def smallest_push(
    P: list[list[float]], tau: Quad, zone: Quad, sides: Signs
) -> tuple[Quad | None, tuple[int, ...]]:
    """The smallest null-space ``delta`` with ``sides_i (tau_i + delta_i) >= zone_i``, and its active set.

    Args:
        P: the projector on the null space (4 x 4, :func:`finger_control.prestress.null_projector`).
        tau: the total torques [N*m].
        zone: the dead zone per actuator [N*m], >= 0.
        sides: the sign each total torque keeps (+1 or -1).

    Returns:
        ``delta`` [N*m] (zeros with ``()`` when every bound holds already), or
        ``(None, ())`` when no ``delta`` satisfies all four bounds.
    """
    b, lo = _bounds(tau, zone, sides)
    if b[0] <= 0.0 and b[1] <= 0.0 and b[2] <= 0.0 and b[3] <= 0.0:
        return (0.0, 0.0, 0.0, 0.0), ()
    best: Quad | None = None
    best_norm = float("inf")
    active: tuple[int, ...] = ()
    P0, P1, P2, P3 = P
    for i in range(4):
        pii = P[i][i]
        if pii <= 1e-12:
            continue
        c = sides[i] * b[i] / pii
        d = (c * P0[i], c * P1[i], c * P2[i], c * P3[i])
        if _admissible(d, sides, lo):
            norm = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + d[3] * d[3]
            if norm < best_norm:
                best, best_norm, active = d, norm, (i,)
    for i, j in _PAIRS:
        a, bb, dd = P[i][i], P[i][j], P[j][j]
        det = a * dd - bb * bb
        if det <= 1e-12:
            continue
        ri, rj = sides[i] * b[i], sides[j] * b[j]
        x = (dd * ri - bb * rj) / det
        y = (a * rj - bb * ri) / det
        d = (x * P0[i] + y * P0[j], x * P1[i] + y * P1[j], x * P2[i] + y * P2[j], x * P3[i] + y * P3[j])
        if _admissible(d, sides, lo):
            norm = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + d[3] * d[3]
            if norm < best_norm:
                best, best_norm, active = d, norm, (i, j)
    return best, active


def projector(c: G8) -> tuple[float, ...] | None:
    """``P = I - C (C^T C)^-1 C^T`` row-major (16 floats) for the flat 4 x 2 ``c``; None when singular."""
    a0, b0, a1, b1, a2, b2, a3, b3 = c
    s00 = a0 * a0 + a1 * a1 + a2 * a2 + a3 * a3
    s01 = a0 * b0 + a1 * b1 + a2 * b2 + a3 * b3
    s11 = b0 * b0 + b1 * b1 + b2 * b2 + b3 * b3
    det = s00 * s11 - s01 * s01
    if not det > 0.0:
        return None
    i00, i01, i11 = s11 / det, -s01 / det, s00 / det
    # u_i = (C^T C)^-1 c_i; P_ij = delta_ij - u_i . c_j
    u0x, u0y = i00 * a0 + i01 * b0, i01 * a0 + i11 * b0
    u1x, u1y = i00 * a1 + i01 * b1, i01 * a1 + i11 * b1
    u2x, u2y = i00 * a2 + i01 * b2, i01 * a2 + i11 * b2
    u3x, u3y = i00 * a3 + i01 * b3, i01 * a3 + i11 * b3
    p01 = -(u0x * a1 + u0y * b1)
    p02 = -(u0x * a2 + u0y * b2)
    p03 = -(u0x * a3 + u0y * b3)
    p12 = -(u1x * a2 + u1y * b2)
    p13 = -(u1x * a3 + u1y * b3)
    p23 = -(u2x * a3 + u2y * b3)
    return (
        1.0 - (u0x * a0 + u0y * b0), p01, p02, p03,
        p01, 1.0 - (u1x * a1 + u1y * b1), p12, p13,
        p02, p12, 1.0 - (u2x * a2 + u2y * b2), p23,
        p03, p13, p23, 1.0 - (u3x * a3 + u3y * b3),
    )  # fmt: skip


def _kkt(P: tuple[float, ...], b: Quad, lo: Quad, sides: Signs, active: tuple[int, ...]) -> Quad | None:
    """``delta`` of the active set if it is the optimum (admissible, multipliers >= 0), else None."""
    i = active[0]
    if len(active) == 1:
        pii = P[5 * i]
        if pii <= 1e-12 or b[i] < 0.0:
            return None  # the multiplier b_i / P_ii < 0
        k = sides[i] * b[i] / pii
        d = (k * P[i], k * P[4 + i], k * P[8 + i], k * P[12 + i])
    else:
        j = active[1]
        pa, pb, pd = P[5 * i], P[4 * i + j], P[5 * j]
        det = pa * pd - pb * pb
        if det <= 1e-12:
            return None
        ri, rj = sides[i] * b[i], sides[j] * b[j]
        x = (pd * ri - pb * rj) / det
        y = (pa * rj - pb * ri) / det
        if sides[i] * x < 0.0 or sides[j] * y < 0.0:
            return None  # a multiplier < 0
        d = (
            x * P[i] + y * P[j],
            x * P[4 + i] + y * P[4 + j],
            x * P[8 + i] + y * P[8 + j],
            x * P[12 + i] + y * P[12 + j],
        )
    return d if _admissible(d, sides, lo) else None


def _sets(inside: tuple[int, ...]) -> tuple[tuple[int, ...], ...]:
    """The active sets that can be optimal: one joint inside, or a pair with at least one inside.

    (An optimum whose active bounds all have ``b <= 0`` would be 0, which leaves the joints inside.)
    """
    singles = tuple((i,) for i in inside)
    pairs = tuple(pair for pair in _PAIRS if pair[0] in inside or pair[1] in inside)
    return singles + pairs


_SETS = {inside: _sets(inside) for n in range(1, 5) for inside in itertools.combinations(range(4), n)}
#: The joints of a bit mask (bit i: joint i), increasing.
_JOINTS_OF = tuple(tuple(i for i in range(4) if mask >> i & 1) for mask in range(16))


class DeadZoneGuard:
    """Pushes the total torques out of the dead zone along the null space, cycle after cycle.

    Keeps the last active set (tried first) and the last torques it was
    told of (the sides of the next cycle); a new one per (re)start of the law.
    """

    __slots__ = ("_active", "_before", "_prev", "_sides")

    def __init__(self) -> None:
        self._active: tuple[int, ...] = ()
        #: the active set before the last one that differed (tried second: the optimum often
        #: alternates between two sets from cycle to cycle).
        self._before: tuple[int, ...] = ()
        #: the torques of the last cycle [N*m] (see :meth:`remember`).
        self._prev: Quad | None = None
        #: the sides of the last cycle of :meth:`hold` (None before the first).
        self._sides: Signs | None = None

    def remember(self, tau: Quad) -> None:
        """The torques this cycle commands [N*m] (their signs are the sides of the next cycle)."""
        self._prev = tau

    def sides(self, tau: Quad, zone: Quad, preferred: Signs | None) -> tuple[Signs, tuple[int, ...]]:
        """The side of each total torque and the joints inside their zone (see the module docstring)."""
        prev = self._prev
        out = [1, 1, 1, 1]
        inside: list[int] = []
        for i in range(4):
            t = tau[i]
            if t >= zone[i] or -t >= zone[i]:
                out[i] = 1 if t >= 0.0 else -1
                continue
            inside.append(i)
            p = prev[i] if prev is not None else 0.0
            if p != 0.0:
                out[i] = 1 if p > 0.0 else -1
            elif preferred is not None:
                out[i] = preferred[i]
            else:
                out[i] = 1 if t >= 0.0 else -1
        return (out[0], out[1], out[2], out[3]), tuple(inside)

    def push(self, c: G8, tau: Quad, zone: Quad, preferred: Signs | None = None) -> Quad:
        """``tau + delta``: every total torque at least its dead zone from zero, the tip force unchanged.

        The optimum is found as the first candidate that passes the optimality
        test (the problem is strictly convex on the null space: there is one),
        the last cycle's active set first; it equals :func:`smallest_push`.

        Args:
            c: the actuated rows of the closure Jacobian at the measured pose
                (flat like ``G8``, spanning the columns of ``G``) [rad/rad].
            tau: the total torques [N*m].
            zone: the drives' dead zone per actuator [N*m], >= 0.
            preferred: the side of a torque inside its zone with no side from
                the cycle before (the prestress signs), or None.

        Returns:
            The pushed torques [N*m]; ``tau`` itself when every torque is out
            of its zone already or no side pattern admits a push.
        """
        sides, inside = self.sides(tau, zone, preferred)
        if not inside:
            return tau
        P = projector(c)
        if P is None:
            return tau
        return self._search(P, tau, zone, sides, inside)[0]

    def _search(  # noqa: PLR0917 (one programme's inputs)
        self,
        P: tuple[float, ...],
        tau: Quad,
        zone: Quad,
        sides: Signs,
        inside: tuple[int, ...],
        smallest: bool = False,
        flippable: tuple[int, ...] | None = None,
    ) -> tuple[Quad, Signs | None]:
        """The pushed torques and the sides they are on (None: no side pattern admits a push).

        ``inside``: the joints whose bound ``sides_i tau_i >= zone_i`` fails; the
        other sides of those in ``flippable`` (default: all of them) are tried
        when ``sides`` admits no push: the first pattern that admits one, or
        with ``smallest`` the one whose push is smallest.
        """
        last, before = self._active, self._before
        best: tuple[float, Quad, Signs, tuple[int, ...]] | None = None
        flip = inside if flippable is None else flippable
        for flips in itertools.product((1, -1), repeat=len(flip)):
            s = sides
            if -1 in flips:
                sl = list(sides)
                for k, f in zip(flip, flips, strict=True):
                    sl[k] *= f
                s = (sl[0], sl[1], sl[2], sl[3])
            b, lo = _bounds(tau, zone, s)
            found: tuple[Quad, tuple[int, ...]] | None = None
            if b[0] <= 0.0 and b[1] <= 0.0 and b[2] <= 0.0 and b[3] <= 0.0:
                found = (0.0, 0.0, 0.0, 0.0), ()  # the other sides hold already: no push
            else:
                # The optimum is unique (strictly convex on the null space), so the order the
                # candidates are tried in changes only the time: the last two sets first.
                if last:
                    d = _kkt(P, b, lo, s, last)
                    if d is not None:
                        found = d, last
                if found is None and before and before != last:
                    d = _kkt(P, b, lo, s, before)
                    if d is not None:
                        found = d, before
                if found is None:
                    for active in _SETS[inside]:
                        if active in (last, before):
                            continue
                        d = _kkt(P, b, lo, s, active)
                        if d is not None:
                            found = d, active
                            break
            if found is None:
                continue
            d, active = found
            if s is sides or not smallest:
                self._remember_active(active)
                return (tau[0] + d[0], tau[1] + d[1], tau[2] + d[2], tau[3] + d[3]), s
            norm = d[0] * d[0] + d[1] * d[1] + d[2] * d[2] + d[3] * d[3]
            if best is None or norm < best[0]:
                best = norm, d, s, active
        if best is not None:
            _, d, s, active = best
            self._remember_active(active)
            return (tau[0] + d[0], tau[1] + d[1], tau[2] + d[2], tau[3] + d[3]), s
        self._remember_active(())
        return tau, None

    def _remember_active(self, active: tuple[int, ...]) -> None:
        """The active set of this cycle; the last one moves to ``_before`` when it differs."""
        if active != self._active:
            if self._active:
                self._before = self._active
            self._active = active

    def load_sides(self, load: Quad, bound: Quad, preferred: Signs | None) -> Signs:
        """The side of each actuator from its load (see the module docstring), no state change.

        A load at least ``bound_i`` from zero gives its sign; one inside the band
        the side of the last :meth:`hold`, else ``preferred``, else its own sign.
        """
        fb = self._sides if self._sides is not None else preferred  # the side of a load inside its band
        v0, v1, v2, v3 = load
        b0, b1, b2, b3 = bound
        # Written out per actuator (the cycle's path): outside the band its sign, else fb, else its own sign.
        return (
            1 if v0 >= b0 else (-1 if -v0 >= b0 else (fb[0] if fb is not None else (-1 if v0 < 0.0 else 1))),
            1 if v1 >= b1 else (-1 if -v1 >= b1 else (fb[1] if fb is not None else (-1 if v1 < 0.0 else 1))),
            1 if v2 >= b2 else (-1 if -v2 >= b2 else (fb[2] if fb is not None else (-1 if v2 < 0.0 else 1))),
            1 if v3 >= b3 else (-1 if -v3 >= b3 else (fb[3] if fb is not None else (-1 if v3 < 0.0 else 1))),
        )

    def hold(self, c: G8, tau: Quad, load: Quad, bound: Quad, preferred: Signs | None = None) -> Quad:
        """``tau + delta``: every torque at least ``bound_i`` from zero on its load's side.

        Seed 001 eq 14 on the total torques (the module docstring): the smallest
        null-space ``delta`` (``C^T delta = 0``: no tip force, hence no tip
        stiffness) with ``s_i (tau_i + delta_i) >= bound_i``, the sides ``s``
        from :meth:`load_sides`, remembered for the next cycle's hysteresis.

        Args:
            c: the actuated rows of the closure Jacobian at the measured pose
                (flat like ``G8``, spanning the columns of ``G``) [rad/rad].
            tau: the total torques (springs, load distribution, damping, clipped) [N*m].
            load: the springs' torques after the load distribution [N*m] (the sides).
            bound: the least magnitude per actuator, ``max(db_i, prestress)`` [N*m], >= 0.
            preferred: the sides at the first cycle for a load inside its band
                (:func:`finger_control.prestress.choose_signs`), or None.

        Returns:
            The held torques [N*m]; ``tau`` itself when every bound holds
            already or no side pattern admits a push (then nothing is pushed).
        """
        s = self.load_sides(load, bound, preferred)
        s0, s1, s2, s3 = s
        t0, t1, t2, t3 = tau
        b0, b1, b2, b3 = bound
        self._sides = s
        # The joints short of their bound, and of those the ones whose load is inside its band
        # (only a side the load leaves open may move), as bit masks of joints 0..3.
        short = (s0 * t0 < b0) + 2 * (s1 * t1 < b1) + 4 * (s2 * t2 < b2) + 8 * (s3 * t3 < b3)
        if not short:
            return tau
        P = projector(c)
        if P is None:
            return tau
        v0, v1, v2, v3 = load
        open_ = (-b0 < v0 < b0) + 2 * (-b1 < v1 < b1) + 4 * (-b2 < v2 < b2) + 8 * (-b3 < v3 < b3)
        inside, flippable = _JOINTS_OF[short], _JOINTS_OF[short & open_]
        held, used = self._search(P, tau, bound, s, inside, smallest=True, flippable=flippable)
        if used is not None:
            self._sides = used
        return held
