"""``finger-experiment``: the paper's wall experiment on the full stack (seed 000 section 5).

Runs ``finger-stack`` (:mod:`finger_sim.stack`) in the deterministic lock-step mode,
one-process layout, once per case and speed: K = diag(5000, 500) N/m, 3 N along y
from 6 mm of commanded penetration (eq 41), sliding along x from x_start to x_end and
back (both directions in one run):

* ``joint``: joint-based, with the ``T_phi . H`` preload correction of eq 34 (Fig 7);
* ``joint_no_th``: joint-based without it (Fig 6);
* ``operational``: the former scheme (eqs 1-3);
* ``force_feedback``: joint-based with T_phi . H plus the closed-loop force
  correction (controller ``force.feedback_gain``) from the F/T sensor;

each at 20 mm/s and 5 mm/s. Then the force breakdown at 20 mm/s (``joint`` with one
source switched off per run: gear efficiency 1, controller joint damping 0, motor
speed droop 0), and the realised stiffness measured on the stack by small tip forces
through ``/sim/external_wrench`` (:func:`finger_sim.experiment_analysis.probe_stiffness`),
in ``hold`` mode mid-slide: at a free pose 8 mm short of the wall and pressing it (the
target 6 mm inside; the controller plans a hold point unloaded, so there its synthesis has
no T_phi . H correction in either joint-based case).

Writes into ``--output`` (default ``runs/experiment_<time>``): one run folder per
run (``finger-stack``'s: params, logs, bag), ``results.md`` (the table, printed too),
``results.json`` and the figures (``fig6_force_no_th.png``, ``fig7_force_th.png``,
``fig8_preload_term.png``, ``fig9_position.png``, ``force_operational.png``,
``force_feedback.png``). ``--quick``: 20 mm/s, the ``joint`` and ``operational``
cases, one probe pose (for tests). Exit status 0 when every run produced its
figures of merit, 1 otherwise, 2 for bad options.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from finger_control.domain_claim import run_on_own_domain
from finger_control.hybrid_task import TaskMode, TaskSettings
from finger_control.kinematics import FiveBar, FiveBarGeometry
from finger_control.params_file import default_config_dir, load_params
from finger_control.ros_env import ensure_local_ros_env
from finger_control.stiffness import preload_term
from finger_sim.experiment_analysis import (
    ForceStats,
    PositionStats,
    Probe,
    SlideWindow,
    desired_x,
    force_stats,
    position_stats,
    probe_schedule,
    probe_stiffness,
    slide_windows,
    task_end,
    task_origin,
    window_mean,
)
from finger_sim.run_check import RunCheckConfig
from finger_sim.stack import CONFIG_FILES, StackOptions, lockstep_wall_bound, run_stack

CONTROLLER = "compliance_controller"
SPEEDS = (0.020, 0.005)  # [m/s]
#: [m/(N*s)] force correction of the force_feedback case: K_yy * gain = 5 1/s (0.2 s time constant).
FEEDBACK_GAIN = 0.01
PROBE_DWELL = 0.8  # [s] per probe
#: [s] a slide run goes on this long after the task's end on the stack monitor's clock (the
#: controller starts its task up to ~0.5 s before the first command the monitor sees).
END_MARGIN = 1.0
#: [m] RMS of x against the fitted task beyond which a record counts as incomplete (a good fit: 0.1 mm).
MAX_MISFIT = 0.001
PROBE_SETTLE = 0.4  # [s] skipped at each probe's start
#: [N] probe forces (x, y) per pose. Pressing the wall, a y probe moves the tip only F / (K_yy + k_wall)
#: (25 um at 0.5 N): 2 N there (the contact force swings 1-5 N, the tip stays on the wall).
PROBE_FORCE = {"free": (0.5, 0.5), "wall": (0.5, 2.0)}
FREE_GAP = 0.008  # [m] the free pose: this far short of the wall
CONTACT_PENETRATION = 0.006  # [m] pressing: the hold target this far inside the wall (3 N at 500 N/m)


@dataclass(frozen=True)
class Case:
    """A controller configuration of the experiment.

    Attributes:
        key: short name (file names, table).
        title: what it is.
        scheme: ``joint_based`` or ``operational``.
        preload_correction: the T_phi . H term of eq 34.
        feedback_gain: ``force.feedback_gain`` [m/(N*s)].
    """

    key: str
    title: str
    scheme: str
    preload_correction: bool
    feedback_gain: float = 0.0


CASES = (
    Case("joint", "joint-based, with T_phi.H (Fig 7)", "joint_based", True),
    Case("joint_no_th", "joint-based, without T_phi.H (Fig 6)", "joint_based", False),
    Case("operational", "operational (former, eqs 1-3)", "operational", True),
    Case("force_feedback", "joint-based, T_phi.H, F/T force feedback", "joint_based", True, FEEDBACK_GAIN),
)


@dataclass(frozen=True)
class Source:
    """A force-error source switched off for the breakdown: ``(node, param, value)`` overrides."""

    key: str
    title: str
    sets: tuple[tuple[str, str, Any], ...]


SOURCES = (
    Source("efficiency", "gear efficiency 1 (sim)", (("sim", "actuator_model.efficiency", [1.0] * 4),)),
    Source("damping", "controller joint damping 0", ((CONTROLLER, "damping", [0.0] * 4),)),
    Source("droop", "motor speed droop 0 (sim)", (("sim", "actuator_model.speed_droop", [0.0] * 4),)),
)


@dataclass(frozen=True)
class SlideResult:
    """Figures of merit of one direction of one slide run.

    Attributes:
        case, speed [m/s], direction (+1 / -1), source (breakdown: the source off, else "").
        force: F/T |F_y| - 3 N along the slide.
        truth: the same from the simulator's contact force.
        x_error: tip x (true) minus the task's desired x.
        preload: mean T_phi . H (xx, xy, yy) [N/m] along the slide.
        rest: mean F/T |F_y| - 3 N [N] at rest, over the dwell's second half before the slide.
    """

    case: str
    speed: float
    direction: int
    source: str
    force: ForceStats
    truth: ForceStats
    x_error: PositionStats
    preload: tuple[float, float, float]
    rest: float = 0.0


@dataclass(frozen=True)
class StiffnessResult:
    """The realised stiffness measured on the stack at one pose.

    Attributes:
        case, pose (``free`` / ``wall``).
        measured: K (2, 2) [N/m] from the probes.
        reported: the controller's eq 34 K (2, 2) [N/m] at rest (``~/stiffness``).
        desired: the desired K (2, 2) [N/m].
    """

    case: str
    pose: str
    measured: list[list[float]]
    reported: list[list[float]]
    desired: list[list[float]]


@dataclass
class Outcome:
    """Everything measured (``results.json``)."""

    slides: list[SlideResult] = field(default_factory=list)
    stiffness: list[StiffnessResult] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    breakdown_notes: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0


@dataclass(frozen=True)
class Setup:
    """What every run shares."""

    output: Path
    config_dir: Path
    shared: dict[str, Any]
    controller: dict[str, Any]
    domain_id: int
    cycle_rate: float
    ft_rate: float
    recorded: tuple[str, ...] = ()
    wall_stiffness: float = 20000.0

    @property
    def target(self) -> float:
        """[N] the force target (experiment.force)."""
        return float(self.shared["experiment.force"])

    def task(self, **changes: Any) -> TaskSettings:
        """The controller's task settings (config) with ``changes``."""
        p = {**self.shared, **self.controller}
        base = TaskSettings(
            mode=TaskMode(p.get("task.mode", "wall_slide")),
            wall_y=float(p["experiment.wall_y"]),
            x_start=float(p["experiment.x_start"]),
            x_end=float(p["experiment.x_end"]),
            speed=float(p.get("task.speed", 0.01)),
            duration=float(p.get("task.duration", 0.0)),
            approach_time=float(p.get("task.approach_time", 2.0)),
            dwell_time=float(p.get("task.dwell_time", 1.0)),
            back_and_forth=True,
        )
        return replace(base, **changes)


