"""Dynamics-based control with a misplaced drive unit (seed 001 section 8.4): S, parasitic torques, tracking.

Run: ``nice -n 19 .venv/bin/python bench/bench_dynamics.py [--cycles 3200] [--offsets 0.05,-0.05]
[--out docs/figures/dynamics] [--set NAME=YAML ...]`` from the checkout (after ``make install``). ROS-free and
deterministic: ``finger_sim.closed_loop.ClosedLoop`` (simulator with backlash, friction, the
drives' lag and speed droop; driver core; the compliance controller with ``scheme: dynamics``)
stepped one 1 ms cycle at a time along a free-space tip path: ``task.mode free_slide`` at
``y = hold_y`` = 80 mm from x_start to x_end of config/finger.yaml (32 mm) in 0.4 s (peak
150 mm/s), back and forth, 0.2 s dwell at each end.

Plants: the nominal one, and ones whose right base joint (joint 3, the drive unit of the right
chain) is displaced by each of ``--offsets`` x l1 along x (``geometry_error.base_offset``); the
controller keeps the nominal geometry. Along the path (kinematics only, the model's ``A``
against the plant's ``A_p`` at the same theta1, theta3):

* ``|S|``: the spectral norm of ``S = dA^T (A^T)^+`` (eq 28), and the eigenvalues of its symmetric
  part (positive: the standard laws' feedback arrives amplified, ``(I + S) K``);
* ``|A_p^T N|``: the spectral norm of the generalised force a model-force-free prestress makes on
  the plant (eq 27; zero for a perfect model).

Per closed-loop run (one per law: augmented PD eq 17, computed torque eq 18, amended PD eq 29,
amended computed torque eq 30; with the configured prestress), over the cycles after the
approach:

* ``e_q2``: the tracking error of the controlled coordinates, the true theta1, theta3 minus the
  desired ones, mapped to the tip through the nominal Jacobian, ``|J (q2 - q2_d)|`` [mm]
  (RMS and max);
* ``e_tip``: the true tip minus the desired tip [mm] (RMS and max); with the offset it includes the
  kinematic error (the plant's tip at the same theta1, theta3 is elsewhere), which no law removes;
* ``f_par``: the parasitic generalised force ``|dA^T c|`` of the torques ``c`` the gears apply
  (the plant's ground truth: after the drives' lag, dead zone and droop), what the plant receives
  beyond what the model makes of the same torques (``A_p^T c - A^T c``) [mN*m] (RMS and max);
* ``f_cmd``: the same of the commanded torques (the law's, plus the controller's dead-zone
  pre-compensation) [mN*m] (RMS and max);
* the controller's cost per cycle (``ComplianceController.update`` alone, on the pots of a
  moving pose, median over 2000 cycles) for each law and for the default joint-based scheme [us];
* ``c_int``: the internal torques ``|N_{A_p^T} c|`` the plant's structure equilibrates [mN*m] (RMS).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "bench"))
from finger_control.dynamics_laws import DynamicsLaw  # noqa: E402
from finger_control.geometric_error import actuation_error, internal_torques, prestress_leak  # noqa: E402
from finger_control.kinematics import ACTUATED_JOINTS, FiveBar, FiveBarGeometry  # noqa: E402
from finger_control.params_file import load_params  # noqa: E402
from finger_sim.closed_loop import ClosedLoop  # noqa: E402
from machine import describe_machine  # noqa: E402

CONFIG = REPO / "config"
ACT = list(ACTUATED_JOINTS)
PATH_Y = 0.080  # [m]
SLIDE = 0.4  # [s]
DWELL = 0.2  # [s]
APPROACH = 0.5  # [s]
#: Cycles before the statistics start: the soft start, the approach and the first dwell.
SKIP = 800


@dataclass
class Run:
    """One closed-loop run's per-cycle series (cycles with the drives on)."""

    law: DynamicsLaw
    offset: float
    t: np.ndarray
    e_q2: np.ndarray  # [m]
    e_tip: np.ndarray  # [m]
    f_par: np.ndarray  # [N*m]
    f_cmd: np.ndarray  # [N*m]
    c_int: np.ndarray  # [N*m]
    wall: float
    status: str


