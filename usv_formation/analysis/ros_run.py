"""A scenario run as ROS 2 processes (:func:`usv_formation.ros.launch.record_ros_scenario`),
summarised and plotted from its bag: ``usv-formation ros-run``."""

from __future__ import annotations

import json
from pathlib import Path

from ..core.scenario import load_scenario
from ..core.trajectory import summarize
from ..ros.bag_reader import trajectory_from_bag
from ..ros.launch import record_ros_scenario
from .plots import plot_run

__all__ = ["run_ros_scenario"]


def run_ros_scenario(scenario: str, out_dir: str | Path, *, seed: int = 0, disturbance: str = "",
                     timeout_s: float = 600.0, echo=print, leader_policy: str = "gppo",
                     follower_policy: str = "mha_mappo", lockstep_timeout_s: float = 1.0) -> dict:
    """Run ``scenario`` as ROS processes; returns the summary computed from the recorded bag.
    ``leader_policy`` / ``follower_policy`` are the nodes' ``policy`` parameters (learned ones
    load the shipped models)."""
    run = record_ros_scenario(scenario, out_dir, seed=seed, disturbance=disturbance, timeout_s=timeout_s, echo=echo,
                              leader_policy=leader_policy, follower_policy=follower_policy,
                              lockstep_timeout_s=lockstep_timeout_s)
    sc = load_scenario(scenario)
    out = Path(out_dir)
    traj = trajectory_from_bag(run["bag"], sc)
    summary = summarize(traj)
    summary.update(run)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    summary["plot"] = str(plot_run(traj, out / f"{sc.name}.png", title=f"{sc.name} over ROS 2 ({traj.outcome}, {summary['time_s']:.1f} s)"))
    return summary
