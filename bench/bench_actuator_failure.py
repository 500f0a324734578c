"""Actuator failure injected mid-experiment: detection time, tracking and stiffness error before and after.

Run: ``nice -n 19 .venv/bin/python bench/bench_actuator_failure.py [--cycles 12000] [--at 5000]
[--mode wall_slide|hold] [--figures docs/figures/actuator_failure]`` from the checkout (after
``make install``). ROS-free and deterministic:
``finger_sim.closed_loop.SupervisedLoop`` (simulator, driver core, F/T core, failure supervisor
with the detector on, compliance controller) stepped one 1 ms cycle at a time through the wall
experiment of config/ (approach, press 3 N, slide along x, dwell, slide back), with one fault of
the simulator injected at cycle ``--at`` (mid slide) per run.

``--mode hold`` holds the tip in free space instead (``task.hold_*``); ``--prestress`` sets the
controller's prestress, ``--healthy-only`` runs only the fault-free case (its false-alarm margin:
the largest window residual and the smallest best-fit factor before any verdict). Per run it prints, for the
phases *before* (cycles at - 2000 .. at), *failed* (at .. detection) and
*after* (detection + 1000 .. end, on three):

* ``x_rms``: RMS of the true tip x minus the desired x [mm] (x is the position-controlled axis);
* ``fy``: mean contact force into the wall [N] (target 3 N, open loop through K_yy);
* ``dK``: mean relative stiffness error ``||K_true - K_desired||_F / ||K_desired||_F`` [%], with
  ``K_true`` eq 34 of the joint springs as the drives really apply them, each actuator's k and
  spring torque scaled by the plant's true weak factor (0 for a locked or unused drive) at the
  measured pose; sampled every 10 cycles;

and the detection time [cycles] from the injection to the first verdict, with the verdict.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "bench"))
from finger_control.failure_detector import DetectorSettings, FailureDetector  # noqa: E402
from finger_sim.closed_loop import SupervisedLoop  # noqa: E402
from finger_sim.faults import Fault  # noqa: E402
from machine import describe_machine  # noqa: E402

CONFIG = REPO / "config"
SCENARIOS = (
    "",
    "weak_actuator actuator=3 factor=0.3",
    "weak_actuator actuator=1 factor=0.3",
    "weak_actuator actuator=0 factor=0",
    "locked_actuator actuator=2",
)


def _true_stiffness(loop: SupervisedLoop) -> float | None:
    """||K_true - K_desired||_F / ||K_desired||_F of the last update, or None when not commanding."""
    ctl = loop.controller
    st = ctl.state
    if st is None or not st.q or len(st.q) != 5 or st.status.value == "fault":
        return None
    faults = loop.loop.runner.plant.faults()
    f = [0.0 if faults.locked[i] else faults.weak_factor[i] for i in range(4)]
    q = np.array(st.q)
    G = ctl.finger.actuated_jacobian(q)
    H = ctl.finger.actuated_hessian(q)
    k = np.array(st.joint_stiffness) * f
    tau = np.array(st.tau_spring) * f
    K = G.T @ (k[:, None] * G) - np.einsum("i,iab->ab", tau, H)
    kd = st.stiffness_desired
    Kd = np.array([[kd.xx, kd.xy], [kd.xy, kd.yy]])
    return float(np.linalg.norm(K - Kd) / np.linalg.norm(Kd))


def run(fault: str, cycles: int, at: int, mode: str, prestress: float | None = None) -> dict[str, object]:
    """One run (``prestress`` [N*m]: the controller's, None: config/controller.yaml's); its figures
    and per-cycle series."""
    detector = FailureDetector(DetectorSettings(dead_band=(0.02,) * 4, speed_droop=(0.05,) * 4))
    series: list[tuple[int, float, float, float, bool]] = []
    dk: list[tuple[int, float]] = []
    detected: int | None = None
    verdict = ""
    max_residual = 0.0  # the largest |mean residual| of a full window before any verdict [N]
    min_factor = math.inf  # the smallest best-fit factor before any verdict
    t0 = time.perf_counter()
    overrides: dict[str, object] = {"task.mode": mode}
    if prestress is not None:
        overrides["prestress"] = prestress
    with SupervisedLoop(CONFIG, detector=detector, controller_overrides=overrides) as loop:
        for n in range(cycles):
            if fault and n == at:
                loop.loop.runner.inject(Fault.parse(fault))
            cycle, status = loop.step()
            st = loop.controller.state if n % 10 == 0 else None
            desired_x = st.tip_desired[0] if st is not None and st.tip_desired else math.nan
            series.append((n, cycle.truth.tip[0], desired_x, cycle.truth.contact_wrench[1], cycle.commanding))
            if n % 10 == 0:
                e = _true_stiffness(loop)
                if e is not None:
                    dk.append((n, e))
            rep = status.report
            if detected is None and rep is not None and not rep.failed:
                if math.isfinite(rep.residual[0]):
                    max_residual = max(max_residual, math.hypot(*rep.residual))
                if math.isfinite(rep.candidate_factor):
                    min_factor = min(min_factor, rep.candidate_factor)
            if detected is None and rep is not None and rep.failed:
                detected = n
                v = rep.verdicts[rep.failed[0]]
                verdict = f"joint {v.joint} {v.health.value} (factor {v.factor:.2f}); {status.level.name}: "
                verdict += status.message
        out = loop.controller.actuators_out
        halted = loop.controller.halted is not None
    wall = time.perf_counter() - t0
    return {
        "series": series,
        "dk": dk,
        "detected": detected,
        "verdict": verdict,
        "out": out,
        "halted": halted,
        "wall": wall,
        "max_residual": max_residual,
        "min_factor": min_factor,
    }


def _phase(res: dict[str, object], lo: int, hi: int) -> str:
    series = res["series"]
    dk = res["dk"]
    assert isinstance(series, list) and isinstance(dk, list)
    xs = [(s[1] - s[2]) for s in series if lo <= s[0] < hi and math.isfinite(s[2]) and s[4]]
    fy = [s[3] for s in series if lo <= s[0] < hi and s[4]]
    ks = [e for n, e in dk if lo <= n < hi]
    if not xs:
        return "not commanding"
    x_rms = 1e3 * math.sqrt(sum(v * v for v in xs) / len(xs))
    k_txt = f"{100 * sum(ks) / len(ks):6.1f} %" if ks else "   n/a"
    return f"x_rms {x_rms:6.3f} mm  fy {sum(fy) / len(fy):5.2f} N  dK {k_txt}"


def figure(path: Path, fault: str, res: dict[str, object], at: int) -> None:
    """x error and stiffness error against time, the injection and the verdict marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = res["series"]
    dk = res["dk"]
    assert isinstance(series, list) and isinstance(dk, list)
    t = [s[0] * 1e-3 for s in series if math.isfinite(s[2])]
    ex = [1e3 * (s[1] - s[2]) for s in series if math.isfinite(s[2])]
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
    a1.plot(t, ex, lw=0.8)
    a1.set_ylabel("tip x - desired x [mm]")
    a2.plot([n * 1e-3 for n, _ in dk], [100 * e for _, e in dk], lw=0.8)
    a2.set_ylabel("stiffness error [%]")
    a2.set_xlabel("time [s]")
    for ax in (a1, a2):
        ax.axvline(at * 1e-3, color="r", ls="--", lw=0.8, label="fault injected")
        if res["detected"] is not None:
            det = res["detected"]
            assert isinstance(det, int)
            ax.axvline(det * 1e-3, color="g", ls="--", lw=0.8, label="detected, on three")
        ax.grid(True, lw=0.3)
    a1.legend(loc="upper left", fontsize=8)
    a1.set_title(f"{fault} at {at * 1e-3:g} s")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def cycle_cost(count: int = 20000) -> float:
    """Mean cost [us] of one ``FailureSupervisor.on_cycle`` with the detector on (four actuated
    positions given, so the pose comes from the forward kinematics, as in the node)."""
    from finger_control.controller import ComplianceController
    from finger_control.controller_settings import ControllerSettings
    from finger_control.failure_supervisor import FailureSupervisor
    from finger_control.kinematics import FiveBarGeometry
    from finger_control.params_file import load_params

    shared = load_params(CONFIG / "finger.yaml")
    ctl_params = load_params(CONFIG / "controller.yaml", node_name="compliance_controller")
    ctl = ComplianceController(
        FiveBarGeometry.from_params(shared), ControllerSettings.from_params({**shared, **ctl_params})
    )
    sup = FailureSupervisor(ctl, FailureDetector(DetectorSettings(dead_band=(0.02,) * 4)))
    q = ctl.finger.inverse(np.array([-0.010, 0.080]))
    pos = (float(q[0]), float(q[2]), float(q[3]), float(q[4]))
    tau = (0.05, 0.05, 0.1, 0.07)
    t0 = time.perf_counter()
    for n in range(count):
        sup.on_cycle(n, pos, (0.0, 0.0, 0.0, 0.0), tau, n * 1e-3, (0.0, 0.0), (1, 1, 1, 1))
    return (time.perf_counter() - t0) / count * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=12000, help="cycles per run (1 ms each)")
    ap.add_argument("--at", type=int, default=5000, help="cycle of the injection (mid slide)")
    ap.add_argument("--figures", type=Path, default=None, help="folder for a PNG of each weak/dead drive run")
    ap.add_argument("--mode", choices=("wall_slide", "hold"), default="wall_slide", help="the task")
    ap.add_argument(
        "--prestress", type=float, default=None, help="[N*m] the controller's prestress (default: config)"
    )
    ap.add_argument(
        "--healthy-only", action="store_true", help="only the run without a fault (the false-alarm margin)"
    )
    args = ap.parse_args(argv)
    print("machine:", describe_machine())
    given = argv if argv is not None else sys.argv[1:]
    print("command:", " ".join([".venv/bin/python bench/bench_actuator_failure.py", *given]))
    print(f"detector + supervisor per cycle: {cycle_cost():.1f} us (mean of 20000 calls)")
    for fault in SCENARIOS[:1] if args.healthy_only else SCENARIOS:
        res = run(fault, args.cycles, args.at, args.mode, args.prestress)
        start = max(0, args.at - 2000)
        det = res["detected"]
        print(f"\n== {fault or 'healthy (no fault)'}   ({res['wall']:.1f} s wall for {args.cycles} cycles)")
        print(f"  before  [{start}, {args.at}):  {_phase(res, start, args.at)}")
        if fault:
            end = det if isinstance(det, int) else args.cycles
            print(f"  failed  [{args.at}, {end}):  {_phase(res, args.at, end)}")
            if isinstance(det, int):
                print(f"  after   [{det + 1000}, {args.cycles}):  {_phase(res, det + 1000, args.cycles)}")
                print(f"  detected after {det - args.at} cycles: {res['verdict']}")
            else:
                print("  not detected")
        else:
            alarm = "none" if det is None else f"at cycle {det}: {res['verdict']}"
            print(f"  false alarms: {alarm}")
            print(
                f"  largest |mean residual| of a window {res['max_residual']:.3f} N, "
                f"smallest best-fit factor {res['min_factor']:.3f}"
            )
        print(f"  at the end: actuators out {res['out']}, halted {res['halted']}")
        if args.figures is not None and fault.startswith("weak_actuator"):
            index = int(fault.split("actuator=")[1].split()[0])
            path = args.figures / f"{args.mode}_joint{(1, 3, 4, 5)[index]}.png"
            figure(path, f"{args.mode}: {fault}", res, args.at)
            print(f"  figure: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