#: Extra controller parameters (``--set``), applied over the path's.
EXTRA: dict[str, object] = {}


def controller_overrides(law: DynamicsLaw) -> dict[str, object]:
    return {
        **EXTRA,
        "scheme": "dynamics",
        "dynamics.law": law.value,
        "task.mode": "free_slide",
        "task.hold_y": PATH_Y,
        "task.duration": SLIDE,
        "task.dwell_time": DWELL,
        "task.approach_time": APPROACH,
        "task.back_and_forth": True,
    }


def run(law: DynamicsLaw, offset: float, cycles: int, nominal: FiveBar, plant: FiveBar) -> Run:
    """One closed-loop run along the path."""
    rows: list[tuple[float, float, float, float, float, float]] = []
    t0 = time.perf_counter()
    status = ""
    with ClosedLoop(
        CONFIG,
        sim_overrides={"geometry_error.base_offset": [offset, 0.0]},
        controller_overrides=controller_overrides(law),
    ) as loop:
        for n in range(cycles):
            cycle = loop.step()
            if not cycle.commanding or cycle.command is None:
                continue
            st = loop.controller.state
            if st is None or not st.tip_desired or st.status.value == "fault":
                continue
            status = st.status.value + (f" ({st.message})" if st.message else "")
            q = np.array(cycle.truth.joint_angles)
            q2 = np.array([q[0], q[2]])
            qd = nominal.inverse(st.tip_desired)
            J = nominal.forward_jacobian(nominal.forward(q2))
            e_q2 = float(np.linalg.norm(J @ (q2 - np.array([qd[0], qd[2]]))))
            e_tip = math.hypot(cycle.truth.tip[0] - st.tip_desired[0], cycle.truth.tip[1] - st.tip_desired[1])
            c = np.array(cycle.truth.joint_torques)  # what the gears apply (after lag, dead zone, mesh)
            A = nominal.closure_jacobian(nominal.forward(q2))[ACT]
            A_p = plant.closure_jacobian(q)[ACT]
            f_par = float(np.linalg.norm((A_p - A).T @ c))
            f_cmd = float(np.linalg.norm((A_p - A).T @ np.array(cycle.command)))
            c_int = float(np.linalg.norm(internal_torques(A_p, c)))
            rows.append((n * loop.period, e_q2, e_tip, f_par, f_cmd, c_int))
    arr = np.array(rows)
    wall = time.perf_counter() - t0
    return Run(law, offset, arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], arr[:, 4], arr[:, 5], wall, status)


def cycle_cost(scheme: str, law: DynamicsLaw, cycles: int = 2000) -> float:
    """Median wall time of one ``ComplianceController.update`` [s] along the free path."""
    from finger_control.controller import ComplianceController
    from finger_control.controller_settings import ControllerSettings

    shared = load_params(CONFIG / "finger.yaml")
    params = {**shared, **load_params(CONFIG / "controller.yaml", node_name="compliance_controller")}
    params.update(controller_overrides(law))
    params["scheme"] = scheme
    settings = ControllerSettings.from_params(params)
    geometry = FiveBarGeometry.from_params(shared)
    ctl = ComplianceController(geometry, settings)
    finger = FiveBar(geometry)
    times = []
    for n in range(cycles):
        q = finger.inverse((-0.020 + 0.01 * math.sin(0.005 * n), PATH_Y))
        pots = (float(q[0]), float(q[2]), float(q[3]), float(q[4]))
        t0 = time.perf_counter()
        ctl.update(pots, None, None, n * 1e-3)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def path_analysis(nominal: FiveBar, plant: FiveBar, samples: int = 33) -> dict[str, np.ndarray]:
    """|S| and |A_p^T N| along the path (x from x_start to x_end at PATH_Y)."""
    exp = load_params(CONFIG / "finger.yaml")
    xs = np.linspace(float(exp["experiment.x_start"]), float(exp["experiment.x_end"]), samples)
    s_norm, leak, leak_c0, s_eig = [], [], [], []
    for x in xs:
        q = nominal.inverse((float(x), PATH_Y))
        A = nominal.closure_jacobian(q)[ACT]
        A_p = plant.closure_jacobian(plant.forward((q[0], q[2])))[ACT]
        S = actuation_error(A, A_p)
        s_norm.append(np.linalg.norm(S, 2))
        s_eig.append(np.linalg.eigvalsh(0.5 * (S + S.T)))
        L = prestress_leak(A, A_p)
        leak.append(np.linalg.norm(L, 2))
        leak_c0.append(L)
    return {
        "x": xs,
        "s_norm": np.array(s_norm),
        "s_eig": np.array(s_eig),
        "leak": np.array(leak),
        "leak_matrix": np.array(leak_c0),
    }


