"""The verdict of a run from its recorded force, efforts and faults (pure)."""

from __future__ import annotations

import pytest

from finger_sim.run_check import RunCheckConfig, check_run

CFG = RunCheckConfig(target=3.0, force_band=1.5, press_threshold=2.5, release_threshold=1.0,
                     settle_time=0.5, min_window=1.0)


def _force(values: list[float], dt: float = 0.01) -> list[tuple[float, float]]:
    return [(i * dt, v) for i, v in enumerate(values)]


def test_a_steady_press_passes() -> None:
    force = _force([0.0] * 50 + [3.2] * 400 + [0.0] * 20)
    v = check_run(force, [(0.6, [0.1, 0.0, 0.2, 0.3, 0.1])], [], CFG)
    assert v.ok and v.pressed and v.reasons == ()
    assert v.fy_mean == pytest.approx(3.2) and v.fy_max_error == pytest.approx(0.2)
    assert v.window == pytest.approx((0.5 + 0.5, 4.49 - 0.5))


def test_a_spike_outside_the_band_fails() -> None:
    values = [3.0] * 400
    values[200] = 4.8
    v = check_run(_force(values), [], [], CFG)
    assert not v.ok and "max |Fy - 3|" in v.reasons[0] and v.fy_max_error == pytest.approx(1.8)


def test_a_spike_in_the_settle_margin_does_not_count() -> None:
    values = [3.0] * 400
    values[10] = 6.0  # 0.1 s after the first press: inside the settle time
    assert check_run(_force(values), [], [], CFG).ok


def test_never_pressed_and_too_short() -> None:
    low = check_run(_force([2.0] * 300), [], [], CFG)
    assert not low.ok and "never pressed" in low.reasons[0] and low.window is None
    short = check_run(_force([0.0] * 10 + [3.0] * 150 + [0.0] * 10), [], [], CFG)
    assert not short.ok and "too short" in short.reasons[0]


def test_zero_effort_samples_while_pressing_fail() -> None:
    force = _force([3.0] * 400)
    efforts = [(1.0, [0.0] * 5), (2.0, [0.0] * 5), (0.1, [0.0] * 5), (1.5, [0.1, 0, 0, 0, 0])]
    v = check_run(force, efforts, [], CFG)
    assert not v.ok and v.zero_effort_samples == 2


def test_a_driver_fault_fails_and_is_named() -> None:
    v = check_run(_force([3.0] * 400), [], [(2.0, "actuator_driver: driver: FAULT (torque off): JUMP")], CFG)
    assert not v.ok and v.reasons[0].startswith("driver fault: actuator_driver") and len(v.faults) == 1
    assert "1 driver faults" in v.summary()


@pytest.mark.parametrize(
    "changes", [{"force_band": 0.0}, {"release_threshold": 3.0}, {"settle_time": float("nan")}]
)
def test_bad_bounds_are_refused(changes: dict[str, float]) -> None:
    with pytest.raises(ValueError, match=r"check\."):
        RunCheckConfig(**changes)
