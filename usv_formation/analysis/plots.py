"""Plots of a run in the layout of the paper's Figs. 10-12: trajectories, speeds, rudder, error."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

from ..core.geometry import box_corners  # noqa: E402
from ..core.trajectory import Trajectory  # noqa: E402


def _save(fig, path: str | Path, dpi: int) -> Path:
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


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
    return _save(fig, path, dpi=110)


def _clock_label(start_clock: str, t: float) -> str:
    """``HH:MM:SS`` of ``start_clock`` (ISO 8601) + ``t`` seconds, or '' without a clock."""
    if not start_clock:
        return ""
    from datetime import datetime, timedelta

    try:
        t0 = datetime.fromisoformat(start_clock)
    except ValueError:
        return ""
    return (t0 + timedelta(seconds=float(t))).strftime("%H:%M:%S")


def plot_snapshots(traj: Trajectory, path: str | Path, n: int = 8, half_width: float = 350.0,
                   clock_start: str = "") -> Path:
    """Fig. 13-style snapshots: ``n`` panels (a), (b), ... at evenly spaced times of the run, each
    a window of +-``half_width`` m around the virtual leader with the shores, the target ships
    (hull at that time, track so far), the USVs' tracks so far and their expected places."""
    a = traj.arrays()
    sc = traj.scenario
    t, eta, ships = a["t"], a["eta"], a["ships"]
    F = eta.shape[1] - 1
    colors = plt.get_cmap("tab10")
    idx = np.unique(np.linspace(0, len(t) - 1, n).round().astype(int))
    cols = 4 if len(idx) > 4 else len(idx)
    rows = int(np.ceil(len(idx) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.2 * rows), squeeze=False)
    for p, k in enumerate(idx):
        ax = axes[p // cols, p % cols]
        cx, cy = eta[k, 0, :2]
        for poly in sc.polygons:
            ax.add_patch(Polygon(poly, closed=True, fc="0.75", ec="0.3"))
        for line in sc.coastlines:
            ax.plot(line[:, 0], line[:, 1], color="0.3", lw=2)
        for c in a["circles"][k]:
            if c[2] > 0:
                ax.add_patch(Circle(c[:2], c[2], fc="0.6", ec="0.3"))
        if ships.ndim == 3:
            names = [s.name for s in sc.target_ships]
            for s in range(ships.shape[1]):
                ax.plot(ships[: k + 1, s, 0], ships[: k + 1, s, 1], ":", color="tab:brown", lw=1)
                ax.add_patch(Polygon(box_corners(ships[k, s]), closed=True, fc="tab:brown", alpha=0.6))
                label = names[s].upper().replace("_", "-") if s < len(names) else f"TS-{s + 1:02d}"
                if abs(ships[k, s, 0] - cx) < half_width and abs(ships[k, s, 1] - cy) < half_width:
                    ax.annotate(label, ships[k, s, :2], fontsize=7, color="tab:brown")
        ax.plot(eta[: k + 1, 0, 0], eta[: k + 1, 0, 1], "k--", lw=1)
        for i in range(1, F + 1):
            ax.plot(eta[: k + 1, i, 0], eta[: k + 1, i, 1], color=colors(i % 10), lw=1.2,
                    label=f"Follower-{i:02d}" if p == 0 else None)
            ax.plot(*eta[k, i, :2], "o", color=colors(i % 10), ms=4)
        if a["expected"].size:
            ax.plot(a["expected"][k, :, 0], a["expected"][k, :, 1], "kx", ms=5)
        ax.plot(*sc.leader_goal, "*", color="gold", mec="k", ms=12)
        ax.set_xlim(cx - half_width, cx + half_width)
        ax.set_ylim(cy - half_width, cy + half_width)
        ax.set_aspect("equal")
        clock = _clock_label(clock_start, t[k])
        ax.set_title(f"({chr(ord('a') + p)}) t = {t[k]:.0f} s" + (f", {clock}" if clock else ""), fontsize=9)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for p in range(len(idx), rows * cols):
        axes[p // cols, p % cols].axis("off")
    axes[0, 0].legend(fontsize=7, loc="upper right")
    fig.suptitle(f"{sc.name}: {traj.outcome} after {t[-1]:.0f} s (x east, y north, m)")
    return _save(fig, path, dpi=100)