def _task_sets(task: TaskSettings) -> list[tuple[str, str, Any]]:
    return [
        (CONTROLLER, "task.mode", task.mode.value),
        (CONTROLLER, "task.speed", task.speed),
        (CONTROLLER, "task.duration", 0.0),
        (CONTROLLER, "task.back_and_forth", True),
        (CONTROLLER, "task.hold_x", task.hold_x),
        (CONTROLLER, "task.hold_y", task.hold_y),
    ]


def run_checked(setup: Setup, name: str, attempt: Any, tries: int = 2) -> Any:
    """``attempt(name)`` (a run and its analysis), once more under ``name_retry`` when
    its bag misses part of the task (ValueError): a late recorder is the machine's
    load, not the stack's behaviour. The last error propagates."""
    for i in range(tries):
        try:
            return attempt(name if i == 0 else f"{name}_retry{i}")
        except ValueError as err:
            if i == tries - 1:
                raise
            print(f"finger-experiment: {name}: {err}; running it again")
    raise AssertionError("unreachable")


def run_once(
    setup: Setup,
    name: str,
    case: Case,
    task: TaskSettings,
    *,
    end: float,
    sets: Sequence[tuple[str, str, Any]] = (),
    probes: Sequence[Probe] = (),
) -> Path:
    """One lock-step run of the stack; returns its bag folder."""
    out = setup.output / name
    all_sets = [*_task_sets(task), (CONTROLLER, "force.feedback_gain", case.feedback_gain), *sets]
    if probes:
        all_sets.append(("record", "topics", [*setup.recorded, PROBE_TOPIC]))
    options = StackOptions(
        duration=lockstep_wall_bound(end),
        output=out,
        config_dir=setup.config_dir,
        cycle_rate=setup.cycle_rate,
        ft_rate=setup.ft_rate,
        scheme=case.scheme,
        preload_correction=case.preload_correction,
        record=True,
        domain_id=setup.domain_id,
        lockstep=True,
        check=RunCheckConfig(target=setup.target),
        sets=tuple(all_sets),
        probes=tuple((p.t, p.fx, p.fy) for p in probes),
        end_time=end,
        progress_period=0.0,
        figures=False,
    )
    print(f"finger-experiment: run {name} ({case.title}, task {task.mode.value}"
          + (f" at {task.speed * 1e3:g} mm/s" if task.mode is TaskMode.WALL_SLIDE else "") + ")", flush=True)
    run_stack(options)
    verdict = out / "verdict.txt"
    text = verdict.read_text(encoding="utf-8") if verdict.is_file() else ""
    if "wall-time bound" in text:  # cut short: the bag does not hold the whole task
        # ValueError: run_checked runs it once more, as for any bag missing part of the task
        # (a CI run had one stack hang at start-up; its retry is printed with this reason).
        raise ValueError(text.strip().splitlines()[-1])
    return out / "bag"


