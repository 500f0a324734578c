"""The lock-step mode: the same physics, sample for sample, however the host is scheduled.

Plain pytest, no ROS: the simulator's real-time thread in lock step and the driver core
with the compliance controller as its in-cycle law, on python-can virtual buses and on the
simulator's CAN hub (real sockets) (``lockstep_loop.run_lockstep``).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from lockstep_loop import run_lockstep

CYCLES = 400
RATE = {"can.cycle_rate": 500.0}


def _physics(truth: list) -> list[tuple[float, ...]]:
    return [(g.time, *g.joint_angles, *g.joint_velocities, *g.contact_wrench) for g in truth]


@pytest.mark.slow
def test_two_runs_give_the_same_physics_sample_for_sample() -> None:
    quiet = run_lockstep(CYCLES, overrides=RATE)
    # The host sleeps 3 ms every 7th cycle (a loaded machine) and the frames go through TCP.
    loaded = run_lockstep(CYCLES, overrides=RATE, pause_every=7, pause=0.003, hub=True, max_rtf=1.0)
    assert len(quiet) == len(loaded) == CYCLES
    assert _physics(quiet) == _physics(loaded)
    # ... and the finger did move: this is a run of the experiment, not a resting plant.
    moved = max(abs(a - b) for a, b in zip(quiet[0].joint_angles, quiet[-1].joint_angles, strict=True))
    assert moved > 0.01


def test_the_frozen_finger_reads_the_same_in_every_cycle(config_dir: Path) -> None:
    """Before the host enables the drives every sample reads the same, whatever cycle the
    host enables in (the stack's lifecycle gets there at no fixed cycle). The F/T pair goes
    out every other cycle; while it drew from the pots' noise stream, the frozen pot
    readings alternated between two values with the cycle's parity, and the law's first
    sample, hence the whole run, depended on it."""
    import uuid

    import can

    from finger_control.params_file import load_params
    from finger_driver.protocol import ActuatorFeedback, FtForce, FtTorque, decode
    from finger_sim.sim_runner import CONFIG_FILES, Lockstep, SimBridgeRunner

    channel = f"frozen-{uuid.uuid4().hex}"
    params = load_params([config_dir / name for name in CONFIG_FILES], node_name="sim")
    assert float(params["pot_model.noise"]) > 0.0  # else the test would prove nothing
    with can.Bus(interface="virtual", channel=channel) as host:
        runner = SimBridgeRunner.from_params(
            params,
            can.Bus(interface="virtual", channel=channel),
            seed=int(params.get("seed", 0)),
            own_bus=True,
            lockstep=Lockstep(timeout=1.0),
        )
        with runner:
            runner.step_cycles(int(0.06 * runner.bridge.config.cycle_rate))  # past the boot
            while host.recv(0.0) is not None:
                pass
            runner.step_cycles(12)
            assert runner.frozen
            pots: list[tuple[int, tuple[int, ...]]] = []
            ft: list[tuple[type, tuple[int, ...]]] = []
            while (message := host.recv(0.0)) is not None:
                frame = decode(message.arbitration_id, bytes(message.data))
                if isinstance(frame, ActuatorFeedback):
                    pots.append((frame.pair, frame.pot_counts))
                elif isinstance(frame, FtForce | FtTorque):
                    ft.append((type(frame), frame.counts))
    assert len(pots) == 24 and len(ft) >= 10
    assert len(set(pots)) == 2  # one reading per pair, the same in all twelve cycles
    assert len(set(ft)) == 2


@pytest.mark.slow
def test_the_run_depends_on_its_inputs() -> None:
    """The comparison above can fail: another seed gives other sensor noise, other physics."""
    base = run_lockstep(200, overrides=RATE)
    other = run_lockstep(200, overrides={**RATE, "seed": 7})
    assert _physics(base) != _physics(other)


def _runner(config_dir: Path) -> tuple[Any, Any]:
    import uuid

    import can

    from finger_sim.sim_runner import SimBridgeRunner

    bus = can.Bus(interface="virtual", channel=f"forces-{uuid.uuid4().hex}")
    return SimBridgeRunner.from_config_dir(config_dir, bus, own_bus=True), bus


def test_a_scheduled_external_force_acts_from_its_cycle(config_dir: Path) -> None:
    """The probe schedule of the experiment: each force from the step that starts at its
    simulated time, in time order whatever the order it was given in."""
    runner, _bus = _runner(config_dir)
    with runner:
        period = runner.period
        runner.schedule_external_force(10 * period, 0.0, 1.5)
        runner.schedule_external_force(5 * period, 0.5, 0.0)
        assert runner.scheduled_forces == 2
        seen: dict[int, tuple[float, float]] = {}
        # After each step: the step that ended at plant time k * period started at (k - 1) * period.
        runner.add_cycle_hook(lambda r: seen.setdefault(round(r.plant.time / period), r.plant.external_force))
        runner.step_cycles(12)
    assert seen[5] == (0.0, 0.0)
    assert seen[6] == (0.5, 0.0)
    assert seen[10] == (0.5, 0.0)
    assert seen[11] == (0.0, 1.5)
    assert runner.scheduled_forces == 0


def test_a_scheduled_force_must_be_finite(config_dir: Path) -> None:
    from finger_sim.errors import SimConfigError

    runner, _bus = _runner(config_dir)
    with runner:
        for bad in ((float("nan"), 0.0, 0.0), (0.1, float("inf"), 0.0), (0.1, 0.0, float("nan"))):
            with pytest.raises(SimConfigError, match="not finite"):
                runner.schedule_external_force(*bad)
        assert runner.scheduled_forces == 0


def test_a_frozen_finger_settles_before_it_takes_a_command_as_the_answer(config_dir: Path) -> None:
    """A host that comes out of its start-up backlog sends a second command after the
    first one (the answer to a newer feedback it had waiting). The frozen finger must not
    take the first as the answer and send the next feedback at once: the second would
    then count as that feedback's answer, and the host would stay one cycle behind (a
    lock step armed so runs its commands one cycle late). With ``settle`` it waits until
    the host is quiet; with ``settle=0`` a feedback goes out between the two commands
    (checked by hand: this test then fails)."""
    import uuid

    import can

    from finger_control.params_file import load_params
    from finger_driver.protocol import TorqueCommand, encode
    from finger_sim.sim_runner import CONFIG_FILES, Lockstep, SimBridgeRunner

    channel = f"settle-{uuid.uuid4().hex}"
    params = load_params([config_dir / name for name in CONFIG_FILES], node_name="sim")
    gap = 0.02  # [s] between the host's two commands
    with can.Bus(interface="virtual", channel=channel) as host:
        runner = SimBridgeRunner.from_params(
            params,
            can.Bus(interface="virtual", channel=channel),
            seed=0,
            own_bus=True,
            lockstep=Lockstep(timeout=1.0, max_rtf=0.0, settle=0.5),
        )

        def command(counter: int) -> None:
            can_id, data = encode(TorqueCommand((0.0,) * 4, (False,) * 4, counter))
            host.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

        def wait_feedback(timeout: float) -> bool:
            end = time.monotonic() + timeout
            while (left := end - time.monotonic()) > 0.0:
                message = host.recv(left)
                if message is not None and message.arbitration_id == 0x181:
                    return True
            return False

        with runner:
            runner.start()
            assert wait_feedback(5.0)  # past the boot, the frozen finger's feedback
            while host.recv(0.0) is not None:
                pass
            command(1)
            sent_first = time.monotonic()
            between = wait_feedback(gap)
            command(2)
            if not between:
                late = time.monotonic() - sent_first
                assert late < 0.4, f"the host's two commands were {late:.3f} s apart: no proof"
            # The next feedback comes once the host has been quiet for `settle`.
            assert wait_feedback(5.0)
            # In step now; a second command for one feedback puts the pairing in doubt again.
            command(3)
            command(4)
            sent_second = time.monotonic()
            again = wait_feedback(gap)
            if not again:
                late = time.monotonic() - sent_second
                assert late < 0.4, f"the wait for a feedback took {late:.3f} s: no proof"
            assert wait_feedback(5.0)
            stats = runner.stats()
    assert not between, "a feedback went out between the two commands"
    assert not again, "a feedback went out right after a second command for one feedback"
    assert stats.lockstep_settles >= 2 and stats.lockstep_timeouts == 0


def test_lockstep_settings_out_of_range_are_refused() -> None:
    from finger_sim.errors import SimConfigError
    from finger_sim.sim_runner import Lockstep

    for bad in (
        {"timeout": 0.0},
        {"max_rtf": -1.0},
        {"settle": -0.01},
        {"timeout": 0.1, "settle": 0.2},
        {"settle": float("nan")},
    ):
        with pytest.raises(SimConfigError, match="lockstep"):
            Lockstep(**bad)
    assert Lockstep(timeout=0.1, settle=0.1).settle == 0.1
