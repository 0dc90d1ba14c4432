"""A scenario run as ROS 2 processes (:func:`usv_formation.ros.launch.record_ros_scenario`),
summarised and plotted from its bag: ``usv-formation ros-run``; and what the launcher's
supervision did (deaths, respawns, the sim's missed steps and where they were), from the bag
and the launcher's facts, for ``ros-run`` and ``panama`` alike."""

from __future__ import annotations

import json
from pathlib import Path

from ..core.scenario import load_scenario
from ..core.trajectory import summarize
from ..ros.bag_reader import BagError, bag_topics, read_bag, stamp_ns, trajectory_from_bag
from ..ros.launch import RunInterrupted, describe_exit, record_ros_scenario
from .plots import plot_run

__all__ = ["run_ros_scenario", "lockstep_misses", "launch_section", "launch_lines"]


def _vessel_of(node: str) -> str | None:
    if node == "leader_node":
        return "leader"
    if node.startswith("follower_node_"):
        return "follower_" + node.rsplit("_", 1)[1]
    return None


def lockstep_misses(bag: str | Path) -> dict:
    """The steps each vessel missed in a recorded lockstep run.

    ``misses``: the sim's own count per vessel (the last ``sim/status``). ``gaps``: per vessel,
    the runs of consecutive steps without an answer in time, as ``{"from_s", "to_s", "steps"}``
    in sim time. An answer in time is a recorded ``<vessel>/cmd`` whose ``header.stamp`` is the
    step's stamp and that was recorded while that step was current (the sim records each
    command at the sim time it arrives, so a late answer to step k carries stamp t_k but log
    time t_k+1). The episode's last observation is answered by nobody (the run ends) and is
    left out. Only the first namespace-free world of the bag is looked at.
    """
    wanted = [t for t in bag_topics(bag) if t in ("/sim/status", "/leader/odom")
              or (t.endswith("/cmd") and t.count("/") == 2)]
    data = read_bag(bag, wanted)
    statuses = data.get("/sim/status", [])
    misses: dict = {}
    for _, m in reversed(statuses):
        try:
            misses = dict(json.loads(m.data).get("misses", {}))
            break
        except (ValueError, AttributeError):
            continue
    steps = sorted({stamp_ns(m) for _, m in data.get("/leader/odom", [])})
    vessels = sorted({t.split("/")[1] for t in data if t.endswith("/cmd") and t.count("/") == 2},
                     key=lambda v: (v != "leader", int(v.rsplit("_", 1)[1]) if v.startswith("follower_") else 0))
    gaps: dict = {}
    for v in vessels:
        answered = {stamp_ns(m) for t_log, m in data.get(f"/{v}/cmd", []) if stamp_ns(m) == t_log}
        runs, cur = [], None
        for s in steps[:-1]:
            if s in answered:
                cur = None
                continue
            if cur is None:
                cur = {"from_s": s * 1e-9, "to_s": s * 1e-9, "steps": 0}
                runs.append(cur)
            cur["to_s"] = s * 1e-9
            cur["steps"] += 1
        gaps[v] = runs
    return {"misses": misses, "gaps": gaps}


def launch_section(run: dict, bag: str | Path | None = None) -> dict:
    """The launcher's facts (``run["launch"]``) with the sim's misses and their gaps from the bag,
    per node: ``{"respawn", "respawns_total", "nodes": {name: {..., "vessel", "misses", "gaps"}}}``."""
    launch = json.loads(json.dumps(run.get("launch", {"nodes": {}})))
    try:
        m = lockstep_misses(bag if bag is not None else run["bag"])
    except (BagError, OSError, KeyError, ValueError) as exc:
        m = {"misses": {}, "gaps": {}}
        launch["misses_error"] = str(exc)
    for name, node in launch.get("nodes", {}).items():
        v = _vessel_of(name)
        if v is not None:
            node["vessel"] = v
            node["misses"] = m["misses"].get(v)
            node["gaps"] = m["gaps"].get(v, [])
    launch["respawns_total"] = sum(n.get("respawns", 0) for n in launch.get("nodes", {}).values())
    return launch


