"""A route for the virtual leader: the point a fixed distance ahead along a polyline.

The trained leader (G-PPO) observes its goal as a distance and a bearing, and was trained
with goals about 250 m away (``random_arena.start_goal_distance``). A scripted scenario whose
destination lies kilometres away through a channel (Panama, Fig. 13) gives the leader a
waypoint path instead; the leader is then shown, as its goal, the point ``lookahead`` metres
ahead of where it stands on the path (pure pursuit). The goal it sees so stays within the
distances it was trained on, and it keeps heading along the path between waypoints instead
of slowing down or circling at each of them. The last point is the true goal: within
``lookahead`` of it the leader sees the goal itself.

Progress along the path only moves forward, and the nearest point is searched only up to
``2 * lookahead`` beyond the current progress, so that a path that doubles back near itself
does not make the leader jump ahead (or back) to another leg.
"""

from __future__ import annotations

import numpy as np

from .params import ParameterError


class RouteTracker:
    """Pure-pursuit targets along ``route`` (W >= 2 points, metres) for ``n_envs`` leaders."""

    def __init__(self, route, n_envs: int = 1, lookahead: float = 150.0):
        pts = np.asarray(route, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2 or not np.all(np.isfinite(pts)):
            raise ParameterError(f"route must be at least 2 finite (x, y) points, got shape {pts.shape}")
        seg = np.diff(pts, axis=0)
        length = np.hypot(seg[:, 0], seg[:, 1])
        if np.any(length <= 0):
            raise ParameterError(f"route has repeated consecutive points at index {int(np.argmin(length))}")
        if not (np.isfinite(lookahead) and lookahead > 0):
            raise ParameterError(f"route lookahead must be a number > 0 m, got {lookahead!r}")
        self.points = pts
        self.seg = seg
        self.seg_length = length
        self.arc = np.concatenate([[0.0], np.cumsum(length)])  # arc length at each point
        self.total = float(self.arc[-1])
        self.lookahead = float(lookahead)
        self.progress = np.zeros(int(n_envs))  # arc length reached so far, per environment

    def reset(self, env_mask=None) -> None:
        self.progress[slice(None) if env_mask is None else np.asarray(env_mask, dtype=bool)] = 0.0

    def project(self, xy: np.ndarray) -> np.ndarray:
        """Arc length of the nearest path point of each position (E, 2), within the search window."""
        xy = np.asarray(xy, dtype=float)
        rel = xy[:, None, :] - self.points[None, :-1, :]  # (E, S, 2)
        t = np.clip(np.einsum("esk,sk->es", rel, self.seg) / self.seg_length**2, 0.0, 1.0)
        foot = self.points[None, :-1, :] + t[..., None] * self.seg[None]
        dist = np.hypot(*(xy[:, None, :] - foot).transpose(2, 0, 1))
        s = self.arc[None, :-1] + t * self.seg_length[None]
        # only legs that reach the window [progress, progress + 2 lookahead] count
        outside = (self.arc[None, 1:] < self.progress[:, None]) | (self.arc[None, :-1] > self.progress[:, None] + 2 * self.lookahead)
        dist = np.where(outside, np.inf, dist)
        best = np.argmin(dist, axis=1)
        return s[np.arange(len(xy)), best]

    def point_at(self, s: np.ndarray) -> np.ndarray:
        """The path points at arc lengths ``s`` (E,), clamped to the path's ends."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.total)
        i = np.clip(np.searchsorted(self.arc, s, side="right") - 1, 0, len(self.seg) - 1)
        frac = (s - self.arc[i]) / self.seg_length[i]
        return self.points[i] + frac[:, None] * self.seg[i]

    def target(self, xy: np.ndarray) -> np.ndarray:
        """Advance each leader's progress to its position (E, 2) and return its goal (E, 2)."""
        self.progress = np.maximum(self.progress, self.project(xy))
        return self.point_at(self.progress + self.lookahead)


def scenario_route(scenario) -> np.ndarray | None:
    """The leader's path from its start through the scenario's waypoints to the goal, or None when
    the scenario gives no intermediate waypoints (the leader then heads straight for the goal)."""
    if scenario.random is not None or len(scenario.leader_waypoints) < 2:
        return None
    return np.vstack([scenario.leader_start[None, :2], scenario.leader_waypoints])
