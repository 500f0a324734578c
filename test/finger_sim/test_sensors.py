"""Potentiometers and F/T sensor: calibration round trips, noise, saturation, faults."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from finger_control.params_file import load_params
from finger_sim.errors import SimConfigError
from finger_sim.sensors import ForceTorqueSensor, Potentiometers


@pytest.fixture
def params(config_dir: Path) -> dict[str, Any]:
    return load_params([config_dir / "hardware.yaml", config_dir / "sim.yaml"], node_name="sim")


def _pot_angle(params: dict[str, Any], i: int, counts: float) -> float:
    """What the driver does with config/hardware.yaml: theta = (counts - offset) / gain."""
    return (counts - params["pots.offset"][i]) / params["pots.gain"][i]


def _wrench(params: dict[str, Any], counts: tuple[int, ...]) -> np.ndarray:
    """What the driver does: w = calibration @ (s / counts_per_unit)."""
    cal = np.array(params["ft.calibration"], dtype=float).reshape(6, 6)
    cpu = np.array([params["ft.counts_per_force"]] * 3 + [params["ft.counts_per_torque"]] * 3)
    return cal @ (np.array(counts, dtype=float) / cpu)


def test_pot_counts_round_trip_through_calibration(params: dict[str, Any]) -> None:
    pots = Potentiometers.from_params(params, np.random.default_rng(0))
    pots.noise = 0.0
    angles = (-1.59, 1.2, -2.78, 0.3)
    counts = pots.read(angles)
    for i in range(4):
        assert _pot_angle(params, i, counts[i]) == pytest.approx(angles[i], abs=0.5 / params["pots.gain"][i])
    # Clipped to the 12-bit range.
    assert pots.read((10.0, -10.0, 0.0, 0.0))[:2] == (4095, 0)


def test_pot_noise_statistics(params: dict[str, Any]) -> None:
    pots = Potentiometers.from_params(params, np.random.default_rng(3))
    ideal = pots.ideal(0, 0.1234)
    samples = np.array([pots.read((0.1234, 0.0, 0.0, 0.0))[0] for _ in range(4000)], dtype=float)
    assert samples.mean() == pytest.approx(ideal, abs=0.1)
    # Rounding adds 1/12 count^2 of variance.
    assert samples.std() == pytest.approx(np.hypot(params["pot_model.noise"], np.sqrt(1 / 12)), rel=0.08)


def test_pot_faults_open_wire_and_noise_burst(params: dict[str, Any]) -> None:
    pots = Potentiometers.from_params(params, np.random.default_rng(4))
    pots.set_open_wire(1, 4095)
    pots.set_open_wire(2, 0)
    pots.set_noise_burst(3, 200.0)
    burst = [pots.read((0.0, 0.0, 0.0, 0.0)) for _ in range(500)]
    assert all(c[1] == 4095 and c[2] == 0 for c in burst)
    assert np.std([c[3] for c in burst]) > 100.0
    assert np.std([c[0] for c in burst]) < 3.0
    pots.set_open_wire(1, None)
    pots.set_noise_burst(3, 0.0)
    c = pots.read((0.0, 0.0, 0.0, 0.0))
    assert abs(c[1] - 2048) < 10 and abs(c[3] - 2048) < 10
    with pytest.raises(SimConfigError):
        pots.set_open_wire(0, 17)


def test_ft_counts_round_trip_through_calibration(params: dict[str, Any]) -> None:
    # A non-trivial calibration to check that the inverse is applied.
    cal = np.eye(6)
    cal[0, 1] = 0.05
    cal[4, 2] = -0.01
    params = {**params, "ft.calibration": cal.ravel().tolist()}
    ft = ForceTorqueSensor(
        calibration=params["ft.calibration"],
        counts_per_force=params["ft.counts_per_force"],
        counts_per_torque=params["ft.counts_per_torque"],
        rated_force=params["ft.rated_force"],
        rated_torque=params["ft.rated_torque"],
        noise_force=0.0,
        noise_torque=0.0,
        bias=[0.0] * 6,
        rng=np.random.default_rng(0),
    )
    w = np.array([0.5, 3.0, -0.2, 0.01, -0.02, 0.05])
    counts, saturated = ft.sample(w)
    assert not saturated
    assert all(isinstance(c, int) for c in counts)
    np.testing.assert_allclose(_wrench(params, counts), w, atol=1e-3)


def test_ft_noise_and_bias_statistics(params: dict[str, Any]) -> None:
    ft = ForceTorqueSensor.from_params(params, np.random.default_rng(5))
    w = np.array([0.0, 2.0, 0.0, 0.0, 0.0, 0.01])
    samples = np.array([_wrench(params, ft.sample(w)[0]) for _ in range(3000)])
    bias = np.array(params["ft_model.bias"])
    np.testing.assert_allclose(samples.mean(axis=0), w + bias, atol=2e-3)
    assert samples[:, 1].std() == pytest.approx(params["ft_model.noise_force"], rel=0.1)
    assert samples[:, 5].std() == pytest.approx(params["ft_model.noise_torque"], rel=0.15)


def test_ft_saturation_and_forced_saturation(params: dict[str, Any]) -> None:
    ft = ForceTorqueSensor.from_params(params, np.random.default_rng(6))
    rated = params["ft.rated_force"]
    counts, saturated = ft.sample([0.0, 2.0 * rated, 0.0, 0.0, 0.0, 0.0])
    assert saturated
    assert _wrench(params, counts)[1] == pytest.approx(rated, abs=1e-3)
    _, saturated = ft.sample([0.0, 0.5 * rated, 0.0, 0.0, 0.0, 0.0])
    assert not saturated
    ft.forced_saturation = True
    counts, saturated = ft.sample([0.0, 1.0, 0.0, 0.0, 0.0, 0.0])
    assert saturated
    np.testing.assert_allclose(np.abs(_wrench(params, counts)), ft.rated, atol=1e-3)
    ft.forced_saturation = False
    assert not ft.sample([0.0, 1.0, 0.0, 0.0, 0.0, 0.0])[1]


def _numpy_counts(ft_params: dict[str, Any], w: np.ndarray, noise: np.ndarray) -> tuple[list[int], bool]:
    """The sensor model of the module docstring in numpy, as a reference: the scalar sample
    must give the same counts and flag, draw for draw."""
    cal = np.array(ft_params["calibration"], dtype=float).reshape(6, 6)
    cpu = np.array([ft_params["counts_per_force"]] * 3 + [ft_params["counts_per_torque"]] * 3)
    rated = np.array([ft_params["rated_force"]] * 3 + [ft_params["rated_torque"]] * 3)
    std = np.array([ft_params["noise_force"]] * 3 + [ft_params["noise_torque"]] * 3)
    measured = w + np.array(ft_params["bias"]) + std * noise
    saturated = bool(np.any(np.abs(measured) > rated))
    counts = np.rint((cpu[:, None] * np.linalg.inv(cal)) @ np.clip(measured, -rated, rated))
    return np.clip(counts, -32768, 32767).astype(int).tolist(), saturated


@pytest.mark.parametrize("counts_per_force", [None, 1.0e5])
def test_ft_sample_matches_the_numpy_model(params: dict[str, Any], counts_per_force: float | None) -> None:
    cal = np.eye(6)
    cal[0, 1], cal[4, 2], cal[2, 5] = 0.05, -0.01, 0.02
    ft_params = {
        "calibration": cal.ravel().tolist(),
        "counts_per_force": counts_per_force or params["ft.counts_per_force"],  # 1e5: beyond int16
        "counts_per_torque": params["ft.counts_per_torque"],
        "rated_force": params["ft.rated_force"],
        "rated_torque": params["ft.rated_torque"],
        "noise_force": 0.05,
        "noise_torque": 0.002,
        "bias": [0.1, -0.2, 0.05, 0.001, -0.002, 0.003],
    }
    ft = ForceTorqueSensor(**ft_params, rng=np.random.default_rng(3))
    draws = np.random.default_rng(3)
    wrenches = np.random.default_rng(4).uniform(-1.5, 1.5, (400, 6)) * np.array(
        [ft_params["rated_force"]] * 3 + [ft_params["rated_torque"]] * 3
    )
    flags = []
    for w in wrenches:
        expected = _numpy_counts(ft_params, w, draws.standard_normal(6))
        counts, saturated = ft.sample(w.tolist())
        assert (list(counts), saturated) == expected
        flags.append(saturated)
    assert 0 < sum(flags) < len(flags)  # both branches ran


def test_ft_sample_at_the_edges(params: dict[str, Any]) -> None:
    # Noise-free, bias-free, identity calibration, 2 counts/N: exactly rated is not
    # saturated, a hair beyond is; half counts round to even, as numpy's rint does.
    rated = params["ft.rated_force"]
    ft = ForceTorqueSensor(
        calibration=np.eye(6).ravel().tolist(),
        counts_per_force=2.0,
        counts_per_torque=2.0,
        rated_force=rated,
        rated_torque=params["ft.rated_torque"],
        noise_force=0.0,
        noise_torque=0.0,
        bias=[0.0] * 6,
        rng=np.random.default_rng(0),
    )
    counts, saturated = ft.sample([rated, -rated, 1.25, 0.75, -1.25, 0.0])
    assert not saturated
    assert counts == (round(2 * rated), -round(2 * rated), 2, 2, -2, 0)
    assert ft.sample([rated * (1.0 + 1e-12), 0.0, 0.0, 0.0, 0.0, 0.0])[1]
    assert ft.sample([0.0, -rated * (1.0 + 1e-12), 0.0, 0.0, 0.0, 0.0])[1]
