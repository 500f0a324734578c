"""The exception tree of finger_control.

Every error raised on purpose by this package derives from
:class:`FingerControlError` and, where it means bad input, from the matching
builtin too, so callers may catch either::

    try:
        q = finger.inverse((0.3, 0.0))
    except ValueError as err:       # or FingerKinematicsError
        print(err)
"""

from __future__ import annotations


class FingerControlError(Exception):
    """Base class of every error raised by finger_control."""


class ParamsFileError(FingerControlError, ValueError):
    """A ROS 2 params file is missing, unreadable or lacks a required key."""


class ParameterConfigError(FingerControlError, ValueError):
    """A node parameter as given (params file or ``-p``) is unusable: unknown name,
    wrong type, out of range or refused by the node. The message is one line naming
    the parameter, the value, what is allowed and where the value came from."""


class FingerKinematicsError(FingerControlError, ValueError):
    """A five-bar pose cannot be computed or is outside the working mode.

    Raised for an invalid geometry, an unreachable tip target, a pose in another
    assembly mode, and singular or near-singular poses (closure circles tangent,
    or the forward Jacobian's condition number above ``max_condition``)::

        finger.inverse((0.3, 0.0))   # farther than l1 + l2: FingerKinematicsError
    """


class StiffnessInfeasibleError(FingerControlError, ValueError):
    """No admissible joint stiffness realises the requested tip stiffness.

    Raised for a non-finite, non-symmetric or non-positive-definite request, and
    when the joint-stiffness bounds leave no exact solution of eq 34.

    Attributes:
        nearest: the achievable operational stiffness closest to the request
            (2, 2) [N/m], base frame; the request itself when it is malformed
            beyond repair (non-finite), else its best admissible realisation.
        residual: Frobenius norm of ``nearest - requested`` [N/m].
        reason: the message without the appended nearest/residual figures.
    """

    def __init__(self, message: str, nearest: object, residual: float) -> None:
        self.reason = message
        self.nearest = nearest
        self.residual = float(residual)
        super().__init__(
            f"{message} (nearest achievable K = {_fmt(nearest)} N/m, residual {self.residual:.6g} N/m)"
        )


def _fmt(matrix: object) -> str:
    try:
        rows = [[float(v) for v in row] for row in matrix]  # type: ignore[attr-defined]
    except (TypeError, ValueError):
        return repr(matrix)
    return "[" + "; ".join(" ".join(f"{v:.6g}" for v in row) for row in rows) + "]"


class ExperimentConfigError(FingerControlError, ValueError):
    """The wall experiment's parameters (``experiment.*``) are missing or inconsistent."""


class FixedPointError(FingerControlError, ArithmeticError):
    """The joint-stiffness / equilibrium-torque iteration did not converge."""


class WireLayoutError(FingerControlError, ValueError):
    """A fixed-layout serialized message (``finger_control.cdr_wire``) was given values that
    do not fit its layout (another array length, a string holding a NUL)."""
