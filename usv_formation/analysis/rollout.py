"""Run one episode of a scenario with given controllers and keep its full trajectory.

Used by the README's main job, the plots and (later) the ROS nodes' comparisons. The
summary reports success, time, minimum distances and formation errors.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..core.scenario import Scenario
from ..core.tasks import FormationTask
from ..policies.base import FollowerContext
from ..policies.engine import EngineFollowers
from ..policies.forca import FORCAPolicy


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


def run_episode(scenario: str | Scenario, *, seed: int = 0, disturbance: str | None = None,
                leader: Callable | None = None, followers: Callable | None = None,
                progress: Callable[[float], None] | None = None) -> Trajectory:
    """Simulate one episode; controllers default to LOS (leader,
    :class:`usv_formation.core.guidance.LOSLeader`, the formation task's default) and F-ORCA
    (followers, :class:`usv_formation.policies.forca.FORCAPolicy` on the engine's senses)."""
    task = FormationTask(scenario, 1, seed=seed, auto_reset=False, disturbance=disturbance,
                         leader_controller=leader)
    w = task.world
    task.reset(seeds=np.array([seed]))
    follow = followers or EngineFollowers(FORCAPolicy(FollowerContext.from_world(w)))
    traj = Trajectory(w.scenario)

    def record(cmd_speed):
        o = w.obs
        traj.t.append(float(w.t[0]))
        traj.eta.append(w.vessels.eta[0].copy())
        traj.nu.append(w.vessels.nu[0].copy())
        traj.rudder.append(w.vessels.rudder[0].copy())
        traj.speed_cmd.append(cmd_speed)
        traj.expected.append(o["expected"][0].copy())
        traj.follower_error.append(o["follower_error"][0].copy())
        traj.clearance.append(np.concatenate([o["leader_clearance"][:1], o["follower_clearance"][0]]))
        traj.circles.append(w.circles[0].copy())
        traj.ships.append(w.boxes[0, : w.n_ships].copy())

    record(np.zeros(w.n_vessels))
    while True:
        act = follow(w)
        _, _, term, trunc, info = task.step(act)
        record(np.concatenate([task.last_leader_command[0, 1:2], act[0, :, 1]]))
        if progress:
            progress(float(w.t[0]))
        if term[0] or trunc[0]:
            traj.outcome = "success" if info["success"][0] else ("collision" if info["collision"][0] else "timeout")
            return traj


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
        "max_follower_error_after_forming_m": _after_forming(err),
        "mean_formation_error_m": float(err.mean()),
        "max_speed_mps": float(np.hypot(a["nu"][..., 0], a["nu"][..., 1]).max()),
        "max_rudder_deg": float(np.degrees(np.abs(a["rudder"]).max())),
    }


def _after_forming(err: np.ndarray, tol: float = 2.0) -> float | None:
    formed = np.flatnonzero((err < tol).all(axis=1))
    return float(err[formed[0]:].max()) if len(formed) else None
