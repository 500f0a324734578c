"""Benchmark of the compliance controller: cost, latency, stiffness and wall-experiment figures.

Run: ``.venv/bin/python bench/bench_controller.py [--quick]`` from the checkout.

1. ``update()`` cost per cycle of the pure core (the 1 kHz budget is 1000 us),
   for the three schemes, on the wall slide.
2. Sample-to-command latency of the node for ``control_mode`` ``on_message``
   and ``timer`` (1 kHz): a probe node publishes /joint_states at 1 kHz with
   its send time in the stamp; the controller (a separate process) stamps
   ``~/tip`` with the stamp of the joint state it used, so ``receive time -
   stamp`` is the age of the sample when the result of the cycle arrives.
   The same publish path carries /finger/effort_command, so this is the
   sensor-to-command delay seen by a subscriber.
3. The realised tip stiffness measured on the plant (small tip forces, central
   differences), unloaded and pressing the wall at 3 N, for the three cases.
4. The 30 mm wall slide at 3 N: RMS and max force error for the three cases
   (and the optional closed-loop force correction).
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parent.parent
for sub in ("src/finger_control", "src/finger_driver", "src/finger_sim", "test/finger_control"):
    sys.path.insert(0, str(REPO / sub))

from controller_harness import (  # type: ignore[import-not-found]  # noqa: E402
    CASES,
    Loop,
    controller_settings,
    hold_settings,
    make_plant,
    measure_stiffness,
    shared_params,
    stiffness_error,
    wall_experiment,
)

from finger_control.controller import ComplianceController  # noqa: E402
from finger_control.kinematics import FiveBar, FiveBarGeometry  # noqa: E402
from finger_control.ros_env import ensure_local_ros_env  # noqa: E402

#: ~/tip every 10th cycle, as config/controller.yaml (100 Hz of latency samples at 1 kHz).
DECIMATION = 10


def _pct(values: list[float], p: float) -> float:
    return float(np.percentile(np.asarray(values), p))


def bench_update(cycles: int) -> None:
    print(
        f"\n== 1. ComplianceController.update() cost, {cycles} cycles on the wall slide (plant-free replay)"
    )
    geometry = FiveBarGeometry.from_params(shared_params())
    finger = FiveBar(geometry)
    shared = shared_params()
    wall_y = float(shared["experiment.wall_y"])
    xs = np.linspace(float(shared["experiment.x_start"]), float(shared["experiment.x_end"]), cycles)
    poses = [finger.inverse((x, wall_y))[[0, 2, 3, 4]] for x in xs]
    for case in CASES:
        for pose_mode in ("planned", "measured") if case == "joint_based+correction" else ("planned",):
            ctl = ComplianceController(geometry, controller_settings(**CASES[case], stiffness_pose=pose_mode))
            times = []
            for i, m in enumerate(poses):
                t0 = time.perf_counter()
                ctl.update(m, None, (0.0, 3.0), 0.001 * i)
                times.append(time.perf_counter() - t0)
            us = [1e6 * t for t in times[10:]]
            print(
                f"  {case:28s} stiffness_pose={pose_mode:8s} mean {statistics.fmean(us):6.1f} us, "
                f"p50 {_pct(us, 50):6.1f} us, p99 {_pct(us, 99):6.1f} us, max {max(us):7.1f} us"
            )


def _latency_run(mode: str, seconds: float) -> dict[str, float]:
    import rclpy
    from geometry_msgs.msg import PointStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    shared = shared_params()
    finger = FiveBar(FiveBarGeometry.from_params(shared))
    wall_y = float(shared["experiment.wall_y"])
    pose = finger.inverse((-0.010, wall_y - 0.010))
    cmd = [
        sys.executable,
        "-m",
        "finger_control.compliance_controller_node",
        "--ros-args",
        "--params-file",
        str(REPO / "config" / "finger.yaml"),
        "--params-file",
        str(REPO / "config" / "controller.yaml"),
        "-p",
        f"control_mode:={mode}",
        "-p",
        "state_decimation:=1",
        "-p",
        "task.mode:=hold",
        "-p",
        "task.hold_x:=-0.010",
        "-p",
        f"task.hold_y:={wall_y - 0.008}",
        "-p",
        "task.approach_time:=0.1",
    ]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(
        str(REPO / s) for s in ("src/finger_control", "src/finger_driver", "src/finger_sim")
    )
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    context = rclpy.context.Context()
    rclpy.init(context=context)
    lat: list[float] = []
    commands = [0]
    try:
        node = Node("bench_controller_probe", context=context)
        pub = node.create_publisher(JointState, "/joint_states", qos_profile_sensor_data)
        msg = JointState()
        msg.name = ["joint1", "joint2", "joint3", "joint4", "joint5"]
        msg.position = [float(v) for v in pose]
        msg.velocity = [0.0] * 5

        def on_tip(m: Any) -> None:
            now = time.time_ns()
            stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
            lat.append((now - stamp) * 1e-9)

        def on_cmd(_m: Any) -> None:
            commands[0] += 1

        def tick() -> None:
            now = time.time_ns()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now, 1_000_000_000)
            pub.publish(msg)

        node.create_subscription(PointStamped, "/compliance_controller/tip", on_tip, qos_profile_sensor_data)
        node.create_subscription(
            Float64MultiArray,
            "/finger/effort_command",
            on_cmd,
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE),
        )
        node.create_timer(0.001, tick)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        warm = time.monotonic() + 3.0
        while time.monotonic() < warm and len(lat) < 200:
            executor.spin_once(timeout_sec=0.001)
        lat.clear()
        commands[0] = 0
        t_end = time.monotonic() + seconds
        ticks = 0
        while time.monotonic() < t_end:
            executor.spin_once(timeout_sec=0.001)
            ticks += 1
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
        proc.terminate()
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
    if not lat:
        err = proc.stderr.read().decode() if proc.stderr else ""
        raise RuntimeError(f"no ~/tip received in {mode} mode: {err[-2000:]}")
    ms = [1e3 * v for v in lat]
    return {
        "n": len(ms),
        "mean": statistics.fmean(ms),
        "p50": _pct(ms, 50),
        "p90": _pct(ms, 90),
        "p99": _pct(ms, 99),
        "rate": commands[0] / seconds,
    }


def bench_latency(seconds: float, rounds: int = 3) -> None:
    print(
        f"\n== 2. sample-to-command latency, joint states at 1 kHz, {seconds:g} s per mode "
        "(controller in its own process)"
    )
    ensure_local_ros_env()
    os.environ.setdefault("ROS_DOMAIN_ID", str(40 + os.getpid() % 50))
    # Alternate the modes so that both see the same (shared, varying) machine load.
    for rnd in range(rounds):
        for mode in ("on_message", "timer"):
            r = _latency_run(mode, seconds)
            print(
                f"  round {rnd + 1} control_mode={mode:10s}: {r['n']} samples, mean {r['mean']:.3f} ms, "
                f"p50 {r['p50']:.3f} ms, p90 {r['p90']:.3f} ms, p99 {r['p99']:.3f} ms; "
                f"commands received {r['rate']:.0f}/s; load average {os.getloadavg()[0]:.2f}"
            )


def bench_stiffness() -> None:
    from dataclasses import replace

    from finger_control.hybrid_task import TaskMode

    print(
        "\n== 3. realised tip stiffness on the plant (2 N / 0.5 N probes), error = ||K - K_d||_F / ||K_d||_F"
    )
    shared = shared_params()
    wall_y = float(shared["experiment.wall_y"])
    x_mid = 0.5 * (float(shared["experiment.x_start"]) + float(shared["experiment.x_end"]))
    kd = np.diag([float(shared["experiment.k_xx"]), float(shared["experiment.k_yy"])])
    geometry = FiveBarGeometry.from_params(shared)
    finger = FiveBar(geometry)
    point = (x_mid, wall_y)
    for loaded in (False, True):
        for case in CASES:
            for pose_mode in ("planned", "measured") if case == "joint_based+correction" else ("planned",):
                ch: dict[str, Any] = {"velocity_cutoff": 0.0, "stiffness_pose": pose_mode}
                base_force = (0.0, 0.0)
                if loaded:
                    base = controller_settings()
                    task = replace(
                        base.task,
                        mode=TaskMode.WALL_SLIDE,
                        x_start=x_mid,
                        x_end=x_mid,
                        approach_time=0.2,
                        dwell_time=0.0,
                        back_and_forth=False,
                    )
                    settings = replace(base, task=task, **CASES[case], **ch)
                    probe = ComplianceController(geometry, settings)
                    qc = finger.inverse(point)[[0, 2, 3, 4]]
                    for i in range(1500):
                        probe.update(qc, np.zeros(4), None, 0.001 * i)
                    assert probe.state is not None
                    base_force = (0.0, -probe.state.tip_force[1])
                else:
                    settings = hold_settings(case, point, **ch)
                ctl = ComplianceController(geometry, settings)
                loop = Loop(make_plant(frictionless=True, wall=False, start=point), ctl, "true")
                K = measure_stiffness(loop, base_force=base_force, settle=0.4)
                label = "pressing 3 N" if loaded else "unloaded    "
                print(
                    f"  [{label}] {case:28s} k on {pose_mode:8s} pose: "
                    f"K = [[{K[0, 0]:7.1f}, {K[0, 1]:6.1f}], [{K[1, 0]:6.1f}, {K[1, 1]:6.1f}]] N/m, "
                    f"error {100 * stiffness_error(K, kd):5.2f} %"
                )


def bench_wall() -> None:
    print("\n== 4. wall slide: 30 mm at 20 mm/s mean speed, 3 N target, pots as the driver reads them")
    runs: list[tuple[str, dict[str, Any]]] = [(case, {}) for case in CASES]
    runs.append(("joint_based+correction", {"force": None}))
    for case, extra in runs:
        kwargs: dict[str, Any] = {}
        label = case
        if "force" in extra:
            from dataclasses import replace

            base = controller_settings()
            kwargs["force"] = replace(base.force, feedback_gain=0.002)
            label = case + " + F/T feedback 0.002 m/(N s)"
        r = wall_experiment(case, **kwargs)
        print(
            f"  {label:50s} RMS {r.rms_error:.3f} N, max {r.max_error:.3f} N, mean {r.mean_force:.3f} N, "
            f"max |x err| {1e3 * r.x_error_max:.2f} mm"
        )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer cycles, shorter latency runs")
    parser.add_argument("--skip-ros", action="store_true", help="skip the node latency part")
    parser.add_argument("--latency-only", action="store_true", help="only the node latency part")
    args = parser.parse_args()
    print(
        f"machine: {platform.node()} {platform.machine()} {platform.processor() or ''}, "
        f"{os.cpu_count()} CPUs, Python {platform.python_version()}"
    )
    print(f"command: {' '.join([Path(sys.executable).name, *sys.argv])}")
    if args.latency_only:
        bench_latency(3.0 if args.quick else 5.0)
        return 0
    bench_update(1000 if args.quick else 5000)
    if not args.skip_ros:
        bench_latency(3.0 if args.quick else 5.0, 1 if args.quick else 3)
    bench_stiffness()
    bench_wall()
    return 0


if __name__ == "__main__":
    sys.exit(main())