def launch_lines(launch: dict, tag: str = "[ros-run]") -> list[str]:
    """What the supervision did, for the terminal: nothing when every node lived and answered."""
    lines = []
    nodes = launch.get("nodes", {})
    for name, n in nodes.items():
        if n.get("exits"):
            lines.append(f"{tag} {name}: {len(n['exits'])} process(es) died ("
                         + ", ".join(describe_exit(rc) for rc in n["exits"]) + f"), respawned {n.get('respawns', 0)} time(s)")
    missed = {n["vessel"]: n for n in nodes.values() if n.get("misses")}
    if missed:
        lines.append(f"{tag} missed steps (sim/status): " + ", ".join(f"{v} {n['misses']}" for v, n in missed.items()))
        for v, n in missed.items():
            for g in n.get("gaps", []):
                lines.append(f"{tag}   {v}: no answer from t = {g['from_s']:.1f} s to {g['to_s']:.1f} s ({g['steps']} steps)")
    if launch.get("respawn"):
        lines.append(f"{tag} respawns: {launch.get('respawns_total', 0)}")
    return lines


def run_ros_scenario(scenario: str, out_dir: str | Path, *, seed: int = 0, disturbance: str = "",
                     timeout_s: float = 600.0, echo=print, leader_policy: str = "gppo",
                     follower_policy: str = "mha_mappo", lockstep_timeout_s: float = 1.0,
                     respawn: bool = False, respawn_delay_s: float = 1.0, dead_after_misses: int | None = None,
                     realtime_hz: float | None = None, pace_hz: float | None = None) -> dict:
    """Run ``scenario`` as ROS processes; returns the summary computed from the recorded bag.
    ``leader_policy`` / ``follower_policy`` are the nodes' ``policy`` parameters (learned ones
    load the shipped models). The summary's ``launch`` section says which nodes died, how often
    they were respawned and which steps each vessel missed.

    On SIGINT/SIGTERM the launcher stops every process; this writes the summary and the plot of
    what the bag holds (``interrupted`` true) and re-raises its
    :class:`~usv_formation.ros.launch.RunInterrupted`."""
    sc = load_scenario(scenario)
    out = Path(out_dir)
    try:
        run = record_ros_scenario(scenario, out_dir, seed=seed, disturbance=disturbance, timeout_s=timeout_s,
                                  echo=echo, leader_policy=leader_policy, follower_policy=follower_policy,
                                  lockstep_timeout_s=lockstep_timeout_s, respawn=respawn,
                                  respawn_delay_s=respawn_delay_s, dead_after_misses=dead_after_misses,
                                  realtime_hz=realtime_hz, pace_hz=pace_hz)
    except RunInterrupted as exc:
        try:
            s = _summarise(exc.run, sc, out, interrupted=True)
            echo(f"[ros-run] interrupted after {s['time_s']:.1f} s of sim time; wrote {out / 'summary.json'} "
                 f"and {s['plot']} from the bag")
        except (BagError, OSError, ValueError) as err:
            echo(f"[ros-run] interrupted; no summary: {err}")
        raise
    s = _summarise(run, sc, out, interrupted=False)
    for line in launch_lines(s["launch"]):
        echo(line)
    return s


def _summarise(run: dict, sc, out: Path, interrupted: bool) -> dict:
    traj = trajectory_from_bag(run["bag"], sc)
    summary = summarize(traj)
    summary.update(run)
    summary["interrupted"] = interrupted
    summary["launch"] = launch_section(run)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    title = f"{sc.name} over ROS 2 ({'interrupted' if interrupted else traj.outcome}, {summary['time_s']:.1f} s)"
    summary["plot"] = str(plot_run(traj, out / f"{sc.name}.png", title=title))
    return summary