def stats(values: np.ndarray) -> tuple[float, float]:
    return float(np.sqrt(np.mean(values**2))), float(np.max(np.abs(values)))


def plot(paths: dict[float, dict[str, np.ndarray]], runs: list[Run], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    files = []
    fig, ax = plt.subplots(figsize=(7, 4))
    displaced = [(off, pa) for off, pa in paths.items() if off != 0.0]
    for (off, pa), ls in zip(displaced, ("-", "--", ":"), strict=False):
        x = pa["x"] * 1e3
        ax.plot(x, pa["s_norm"], "C0" + ls, label=f"|S| (eq 28), dx = {off * 1e3:+.2f} mm")
        ax.plot(x, pa["s_eig"][:, 0], "C2" + ls, lw=0.8, label=f"eig sym(S) min, dx = {off * 1e3:+.2f} mm")
        ax.plot(x, pa["s_eig"][:, 1], "C3" + ls, lw=0.8, label=f"eig sym(S) max, dx = {off * 1e3:+.2f} mm")
        ax.plot(x, pa["leak"], "C1" + ls, label=f"|A_p^T N| (prestress leak), dx = {off * 1e3:+.2f} mm")
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("tip x along the path (y = 80 mm) [mm]")
    ax.set_ylabel("[-]")
    ax.set_title("Right base joint displaced along x by 5 % of l1")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    files.append(out / "s_norm.png")
    fig.savefig(files[-1], dpi=100)
    plt.close(fig)

    offsets = [off for off in paths if off != 0.0]
    fig, axes = plt.subplots(3, len(offsets), figsize=(6 * len(offsets), 8), sharex=True, squeeze=False)
    for col, off in enumerate(offsets):
        for r in runs:
            if r.offset != off:
                continue
            axes[0, col].plot(r.t, r.e_q2 * 1e3, lw=0.7, label=f"{r.law.value} (eq {r.law.equation})")
            axes[1, col].plot(r.t, r.f_par * 1e3, lw=0.7, label=r.law.value)
            axes[2, col].plot(r.t, r.c_int * 1e3, lw=0.7, label=r.law.value)
        axes[0, col].set_title(f"base joint 3 displaced {off * 1e3:+.2f} mm in x", fontsize=10)
        axes[2, col].set_xlabel("time [s]")
    axes[0, 0].set_ylabel("|J (q2 - q2_d)| [mm]")
    axes[1, 0].set_ylabel("parasitic |dA^T c|, c applied [mN*m]")
    axes[2, 0].set_ylabel("internal |N_{A_p^T} c| [mN*m]")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Free-space path: standard (17, 18) against amended (29, 30) laws")
    fig.tight_layout()
    files.append(out / "tracking_parasitic.png")
    fig.savefig(files[-1], dpi=100)
    plt.close(fig)
    return files


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=3200, help="1 ms cycles per run (default 3200)")
    parser.add_argument(
        "--offsets", default="0.05,-0.05", help="base offsets along x as fractions of l1 (0.05,-0.05)"
    )
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "figures" / "dynamics")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=YAML",
        help="a controller parameter for every run, e.g. prestress=0.0 (repeatable)",
    )
    args = parser.parse_args()
    import yaml

    for item in args.set:
        name, _, value = item.partition("=")
        EXTRA[name.strip()] = yaml.safe_load(value)
    geometry = FiveBarGeometry.from_params_file(CONFIG / "finger.yaml")
    offsets = [float(v) * geometry.l1 for v in args.offsets.split(",") if v.strip()]
    nominal = FiveBar(geometry)
    plants = {0.0: nominal}
    for off in offsets:
        plants[off] = FiveBar(replace(geometry, base3=(geometry.base3[0] + off, geometry.base3[1])))
    ctl = load_params(CONFIG / "controller.yaml", node_name="compliance_controller")
    print(f"machine: {describe_machine()}")
    print(f"command: {' '.join(sys.argv)}")
    print(
        f"path: y = {PATH_Y * 1e3:g} mm, x_start..x_end of config/finger.yaml, {SLIDE:g} s per slide, "
        f"dwell {DWELL:g} s; prestress {float(ctl['prestress']):g} N*m; base offsets "
        f"{[round(o * 1e3, 3) for o in offsets]} mm ({args.offsets} l1) along x; statistics from cycle {SKIP}"
        + (f"; controller {EXTRA}" if EXTRA else "")
    )
    paths = {off: path_analysis(nominal, plant) for off, plant in plants.items()}
    for off, pa in paths.items():
        if off == 0.0:
            continue
        print(
            f"along the path, dx = {off * 1e3:+.2f} mm: "
            f"|S| {pa['s_norm'].min():.4f} .. {pa['s_norm'].max():.4f}, "
            f"eigenvalues of sym(S) {pa['s_eig'].min():+.4f} .. {pa['s_eig'].max():+.4f}, "
            f"|A_p^T N| {pa['leak'].min():.4f} .. {pa['leak'].max():.4f}"
        )
    runs: list[Run] = []
    for off, plant in plants.items():
        for law in DynamicsLaw:
            r = run(law, off, args.cycles, nominal, plant)
            runs.append(r)
            print(f"  {law.value}, offset {off * 1e3:.2f} mm: {r.t.size} cycles in {r.wall:.1f} s wall; "
                  f"last status {r.status}")
    header = (
        "| offset [mm] | law (eq) | e_q2 RMS / max [mm] | e_tip RMS / max [mm] | f_par RMS / max [mN*m] "
        "| f_cmd RMS / max [mN*m] | c_int RMS [mN*m] |"
    )
    print(header)
    print("|" + "---|" * 7)
    for r in runs:
        m = r.t >= SKIP * 1e-3
        eq, eqm = stats(r.e_q2[m])
        et, etm = stats(r.e_tip[m])
        fp, fpm = stats(r.f_par[m])
        fc, fcm = stats(r.f_cmd[m])
        ci, _ = stats(r.c_int[m])
        print(
            f"| {r.offset * 1e3:+.2f} | {r.law.value} ({r.law.equation}) | "
            f"{eq * 1e3:.3f} / {eqm * 1e3:.3f} | "
            f"{et * 1e3:.3f} / {etm * 1e3:.3f} | {fp * 1e3:.2f} / {fpm * 1e3:.2f} | "
            f"{fc * 1e3:.2f} / {fcm * 1e3:.2f} | {ci * 1e3:.1f} |"
        )
    costs = [f"joint_based {cycle_cost('joint_based', DynamicsLaw.AMENDED_PD) * 1e6:.0f}"]
    costs += [f"{law.value} {cycle_cost('dynamics', law) * 1e6:.0f}" for law in DynamicsLaw]
    print(f"controller update, median [us]: {', '.join(costs)}")
    for path in plot(paths, runs, args.out):
        print(f"figure: {path.relative_to(REPO) if path.is_relative_to(REPO) else path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
