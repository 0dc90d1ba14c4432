"""Plots of a run in the layout of the paper's Figs. 10-12: trajectories, speeds, rudder, error."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

from .core.geometry import box_corners  # noqa: E402
from .core.rollout import Trajectory  # noqa: E402


def plot_run(traj: Trajectory, path: str | Path, title: str | None = None) -> Path:
    """Write the four-panel figure of a run to ``path`` (PNG) and return the path."""
    a = traj.arrays()
    sc = traj.scenario
    t, eta, nu = a["t"], a["eta"], a["nu"]
    F = eta.shape[1] - 1
    colors = plt.get_cmap("tab10")
    fig = plt.figure(figsize=(13, 9))
    gs = fig.add_gridspec(3, 2, width_ratios=[1.35, 1])
    ax = fig.add_subplot(gs[:, 0])
    ax.set_title(title or f"{sc.name}: trajectories ({traj.outcome}, {t[-1]:.1f} s)")
    for poly in sc.polygons:
        ax.add_patch(Polygon(poly, closed=True, fc="0.75", ec="0.3"))
    for line in sc.coastlines:
        ax.plot(line[:, 0], line[:, 1], color="0.3", lw=2)
    circles = a["circles"]
    for k in range(circles.shape[1]):
        if circles[0, k, 2] <= 0:
            continue
        moving = not np.allclose(circles[0, k, :2], circles[-1, k, :2])
        if moving:
            ax.plot(circles[:, k, 0], circles[:, k, 1], ":", color="0.5", lw=1)
        ax.add_patch(Circle(circles[-1, k, :2] if moving else circles[0, k, :2], circles[0, k, 2],
                            fc="0.6" if moving else "0.8", ec="0.3", alpha=0.8))
    ships = a["ships"]
    if ships.ndim == 3 and ships.shape[1]:
        for k in range(ships.shape[1]):
            ax.plot(ships[:, k, 0], ships[:, k, 1], "--", color="tab:brown", lw=1)
            for idx in sorted({0, len(t) // 2, len(t) - 1}):
                ax.add_patch(Polygon(box_corners(ships[idx, k]), closed=True, fc="tab:brown", alpha=0.35))
            ax.annotate(f"TS-{k + 1:02d}", ships[0, k, :2], fontsize=8, color="tab:brown")
    ax.plot(eta[:, 0, 0], eta[:, 0, 1], "k--", lw=1.5, label="virtual leader")
    for i in range(1, F + 1):
        ax.plot(eta[:, i, 0], eta[:, i, 1], color=colors(i % 10), lw=1.5, label=f"Follower-{i:02d}")
        ax.plot(*eta[0, i, :2], "o", color=colors(i % 10), ms=4)
        ax.plot(*eta[-1, i, :2], "s", color=colors(i % 10), ms=5)
    if a["expected"].size:
        ax.plot(a["expected"][-1, :, 0], a["expected"][-1, :, 1], "kx", ms=6, label="expected (end)")
    ax.plot(*sc.leader_goal, "*", color="gold", mec="k", ms=14, label="goal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")

    speed = np.hypot(nu[..., 0], nu[..., 1])
    ax1 = fig.add_subplot(gs[0, 1])
    ax2 = fig.add_subplot(gs[1, 1], sharex=ax1)
    ax3 = fig.add_subplot(gs[2, 1], sharex=ax1)
    ax1.plot(t, speed[:, 0], "k--", label="leader")
    for i in range(1, F + 1):
        ax1.plot(t, speed[:, i], color=colors(i % 10), label=f"F{i}")
        ax2.plot(t, np.degrees(a["rudder"][:, i]), color=colors(i % 10))
        ax3.plot(t, a["follower_error"][:, i - 1], color=colors(i % 10))
    ax2.plot(t, np.degrees(a["rudder"][:, 0]), "k--")
    ax1.set_ylabel("speed (m/s)")
    ax2.set_ylabel("rudder (deg)")
    ax3.set_ylabel("formation error (m)")
    ax3.axhline(2.0, color="r", lw=0.8, ls=":", label="d_e^2")
    ax3.set_xlabel("time (s)")
    ax3.set_ylim(0.0, max(5.0, min(float(np.nanmax(a["follower_error"])) * 1.05, 60.0)))
    for x in (ax1, ax2, ax3):
        x.grid(alpha=0.3)
    ax1.legend(fontsize=7, ncol=4)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
