"""Run one episode of a scenario in-process with given controllers and keep its full trajectory
(:class:`usv_formation.core.trajectory.Trajectory`; :func:`summarize` gives its summary)."""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..core.scenario import Scenario
from ..core.trajectory import Trajectory, summarize  # noqa: F401  (summarize: with the run, for callers)
from ..core.tasks import FormationTask
from ..policies.base import FollowerContext
from ..policies.engine import EngineFollowers
from ..policies.forca import FORCAPolicy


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


