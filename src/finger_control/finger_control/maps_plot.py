"""PNG figures of :class:`finger_control.maps.WorkspaceMaps` (matplotlib, Agg backend).

Axes are the fingertip position in the base frame, in mm; the wall slide of
the experiment is drawn as a black segment.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import BoundaryNorm, ListedColormap

from finger_control.maps import Region, WorkspaceMaps

#: Figure resolution [dots per inch]; keeps each PNG well under 200 kB.
DPI = 90
#: Colours and labels of the Region codes 0..3 (in that order).
REGION_COLOURS = ("#ffffff", "#bdbdbd", "#e66101", "#1a9641")
REGION_LABELS = ("unreachable / singular", "not realisable", "unstable", "realisable and stable")

Slide = tuple[float, float, float]


def _slide(ax: plt.Axes, slide: Slide | None) -> None:
    if slide is None:
        return
    x0, x1, y = slide
    ax.plot([x0 * 1e3, x1 * 1e3], [y * 1e3, y * 1e3], color="black", linewidth=2.0, label="wall slide")


def _frame(ax: plt.Axes, title: str) -> None:
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_aspect("equal")
    ax.plot(0.0, 0.0, "k+", markersize=8)


def plot_manipulability(maps: WorkspaceMaps, path: Path, slide: Slide | None = None) -> Path:
    """mu' (log10) and mu'' for four actuators against the two base actuators alone; returns ``path``."""
    X, Y = maps.xs * 1e3, maps.ys * 1e3
    fig, axes = plt.subplots(2, 2, figsize=(10.0, 8.6), constrained_layout=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        logs = [np.log10(maps.mu_prime_4), np.log10(maps.mu_prime_2)]
    finite = np.concatenate([v[np.isfinite(v)] for v in logs])
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    titles = ("four actuators (joints 1, 3, 4, 5)", "two base actuators (joints 1, 3)")
    for col, (lg, title) in enumerate(zip(logs, titles, strict=True)):
        ax = axes[0, col]
        mesh = ax.pcolormesh(X, Y, lg, shading="nearest", cmap="viridis", vmin=lo, vmax=hi)
        _frame(ax, f"log10 mu' [rad^4/m^4], {title}")
        _slide(ax, slide)
    fig.colorbar(mesh, ax=axes[0, :], shrink=0.9, label="log10 mu'")
    inverse_conditions = (maps.mu_double_prime_4, maps.mu_double_prime_2)
    for col, (mu, title) in enumerate(zip(inverse_conditions, titles, strict=True)):
        ax = axes[1, col]
        mesh = ax.pcolormesh(X, Y, mu, shading="nearest", cmap="magma", vmin=0.0, vmax=1.0)
        _frame(ax, f"mu'' = 1/cond(W), {title}")
        _slide(ax, slide)
    fig.colorbar(mesh, ax=axes[1, :], shrink=0.9, label="mu''")
    fig.suptitle("Manipulability of the five-bar finger (seed 001 section 3)")
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def plot_regions(maps: WorkspaceMaps, path: Path, slide: Slide | None = None) -> Path:
    """Where K is realisable and stable: joint-based and operational schemes; returns ``path``."""
    X, Y = maps.xs * 1e3, maps.ys * 1e3
    cmap = ListedColormap(list(REGION_COLOURS))
    norm = BoundaryNorm([r - 0.5 for r in range(len(Region) + 1)], cmap.N)
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 5.4), constrained_layout=True)
    K = maps.stiffness
    k_text = f"K = [[{K[0, 0]:g}, {K[0, 1]:g}], [{K[1, 0]:g}, {K[1, 1]:g}]] N/m"
    droop = "with" if maps.droop else "without"
    for ax, codes, name in (
        (axes[0], maps.joint_based, "joint-based (bounded eqs 34-40)"),
        (axes[1], maps.operational, "operational (J^T K J on joints 1, 3)"),
    ):
        ax.pcolormesh(X, Y, codes, shading="nearest", cmap=cmap, norm=norm)
        _frame(ax, name)
        _slide(ax, slide)
    handles = [plt.Rectangle((0, 0), 1, 1, facecolor=c, edgecolor="black") for c in REGION_COLOURS]
    fig.legend(handles, REGION_LABELS, loc="lower center", ncol=4, fontsize=9, bbox_to_anchor=(0.5, -0.01))
    fig.suptitle(
        f"{k_text}: realisable and closed-loop stable at {maps.rate:g} Hz, one cycle of delay, "
        f"{droop} motor speed droop",
        fontsize=11,
    )
    fig.get_layout_engine().set(rect=(0.0, 0.06, 1.0, 0.94))
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path
