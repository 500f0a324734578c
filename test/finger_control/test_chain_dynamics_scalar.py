"""The ``dynamics`` scheme's per-cycle fast path (finger_control.chain_dynamics_scalar and
``DynamicsSchemeLaw.compute``) against the numpy reference: eq 7's terms, eq 12's distribution
and the four laws' torques, to 1e-9 relative over random poses, states, models, weights and
prestress."""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from types import FrameType

import numpy as np
import pytest

from finger_control.chain_dynamics import ChainModel, ClosedChainDynamics
from finger_control.chain_dynamics_scalar import ScalarChainDynamics, distribute
from finger_control.controller import LawConfig, LawOutput, _Cycle
from finger_control.controller_settings import Scheme
from finger_control.dynamics_laws import DynamicsLaw
from finger_control.dynamics_scheme_law import DynamicsSchemeLaw
from finger_control.dynamics_settings import DynamicsSettings
from finger_control.errors import FingerKinematicsError
from finger_control.fivebar_scalar import Q5, Rates4, ScalarFiveBar
from finger_control.kinematics import FiveBar, FiveBarGeometry
from finger_control.redundancy import inverse_dynamics
from finger_control.stability import LinkMass

CONFIG = Path(__file__).resolve().parents[2] / "config"
GEOMETRY = FiveBarGeometry.from_params_file(CONFIG / "finger.yaml")
FINGER = FiveBar(GEOMETRY)
SCALAR = ScalarFiveBar(GEOMETRY)
MODEL = ChainModel.from_config(CONFIG)
RTOL = 1e-9
CASES = 300


def close(fast: object, ref: object) -> None:
    """``fast`` equals ``ref`` to RTOL relative to the largest magnitude in ``ref``."""
    a = np.asarray(fast, dtype=float)
    b = np.asarray(ref, dtype=float)
    assert a.shape == b.shape
    scale = float(np.abs(b).max())
    assert scale > 0.0
    assert float(np.abs(a - b).max()) <= RTOL * scale, (a, b)


def random_pose(rng: np.random.Generator) -> tuple[Q5, Rates4]:
    """A closed pose of the working mode as the controller gets it (from the scalar forward)."""
    while True:
        tip = (rng.uniform(-0.045, 0.015), rng.uniform(0.065, 0.105))
        try:
            q = FINGER.inverse(tip)
            return SCALAR.forward(float(q[0]), float(q[2]))
        except FingerKinematicsError:
            continue


def random_model(rng: np.random.Generator) -> ChainModel:
    """Random masses, centres of mass (also across the links), inertias, in-plane gravity, friction."""
    links = tuple(
        LinkMass(rng.uniform(0.005, 0.05), rng.uniform(0.0, 0.05), rng.uniform(-0.005, 0.005),
                 rng.uniform(1e-7, 1e-5))
        for _ in range(4)
    )
    return ChainModel(
        links=(links[0], links[1], links[2], links[3]),
        gravity=(rng.uniform(-9.81, 9.81), rng.uniform(-9.81, 9.81)),
        joint_viscous=tuple(rng.uniform(0.0, 1e-3, 5).tolist()),  # type: ignore[arg-type]
        drive_viscous=tuple(rng.uniform(0.0, 5e-3, 4).tolist()),  # type: ignore[arg-type]
    )


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_terms_equal_the_reference(seed: int) -> None:
    """F, A, Gb, Cb (times two sets of rates) and Qb of the scalar closed forms are the reference's."""
    rng = np.random.default_rng(seed)
    for n in range(CASES):
        model = MODEL if n % 5 == 0 else random_model(rng)  # the config's: horizontal, no gravity term
        ref_dyn = ClosedChainDynamics(FINGER, model)
        fast = ScalarChainDynamics(ref_dyn)
        q, _ = random_pose(rng)
        w = rng.normal(0.0, 5.0, 2)
        wf = rng.normal(0.0, 5.0, 2)
        ref = ref_dyn.terms_at(np.array(q), w, friction_rates=wf)
        p1, p3, s1, s3, g11, g12, g22, c11, c12, c21, c22, q1, q3 = fast.terms(
            q, float(w[0]), float(w[1]), float(wf[0]), float(wf[1])
        )
        close([[1.0, 0.0], [p1, p3], [0.0, 1.0], [s1, s3]], ref.F)
        close([[1.0, 0.0], [0.0, 1.0], [s1, s3 - 1.0], [p1 - s1, p3 - s3]], ref.A)
        close([[g11, g12], [g12, g22]], ref.G)
        close([[c11, c12], [c21, c22]], ref.C)
        close([q1, q3], ref.Q)