@dataclass(frozen=True)
class Signals:
    """A bag's signals on the task clock (t = 0 at the first torque command) [s]."""

    ft: tuple[np.ndarray, np.ndarray]
    truth: tuple[np.ndarray, np.ndarray]
    tip: tuple[np.ndarray, np.ndarray]
    torques: tuple[np.ndarray, np.ndarray]
    stiffness: tuple[np.ndarray, np.ndarray]
    probe: tuple[np.ndarray, np.ndarray] = (np.zeros(0), np.zeros((0, 2)))


PROBE_TOPIC = "/sim/external_wrench"
LOCKSTEP_ORIGIN = 0.0
"""[s] simulated time of the first enabled command in lock step (the plant's clock starts there)."""
STAMPED = {"/ft_sensor/wrench": "ft", "/sim/contact_wrench": "truth", "/sim/tip": "tip", PROBE_TOPIC: "probe"}
UNSTAMPED = {"/finger/effort_command": "torques", "/compliance_controller/stiffness": "stiffness"}


def read_signals(bag: Path, origin: float | None = None) -> Signals:
    """The signals the figures of merit need, on simulated time.

    The stamped topics carry their sample's simulated time (header stamps); the
    unstamped ones (torque commands, the controller's stiffness) get theirs by
    interpolating their receive time against the receive times and stamps of
    ``/sim/tip`` (in lock step the bag's receive time is the wall clock, which runs
    at a varying rate against simulated time).

    Args:
        bag: the bag folder.
        origin: [s of simulated time] t = 0 of the result; in lock step
            ``LOCKSTEP_ORIGIN`` (the plant's clock starts at the first enabled
            command: exact). ``None``: the first recorded torque command (its receive
            time mapped to simulated time: only as good as the recorder kept up).

    Raises:
        BagError: unreadable bag; ValueError: no torque command or no /sim/tip in it.
    """
    from finger_sim.bags.series import iter_decoded

    names = (*STAMPED.values(), *UNSTAMPED.values())
    rows: dict[str, list[tuple[float, list[float]]]] = {k: [] for k in names}
    clock: list[tuple[float, float]] = []  # (receive [s], stamp [s]) of /sim/tip
    for item in iter_decoded(bag, [*STAMPED, *UNSTAMPED]):
        received = item.t_ns * 1e-9
        msg = item.msg
        if item.topic in STAMPED:
            stamp = float(msg.header.stamp.sec) + 1e-9 * float(msg.header.stamp.nanosec)
            if item.topic == "/sim/tip":
                clock.append((received, stamp))
                values = [float(msg.point.x), float(msg.point.y)]
            else:
                values = [float(msg.wrench.force.x), float(msg.wrench.force.y)]
            rows[STAMPED[item.topic]].append((stamp, values))
        else:
            rows[UNSTAMPED[item.topic]].append((received, [float(v) for v in msg.data]))
    if not clock or not rows["torques"]:
        raise ValueError(f"{bag}: no /sim/tip or no torque command recorded")
    c = np.array(clock)
    for key in UNSTAMPED.values():
        rows[key] = [(float(np.interp(r, c[:, 0], c[:, 1])), v) for r, v in rows[key]]
    t0 = rows["torques"][0][0] if origin is None else origin

    def arrays(key: str, width: int) -> tuple[np.ndarray, np.ndarray]:
        data = sorted(rows[key], key=lambda r: r[0])
        # The first ``width`` entries; a longer message carries more after them (~/stiffness:
        # its ``commanding`` flag, 0 while not commanding, when the K entries are NaN).
        data = [(t, v[:width]) for t, v in data if len(v) >= width and all(np.isfinite(v[:width]))]
        t = np.array([r[0] for r in data], dtype=float) - t0
        v = np.array([r[1] for r in data], dtype=float).reshape(len(data), width)
        return t, v

    return Signals(arrays("ft", 2), arrays("truth", 2), arrays("tip", 2), arrays("torques", 4),
                   arrays("stiffness", 12), arrays("probe", 2))


