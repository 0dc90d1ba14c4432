"""The record of one run (every vessel's state per step) and its summary.

Filled by an in-process run (:func:`usv_formation.analysis.rollout.run_episode`) or rebuilt from
a recorded bag (:func:`usv_formation.ros.bag_reader.trajectory_from_bag`); the summary reports
success, time, minimum distances and formation errors.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .scenario import Scenario

__all__ = ["Trajectory", "summarize"]


@dataclass
class Trajectory:
    scenario: Scenario
    t: list = field(default_factory=list)
    eta: list = field(default_factory=list)  # (V, 3)
    nu: list = field(default_factory=list)
    rudder: list = field(default_factory=list)  # actual rudder angle (V,)
    speed_cmd: list = field(default_factory=list)
    expected: list = field(default_factory=list)  # (F, 2)
    follower_error: list = field(default_factory=list)  # (F,)
    clearance: list = field(default_factory=list)  # (V,) distance to nearest obstacle surface
    circles: list = field(default_factory=list)
    ships: list = field(default_factory=list)
    outcome: str = "running"

    @classmethod
    def from_arrays(cls, scenario: Scenario, *, t, eta, nu, rudder, speed_cmd, expected, follower_error,
                    clearance, circles=None, ships=None, outcome: str = "unknown") -> "Trajectory":
        """A trajectory from per-step arrays (first axis: step), e.g. read back from a bag.

        Shapes as :meth:`arrays` returns them: ``t`` (T,), ``eta``/``nu`` (T, V, 3), ``rudder``/
        ``speed_cmd``/``clearance`` (T, V), ``expected`` (T, F, 2), ``follower_error`` (T, F),
        ``circles`` (T, C, 3) and ``ships`` (T, S, 5) (empty if None).
        """
        t = np.asarray(t, dtype=float)
        n = len(t)
        circles = np.zeros((n, 0, 3)) if circles is None else np.asarray(circles, dtype=float)
        ships = np.zeros((n, 0, 5)) if ships is None else np.asarray(ships, dtype=float)
        fields = dict(t=t, eta=eta, nu=nu, rudder=rudder, speed_cmd=speed_cmd, expected=expected,
                      follower_error=follower_error, clearance=clearance, circles=circles, ships=ships)
        for k, v in fields.items():
            if len(v) != n:
                raise ValueError(f"Trajectory.from_arrays: {k!r} has {len(v)} steps, 't' has {n}")
        traj = cls(scenario, outcome=outcome)
        for k, v in fields.items():
            setattr(traj, k, [np.asarray(x) if k != "t" else float(x) for x in v])
        return traj

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(getattr(self, k)) for k in
                ("t", "eta", "nu", "rudder", "speed_cmd", "expected", "follower_error", "clearance", "circles", "ships")}


def summarize(traj: Trajectory) -> dict:
    a = traj.arrays()
    F = a["follower_error"].shape[1]
    eta = a["eta"]
    # distance between followers' centres (hull to hull would subtract the hull sizes)
    pair_min = np.inf
    for i in range(1, F + 1):
        for j in range(i + 1, F + 1):
            pair_min = min(pair_min, float(np.min(np.hypot(*(eta[:, i, :2] - eta[:, j, :2]).T))))
    err = a["follower_error"]
    return {
        "scenario": traj.scenario.name,
        "outcome": traj.outcome,
        "success": traj.outcome == "success",
        "time_s": float(a["t"][-1]),
        "leader_goal_distance_m": float(np.hypot(*(traj.scenario.leader_goal - eta[-1, 0, :2]))) if traj.scenario.random is None else None,
        "min_clearance_leader_m": float(a["clearance"][:, 0].min()),
        "min_clearance_followers_m": [float(x) for x in a["clearance"][:, 1:].min(axis=0)],
        "min_follower_separation_m": pair_min if F > 1 else None,
        "final_follower_error_m": [float(x) for x in err[-1]],
        # speed over ground at the end: Fig. 10's followers park (within 1 m, below 0.2 m/s)
        "final_follower_speed_mps": [float(x) for x in np.hypot(a["nu"][-1, 1:, 0], a["nu"][-1, 1:, 1])],
        "max_follower_error_after_forming_m": _after_forming(err),
        "mean_formation_error_m": float(err.mean()),
        "max_speed_mps": float(np.hypot(a["nu"][..., 0], a["nu"][..., 1]).max()),
        "max_rudder_deg": float(np.degrees(np.abs(a["rudder"]).max())),
    }


def _after_forming(err: np.ndarray, tol: float = 2.0) -> float | None:
    formed = np.flatnonzero((err < tol).all(axis=1))
    return float(err[formed[0]:].max()) if len(formed) else None
