"""Prestress and load distribution, measured on the wall experiment with the gears' backlash on.

Run: ``.venv/bin/python bench/bench_prestress.py [--backlash RAD] [--out docs/figures/prestress]``
from the checkout. ROS-free: the lock-step loop of ``test/finger_sim/lockstep_loop.py``
(simulator with backlash, gear friction and compliance, driver core, pure controller;
deterministic), one wall experiment per case (approach, dwell pressing at
``force.target``, one slide from ``x_start`` to ``x_end``, dwell) with the settings of
config/controller.yaml except what the case changes:

* prestress 0 against ``prestress`` of config/controller.yaml (seed 001 eqs 14-16, section 7.3);
* ``load_distribution.weights`` (section 7.2, eq 12): equal, and heavier on some drives,
  with and without the prestress.

Printed, per case: during the slide, the tip's x error against the desired x (RMS, max) and
the contact force along y (RMS and max deviation from the target; ripple: RMS about its own
mean); over the task after the ramp-in, per joint (1, 3, 4, 5), the sign changes of the
commanded torque and of the torque the gear mesh passes to the joint, the fraction of time
each is on its minority sign (the gear: or inside the backlash gap, |torque| < 1e-6 N*m),
the time the gear torque is inside the gap alone, and the peak and RMS |commanded torque|.
The ground truth is matched to the controller's cycles by the offset that best fits the
controller's own tip estimate to it.

Figures (PNG, in ``--out``): ``torque_sign_history.png`` (commanded and gear torques of the
four drives without and with prestress, like seed 001's Fig 5), ``ripple.png`` (x error, its
ripple and the contact force along the slide, without and with prestress), ``peak_torque.png`` (peak
torque per drive for each weighting).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "bench"))
sys.path.insert(0, str(REPO / "test" / "finger_sim"))
for _package in ("finger_control", "finger_driver", "finger_sim"):  # the checkout, not a stale install
    sys.path.insert(0, str(REPO / "src" / _package))
from lockstep_loop import run_lockstep  # type: ignore[import-not-found]  # noqa: E402

from finger_control.controller import ComplianceController  # noqa: E402
from finger_control.hybrid_task import TaskPhase  # noqa: E402
from finger_control.params_file import load_params  # noqa: E402
from machine import describe_machine  # noqa: E402

CONFIG = REPO / "config"
JOINTS = ("1", "3", "4", "5")
#: A gear torque below this is inside the backlash gap [N*m].
GAP = 1e-6
#: Task timing of every case [s] (slide at the speed of config/controller.yaml).
APPROACH, DWELL = 1.5, 0.8
#: Ripple: the deviation from the centred moving mean over this many cycles (50 ms at 1 kHz).
RIPPLE_WINDOW = 50
#: Wall-clock safety nets of the driver and the bridge, widened: in lock step the physics waits for
#: every answer, but a host thread starved on a loaded machine (nice 19 under other jobs) tripped the
#: 50 ms feedback/command timeouts and took the drives off mid-run [s].
TIMEOUTS = {"command_timeout": 1.0, "feedback_timeout": 1.0, "can.watchdog_timeout": 1.0}
#: Runs of a case whose drives went off (the lock-step host starved on a loaded machine) are repeated.
ATTEMPTS = 3


@dataclass
class Record:
    """What one case recorded, per controller cycle."""

    t: list[float] = field(default_factory=list)
    tau: list[list[float]] = field(default_factory=list)
    desired_x: list[float] = field(default_factory=list)
    estimate: list[tuple[float, float]] = field(default_factory=list)
    phase: list[str] = field(default_factory=list)

    def __call__(self, t: float, controller: ComplianceController, tau: list[float]) -> None:
        st = controller.state
        if st is None:
            return
        self.t.append(t)
        self.tau.append(tau)
        self.desired_x.append(st.tip_desired[0])
        self.estimate.append(st.tip)
        self.phase.append(st.phase.value)


@dataclass(frozen=True)
class Case:
    """One run: its label and the controller parameters it changes."""

    label: str
    prestress: float
    weights: tuple[float, float, float, float]


@dataclass(frozen=True)
class Result:
    """One run's series (aligned per controller cycle) and figures."""

    case: Case
    t: np.ndarray  # [s] controller time
    tau: np.ndarray  # (n, 4) commanded [N*m]
    gear: np.ndarray  # (n, 4) gear mesh torque at the joint [N*m]
    x_err: np.ndarray  # (n,) true tip x - desired x [m]
    force: np.ndarray  # (n,) contact force along +y [N]
    slide: np.ndarray  # (n,) bool: slide phase
    task: np.ndarray  # (n,) bool: after the ramp-in
    offset: int  # cycles between the controller's record and the ground truth


