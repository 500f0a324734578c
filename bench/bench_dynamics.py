"""Dynamics-based control with a misplaced drive unit (seed 001 section 8.4): S, parasitic torques, tracking.

Run: ``nice -n 19 .venv/bin/python bench/bench_dynamics.py [--cycles 3200] [--offset 0.05]
[--out docs/figures/dynamics]`` from the checkout (after ``make install``). ROS-free and
deterministic: ``finger_sim.closed_loop.ClosedLoop`` (simulator with backlash, friction, the
drives' lag and speed droop; driver core; the compliance controller with ``scheme: dynamics``)
stepped one 1 ms cycle at a time along a free-space tip path: ``task.mode free_slide`` at
``y = hold_y`` = 80 mm from x_start to x_end of config/finger.yaml (32 mm) in 0.4 s (peak
150 mm/s), back and forth, 0.2 s dwell at each end.

Two plants: the nominal one, and one whose right base joint (joint 3, the drive unit of the
right chain) is displaced by ``--offset`` x l1 along x (``geometry_error.base_offset``); the
controller keeps the nominal geometry. Along the path (kinematics only, the model's ``A``
against the plant's ``A_p`` at the same theta1, theta3):

* ``|S|``: the spectral norm of ``S = dA^T (A^T)^+`` (eq 28);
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
* ``f_par``: the parasitic generalised force ``|dA^T c|`` of the commanded torques, what the plant
  receives beyond what the model intends (``A_p^T c - A^T c``) [mN*m] (RMS and max);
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
    c_int: np.ndarray  # [N*m]
    wall: float
    status: str


def controller_overrides(law: DynamicsLaw) -> dict[str, object]:
    return {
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
    rows: list[tuple[float, float, float, float, float]] = []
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
            c = np.array(cycle.command)
            A = nominal.closure_jacobian(nominal.forward(q2))[ACT]
            A_p = plant.closure_jacobian(q)[ACT]
            f_par = float(np.linalg.norm((A_p - A).T @ c))
            c_int = float(np.linalg.norm(internal_torques(A_p, c)))
            rows.append((n * loop.period, e_q2, e_tip, f_par, c_int))
    arr = np.array(rows)
    wall = time.perf_counter() - t0
    return Run(law, offset, arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], arr[:, 4], wall, status)


def path_analysis(nominal: FiveBar, plant: FiveBar, samples: int = 33) -> dict[str, np.ndarray]:
    """|S| and |A_p^T N| along the path (x from x_start to x_end at PATH_Y)."""
    exp = load_params(CONFIG / "finger.yaml")
    xs = np.linspace(float(exp["experiment.x_start"]), float(exp["experiment.x_end"]), samples)
    s_norm, leak, leak_c0 = [], [], []
    for x in xs:
        q = nominal.inverse((float(x), PATH_Y))
        A = nominal.closure_jacobian(q)[ACT]
        A_p = plant.closure_jacobian(plant.forward((q[0], q[2])))[ACT]
        s_norm.append(np.linalg.norm(actuation_error(A, A_p), 2))
        L = prestress_leak(A, A_p)
        leak.append(np.linalg.norm(L, 2))
        leak_c0.append(L)
    return {"x": xs, "s_norm": np.array(s_norm), "leak": np.array(leak), "leak_matrix": np.array(leak_c0)}


def stats(values: np.ndarray) -> tuple[float, float]:
    return float(np.sqrt(np.mean(values**2))), float(np.max(np.abs(values)))


def plot(paths: dict[str, np.ndarray], runs: list[Run], offset: float, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    files = []
    fig, ax = plt.subplots(figsize=(7, 3.6))
    ax.plot(paths["x"] * 1e3, paths["s_norm"], label="|S| = |dA^T (A^T)^+| (eq 28)")
    ax.plot(paths["x"] * 1e3, paths["leak"], label="|A_p^T N_{A^T}| (prestress leak, eq 27)")
    ax.set_xlabel("tip x along the path (y = 80 mm) [mm]")
    ax.set_ylabel("spectral norm [-]")
    ax.set_title(f"Right base joint displaced by {offset * 1e3:.2f} mm (5 % of l1) along x")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    files.append(out / "s_norm.png")
    fig.savefig(files[-1], dpi=100)
    plt.close(fig)

    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for r in runs:
        if r.offset == 0.0:
            continue
        axes[0].plot(r.t, r.e_q2 * 1e3, lw=0.7, label=f"{r.law.value} (eq {r.law.equation})")
        axes[1].plot(r.t, r.f_par * 1e3, lw=0.7, label=r.law.value)
        axes[2].plot(r.t, r.c_int * 1e3, lw=0.7, label=r.law.value)
    axes[0].set_ylabel("|J (q2 - q2_d)| [mm]")
    axes[1].set_ylabel("parasitic |dA^T c| [mN*m]")
    axes[2].set_ylabel("internal |N_{A_p^T} c| [mN*m]")
    axes[2].set_xlabel("time [s]")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Free-space path, base joint 3 displaced {offset * 1e3:.2f} mm: standard vs amended laws")
    fig.tight_layout()
    files.append(out / "tracking_parasitic.png")
    fig.savefig(files[-1], dpi=100)
    plt.close(fig)
    return files


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=3200, help="1 ms cycles per run (default 3200)")
    parser.add_argument("--offset", type=float, default=0.05, help="base offset as a fraction of l1 (0.05)")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "figures" / "dynamics")
    args = parser.parse_args()
    geometry = FiveBarGeometry.from_params_file(CONFIG / "finger.yaml")
    offset = args.offset * geometry.l1
    nominal = FiveBar(geometry)
    displaced = FiveBar(replace(geometry, base3=(geometry.base3[0] + offset, geometry.base3[1])))
    ctl = load_params(CONFIG / "controller.yaml", node_name="compliance_controller")
    print(f"machine: {describe_machine()}")
    print(f"command: {' '.join(sys.argv)}")
    print(
        f"path: y = {PATH_Y * 1e3:g} mm, x_start..x_end of config/finger.yaml, {SLIDE:g} s per slide, "
        f"dwell {DWELL:g} s; prestress {float(ctl['prestress']):g} N*m; base offset {offset * 1e3:.3f} mm "
        f"({args.offset:g} l1) along x; statistics from cycle {SKIP}"
    )
    paths = path_analysis(nominal, displaced)
    print(
        f"along the path: |S| {paths['s_norm'].min():.4f} .. {paths['s_norm'].max():.4f}, "
        f"|A_p^T N| {paths['leak'].min():.4f} .. {paths['leak'].max():.4f}"
    )
    runs: list[Run] = []
    for off in (0.0, offset):
        plant = displaced if off else nominal
        for law in DynamicsLaw:
            r = run(law, off, args.cycles, nominal, plant)
            runs.append(r)
            print(f"  {law.value}, offset {off * 1e3:.2f} mm: {r.t.size} cycles in {r.wall:.1f} s wall; "
                  f"last status {r.status}")
    header = (
        "| offset [mm] | law (eq) | e_q2 RMS / max [mm] | e_tip RMS / max [mm] | f_par RMS / max [mN*m] "
        "| c_int RMS [mN*m] |"
    )
    print(header)
    print("|" + "---|" * 6)
    for r in runs:
        m = r.t >= SKIP * 1e-3
        eq, eqm = stats(r.e_q2[m])
        et, etm = stats(r.e_tip[m])
        fp, fpm = stats(r.f_par[m])
        ci, _ = stats(r.c_int[m])
        print(
            f"| {r.offset * 1e3:.2f} | {r.law.value} ({r.law.equation}) | {eq * 1e3:.3f} / {eqm * 1e3:.3f} | "
            f"{et * 1e3:.3f} / {etm * 1e3:.3f} | {fp * 1e3:.2f} / {fpm * 1e3:.2f} | {ci * 1e3:.1f} |"
        )
    for path in plot(paths, runs, offset, args.out):
        print(f"figure: {path.relative_to(REPO) if path.is_relative_to(REPO) else path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
