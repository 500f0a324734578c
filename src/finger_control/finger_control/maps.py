"""Workspace maps of the redundancy (issue 14): manipulability and where a K is usable.

Over a grid of fingertip positions (x, y) [m, base frame] in the configured
working mode:

* manipulability of seed 001 section 3 (:mod:`finger_control.manipulability`),
  ``mu' = det W`` [rad^4/m^4] and ``mu'' = 1 / cond W`` with ``W = G^T G``,
  for the four actuators (joints 1, 3, 4, 5: ``G`` the actuated Jacobian of
  seed 000 eq 30) and for the two base actuators alone (joints 1, 3:
  ``G_a = J_E^-1``), the comparison of seed 001 Fig 2 (there the redundant
  RP/2RPR against the non-redundant RP/RPR);
* the region where a tip stiffness K [N/m] is realisable by the joint-based
  scheme with every joint stiffness in ``[k_min, k_max]`` (the bounded
  synthesis of eqs 34-40, unloaded: ``tau = 0``) **and** its closed loop is
  stable (:mod:`finger_control.stability`: plant inertia, joint damping, motor
  speed droop, drive lag, one cycle of delay at ``can.cycle_rate``); and, for
  comparison, where the operational scheme (``K_phiphi = J^T K J``, always
  realisable) is stable with the same K.

Run ``finger-maps`` (see :func:`main`); docs/REDUNDANCY.md shows the figures.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from finger_control.errors import FingerControlError, FingerKinematicsError, StiffnessInfeasibleError
from finger_control.kinematics import FiveBar, FiveBarGeometry
from finger_control.manipulability import manipulability
from finger_control.params_file import default_config_dir, load_params
from finger_control.stability import (
    FeedbackScheme,
    LoopModel,
    PlantModel,
    StabilityError,
    StabilityResult,
    SynthesisBounds,
    check_stiffness,
    nearest_stable_stiffness,
    worst,
)
from finger_control.wall_experiment import WallExperiment

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

#: Default number of grid points per axis.
DEFAULT_RESOLUTION = 60


class Region(IntEnum):
    """What a grid point is for the requested K (values stored in :attr:`WorkspaceMaps.joint_based`)."""

    UNREACHABLE = 0  # outside the working mode, or (near) singular
    NOT_REALISABLE = 1  # no joint stiffness in [k_min, k_max] realises K (joint-based only)
    UNSTABLE = 2  # realisable, but the sampled closed loop is not stable with the margin
    USABLE = 3  # realisable and stable


@dataclass(frozen=True)
class WorkspaceMaps:
    """The maps on a grid; arrays are (len(ys), len(xs)), NaN where unreachable.

    Attributes:
        xs, ys: grid coordinates [m, base frame].
        mu_prime_4, mu_double_prime_4: mu' [rad^4/m^4] and mu'' (-) with the four actuators.
        mu_prime_2, mu_double_prime_2: the same with the two base actuators alone.
        joint_based: :class:`Region` codes of the joint-based scheme.
        operational: :class:`Region` codes of the operational scheme.
        radius_joint_based, radius_operational: spectral radius of the sampled loop
            (NaN where not computed).
        stiffness: the requested K (2, 2) [N/m].
        rate: control rate [Hz].
        droop: whether the plant's motor speed droop was included.
    """

    xs: FloatArray
    ys: FloatArray
    mu_prime_4: FloatArray
    mu_double_prime_4: FloatArray
    mu_prime_2: FloatArray
    mu_double_prime_2: FloatArray
    joint_based: IntArray
    operational: IntArray
    radius_joint_based: FloatArray
    radius_operational: FloatArray
    stiffness: FloatArray
    rate: float
    droop: bool

    def count(self, scheme: FeedbackScheme | str, region: Region) -> int:
        """Number of grid points of ``scheme`` in ``region``."""
        codes = self.joint_based if FeedbackScheme(scheme) is FeedbackScheme.JOINT_BASED else self.operational
        return int(np.count_nonzero(codes == int(region)))


def workspace_box(finger: FiveBar, samples: int = 41) -> tuple[float, float, float, float]:
    """(x_min, x_max, y_min, y_max) [m] of the tips reachable in the working mode, padded by one cell.

    Scans a ``samples`` x ``samples`` grid over the left chain's reach.

    Raises:
        FingerKinematicsError: no tip of that grid is reachable.
    """
    g = finger.geometry
    reach = g.l1 + g.l2
    axis = np.linspace(-reach, reach, samples)
    pts = []
    for x in axis:
        for y in axis:
            try:
                finger.inverse((x, y))
            except FingerKinematicsError:
                continue
            pts.append((x, y))
    if not pts:
        raise FingerKinematicsError("no reachable fingertip position in the working mode")
    arr = np.array(pts)
    cell = float(axis[1] - axis[0])
    return (
        float(arr[:, 0].min()) - cell,
        float(arr[:, 0].max()) + cell,
        float(arr[:, 1].min()) - cell,
        float(arr[:, 1].max()) + cell,
    )


def compute_maps(
    finger: FiveBar,
    model: LoopModel,
    K: FloatArray,
    *,
    bounds: SynthesisBounds,
    xs: FloatArray,
    ys: FloatArray,
) -> WorkspaceMaps:
    """Every map on the grid ``xs`` x ``ys`` [m].

    Args:
        finger: the kinematics.
        model: the loop (plant, rate, damping, margin), free space.
        K: the tip stiffness [N/m] (2, 2).
        bounds: weights and joint-stiffness bounds of the synthesis.
        xs, ys: grid coordinates [m].
    """
    shape = (len(ys), len(xs))
    nan = np.full(shape, np.nan)
    mu4p, mu4d, mu2p, mu2d = nan.copy(), nan.copy(), nan.copy(), nan.copy()
    rad_j, rad_o = nan.copy(), nan.copy()
    jb = np.zeros(shape, dtype=np.int64)
    op = np.zeros(shape, dtype=np.int64)
    for iy, y in enumerate(ys):
        for ix, x in enumerate(xs):
            try:
                q = finger.inverse((float(x), float(y)))
                G = finger.actuated_jacobian(q)
            except FingerKinematicsError:
                continue
            m4 = manipulability(G)
            m2 = manipulability(G[:2])
            mu4p[iy, ix], mu4d[iy, ix] = m4.mu_prime, m4.mu_double_prime
            mu2p[iy, ix], mu2d[iy, ix] = m2.mu_prime, m2.mu_double_prime
            ro = check_stiffness(model, q, K, FeedbackScheme.OPERATIONAL)
            rad_o[iy, ix] = ro.spectral_radius
            op[iy, ix] = Region.USABLE if ro.stable else Region.UNSTABLE
            try:
                rj = check_stiffness(model, q, K, FeedbackScheme.JOINT_BASED, bounds=bounds)
            except StiffnessInfeasibleError:
                jb[iy, ix] = Region.NOT_REALISABLE
                continue
            rad_j[iy, ix] = rj.spectral_radius
            jb[iy, ix] = Region.USABLE if rj.stable else Region.UNSTABLE
    return WorkspaceMaps(
        xs=np.asarray(xs, dtype=float),
        ys=np.asarray(ys, dtype=float),
        mu_prime_4=mu4p,
        mu_double_prime_4=mu4d,
        mu_prime_2=mu2p,
        mu_double_prime_2=mu2d,
        joint_based=jb,
        operational=op,
        radius_joint_based=rad_j,
        radius_operational=rad_o,
        stiffness=np.asarray(K, dtype=float),
        rate=model.rate,
        droop=any(v > 0.0 for v in model.plant.speed_droop),
    )


@dataclass(frozen=True)
class MapsSetup:
    """The configuration a ``finger-maps`` run uses.

    Attributes:
        finger: kinematics of config/finger.yaml.
        experiment: the wall experiment (K, bounds, the slide).
        model: the loop model (free space).
        bounds: synthesis weights and bounds.
    """

    finger: FiveBar
    experiment: WallExperiment
    model: LoopModel
    bounds: SynthesisBounds


def load_setup(config_dir: Path, *, rate: float | None = None, droop: bool = True) -> MapsSetup:
    """Geometry, experiment, plant and controller settings from ``config_dir``.

    The control rate is ``can.cycle_rate`` (hardware.yaml) unless ``rate`` is
    given [Hz]; damping and ``velocity_cutoff`` are the controller's
    (controller.yaml); the plant is sim.yaml's, without its speed droop when
    ``droop`` is false.

    Raises:
        FingerControlError: a file or a parameter is missing or invalid.
    """
    finger_file = config_dir / "finger.yaml"
    finger = FiveBar(FiveBarGeometry.from_params_file(finger_file))
    experiment = WallExperiment.from_params_file(finger_file)
    hardware = load_params(config_dir / "hardware.yaml")
    ctrl = load_params([finger_file, config_dir / "controller.yaml"], node_name="compliance_controller")
    plant = PlantModel.from_config(config_dir)
    if not droop:
        plant = plant.without_droop()
    damping = ctrl.get("damping", [0.03] * 4)
    try:
        d = tuple(float(v) for v in damping)
        cutoff = float(ctrl.get("velocity_cutoff", 0.0))
        cycle = float(rate if rate is not None else hardware.get("can.cycle_rate", 1000.0))
    except (TypeError, ValueError) as err:
        raise StabilityError(f"controller damping, velocity_cutoff or can.cycle_rate invalid: {err}") from err
    if len(d) != 4:
        raise StabilityError(f"controller damping must be four numbers, got {damping!r}")
    model = LoopModel(
        finger=finger,
        plant=plant,
        rate=cycle,
        damping=(d[0], d[1], d[2], d[3]),
        velocity_cutoff=cutoff,
    )
    bounds = SynthesisBounds(weights=experiment.weights, k_min=experiment.k_min, k_max=experiment.k_max)
    return MapsSetup(finger, experiment, model, bounds)


def slide_report(setup: MapsSetup, K: FloatArray) -> list[str]:
    """One line per scheme: the worst loop along the wall slide (free space, at the contact poses)
    and, when unstable, the nearest stable K along the ray (:func:`nearest_stable_stiffness`)."""
    finger, exp = setup.finger, setup.experiment
    poses = [finger.inverse((float(x), exp.wall_y)) for x in exp.xs()]
    lines = []
    for scheme in FeedbackScheme:

        def check(Ks: FloatArray, scheme: FeedbackScheme = scheme) -> StabilityResult:
            return worst(check_stiffness(setup.model, q, Ks, scheme, bounds=setup.bounds) for q in poses)

        try:
            found = nearest_stable_stiffness(check, K)
        except StiffnessInfeasibleError as err:
            lines.append(f"  slide, {scheme.value}: not realisable ({err.reason})")
            continue
        except StabilityError as err:
            lines.append(f"  slide, {scheme.value}: {err}")
            continue
        line = f"  slide, {scheme.value}: {found.requested.reason}"
        if found.scale < 1.0:
            Kn = found.stiffness
            line += (
                f"; nearest stable K = {found.scale:.3g} K = [[{Kn[0, 0]:.4g}, {Kn[0, 1]:.4g}], "
                f"[{Kn[1, 0]:.4g}, {Kn[1, 1]:.4g}]] N/m"
            )
        lines.append(line)
    return lines


def _parse(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="finger-maps",
        description="PNG maps of mu', mu'' (four vs two actuators) and of where K is realisable and stable.",
    )
    parser.add_argument("--out", type=Path, default=Path("maps"), help="output folder (default: ./maps)")
    parser.add_argument(
        "--resolution", type=int, default=DEFAULT_RESOLUTION, help="grid points per axis (default: 60)"
    )
    parser.add_argument("--k-xx", type=float, default=None, help="[N/m] default: experiment.k_xx")
    parser.add_argument("--k-xy", type=float, default=None, help="[N/m] default: experiment.k_xy")
    parser.add_argument("--k-yy", type=float, default=None, help="[N/m] default: experiment.k_yy")
    parser.add_argument("--rate", type=float, default=None, help="[Hz] control rate, default: can.cycle_rate")
    parser.add_argument("--no-droop", action="store_true", help="plant without the motors' speed droop")
    parser.add_argument("--config", type=Path, default=None, help="config folder (default: the project's)")
    ns = parser.parse_args(list(argv))
    if ns.resolution < 3:
        parser.error("--resolution must be >= 3")
    return ns


def main(argv: Sequence[str] | None = None) -> int:
    """Write ``manipulability.png`` and ``stiffness_region.png`` into ``--out``; 0 on success.

    Args:
        argv: arguments without the program name (``None``: ``sys.argv[1:]``).
    """
    ns = _parse(sys.argv[1:] if argv is None else argv)
    from finger_control.maps_plot import plot_manipulability, plot_regions

    try:
        config_dir = ns.config if ns.config is not None else default_config_dir()
        setup = load_setup(config_dir, rate=ns.rate, droop=not ns.no_droop)
        K0 = setup.experiment.k_matrix
        kxx = K0[0, 0] if ns.k_xx is None else ns.k_xx
        kxy = K0[0, 1] if ns.k_xy is None else ns.k_xy
        kyy = K0[1, 1] if ns.k_yy is None else ns.k_yy
        K = np.array([[kxx, kxy], [kxy, kyy]], dtype=float)
        if not (np.all(np.isfinite(K)) and kxx > 0.0 and kxx * kyy - kxy * kxy > 0.0):
            print(f"finger-maps: K = {K.tolist()} N/m is not positive definite", file=sys.stderr)
            return 2
        x0, x1, y0, y1 = workspace_box(setup.finger)
        xs = np.linspace(x0, x1, ns.resolution)
        ys = np.linspace(y0, y1, ns.resolution)
        maps = compute_maps(setup.finger, setup.model, K, bounds=setup.bounds, xs=xs, ys=ys)
        report = slide_report(setup, K)
    except FingerControlError as err:
        print(f"finger-maps: {err}", file=sys.stderr)
        return 1
    ns.out.mkdir(parents=True, exist_ok=True)
    slide = (setup.experiment.x_start, setup.experiment.x_end, setup.experiment.wall_y)
    paths = [
        plot_manipulability(maps, ns.out / "manipulability.png", slide),
        plot_regions(maps, ns.out / "stiffness_region.png", slide),
    ]
    reachable = int(np.count_nonzero(np.isfinite(maps.mu_prime_4)))
    print(
        f"K = [[{kxx:g}, {kxy:g}], [{kxy:g}, {kyy:g}]] N/m, {maps.rate:g} Hz, "
        f"droop {'on' if maps.droop else 'off'}, grid {ns.resolution} x {ns.resolution}, "
        f"{reachable} reachable points"
    )
    for scheme in FeedbackScheme:
        counted = [r for r in Region if r is not Region.UNREACHABLE]
        parts = ", ".join(f"{r.name.lower()} {maps.count(scheme, r)}" for r in counted)
        print(f"  {scheme.value}: {parts}")
    finite4 = maps.mu_double_prime_4[np.isfinite(maps.mu_double_prime_4)]
    finite2 = maps.mu_double_prime_2[np.isfinite(maps.mu_double_prime_2)]
    if finite4.size:
        print(
            f"  median mu'': four actuators {float(np.median(finite4)):.3g}, "
            f"base pair {float(np.median(finite2)):.3g}"
        )
    for line in report:
        print(line)
    for path in paths:
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
