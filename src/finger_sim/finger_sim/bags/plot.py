"""PNG figures of a recorded run, like the paper's Figs 6-9 (seed 000, section 5).

* ``contact_force.png``: the normal contact force |F_y| [N] against time with the
  target band (target +- tolerance; the paper's hybrid experiment asks 3 N from a
  6 mm commanded penetration with K_yy = 500 N/m).
* ``tip_path.png``: the fingertip path y(x) [m] in the base frame, measured and true.
* ``torques.png``: the four actuator torque commands [N*m] (joints 1, 3, 4, 5).
* ``stiffness.png``: the stiffness the controller reports, each series named by the
  message's own layout labels, one axis per unit: the realised (solid) and desired
  (dashed) Cartesian stiffness K [N/m] (eq 34), the joint stiffnesses [N*m/rad].

Matplotlib with the Agg backend (no display). A figure whose topics are not in the bag
is skipped and named in :attr:`PlotResult.skipped`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from finger_sim.bags.series import BagSeries, Series, read_series
from finger_sim.errors import BagError


class PlotResult(NamedTuple):
    """Figures written (paths) and skipped (name: reason)."""

    written: list[Path]
    skipped: dict[str, str]


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)
    return path


def plot_contact_force(series: BagSeries, path: Path, target: float, band: float) -> Path | None:
    """Normal force against the target band; None if no force topic was recorded."""
    sources = [
        (s, name)
        for s, name in (
            (series.force, "F/T sensor"),
            (series.sim_force, "simulator"),
            (series.tip_force, "controller estimate"),
        )
        if not s.empty
    ]
    if not sources:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    t_end = max(float(s.t[-1]) for s, _ in sources)
    ax.axhspan(
        target - band, target + band, color="tab:green", alpha=0.15, label=f"target {target:g} ± {band:g} N"
    )
    ax.axhline(target, color="tab:green", lw=0.8)
    for s, name in sources:
        ax.plot(s.t, np.abs(s.v[:, 1]), lw=0.8, label=name)
    ax.set(
        xlabel="time [s]",
        ylabel="normal force |F_y| [N]",
        xlim=(0.0, max(t_end, 1e-3)),
        title="Contact force against the target band",
    )
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_tip_path(series: BagSeries, path: Path) -> Path | None:
    """Fingertip path in the base frame; None if no tip topic was recorded."""
    sources = [
        (s, n)
        for s, n in ((series.tip, "controller (measured)"), (series.sim_tip, "simulator (true)"))
        if not s.empty
    ]
    if not sources:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 5))
    for s, name in sources:
        ax.plot(s.v[:, 0] * 1e3, s.v[:, 1] * 1e3, lw=0.8, label=name)
        ax.plot(s.v[0, 0] * 1e3, s.v[0, 1] * 1e3, "o", ms=4, color=ax.lines[-1].get_color())
    ax.set(xlabel="x [mm] (along the wall)", ylabel="y [mm] (into the wall)", title="Fingertip path")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def _plot_columns(s: Series, path: Path, ylabel: str, title: str) -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    for i in range(s.v.shape[1]):
        label = s.labels[i] if i < len(s.labels) else f"[{i}]"
        ax.plot(s.t, s.v[:, i], lw=0.8, label=label)
    ax.set(xlabel="time [s]", ylabel=ylabel, title=title)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def stiffness_figure(s: Series) -> Any:
    """The stiffness figure: one axis per unit (in the order the units first appear), each
    column a line named by its layout label; desired values dashed, in the colour of the
    realised entry they belong to. Returns the Figure."""
    plt = _pyplot()
    colours: dict[str, str] = {}
    units: list[str] = []
    for i in range(s.v.shape[1]):
        if s.unit(i) not in units:
            units.append(s.unit(i))
    fig, axes = plt.subplots(len(units), 1, figsize=(7, 2.2 + 2.3 * len(units)), sharex=True, squeeze=False)
    for ax, unit in zip(axes[:, 0], units, strict=True):
        for i in range(s.v.shape[1]):
            if s.unit(i) != unit:
                continue
            label = s.labels[i] if i < len(s.labels) else f"[{i}]"
            key = label.replace("desired", "realised")
            colour = colours.setdefault(key, f"C{len(colours) % 10}")
            ax.plot(s.t, s.v[:, i], lw=0.8, ls="--" if "desired" in label else "-", label=label, color=colour)
        ax.set_ylabel(f"stiffness [{unit}]" if unit else "stiffness")
        ax.legend(loc="best", fontsize=7, ncol=2)
        ax.grid(alpha=0.3)
    axes[0, 0].set_title("Stiffness reported by the controller")
    axes[-1, 0].set_xlabel("time [s]")
    return fig


def plot_stiffness(series: BagSeries, path: Path) -> Path | None:
    """:func:`stiffness_figure` saved to ``path``; None if no stiffness topic was recorded."""
    if series.stiffness.empty:
        return None
    return _save(stiffness_figure(series.stiffness), path)


def plot_bag(bag: Path, out_dir: Path, *, target_force: float = 3.0, band: float = 0.3) -> PlotResult:
    """Write the figures of ``bag`` into ``out_dir`` (created).

    Args:
        bag: the bag folder.
        out_dir: where the PNG files go.
        target_force: the commanded normal force [N].
        band: half-width of the accepted band around it [N].

    Returns:
        Paths written and figures skipped.

    Raises:
        BagError: the bag cannot be read or the folder not created.
    """
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise BagError(f"cannot create {out_dir}: {err}") from err
    series = read_series(bag)
    written: list[Path] = []
    skipped: dict[str, str] = {}

    def keep(name: str, result: Path | None, reason: str) -> None:
        if result is None:
            skipped[name] = reason
        else:
            written.append(result)

    keep(
        "contact_force",
        plot_contact_force(series, out_dir / "contact_force.png", target_force, band),
        "no /ft_sensor/wrench, /sim/contact_wrench or /compliance_controller/tip_force",
    )
    keep(
        "tip_path",
        plot_tip_path(series, out_dir / "tip_path.png"),
        "no /compliance_controller/tip or /sim/tip",
    )
    keep(
        "torques",
        None
        if series.torques.empty
        else _plot_columns(
            series.torques, out_dir / "torques.png", "torque [N*m]", "Actuator torque commands"
        ),
        "no /finger/effort_command",
    )
    keep(
        "stiffness", plot_stiffness(series, out_dir / "stiffness.png"), "no /compliance_controller/stiffness"
    )
    return PlotResult(written, skipped)
