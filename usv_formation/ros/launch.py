"""Run a scenario as separate ROS 2 processes, record it, and report from the bag.

What ``ros2 launch`` would do, for machines without it: starts ``sim_node`` (lockstep,
recording an MCAP bag, ending with the episode), ``leader_node`` and one ``follower_node``
per follower, each its own process on a DDS domain of its own with discovery limited to
this host (unless the caller set ``ROS_AUTOMATIC_DISCOVERY_RANGE``); waits for the
simulation to end, stops every process it started (also on error or Ctrl-C), then reads the
bag back and writes the summary and the four-panel plot.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from ..core.scenario import load_scenario


def _domain_id() -> str:
    if os.environ.get("ROS_DOMAIN_ID"):
        return os.environ["ROS_DOMAIN_ID"]
    return str(1 + os.getpid() % 100)  # valid ids are 0..101; 0 is everybody's default


def _stop(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    if proc.poll() is not None:
        return
    for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=wait)
            return
        except subprocess.TimeoutExpired:
            continue


def record_ros_scenario(scenario: str, out_dir: str | Path, *, seed: int = 0, disturbance: str = "",
                        timeout_s: float = 600.0, echo=print, leader_policy: str = "gppo",
                        follower_policy: str = "mha_mappo", lockstep_timeout_s: float = 1.0) -> dict:
    """Run ``scenario`` as ROS processes, recording ``out_dir/bag``; reads nothing back.
    Returns the run's facts: ``seed``, ``disturbance``, ``bag``, ``wall_time_s``,
    ``controllers``, ``processes`` (what :func:`run_ros_scenario` adds to its summary)."""
    sc = load_scenario(scenario)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    bag = out / "bag"
    if bag.exists():  # a rerun replaces its own previous recording
        import shutil

        shutil.rmtree(bag)
    logs = out / "logs"
    logs.mkdir(exist_ok=True)
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["ROS_DOMAIN_ID"] = _domain_id()
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("ROS_LOG_DIR", str(logs / "ros"))
    scen_arg = str(scenario)

    def start(name, module, params):
        args = [sys.executable, "-m", module, "--ros-args"]
        for k, v in params.items():
            args += ["-p", f"{k}:={v}"]
        log = open(logs / f"{name}.log", "w")
        return name, subprocess.Popen(args, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)

    procs = []
    t0 = time.monotonic()
    try:
        # the agents first, so that they are listening when the first observation goes out
        procs.append(start("leader_node", "usv_formation.ros.leader_node", {"scenario": scen_arg, "policy": leader_policy}))
        for i in range(1, sc.n_followers + 1):
            procs.append(start(f"follower_node_{i}", "usv_formation.ros.follower_node",
                               {"follower_id": i, "scenario": scen_arg, "policy": follower_policy}))
        sim_params = {"scenario": scen_arg, "seed": seed, "mode": "lockstep", "record": str(bag),
                      "stop_at_episode_end": "true", "lockstep_timeout_s": float(lockstep_timeout_s)}
        if disturbance:
            sim_params["disturbance"] = disturbance
        name, sim = start("sim_node", "usv_formation.ros.sim_node", sim_params)
        procs.append((name, sim))
        echo(f"[ros-run] {sc.name}: sim_node, leader_node and {sc.n_followers} follower_node processes on "
             f"ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']} ({env['ROS_AUTOMATIC_DISCOVERY_RANGE']}); logs in {logs}")
        while sim.poll() is None:
            if time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"sim_node did not finish within {timeout_s:.0f} s (see {logs / 'sim_node.log'})")
            dead = [n for n, p in procs if p is not sim and p.poll() is not None]
            if dead:
                raise RuntimeError(f"{', '.join(dead)} exited early; see the logs in {logs}")
            time.sleep(0.2)
        if sim.returncode != 0:
            raise RuntimeError(f"sim_node exited with code {sim.returncode}; see {logs / 'sim_node.log'}")
    finally:
        for _, p in reversed(procs):
            _stop(p)
    return {"seed": seed, "disturbance": disturbance or sc.disturbance, "bag": str(bag),
            "wall_time_s": time.monotonic() - t0,
            "controllers": {"leader": f"leader_node policy:={leader_policy}",
                            "followers": f"follower_node policy:={follower_policy}"},
            "processes": [n for n, _ in procs]}
