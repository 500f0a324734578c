"""What a cycle's calls cost right after an idle wait, against back to back.

Run: ``.venv/bin/python bench/bench_cold_calls.py [--calls 500] [--gap 0.001]`` from the checkout.

A 1 kHz loop sleeps between its cycles, and on this project's 2-core VM an idle CPU halts
the virtual CPU: the host runs other work on it, and the loop's code and data come back
from memory at the next wake. So every call of a cycle runs on a cold cache, and costs more
than a benchmark that calls it back to back says (``bench_cycle_costs.py`` measures the
live stack's calls 2-8x above their back-to-back figures). This prints, for the pieces of
a simulated cycle and for ``ComplianceController.update()``, the median time per call

- back to back (``--calls`` calls in a row), and
- each call after a ``time.sleep(--gap)``, as in a cycle.

It also times the F/T sensor model written with numpy on its six numbers (how
``ForceTorqueSensor.sample`` was written until it became a plain loop): numpy's calls on
tiny arrays cost little warm but much more cold.

``--hold-pm-qos``: hold ``/dev/cpu_dma_latency`` at 0 us while it runs (root), so that an
idle CPU polls instead of halting. On this VM that removes most of the cold cost, but a
guest that polls looks busy to its host: a real-time stack run with it held had 31 host
stalls of up to 103 ms (README, *Measured*). It is here to show the cause, not a cure.
"""

from __future__ import annotations

import argparse
import os
import statistics
import struct
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
for sub in ("src/finger_control", "src/finger_driver", "src/finger_sim", "test/finger_control"):
    sys.path.insert(0, str(REPO / sub))

import can  # noqa: E402
from controller_harness import CASES, controller_settings, shared_params  # type: ignore[import-not-found]  # noqa: E402

from finger_control.controller import ComplianceController  # noqa: E402
from finger_control.kinematics import FiveBar, FiveBarGeometry  # noqa: E402
from finger_control.params_file import load_params  # noqa: E402
from finger_sim.sensors import ForceTorqueSensor  # noqa: E402
from finger_sim.sim_runner import SimBridgeRunner  # noqa: E402
from machine import describe_machine  # noqa: E402


def median_us(fn: Callable[[], object], calls: int, gap: float) -> float:
    """Median wall time of ``fn`` [us] over ``calls`` calls, each after ``time.sleep(gap)``
    (0: back to back)."""
    times = []
    clock = time.perf_counter
    for _ in range(calls):
        if gap > 0.0:
            time.sleep(gap)
        start = clock()
        fn()
        times.append(clock() - start)
    return statistics.median(times) * 1e6


def numpy_ft_sample(ft: ForceTorqueSensor, rng: np.random.Generator) -> Callable[[], object]:
    """The F/T model of :mod:`finger_sim.sensors` in numpy on six numbers (the reference)."""
    to_counts = np.array(ft._to_counts)
    rated, noise, bias = np.array(ft.rated), np.array(ft._noise), np.array(ft.bias)
    wrench = np.array([0.0, 3.0, 0.0, 0.0, 0.0, 0.0])
    buf = np.zeros(6)

    def sample() -> object:
        buf[:] = wrench
        np.add(buf, bias, out=buf)
        np.add(buf, noise * rng.standard_normal(6), out=buf)
        saturated = bool(np.any(np.abs(buf) > rated))
        np.clip(buf, -rated, rated, out=buf)
        return np.clip(np.rint(to_counts @ buf), -32768, 32767).astype(int).tolist(), saturated

    return sample


def pieces() -> tuple[list[tuple[str, Callable[[], object]]], SimBridgeRunner]:
    """The timed calls (a simulated cycle's pieces, the numpy reference, the controller)
    and the runner to shut down after."""
    config = REPO / "config"
    params = load_params([config / n for n in ("finger.yaml", "hardware.yaml", "sim.yaml")], node_name="sim")
    bus = can.Bus(interface="virtual", channel=f"cold-{uuid.uuid4().hex}")
    runner = SimBridgeRunner.from_params(params, bus, seed=0, own_bus=True)
    runner.step_cycles(300)
    plant, bridge = runner.plant, runner.bridge
    clock = [runner.time]

    def tick() -> object:
        clock[0] += 0.001
        return bridge.tick(clock[0])

    geometry = FiveBarGeometry.from_params(shared_params())
    shared = shared_params()
    start = (float(shared["experiment.x_start"]), float(shared["experiment.wall_y"]))
    pose = FiveBar(geometry).inverse(start)
    measured = tuple(float(v) for v in pose[[0, 2, 3, 4]])  # as the node passes it
    ctl = ComplianceController(geometry, controller_settings(**CASES["joint_based+correction"]))
    now = [0.0]

    def update() -> object:
        now[0] += 0.001
        return ctl.update(measured, None, (0.0, 3.0), now[0])

    wrench = (0.0, 3.0, 0.0, 0.0, 0.0, 0.0)
    return [
        ("FingerPlant.step(1 ms)", lambda: plant.step(0.001)),
        ("FingerPlant.pot_counts", plant.pot_counts),
        ("FingerPlant.ft_sample", plant.ft_sample),
        ("Bridge.tick (1 kHz)", tick),
        ("ForceTorqueSensor.sample", lambda: plant.ft.sample(wrench)),
        ("  the same in numpy", numpy_ft_sample(plant.ft, np.random.default_rng(1))),
        ("ComplianceController.update", update),
    ], runner


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=500, help="calls per figure")
    parser.add_argument("--gap", type=float, default=0.001, help="[s] sleep before each cold call")
    parser.add_argument("--hold-pm-qos", action="store_true",
                        help="hold /dev/cpu_dma_latency at 0 while running (root; see the docstring)")
    args = parser.parse_args()
    if args.calls < 1 or args.gap <= 0.0:
        parser.error("--calls must be >= 1 and --gap > 0")
    qos = None
    if args.hold_pm_qos:
        try:
            qos = os.open("/dev/cpu_dma_latency", os.O_WRONLY)
            os.write(qos, struct.pack("i", 0))
        except OSError as err:
            parser.error(f"--hold-pm-qos: {err}")
    try:
        print(describe_machine(f"numpy {np.__version__}"), f"load average {os.getloadavg()[0]:.2f}")
        print(f"command: {' '.join([Path(sys.argv[0]).name, *sys.argv[1:]])}")
        print(f"median per call [us], {args.calls} calls; cold = each after a {args.gap * 1e3:.1f} ms sleep"
              + ("; PM QoS held at 0 us" if qos is not None else ""))
        print(f"  {'call':30s} {'back to back':>12s} {'cold':>9s} {'ratio':>6s}")
        calls, runner = pieces()
        try:
            for name, fn in calls:
                for _ in range(50):
                    fn()
                warm = median_us(fn, args.calls, 0.0)
                cold = median_us(fn, args.calls, args.gap)
                print(f"  {name:30s} {warm:12.1f} {cold:9.1f} {cold / warm:6.1f}")
        finally:
            runner.shutdown()
    finally:
        if qos is not None:
            os.close(qos)
    return 0


if __name__ == "__main__":
    sys.exit(main())