def test_terms_carry_gravity_and_friction_when_the_model_has_them() -> None:
    """The comparison above is not of zeros: Qb moves with gravity and with the friction rates."""
    rng = np.random.default_rng(7)
    q, _ = random_pose(rng)
    model = random_model(rng)
    no_g = ScalarChainDynamics(ClosedChainDynamics(FINGER, replace(model, gravity=(0.0, 0.0))))
    with_g = ScalarChainDynamics(ClosedChainDynamics(FINGER, model))
    assert abs(with_g.terms(q, 0.0, 0.0, 0.0, 0.0)[11]) > 1e-6
    assert no_g.terms(q, 0.0, 0.0, 0.0, 0.0)[11:] == (0.0, 0.0)
    assert abs(no_g.terms(q, 0.0, 0.0, 1.0, -1.0)[11]) > 1e-6


@pytest.mark.parametrize("seed", [11, 12])
def test_distribution_is_eq_12(seed: int) -> None:
    """``distribute`` is redundancy.inverse_dynamics: weighted pseudo-inverse plus N c0."""
    rng = np.random.default_rng(seed)
    for n in range(CASES):
        _, (dphi1, dphi3, dpsi1, dpsi3) = random_pose(rng)
        A = np.array([[1.0, 0.0], [0.0, 1.0], [dpsi1, dpsi3 - 1.0], [dphi1 - dpsi1, dphi3 - dpsi3]])
        phi = rng.normal(0.0, 0.2, 2)
        weights = None if n % 3 == 0 else rng.uniform(0.2, 5.0, 4)
        c0 = None if n % 2 == 0 else rng.normal(0.0, 0.1, 4)
        iw = (1.0, 1.0, 1.0, 1.0) if weights is None else tuple((1.0 / weights).tolist())
        fast = distribute(
            dphi1, dphi3, dpsi1, dpsi3, float(phi[0]), float(phi[1]),
            iw,  # type: ignore[arg-type]
            None if c0 is None else tuple(c0.tolist()),  # type: ignore[arg-type]
        )
        ref = inverse_dynamics(A, phi, weights=weights, prestress=c0)
        close(fast, ref)
        assert A.T @ np.array(fast) == pytest.approx(phi, rel=1e-9, abs=1e-12)


def law_config(law: DynamicsLaw, prestress: float, weights: tuple[float, float, float, float]) -> LawConfig:
    """A dynamics law's settings with limits out of reach (no clipping hides a difference)."""
    return LawConfig(
        scheme=Scheme.DYNAMICS,
        preload_correction=False,
        weights=(1.0, 1.0, 1.0, 1.0),
        k_min=0.0,
        k_max=1.0,
        damping=(0.0, 0.0, 0.0, 0.0),
        torque_limit=(1e9, 1e9, 1e9, 1e9),
        prestress=prestress,
        load_weights=weights,
        dynamics=DynamicsSettings(law, kp=(16.0, 9.0), kd=(0.02, 0.05), bandwidth=40.0, damping_ratio=0.8),
    )


def random_cycle(rng: np.random.Generator) -> _Cycle:
    ctx = _Cycle()
    q, (dphi1, dphi3, dpsi1, dpsi3) = random_pose(rng)
    ctx.q = q
    w = rng.normal(0.0, 3.0, 2)
    ctx.q2 = (q[0], q[2], float(w[0]), float(w[1]))
    d = rng.normal(0.0, 1.0, 6) * (0.02, 0.02, 3.0, 3.0, 300.0, 300.0)
    ctx.traj = (q[0] + float(d[0]), q[2] + float(d[1]), float(d[2]), float(d[3]), float(d[4]), float(d[5]))
    ctx.c = (1.0, 0.0, 0.0, 1.0, dpsi1, dpsi3 - 1.0, dphi1 - dpsi1, dphi3 - dpsi3)
    return ctx