def sign_stats(series: np.ndarray, gap: float = 0.0) -> tuple[int, float, float]:
    """Sign changes of ``series`` (values within ``gap`` of 0 keep the last sign), the
    fraction of samples not on its majority sign (inside the gap counted as not) and the
    fraction inside the gap (``|v| <= gap``)."""
    signs = np.where(series > gap, 1, np.where(series < -gap, -1, 0))
    nonzero = signs[signs != 0]
    changes = int(np.count_nonzero(np.diff(nonzero))) if nonzero.size else 0
    major = 1 if np.count_nonzero(signs > 0) >= np.count_nonzero(signs < 0) else -1
    n = max(1, series.size)
    return changes, float(np.count_nonzero(signs != major)) / n, float(np.count_nonzero(signs == 0)) / n


def run_case(case: Case, backlash: float, ramp_time: float, seed: int) -> tuple[Result, float]:
    """One lock-step wall experiment with the plant's noise ``seed``; the result and its wall time [s]."""
    shared = load_params(CONFIG / "finger.yaml")
    ctl_params = load_params(CONFIG / "controller.yaml", node_name="compliance_controller")
    speed = float(ctl_params["task.speed"])
    slide = abs(float(shared["experiment.x_end"]) - float(shared["experiment.x_start"])) / speed
    total = APPROACH + 2.0 * DWELL + slide
    driver = load_params([CONFIG / "hardware.yaml", CONFIG / "driver.yaml"], node_name="actuator_driver")
    period = 1.0 / float(driver["can.cycle_rate"])
    cycles = math.ceil(total / period)
    sim = {"actuator_model.backlash": [backlash] * 4, "seed": seed, **TIMEOUTS}
    controller = {
        "prestress": case.prestress,
        "load_distribution.weights": list(case.weights),
        "task.mode": "wall_slide",
        "task.back_and_forth": False,
        "task.approach_time": APPROACH,
        "task.dwell_time": DWELL,
        "task.duration": 0.0,
    }
    t0 = time.monotonic()
    for attempt in range(1, ATTEMPTS + 1):
        record = Record()
        truth = run_lockstep(cycles, overrides=sim, controller_overrides=controller, on_command=record)
        t = np.array(record.t)
        if t.size >= cycles - 2 and bool(np.all(np.diff(t) > 0.0)):
            break
        # The driver core's wall-clock checks took the drives off (a starved host): run again.
        print(f"    {case.label}, seed {seed}: the drives went off after {t.size} commands "
              f"(attempt {attempt} of {ATTEMPTS})")
    else:
        raise RuntimeError(f"{case.label}, seed {seed}: the drives went off in {ATTEMPTS} attempts")
    wall = time.monotonic() - t0
    n = min(len(record.t), len(truth))
    est = np.array(record.estimate[:n])
    tips = np.array([g.tip for g in truth])
    # The ground truth index matching each controller cycle: the offset that best fits the estimate.
    best, offset = math.inf, 0
    for k in range(-5, 6):
        lo, hi = max(0, -k), min(n, len(truth) - k)
        d = float(np.mean(np.sum((tips[lo + k : hi + k] - est[lo:hi]) ** 2, axis=1)))
        if d < best:
            best, offset = d, k
    lo, hi = max(0, -offset), min(n, len(truth) - offset)
    idx = np.arange(lo, hi)
    gt = [truth[i + offset] for i in idx]
    t = np.array(record.t)[idx]
    return (
        Result(
            case,
            t,
            np.array(record.tau)[idx],
            np.array([g.joint_torques for g in gt]),
            np.array([g.tip[0] for g in gt]) - np.array(record.desired_x)[idx],
            np.array([g.contact_wrench[1] for g in gt]),
            np.array([record.phase[i] == TaskPhase.SLIDE.value for i in idx]),
            t > ramp_time,
            offset,
        ),
        wall,
    )


def rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(v**2))) if v.size else math.nan


def peak_abs(v: np.ndarray) -> float:
    return float(np.max(np.abs(v))) if v.size else math.nan


def ripple(v: np.ndarray, window: int = RIPPLE_WINDOW) -> np.ndarray:
    """``v`` minus its centred moving mean over ``window`` samples (the ends: the shorter window)."""
    if v.size == 0:
        return v
    kernel = np.ones(min(window, v.size))
    mean = np.convolve(v, kernel, mode="same") / np.convolve(np.ones_like(v), kernel, mode="same")
    return np.asarray(v - mean)