def _rest(sig: Signals, window: SlideWindow, target: float) -> float:
    """Mean F/T |F_y| - target [N] in ``window``; NaN when the record does not reach back to it."""
    try:
        return force_stats(sig.ft[0], sig.ft[1][:, 1], window, target).mean
    except ValueError:
        return math.nan


def dwell_before(task: TaskSettings, window: SlideWindow) -> SlideWindow:
    """The second half of the dwell before the slide of ``window`` (the tip at rest) [s]."""
    slide = task.slide_duration()
    end = task.approach_time + task.dwell_time
    if window.direction < 0:
        end += slide + task.dwell_time
    return SlideWindow(window.direction, end - 0.5 * task.dwell_time, end)


def aligned(sig: Signals, task: TaskSettings) -> tuple[Signals, float]:
    """``sig`` with t = 0 at the fitted task start (:func:`task_origin`), and that start [s].

    Raises:
        ValueError: the bag does not hold the task from its first dwell to its end
            (the recorder subscribed late, e.g. on a starved machine).
    """
    origin = task_origin(task, sig.tip[0], sig.tip[1][:, 0])
    t = sig.tip[0] - origin
    slides = slide_windows(task)
    sel = (t >= slides[0].start) & (t <= slides[1].end)
    if np.any(sel):
        j = int(np.searchsorted(t, 0.0).clip(0, len(t) - 1))
        xd = desired_x(task, (float(sig.tip[1][j, 0]), float(sig.tip[1][j, 1])), t[sel])
        misfit = float(np.sqrt(np.mean((sig.tip[1][sel, 0] - xd) ** 2)))
        if misfit > MAX_MISFIT:
            raise ValueError(f"the task does not fit the tip record ({misfit * 1e3:.1f} mm RMS)")
    if t.size == 0 or t[0] > slides[0].start or t[-1] < slides[1].end:
        first, last = (t[0], t[-1]) if t.size else (math.nan, math.nan)
        raise ValueError(
            f"the bag holds task time {first:.2f} .. {last:.2f} s, not the slides "
            f"({slides[0].start:.2f} .. {slides[1].end:.2f} s)"
        )

    def shift(pair: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        return pair[0] - origin, pair[1]

    shifted = Signals(
        shift(sig.ft), shift(sig.truth), shift(sig.tip), shift(sig.torques), shift(sig.stiffness),
        shift(sig.probe),
    )
    return shifted, origin


def _preload_along(finger: FiveBar, sig: Signals, start: float, end: float) -> np.ndarray:
    """T_phi . H (n, 3: xx, xy, yy) [N/m] at the true tip, with the commanded torques
    averaged over 50 ms (they carry the damping's and the pots' noise)."""
    t, tip = sig.tip
    sel = (t >= start) & (t <= end)
    tq_t, raw = sig.torques
    n = max(1, min(50, len(raw)))
    kernel = np.ones(n) / n
    tq = np.column_stack([np.convolve(raw[:, i], kernel, mode="same") for i in range(raw.shape[1])])
    out = []
    for ti, p in zip(t[sel][::10], tip[sel][::10], strict=True):
        q = finger.inverse((float(p[0]), float(p[1])))
        tau = np.array([np.interp(ti, tq_t, tq[:, i]) for i in range(4)])
        m = preload_term(finger.actuated_hessian(q), tau)
        out.append([m[0, 0], m[0, 1], m[1, 1]])
    return np.array(out).reshape(-1, 3)


def slide_results(
    setup: Setup, finger: FiveBar, case: Case, task: TaskSettings, sig: Signals, *, source: str = ""
) -> list[SlideResult]:
    """Both directions' figures of merit of one slide run."""
    results = []
    tip_t, tip = sig.tip
    j = int(np.searchsorted(tip_t, 0.0).clip(0, len(tip_t) - 1))
    xd = desired_x(task, (float(tip[j, 0]), float(tip[j, 1])), tip_t)
    for w in slide_windows(task):
        pre = _preload_along(finger, sig, w.start, w.end)
        results.append(
            SlideResult(
                case=case.key, speed=task.speed, direction=w.direction, source=source,
                force=force_stats(sig.ft[0], sig.ft[1][:, 1], w, setup.target),
                truth=force_stats(sig.truth[0], sig.truth[1][:, 1], w, setup.target),
                x_error=position_stats(tip_t, tip[:, 0], xd, w),
                preload=(float(pre[:, 0].mean()), float(pre[:, 1].mean()), float(pre[:, 2].mean())),
                rest=_rest(sig, dwell_before(task, w), setup.target),
            )
        )
    return results


def applied_probes(sig: Signals, planned: Sequence[Probe]) -> list[Probe]:
    """The probes as applied: the recorded ``/sim/external_wrench`` changes, on the
    stamps the stack's monitor gave them (simulated time), ending with the rest after
    the last (in lock step the simulator applies each from its stamp's cycle on).

    Raises:
        ValueError: fewer changes recorded than ``planned`` has.
    """
    t, f = sig.probe
    out: list[Probe] = []
    for ti, (fx, fy) in zip(t, f, strict=True):
        if not out or (out[-1].fx, out[-1].fy) != (fx, fy):
            out.append(Probe(float(ti), float(fx), float(fy)))
    if len(out) < len(planned) - 1:
        raise ValueError(f"{len(out)} probe changes recorded, {len(planned) - 1} planned")
    if out[0].fx or out[0].fy:
        out.insert(0, Probe(out[0].t - PROBE_DWELL, 0.0, 0.0))
    elif len(out) > 1:  # the monitor sends zero from the start: the rest is the dwell before the first probe
        out[0] = Probe(max(out[0].t, out[1].t - PROBE_DWELL), 0.0, 0.0)
    if out[-1].fx or out[-1].fy:
        out.append(Probe(out[-1].t + PROBE_DWELL, 0.0, 0.0))
    out.append(Probe(out[-1].t + PROBE_DWELL, 0.0, 0.0))  # the end of the last rest window
    return out


def stiffness_result(
    case: Case, pose: str, probes: Sequence[Probe], sig: Signals, desired: np.ndarray
) -> StiffnessResult:
    """The probes' K against the controller's eq 34 report at rest and the desired K."""
    wall_t, wall = sig.truth
    applied = applied_probes(sig, probes)
    K = probe_stiffness(applied, sig.tip[0], sig.tip[1], wall_t, wall, settle=PROBE_SETTLE)
    k_t, k_v = sig.stiffness
    rest = applied[0]
    reported = window_mean(k_t, k_v[:, 0:4], rest.t + PROBE_SETTLE, applied[1].t).reshape(2, 2)
    return StiffnessResult(case.key, pose, K.round(1).tolist(), reported.round(1).tolist(), desired.tolist())


def run_experiment(setup: Setup, quick: bool) -> Outcome:
    """Every run, its figures of merit, the table and figures."""
    from finger_sim.experiment_report import write_report

    finger = FiveBar(FiveBarGeometry.from_params(setup.shared))
    outcome = Outcome()
    t_start = time.monotonic()
    cases = [c for c in CASES if not quick or c.key in ("joint", "operational")]
    speeds = SPEEDS[:1] if quick else SPEEDS
    signals: dict[str, Signals] = {}
    for case in cases:
        for speed in speeds:
            task = setup.task(speed=speed)
            name = f"{case.key}_{speed * 1e3:g}mms"

            def slide(run: str, case: Case = case, task: TaskSettings = task) -> tuple[Signals, float]:
                bag = run_once(setup, run, case, task, end=task_end(task) + END_MARGIN)
                return aligned(read_signals(bag, LOCKSTEP_ORIGIN), task)

            try:
                sig, origin = run_checked(setup, name, slide)
                print(f"finger-experiment: {name}: task start {origin * 1e3:+.0f} ms "
                      "from the lock step's start")
                signals[name] = sig
                outcome.slides += slide_results(setup, finger, case, task, sig)
            except Exception as err:  # one failed run is reported, the others still count
                outcome.failures.append(f"{name}: {err}")
                print(f"finger-experiment: {name} FAILED: {err}", flush=True)
    if not quick:
        task = setup.task(speed=SPEEDS[0])
        for source in SOURCES:
            name = f"joint_{SPEEDS[0] * 1e3:g}mms_no_{source.key}"
            def off(run: str, source: Source = source) -> tuple[Signals, float]:
                bag = run_once(setup, run, CASES[0], task, end=task_end(task) + END_MARGIN, sets=source.sets)
                verdict = _verdict(setup.output, run)
                if "driver fault" in verdict:  # the stack's own outcome (e.g. unstable): not repeated
                    raise RuntimeError(verdict)
                return aligned(read_signals(bag, LOCKSTEP_ORIGIN), task)

            try:
                sig, _ = run_checked(setup, name, off)
                outcome.slides += slide_results(setup, finger, CASES[0], task, sig, source=source.key)
            except Exception as err:  # e.g. the loop without droop goes unstable: say so in the table
                verdict = _verdict(setup.output, name)
                outcome.breakdown_notes[source.key] = f"{verdict or err}"
    k = setup.shared
    desired = np.array(
        [[k["experiment.k_xx"], k["experiment.k_xy"]], [k["experiment.k_xy"], k["experiment.k_yy"]]],
        dtype=float,
    )
    wall_y = float(k["experiment.wall_y"])
    x_mid = 0.5 * (float(k["experiment.x_start"]) + float(k["experiment.x_end"]))
    for case in cases[:3]:
        for pose in ("free", "wall"):
            if quick and (case.key != "joint" or pose != "wall"):
                continue
            # hold mode: FREE_GAP short of the wall, or the target CONTACT_PENETRATION inside it
            # (3 N at K_yy). Probing the wall slide's dwell instead gave no usable displacements
            # (not understood; see docs/RESULTS.md).
            hold_y = wall_y - FREE_GAP if pose == "free" else wall_y + CONTACT_PENETRATION
            task = setup.task(mode=TaskMode.HOLD, hold_x=x_mid, hold_y=hold_y)
            probes = probe_schedule(task.approach_time + 0.5, PROBE_DWELL, *PROBE_FORCE[pose])
            name = f"{case.key}_probe_{pose}"

            def probe(
                run: str, case: Case = case, task: TaskSettings = task, pose: str = pose,
                probes: list[Probe] = probes,
            ) -> StiffnessResult:
                bag = run_once(setup, run, case, task, end=probes[-1].t + PROBE_DWELL, probes=probes)
                return stiffness_result(case, pose, probes, read_signals(bag, LOCKSTEP_ORIGIN), desired)

            try:
                outcome.stiffness.append(run_checked(setup, name, probe))
            except Exception as err:
                outcome.failures.append(f"{name}: {err}")
                print(f"finger-experiment: {name} FAILED: {err}", flush=True)
    outcome.seconds = time.monotonic() - t_start
    write_report(setup, outcome, signals, finger)
    return outcome


def _verdict(output: Path, name: str) -> str:
    """The last attempt's finger-stack verdict of run ``name`` ("" when none)."""
    paths = sorted(output.glob(f"{name}*/verdict.txt"))
    return paths[-1].read_text(encoding="utf-8").strip() if paths else ""


def _outcome_json(outcome: Outcome) -> str:
    return json.dumps(asdict(outcome), indent=1)


def build_setup(args: argparse.Namespace) -> Setup:
    """The shared setup from the options and the config files."""
    config_dir = args.config_dir or default_config_dir()
    shared = load_params([config_dir / "finger.yaml", config_dir / "hardware.yaml"])
    controller = load_params([config_dir / n for n in CONFIG_FILES], node_name=CONTROLLER)
    output = args.output or Path("runs") / time.strftime("experiment_%Y%m%d_%H%M%S")
    domain = int(os.environ.get("ROS_DOMAIN_ID", "") or random.randint(1, 100))
    recorder = load_params(config_dir / "recorder.yaml", node_name="record")
    recorded = tuple(str(t) for t in recorder["topics"])
    wall = float(load_params(config_dir / "sim.yaml", node_name="sim")["wall.stiffness"])
    return Setup(output, config_dir, shared, controller, domain,
                 float(shared["can.cycle_rate"]), float(shared["can.ft_rate"]), recorded, wall)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``finger-experiment``."""
    parser = argparse.ArgumentParser(prog="finger-experiment", description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=None, help="folder (default runs/experiment_<time>)")
    parser.add_argument("--config-dir", type=Path, default=None, help="params files (default: config/)")
    parser.add_argument("--quick", action="store_true",
                        help="20 mm/s, joint and operational cases, one probe pose (tests)")
    args = parser.parse_args(argv)
    ensure_local_ros_env()
    # The user's ROS_DOMAIN_ID, else one claimed for the run (finger_control.domain_claim).
    return run_on_own_domain("finger-experiment", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    try:
        setup = build_setup(args)
        setup.output.mkdir(parents=True, exist_ok=False)
    except (OSError, KeyError, ValueError) as err:
        print(f"finger-experiment: {err}", file=sys.stderr)
        return 2
    try:
        outcome = run_experiment(setup, args.quick)
    except KeyboardInterrupt:
        print("finger-experiment: interrupted", file=sys.stderr)
        return 130
    (setup.output / "results.json").write_text(_outcome_json(outcome), encoding="utf-8")
    print((setup.output / "results.md").read_text(encoding="utf-8"))
    for failure in outcome.failures:
        print(f"finger-experiment: FAILED {failure}")
    print(f"finger-experiment: {outcome.seconds:.0f} s; results in {setup.output}")
    return 1 if outcome.failures else 0


if __name__ == "__main__":
    raise SystemExit(main())
