"""The ``usv-formation`` command.

    usv-formation run --scenario triangle_static --out out/demo   simulate one episode (engine, classical controllers)
    usv-formation ros-run --scenario triangle_static --out out/demo  the same as ROS 2 processes, recorded to a bag
    usv-formation scenarios                                       list the shipped scenarios
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def _cmd_run(args) -> int:
    from tqdm import tqdm

    from .core.rollout import run_episode, summarize
    from .core.scenario import load_scenario
    from .plots import plot_run

    overrides = {}
    if args.obstacles is not None:
        overrides["n_dynamic_obstacles"] = args.obstacles
    sc = load_scenario(args.scenario, overrides)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tqdm(total=sc.duration, unit="sim s", desc=f"{sc.name}", bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} sim s") as bar:
        def progress(t):
            bar.update(t - bar.n)
        traj = run_episode(sc, seed=args.seed, disturbance=args.disturbance, progress=progress)
    summary = summarize(traj)
    summary["seed"] = args.seed
    summary["disturbance"] = args.disturbance or sc.disturbance
    summary["controllers"] = {"leader": "LOS guidance", "followers": "F-ORCA"}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    plot = plot_run(traj, out / f"{sc.name}.png")
    _print_summary(summary)
    print(f"  wrote {plot} and {out / 'summary.json'}")
    return 0 if summary["success"] or not args.require_success else 1


def _cmd_ros_run(args) -> int:
    from .ros.launch import run_ros_scenario

    s = run_ros_scenario(args.scenario, args.out, seed=args.seed, disturbance=args.disturbance or "",
                         timeout_s=args.timeout)
    _print_summary(s)
    print(f"  bag: {s['bag']} (MCAP, rosbag2 version 9; replay with `replay_node --ros-args -p bag:={s['bag']}`)")
    print(f"  wrote {s['plot']} and {Path(args.out) / 'summary.json'} (wall time {s['wall_time_s']:.1f} s)")
    return 0 if s["success"] or not args.require_success else 1


def _print_summary(summary) -> None:
    print(f"scenario {summary['scenario']}: {summary['outcome']} after {summary['time_s']:.1f} s (seed {summary['seed']})")
    print(f"  min clearance: leader {summary['min_clearance_leader_m']:.1f} m, followers "
          + ", ".join(f"{x:.1f}" for x in summary["min_clearance_followers_m"]) + " m")
    if summary["min_follower_separation_m"] is not None:
        print(f"  min follower-follower centre distance: {summary['min_follower_separation_m']:.1f} m")
    print("  final formation error per follower: " + ", ".join(f"{x:.2f}" for x in summary["final_follower_error_m"]) + " m")
    print(f"  max speed {summary['max_speed_mps']:.2f} m/s, max rudder {summary['max_rudder_deg']:.1f} deg")


def _cmd_scenarios(args) -> int:
    from .core.scenario import available_scenarios, load_scenario

    for name in available_scenarios():
        print(f"{name:18s} {load_scenario(name).description}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="usv-formation", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="simulate one episode with the classical controllers and plot it")
    r.add_argument("--scenario", default="triangle_static", help="scenario name or YAML path")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--obstacles", type=int, default=None, help="number of dynamic obstacles (random arenas, 1..10)")
    r.add_argument("--disturbance", choices=["calm", "verification"], default=None)
    r.add_argument("--out", default="out/run")
    r.add_argument("--require-success", action="store_true", help="exit 1 unless the episode succeeds")
    r.set_defaults(func=_cmd_run)
    rr = sub.add_parser("ros-run", help="run a scenario as ROS 2 processes (sim, leader, followers), record a bag, report")
    rr.add_argument("--scenario", default="triangle_static", help="scenario name or YAML path")
    rr.add_argument("--seed", type=int, default=0)
    rr.add_argument("--disturbance", choices=["calm", "verification"], default=None)
    rr.add_argument("--out", default="out/ros_run")
    rr.add_argument("--timeout", type=float, default=600.0, help="wall-clock limit in seconds")
    rr.add_argument("--require-success", action="store_true", help="exit 1 unless the episode succeeds")
    rr.set_defaults(func=_cmd_ros_run)
    s = sub.add_parser("scenarios", help="list the shipped scenarios")
    s.set_defaults(func=_cmd_scenarios)
    args = ap.parse_args(argv)
    from .core.params import ParameterError

    try:
        return args.func(args)
    except ParameterError as exc:
        print(f"usv-formation: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