def _metrics(r: Result, force_target: float) -> dict[str, np.ndarray]:
    """The figures of one run (scalars, or per joint)."""
    s = r.slide
    xe, fe = r.x_err[s], r.force[s] - force_target
    xr, fr = ripple(xe), ripple(r.force[s])
    cmd = np.array([sign_stats(r.tau[r.task, j]) for j in range(4)])
    gear = np.array([sign_stats(r.gear[r.task, j], GAP) for j in range(4)])
    return {
        "x": np.array([rms(xe) * 1e6, peak_abs(xe) * 1e6]),
        "xr": np.array([rms(xr) * 1e6, peak_abs(xr) * 1e6]),
        "f": np.array([rms(fe), peak_abs(fe)]),
        "fr": np.array([rms(fr), peak_abs(fr)]),
        "cmd_n": cmd[:, 0],
        "cmd_t": 100.0 * cmd[:, 1],
        "gear_n": gear[:, 0],
        "gear_t": 100.0 * gear[:, 1],
        "gear_gap": 100.0 * gear[:, 2],
        "rms_cmd": np.sqrt(np.mean(r.tau[r.task] ** 2, axis=0)),
        "peak": np.max(np.abs(r.tau[r.task]), axis=0),
    }


def tables(runs: list[list[Result]], force_target: float) -> list[str]:
    """The two printed tables (markdown), each cell the mean over the seeds of a case
    (``[lo-hi]``: the range over the seeds); peaks: the largest over the seeds."""

    def cell(values: np.ndarray, fmt: str) -> str:
        mean = f"{np.mean(values):{fmt}}"
        return mean if values.size == 1 else f"{mean} [{np.min(values):{fmt}}-{np.max(values):{fmt}}]"

    lines = [
        "| case | x error RMS [um] | x error max [um] | x ripple RMS / max [um] | force error RMS [N] "
        "| force error max [N] | force ripple RMS / max [N] |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    table2 = [
        "",
        "| case | sign changes, commanded (1, 3, 4, 5) | off-sign time, commanded [%] "
        "| sign changes, gear | off-sign or in-gap time, gear [%] | in-gap time, gear [%] "
        "| peak abs commanded [N*m] | RMS commanded [N*m] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for results in runs:
        m = [_metrics(r, force_target) for r in results]

        def col(key: str, i: int) -> np.ndarray:
            return np.array([x[key][i] for x in m])  # noqa: B023

        def joints(key: str, fmt: str) -> str:
            return ", ".join(f"{np.mean(col(key, j)):{fmt}}" for j in range(4))

        label = results[0].case.label
        lines.append(
            f"| {label} | {cell(col('x', 0), '.0f')} | {cell(col('x', 1), '.0f')} "
            f"| {np.mean(col('xr', 0)):.1f} / {np.mean(col('xr', 1)):.1f} "
            f"| {cell(col('f', 0), '.3f')} | {cell(col('f', 1), '.3f')} "
            f"| {np.mean(col('fr', 0)):.3f} / {np.mean(col('fr', 1)):.3f} |"
        )
        peak = ", ".join(f"{np.max(col('peak', j)):.3f}" for j in range(4))
        table2.append(
            f"| {label} | {joints('cmd_n', '.0f')} | {joints('cmd_t', '.1f')} "
            f"| {joints('gear_n', '.1f')} | {joints('gear_t', '.1f')} | {joints('gear_gap', '.1f')} "
            f"| {peak} | {joints('rms_cmd', '.3f')} |"
        )
    return lines + table2


def plot(results: list[Result], out: Path, force_target: float) -> list[Path]:
    """The three figures; their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    pair = [r for r in results if r.case.weights == (1.0, 1.0, 1.0, 1.0)][:3]
    colours = ("tab:gray", "tab:blue", "tab:red")[: len(pair)]
    fig, axes = plt.subplots(4, 2, figsize=(11, 9), sharex=True)
    for r, colour in zip(pair, colours, strict=True):
        for j in range(4):
            for col, series in ((0, r.tau), (1, r.gear)):
                ax = axes[j][col]
                ax.plot(r.t, series[:, j], color=colour, lw=0.8, label=r.case.label)
                ax.axhline(0.0, color="k", lw=0.5)
                ax.set_ylabel(f"joint {JOINTS[j]} [N*m]")
    for col, title in enumerate(("commanded torque", "gear mesh torque at the joint")):
        axes[0][col].set_title(title)
        axes[3][col].set_xlabel("t [s]")
        s = pair[-1].slide
        if s.any():
            for j in range(4):
                axes[j][col].axvspan(pair[-1].t[s][0], pair[-1].t[s][-1], color="tab:orange", alpha=0.1)
    axes[0][0].legend(fontsize=8, loc="upper right")
    fig.suptitle("Torque sign history on the wall experiment (backlash on; shaded: slide)")
    fig.tight_layout()
    paths.append(out / "torque_sign_history.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    for r, colour in zip(pair, colours, strict=True):
        s = r.slide
        ts = r.t[s] - r.t[s][0]
        axes[0].plot(ts, r.x_err[s] * 1e6, color=colour, lw=0.8, label=r.case.label)
        axes[1].plot(ts, ripple(r.x_err[s]) * 1e6, color=colour, lw=0.6, label=r.case.label)
        axes[2].plot(ts, r.force[s], color=colour, lw=0.6, label=r.case.label)
    axes[2].axhline(force_target, color="k", lw=0.5, ls="--")
    axes[0].set_ylabel("tip x - desired x [um]")
    axes[1].set_ylabel(f"x ripple (- {RIPPLE_WINDOW} ms mean) [um]")
    axes[2].set_ylabel("contact force y [N]")
    axes[2].set_xlabel("time into the slide [s]")
    axes[0].legend(fontsize=8)
    fig.suptitle("Position and force along the slide (backlash on)")
    fig.tight_layout()
    paths.append(out / "ripple.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 4))
    width = 0.8 / len(results)
    for i, r in enumerate(results):
        peak = np.max(np.abs(r.tau[r.task]), axis=0)
        ax.bar(np.arange(4) + (i - (len(results) - 1) / 2) * width, peak, width, label=r.case.label)
    ax.set_xticks(range(4), [f"joint {j}" for j in JOINTS])
    ax.set_ylabel("peak |commanded torque| [N*m]")
    ax.legend(fontsize=7)
    ax.set_title("Peak torque per drive by load weighting (seed 001 section 7.2)")
    fig.tight_layout()
    paths.append(out / "peak_torque.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sim = load_params(CONFIG / "sim.yaml", node_name="sim")
    parser.add_argument(
        "--backlash",
        type=float,
        default=float(sim["actuator_model.backlash"][0]),
        help="[rad] total gear backlash of every drive (default: config/sim.yaml)",
    )
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "figures" / "prestress")
    parser.add_argument(
        "--seeds", type=int, default=2, help="runs per case, plant noise seeds 1..N (default 2)"
    )
    args = parser.parse_args()
    ctl = load_params(CONFIG / "controller.yaml", node_name="compliance_controller")
    prestress = float(ctl["prestress"])
    ramp_time = float(ctl["stiffness.ramp_time"])
    force_target = float(load_params(CONFIG / "finger.yaml")["experiment.force"])
    equal = (1.0, 1.0, 1.0, 1.0)
    cases = [
        Case("no prestress", 0.0, equal),
        Case(f"prestress {prestress:g} N*m", prestress, equal),
        Case("prestress 0.1 N*m", 0.1, equal),
        Case("no prestress, w=(1,1,4,4)", 0.0, (1.0, 1.0, 4.0, 4.0)),
        Case("no prestress, w=(4,1,1,1)", 0.0, (4.0, 1.0, 1.0, 1.0)),
        Case(f"prestress {prestress:g}, w=(1,1,4,4)", prestress, (1.0, 1.0, 4.0, 4.0)),
        Case(f"prestress {prestress:g}, w=(4,1,1,1)", prestress, (4.0, 1.0, 1.0, 1.0)),
    ]
    print(f"machine: {describe_machine()}")
    print(f"command: {' '.join(sys.argv)}")
    print(
        f"backlash {args.backlash:g} rad per gear, force target {force_target:g} N, "
        f"approach {APPROACH:g} s, dwell {DWELL:g} s, slide at task.speed {float(ctl['task.speed']):g} m/s"
    )
    runs = []
    for case in cases:
        results = []
        for seed in range(1, args.seeds + 1):
            result, wall = run_case(case, args.backlash, ramp_time, seed)
            print(f"  {case.label}, seed {seed}: {result.t.size} cycles ({int(result.slide.sum())} sliding) "
                  f"in {wall:.1f} s wall (truth offset {result.offset})")
            results.append(result)
        runs.append(results)
    print(f"means over seeds 1-{args.seeds} ([lo-hi]: their range):")
    for line in tables(runs, force_target):
        print(line)
    for path in plot([r[0] for r in runs], args.out, force_target):
        print(f"figure: {path.relative_to(REPO) if path.is_relative_to(REPO) else path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
