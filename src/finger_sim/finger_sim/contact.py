"""A smooth, frictionless wall parallel to x (seed 000 section 5, the hybrid experiment).

The wall occupies ``y >= wall_y`` [m, base frame]; the finger presses in +y.
With the penetration ``p = tip_y - wall_y`` and its rate ``p'`` the normal
force is a stiff spring-damper that never pulls:
``F_n = max(0, k p + c p')`` for ``p > 0``, else 0 [N]. Frictionless, so the
force on the tip is ``(0, -F_n)`` [N].

The wrench on the wall, (Fx, Fy, Fz, Tx, Ty, Tz) [N, N*m], is given in the
F/T sensor frame (axes parallel to the base frame) about the sensor origin
``origin`` [m, base frame]: the force ``(0, F_n, 0)`` acts at the contact
point ``(tip_x, wall_y, 0)``, so with ``r = contact - origin`` the moment is
``r x F = (-r_z F_n, 0, r_x F_n)``.
"""

from __future__ import annotations

from collections.abc import Sequence


class Wall:
    """Spring-damper wall contact.

    Args:
        wall_y: wall surface [m, base frame].
        stiffness: [N/m].
        damping: [N*s/m].
        origin: F/T sensor origin (x, y, z) [m, base frame].
    """

    def __init__(self, wall_y: float, stiffness: float, damping: float, origin: Sequence[float]) -> None:
        self.wall_y = float(wall_y)
        self.stiffness = float(stiffness)
        self.damping = float(damping)
        self.origin = (float(origin[0]), float(origin[1]), float(origin[2]))

    def normal_force(self, tip_y: float, tip_vy: float) -> float:
        """Normal force the wall pushes the tip with, in -y [N] (>= 0)."""
        p = tip_y - self.wall_y
        if p <= 0.0:
            return 0.0
        return max(0.0, self.stiffness * p + self.damping * tip_vy)

    def energy(self, tip_y: float) -> float:
        """Elastic energy of the contact [J]."""
        p = tip_y - self.wall_y
        return 0.5 * self.stiffness * p * p if p > 0.0 else 0.0

    def wrench_on_wall(self, tip_x: float, normal: float) -> tuple[float, float, float, float, float, float]:
        """Wrench the tip applies to the wall, sensor frame about its origin [N, N*m]."""
        rx = tip_x - self.origin[0]
        rz = -self.origin[2]
        return 0.0, normal, 0.0, -rz * normal, 0.0, rx * normal
