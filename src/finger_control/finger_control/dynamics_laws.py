"""Model-based motion control of the redundantly actuated five-bar (seed 001, eqs 12, 17, 18, 29, 30).

With the model terms of eq 7 (:mod:`finger_control.chain_dynamics`) at the
measured state, the tracking error ``e = q2 - q2_d`` [rad] and its rate
``e' = q2' - q2'_d`` [rad/s] in the independent coordinates ``q2 = (theta1,
theta3)``, the four actuator torques ``c`` [N*m] (joints 1, 3, 4, 5) are:

* ``augmented_pd`` (eq 17): ``c = (A^T)^+_M [Gb q2''_d + Cb q2'_d + Qb - K_D e' - K_P e] + N c0``;
* ``computed_torque`` (eq 18): ``c = (A^T)^+_M [Gb v + Cb q2' + Qb] + N c0``,
  ``v = q2''_d - K_D e' - K_P e``;
* ``amended_pd`` (eq 29): ``c = (A^T)^+_M [Gb q2''_d + Cb q2'_d + Qb] + N c0 - (I; 0) (K_D e' + K_P e)``;
* ``amended_computed_torque`` (eq 30): ``c = (A^T)^+_M [Gb q2''_d + Cb q2' + Qb] + N c0
  - (Gb; 0) (K_D e' + K_P e)``.

``(A^T)^+_M`` is the weighted right pseudo-inverse and ``N`` the null-space
projector of eq 12 (:func:`finger_control.redundancy.inverse_dynamics`, ``M``
the drives' load weights; the chapter writes the laws with ``M = I``), ``c0``
a prestress. ``(I; 0)`` puts the feedback on the actuators of the
independent joints 1 and 3 only: the chapter orders ``q_a = (..., q2)``, the
finger's actuator order puts q2 first. Those two rows of ``A`` are the
identity whatever the geometry, so a plant whose ``A`` differs from the
model's (a misplaced joint, eqs 19-28) feels the amended feedback exactly,
while the standard laws' feedback reaches it as ``(I + S)(K_D e' + K_P e)``,
``S = dA^T (A^T)^+`` (eq 28, :mod:`finger_control.geometric_error`).

Gains: the PD laws take ``K_P`` [N*m/rad] and ``K_D`` [N*m*s/rad] (generalised
forces); the computed-torque laws take them as accelerations, ``K_P`` [1/s^2]
and ``K_D`` [1/s].

Units: SI; rad, rad/s, rad/s^2, N*m.
"""

from __future__ import annotations

from enum import StrEnum
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from finger_control.chain_dynamics import ChainTerms
from finger_control.redundancy import inverse_dynamics

FloatArray = NDArray[np.float64]


class DynamicsLaw(StrEnum):
    """The four control laws (the values of ``dynamics.law``)."""

    AUGMENTED_PD = "augmented_pd"
    COMPUTED_TORQUE = "computed_torque"
    AMENDED_PD = "amended_pd"
    AMENDED_COMPUTED_TORQUE = "amended_computed_torque"

    @property
    def amended(self) -> bool:
        """Feedback only through the independent coordinates (eqs 29, 30)."""
        return self in (DynamicsLaw.AMENDED_PD, DynamicsLaw.AMENDED_COMPUTED_TORQUE)

    @property
    def computed_torque(self) -> bool:
        """Gains are accelerations, scaled by ``Gb`` (eqs 18, 30)."""
        return self in (DynamicsLaw.COMPUTED_TORQUE, DynamicsLaw.AMENDED_COMPUTED_TORQUE)

    @property
    def equation(self) -> str:
        """The law's equation number in seed 001."""
        return {"augmented_pd": "17", "computed_torque": "18", "amended_pd": "29"}.get(self.value, "30")


class DynamicsCommand(NamedTuple):
    """One law's torques and their parts.

    Attributes:
        torques: c (4,) [N*m], joints 1, 3, 4, 5.
        feedforward: the model part ``(A^T)^+_M phi + N c0`` (4,) [N*m] (eqs 17/18: with the
            feedback inside ``phi``, so there it is all of ``c`` but the prestress).
        feedback: the feedback part of ``c`` (4,) [N*m]: for eqs 17, 18 ``(A^T)^+_M`` of the
            feedback's generalised force, for eqs 29, 30 the rows of joints 1, 3.
        generalized_feedback: the feedback as a generalised force on q2 in the model (2,) [N*m].
    """

    torques: FloatArray
    feedforward: FloatArray
    feedback: FloatArray
    generalized_feedback: FloatArray


def control_torques(
    law: DynamicsLaw,
    terms: ChainTerms,
    error: ArrayLike,
    error_rate: ArrayLike,
    *,
    desired_rates: ArrayLike,
    desired_accelerations: ArrayLike,
    kp: ArrayLike,
    kd: ArrayLike,
    weights: ArrayLike | None = None,
    prestress: ArrayLike | None = None,
) -> DynamicsCommand:
    """The actuator torques of ``law`` (see the module docstring).

    Args:
        law: which of eqs 17, 18, 29, 30.
        terms: eq 7 at the measured state (``terms.rates`` is q2').
        error: e = q2 - q2_d (2,) [rad].
        error_rate: e' = q2' - q2'_d (2,) [rad/s].
        desired_rates: q2'_d (2,) [rad/s].
        desired_accelerations: q2''_d (2,) [rad/s^2].
        kp: K_P (2, 2) or its diagonal (2,) [N*m/rad, or 1/s^2 for the computed-torque laws].
        kd: K_D likewise [N*m*s/rad, or 1/s].
        weights: M of eq 12, (4,) or (4, 4); ``None`` is I.
        prestress: c0 (4,) [N*m]; ``None`` is zero.

    Raises:
        ValueError: malformed input or a rank-deficient ``A``.
    """
    e = np.asarray(error, dtype=float)
    ed = np.asarray(error_rate, dtype=float)
    Kp = _gain(kp)
    Kd = _gain(kd)
    pd = Kd @ ed + Kp @ e  # [N*m] or [rad/s^2]
    acc_d = np.asarray(desired_accelerations, dtype=float)
    if law is DynamicsLaw.AUGMENTED_PD:
        fb = -pd
        phi = terms.inverse_dynamics(acc_d, desired_rates) + fb
    elif law is DynamicsLaw.COMPUTED_TORQUE:
        fb = -(terms.G @ pd)
        phi = terms.inverse_dynamics(acc_d - pd)
    elif law is DynamicsLaw.AMENDED_PD:
        fb = -pd
        phi = terms.inverse_dynamics(acc_d, desired_rates)
    else:
        fb = -(terms.G @ pd)
        phi = terms.inverse_dynamics(acc_d)
    c = inverse_dynamics(terms.A, phi, weights=weights, prestress=prestress)
    if law.amended:
        direct = np.array([fb[0], fb[1], 0.0, 0.0])
        return DynamicsCommand(c + direct, c, direct, np.asarray(fb, dtype=float))
    through = inverse_dynamics(terms.A, fb, weights=weights)
    ff = c - through
    return DynamicsCommand(c, ff, through, np.asarray(fb, dtype=float))


def _gain(value: ArrayLike) -> FloatArray:
    g = np.asarray(value, dtype=float)
    if g.shape == (2,):
        return np.diag(g)
    if g.shape != (2, 2):
        raise ValueError(f"a gain must be (2,) or (2, 2), got shape {g.shape}")
    return g
