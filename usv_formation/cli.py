"""The ``usv-formation`` command.

    usv-formation run --scenario triangle_static --out out/demo   simulate one episode (engine, classical controllers)
    usv-formation ros-run --scenario triangle_static --out out/demo  as ROS 2 processes (shipped models), recorded to a bag
    usv-formation scenarios                                       list the shipped scenarios
    usv-formation train leader --obstacles 10 --steps 4000000     G-PPO for the virtual leader
    usv-formation train followers --followers 6 --obstacles 5     MHA-MAPPO (--algorithm mappo: MAPPO)
    usv-formation evaluate --policy gppo --obstacles 1-10         success, time, reward on fresh seeds
    usv-formation evaluate --policy mha_mappo --followers 6 --obstacles 5,10

Learned policies default to the models shipped in usv_formation/models (docs/learning.md).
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
                         timeout_s=args.timeout, leader_policy=args.leader_policy, follower_policy=args.follower_policy)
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


def _cmd_train(args) -> int:
    import torch

    torch.set_num_threads(1)  # deterministic under the seed; on 2 cores the engine is the bottleneck anyway
    if args.resume and args.init:
        print("usv-formation: error: --resume and --init exclude each other", file=sys.stderr)
        return 2
    if args.who == "leader":
        from .learn.gppo import GPPOConfig, GPPOTrainer

        overrides = {"safety_form": args.safety_form, "safety_weight": args.safety_weight,
                     "distance_weight": args.distance_weight, "yaw_weight": args.yaw_weight}
        cfg = GPPOConfig(n_dynamic_obstacles=args.obstacles, n_envs=args.envs or 128, total_steps=args.steps, seed=args.seed,
                         reward_overrides=overrides, actor_lr=args.lr, critic_lr=args.lr)
        trainer = GPPOTrainer(cfg)
        out = args.out or "out/gppo_leader.pt"
    else:
        from .learn.mappo import MAPPOConfig, MAPPOTrainer

        cfg = MAPPOConfig(n_followers=args.followers, critic="mha" if args.algorithm == "mha_mappo" else "concat",
                          leader=args.leader, leader_model=args.leader_model or "", n_dynamic_obstacles=args.obstacles,
                          n_envs=args.envs or 64, total_steps=args.steps, seed=args.seed, actor_lr=args.lr,
                          critic_lr=args.lr, pretrain_iterations=args.pretrain, entropy_coef=args.entropy)
        trainer = MAPPOTrainer(cfg)
        out = args.out or f"out/{args.algorithm}_{args.followers}_followers.pt"
    if args.resume:
        trainer.resume(args.resume)
    elif args.init:
        state = torch.load(args.init, map_location="cpu", weights_only=True)
        if args.who == "followers":  # the actor is shared and independent of the number of followers
            trainer.model.actor.load_state_dict({k[6:]: v for k, v in state.items() if k.startswith("actor.")})
            trainer.cfg.pretrain_iterations = 0
        else:
            trainer.model.load_state_dict(state)
    tb = args.tensorboard or str(Path(out).with_suffix("")) + "_tb"
    save = trainer.save
    reproduce = "usv-formation " + " ".join(sys.argv[1:]) if argv_is_cli() else None
    version = code_version()
    trainer.save = lambda path, extra=None: save(path, {**(extra or {}), "reproduce": reproduce, "code_version": version})
    trainer.train(progress=True, checkpoint=out, tensorboard=tb)
    print(f"saved {out} (+ .json sidecar, .history.json, .train_state.pt); TensorBoard: tensorboard --logdir {tb}")
    return 0


def _obstacle_list(text: str) -> list[int]:
    if "-" in text:
        lo, hi = (int(x) for x in text.split("-", 1))
        return list(range(lo, hi + 1))
    return [int(x) for x in text.split(",")]


def _cmd_evaluate(args) -> int:
    from .learn.evaluate import FOLLOWER_POLICIES, evaluate_followers, evaluate_leader

    import torch

    torch.set_num_threads(1)
    rows = []
    for n in _obstacle_list(args.obstacles):
        if args.policy in FOLLOWER_POLICIES:
            model = args.model
            if model is None and args.policy != "forca":
                from .learn.policies import shipped_follower_model

                model = str(shipped_follower_model(args.followers, args.policy))
            r = evaluate_followers(args.policy, model=model, n_followers=args.followers, obstacles=n,
                                   episodes=args.episodes, seed=args.seed, leader=args.leader)
            label = f"{args.policy} x{args.followers}"
        else:
            model = args.model
            if model is None and args.policy == "gppo":
                from .learn.policies import shipped_model

                model = str(shipped_model("gppo_leader.pt"))
            r = evaluate_leader(args.policy, model=model, obstacles=n, episodes=args.episodes, seed=args.seed)
            label = args.policy
        rows.append(r)
        nav = "-" if r["navigation_time_s"] is None else f"{r['navigation_time_s']:.1f} s"
        extra = f"  formation error {r['mean_formation_error_m']:.2f} m" if "mean_formation_error_m" in r else ""
        print(f"{label:5s} obstacles {n:2d}: success {r['success_rate']:.3f}  collisions {r['collision_rate']:.3f}"
              f"  timeouts {r['timeout_rate']:.3f}  navigation time {nav}  average reward {r['average_reward']:.1f}{extra}",
              flush=True)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(rows, indent=2))
    if args.record_in_sidecar:
        if not rows[0].get("model"):
            print("usv-formation: error: --record-in-sidecar needs a learned policy's model", file=sys.stderr)
            return 2
        side = Path(rows[0]["model"]).with_suffix(".json")
        meta = json.loads(side.read_text())
        key = "evaluation" if args.policy == "gppo" else f"evaluation_{args.followers}_followers"
        meta[key] = {"command": "usv-formation " + " ".join(sys.argv[1:]) if argv_is_cli() else None,
                     "deterministic": True, "leader": None if args.policy == "gppo" else args.leader,
                     "code_version": code_version(),
                     "per_obstacle_count": {str(r["obstacles"]): {k: v for k, v in r.items() if k not in ("model", "policy")}
                                            for r in rows}}
        side.write_text(json.dumps(meta, indent=2))
        print(f"recorded the evaluation in {side}")
    return 0


def argv_is_cli() -> bool:
    return Path(sys.argv[0]).name in ("usv-formation", "cli.py", "__main__.py")


def code_version() -> str | None:
    """``git describe`` of the package's checkout (with -dirty), or None outside a git checkout."""
    import subprocess

    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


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
    rr.add_argument("--leader-policy", choices=["gppo", "los"], default="gppo",
                    help="leader_node policy (default: the shipped G-PPO leader)")
    rr.add_argument("--follower-policy", choices=["mha_mappo", "mappo", "forca"], default="mha_mappo",
                    help="follower_node policy (default: the shipped MHA-MAPPO followers for the scenario's count)")
    rr.add_argument("--require-success", action="store_true", help="exit 1 unless the episode succeeds")
    rr.set_defaults(func=_cmd_ros_run)
    t = sub.add_parser("train", help="train a policy in-process on the batched engine")
    t.add_argument("who", choices=["leader", "followers"])
    t.add_argument("--obstacles", type=int, default=10, help="dynamic obstacles per arena (1..10)")
    t.add_argument("--steps", type=int, default=4_000_000, help="environment steps")
    t.add_argument("--envs", type=int, default=None, help="parallel environments (default 128 leader, 64 followers)")
    t.add_argument("--followers", type=int, default=6, help="followers: number of followers (2..12)")
    t.add_argument("--algorithm", choices=["mha_mappo", "mappo"], default="mha_mappo", help="followers: the critic")
    t.add_argument("--leader", choices=["gppo", "los"], default="gppo", help="followers: who drives the virtual leader")
    t.add_argument("--leader-model", default=None, help="followers: G-PPO leader model (default: the shipped one)")
    t.add_argument("--pretrain", type=int, default=4, help="followers: DAgger iterations imitating F-ORCA first (0: none)")
    t.add_argument("--entropy", type=float, default=0.0, help="followers: entropy bonus (eq. 15's alpha)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--safety-form", choices=["paper", "shaped"], default="shaped")
    t.add_argument("--safety-weight", type=float, default=0.01)
    t.add_argument("--distance-weight", type=float, default=1.0)
    t.add_argument("--yaw-weight", type=float, default=0.2)
    t.add_argument("--lr", type=float, default=3e-4, help="actor and critic learning rate (Table 1: 3e-4)")
    t.add_argument("--init", default=None, help="start from this model's weights (fine-tuning)")
    t.add_argument("--resume", default=None, help="continue a run from its checkpoint (needs its .train_state.pt)")
    t.add_argument("--tensorboard", default=None, help="TensorBoard log directory (default: next to --out)")
    t.add_argument("--out", default=None, help="checkpoint path (default out/<algorithm>...pt)")
    t.set_defaults(func=_cmd_train)
    ev = sub.add_parser("evaluate", help="success rate, navigation time, reward, collisions on fresh seeds")
    ev.add_argument("--policy", choices=["gppo", "los", "mha_mappo", "mappo", "forca"], required=True,
                    help="leader: gppo, los; followers: mha_mappo, mappo, forca")
    ev.add_argument("--model", default=None, help="checkpoint (.pt with its .json sidecar); default: the shipped one")
    ev.add_argument("--followers", type=int, default=6, help="followers: number of followers")
    ev.add_argument("--leader", choices=["gppo", "los"], default="gppo", help="followers: who drives the virtual leader")
    ev.add_argument("--obstacles", default="10", help="N, a list '1,5,10' or a range '1-10'")
    ev.add_argument("--episodes", type=int, default=500)
    ev.add_argument("--seed", type=int, default=10_000, help="episode k uses seed + k")
    ev.add_argument("--json", default=None)
    ev.add_argument("--record-in-sidecar", action="store_true",
                    help="write the figures (and this command) into the model's JSON sidecar")
    ev.set_defaults(func=_cmd_evaluate)
    s = sub.add_parser("scenarios", help="list the shipped scenarios")
    s.set_defaults(func=_cmd_scenarios)
    args = ap.parse_args(argv)
    from .core.params import ParameterError

    try:
        return args.func(args)
    except (ParameterError, ValueError, FileNotFoundError) as exc:
        print(f"usv-formation: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