def same_output(fast: LawOutput, ref: LawOutput) -> None:
    close(fast.tau, ref.tau)
    close(fast.tau_spring, ref.tau_spring)
    close(fast.k, ref.k)
    close(fast.k_base, ref.k_base)
    assert (fast.k_springs, fast.k_direct, fast.infeasible) == (ref.k_springs, ref.k_direct, ref.infeasible)


@pytest.mark.parametrize("law", list(DynamicsLaw))
@pytest.mark.parametrize("prestress", [0.0, 0.03])
@pytest.mark.parametrize("weights", [(1.0, 1.0, 1.0, 1.0), (2.0, 2.0, 2.0, 2.0), (1.0, 3.0, 0.5, 2.0)])
def test_law_equals_its_numpy_reference(
    law: DynamicsLaw, prestress: float, weights: tuple[float, float, float, float]
) -> None:
    """``compute`` (floats) and ``compute_reference`` (numpy) give the same output, cycle after
    cycle (two instances, so each prestress tracker sees the same sequence of poses)."""
    seed = [list(DynamicsLaw).index(law), round(prestress * 1e3), round(sum(weights) * 10)]
    rng = np.random.default_rng(seed)
    cfg = law_config(law, prestress, weights)
    fast_law = DynamicsSchemeLaw(cfg, ClosedChainDynamics(FINGER, MODEL))
    ref_law = DynamicsSchemeLaw(cfg, ClosedChainDynamics(FINGER, MODEL))
    preloaded = 0
    for _ in range(CASES):
        ctx = random_cycle(rng)
        fast, ref = fast_law.compute(ctx), ref_law.compute_reference(ctx)
        same_output(fast, ref)
        pre = fast_law._prestress_c0(ctx)
        preloaded += pre is not None and max(abs(v) for v in pre) > 0.0
    assert (preloaded > 0) == (prestress > 0.0)


@pytest.mark.parametrize("law", list(DynamicsLaw))
def test_law_equals_its_reference_with_a_random_model(law: DynamicsLaw) -> None:
    """The same with gravity in the plane, friction and odd mass properties."""
    rng = np.random.default_rng(99)
    for _ in range(20):
        dyn = ClosedChainDynamics(FINGER, random_model(rng))
        cfg = law_config(law, 0.03, (1.5, 1.0, 0.7, 2.5))
        fast_law, ref_law = DynamicsSchemeLaw(cfg, dyn), DynamicsSchemeLaw(cfg, dyn)
        for _ in range(10):
            ctx = random_cycle(rng)
            same_output(fast_law.compute(ctx), ref_law.compute_reference(ctx))


def numpy_calls(fn: Callable[[], object]) -> list[str]:
    """The numpy functions (Python or C) that ``fn()`` calls, seen by a profile hook."""
    seen: list[str] = []

    def hook(frame: FrameType, event: str, arg: object) -> None:
        if event == "call" and "numpy" in frame.f_code.co_filename:
            seen.append(frame.f_code.co_name)
        elif event == "c_call":
            owner = type(getattr(arg, "__self__", None)).__module__
            if "numpy" in str(getattr(arg, "__module__", None) or "") or owner.startswith("numpy"):
                seen.append(getattr(arg, "__name__", "?"))

    sys.setprofile(hook)
    try:
        fn()
    finally:
        sys.setprofile(None)
    return seen


@pytest.mark.parametrize("law", list(DynamicsLaw))
def test_the_cycle_calls_no_numpy(law: DynamicsLaw) -> None:
    """``compute`` touches no numpy function (with prestress and unequal weights); the reference does."""
    rng = np.random.default_rng(5)
    cfg = law_config(law, 0.03, (1.0, 3.0, 0.5, 2.0))
    dyn_law = DynamicsSchemeLaw(cfg, ClosedChainDynamics(FINGER, MODEL))
    ctx = random_cycle(rng)
    dyn_law.compute(ctx)  # the first cycle picks the prestress signs (numpy, once)
    ctx = random_cycle(rng)
    assert numpy_calls(lambda: dyn_law.compute(ctx)) == []
    assert numpy_calls(lambda: dyn_law.compute_reference(ctx)) != []
