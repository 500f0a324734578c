"""The results table (Markdown) and figures of ``finger-experiment`` (seed 000 Figs 6-9).

Figures (matplotlib, Agg), each against the tip's x along the wall [mm]:

* ``fig6_force_no_th.png`` / ``fig7_force_th.png``: the F/T normal force [N] of the
  joint-based scheme without / with ``T_phi . H`` (eq 34), both speeds and directions;
* ``force_operational.png``, ``force_feedback.png``: the same for the operational
  scheme and for the closed-loop force correction;
* ``fig8_preload_term.png``: the elements of ``T_phi . H`` [N/m] along the slide
  (joint-based with the correction, 5 mm/s, or the first run available);
* ``fig9_position.png``: the tip x error (true - desired) [mm] along the slide, every case.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from finger_control.kinematics import FiveBar

if TYPE_CHECKING:
    from finger_sim.experiment import Outcome, Setup, Signals, SlideResult

TABLE_FILE = "results.md"
FORCE_FIGURES = {
    "joint_no_th": ("fig6_force_no_th.png", "Fig 6: joint-based, without T_phi.H"),
    "joint": ("fig7_force_th.png", "Fig 7: joint-based, with T_phi.H"),
    "operational": ("force_operational.png", "operational (former) scheme"),
    "force_feedback": ("force_feedback.png", "joint-based, T_phi.H, F/T force feedback"),
}


def _fmt_k(m: Sequence[Sequence[float]]) -> str:
    return f"[[{m[0][0]:.0f}, {m[0][1]:.0f}], [{m[1][0]:.0f}, {m[1][1]:.0f}]]"


def slide_table(rows: Sequence[SlideResult], titles: Mapping[str, str]) -> list[str]:
    """Markdown rows of the force and position figures of merit."""
    out = [
        "| case | speed [mm/s] | direction | F/T mean err [N] | F/T RMS err [N] | F/T max err [N] "
        "| truth mean err [N] | at rest before [N] | x RMS err [mm] | x max err [mm] "
        "| mean T_phi.H yy [N/m] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        arrow = "+x" if r.direction > 0 else "-x"
        out.append(
            f"| {titles.get(r.case, r.case)} | {r.speed * 1e3:g} | {arrow} | {r.force.mean:+.3f} | "
            f"{r.force.rms:.3f} | {r.force.max:.3f} | {r.truth.mean:+.3f} | {r.rest:+.3f} | "
            f"{r.x_error.rms * 1e3:.3f} | "
            f"{r.x_error.max * 1e3:.3f} | {r.preload[2]:+.1f} |"
        )
    return out


def breakdown_table(slides: Sequence[SlideResult], titles: Mapping[str, str]) -> list[str]:
    """How the mean force error of ``joint`` at the breakdown speed changes with each source off."""
    speeds = {r.speed for r in slides if r.source}
    out = [
        "| switched off | direction | F/T mean err [N] | change vs all on [N] |",
        "|---|---|---|---|",
    ]
    for speed in sorted(speeds):
        ref = {r.direction: r for r in slides if r.case == "joint" and not r.source and r.speed == speed}
        for r in slides:
            if r.speed != speed or not r.source:
                continue
            arrow = "+x" if r.direction > 0 else "-x"
            b = ref.get(r.direction)
            change = f"{r.force.mean - b.force.mean:+.3f}" if b is not None else "-"
            out.append(f"| {titles.get(r.source, r.source)} | {arrow} | {r.force.mean:+.3f} | {change} |")
    return out


def rest_lines(setup: Setup, slides: Sequence[SlideResult]) -> list[str]:
    """At rest (the dwells): the measured offset from 3 N, the wall's share, the spring model's."""
    rest = [r.rest for r in slides if r.case in ("joint", "joint_no_th") and np.isfinite(r.rest)]
    if not rest:
        return []
    k_yy = float(setup.shared["experiment.k_yy"])
    mean = float(np.mean(rest))
    force = setup.target + mean
    wall = -k_yy * force / setup.wall_stiffness  # the tip stops force / k_wall short of the commanded point
    return [
        f"At rest (the dwells before each slide, joint-based runs): F/T |F_y| - 3 N = {mean:+.3f} N "
        f"(range {min(rest):+.3f} .. {max(rest):+.3f} N). Of it, the wall's compliance at rest: "
        f"{wall:+.3f} N (the tip stops F / k_wall = {force / setup.wall_stiffness * 1e3:.3f} mm short of the "
        f"commanded 6 mm, times K_yy = {k_yy:g} N/m); the rest, {mean - wall:+.3f} N, is the spring model's "
        "own nonlinearity over the 6 mm (eq 41 is first order) and the prestress and dead-zone handling.",
    ]


def write_report(setup: Setup, outcome: Outcome, signals: Mapping[str, Signals], finger: FiveBar) -> Path:
    """Write ``results.md`` and the figures into ``setup.output``; returns the table's path."""
    from finger_sim.experiment import CASES, SOURCES

    titles = {c.key: c.title for c in CASES} | {s.key: s.title for s in SOURCES}
    main = [r for r in outcome.slides if not r.source]
    lines = [
        "# The paper's wall experiment on the full stack (lock step)",
        "",
        f"K = diag({setup.shared['experiment.k_xx']:g}, {setup.shared['experiment.k_yy']:g}) N/m, "
        f"target {setup.target:g} N along y, slide x {setup.shared['experiment.x_start'] * 1e3:g} .. "
        f"{setup.shared['experiment.x_end'] * 1e3:g} mm and back. Errors over the middle 80 % of each slide; "
        "F/T = the driver's tared /ft_sensor/wrench, truth = /sim/contact_wrench.",
        "",
        "## Force and position along the slide",
        "",
        *slide_table(main, titles),
    ]
    if any(r.source for r in outcome.slides) or outcome.breakdown_notes:
        lines += ["", "## Force breakdown (joint-based with T_phi.H, one source off per run)", "",
                  *breakdown_table(outcome.slides, titles)]
        for key, note in outcome.breakdown_notes.items():
            lines.append(f"| {titles.get(key, key)} | both | no result: {note} | - |")
        lines += ["", *rest_lines(setup, main)]
    if outcome.stiffness:
        lines += [
            "",
            "## Realised stiffness measured on the stack (probe forces through /sim/external_wrench)",
            "",
            "| case | pose | measured K [N/m] | controller's eq 34 K [N/m] | desired K [N/m] |",
            "|---|---|---|---|---|",
        ]
        for s in outcome.stiffness:
            lines.append(f"| {titles.get(s.case, s.case)} | {s.pose} | {_fmt_k(s.measured)} | "
                         f"{_fmt_k(s.reported)} | {_fmt_k(s.desired)} |")
    if outcome.failures:
        lines += ["", "## Failed runs", "", *(f"- {f}" for f in outcome.failures)]
    lines += ["", f"Wall time of the experiment: {outcome.seconds:.0f} s.", ""]
    path = setup.output / TABLE_FILE
    path.write_text("\n".join(lines), encoding="utf-8")
    try:
        write_figures(setup, signals, finger)
    except Exception as err:  # figures are a by-product: say why, keep the table
        print(f"finger-experiment: figures skipped: {err}")
    return path


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def write_figures(setup: Setup, signals: Mapping[str, Signals], finger: FiveBar) -> list[Path]:
    """The figures of the module docstring from the slide runs' signals."""
    from finger_sim.experiment import _preload_along
    from finger_sim.experiment_analysis import slide_windows

    plt = _pyplot()
    written = []
    for case, (name, title) in FORCE_FIGURES.items():
        runs = {k: v for k, v in signals.items() if re.fullmatch(re.escape(case) + r"_[0-9.]+mms", k)}
        if not runs:
            continue
        fig, ax = plt.subplots(figsize=(7, 4))
        for run, sig in sorted(runs.items()):
            speed = float(run.rsplit("_", 1)[1].removesuffix("mms")) * 1e-3
            task = setup.task(speed=speed)
            for w in slide_windows(task, core=1.0):
                t, f = sig.ft
                sel = (t >= w.start) & (t <= w.end)
                x = np.interp(t[sel], sig.tip[0], sig.tip[1][:, 0])
                ax.plot(x * 1e3, np.abs(f[sel, 1]), lw=0.7,
                        label=f"{speed * 1e3:g} mm/s, {'+x' if w.direction > 0 else '-x'}")
        ax.axhline(setup.target, color="k", lw=0.8, ls="--", label=f"target {setup.target:g} N")
        ax.set(xlabel="tip x [mm]", ylabel="F/T normal force |F_y| [N]", title=title)
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        written.append(_save(fig, setup.output / name))
    key = "joint_5mms" if "joint_5mms" in signals else next(iter(signals), None)
    if key is not None:
        sig = signals[key]
        speed = float(key.rsplit("_", 1)[1].removesuffix("mms")) * 1e-3
        fig, ax = plt.subplots(figsize=(7, 4))
        for w in slide_windows(setup.task(speed=speed), core=1.0):
            t, tip = sig.tip
            sel = (t >= w.start) & (t <= w.end)
            pre = _preload_along(finger, sig, w.start, w.end)
            x = tip[sel][::10, 0][: len(pre)] * 1e3
            d = "+x" if w.direction > 0 else "-x"
            for i, label in enumerate(("xx", "xy", "yy")):
                ax.plot(x, pre[:, i], lw=0.9, ls="-" if w.direction > 0 else ":", label=f"{label} ({d})")
        ax.set(xlabel="tip x [mm]", ylabel="T_phi . H elements [N/m]",
               title=f"Fig 8: T_phi . H along the trajectory ({key})")
        ax.legend(fontsize=8, ncol=2)
        ax.grid(alpha=0.3)
        written.append(_save(fig, setup.output / "fig8_preload_term.png"))
    fig, ax = plt.subplots(figsize=(7, 4))
    from finger_sim.experiment_analysis import desired_x

    for run, sig in sorted(signals.items()):
        speed = float(run.rsplit("_", 1)[1].removesuffix("mms")) * 1e-3
        task = setup.task(speed=speed)
        t, tip = sig.tip
        start = (float(tip[0, 0]), float(tip[0, 1]))
        i0 = int(np.searchsorted(t, 0.0))
        if i0 < len(t):
            start = (float(tip[i0, 0]), float(tip[i0, 1]))
        ws = slide_windows(task, core=1.0)
        sel = (t >= ws[0].start) & (t <= ws[1].end)
        xd = desired_x(task, start, t[sel])
        ax.plot(tip[sel, 0] * 1e3, (tip[sel, 0] - xd) * 1e3, lw=0.7, label=run)
    ax.set(xlabel="tip x [mm]", ylabel="x error (true - desired) [mm]",
           title="Fig 9: position along the planned trajectory")
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    written.append(_save(fig, setup.output / "fig9_position.png"))
    return written


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    _pyplot().close(fig)
    return path
