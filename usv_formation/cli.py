"""The ``usv-formation`` command.

    usv-formation run --scenario triangle_static --out out/demo   simulate one episode (engine, classical controllers)
    usv-formation ros-run --scenario triangle_static --out out/demo  as ROS 2 processes (shipped models), recorded to a bag
    usv-formation scenarios                                       list the shipped scenarios
    usv-formation ais-import AIS.csv --out out/ais.yaml           AIS (CSV / NMEA) -> target ships of a scenario (docs/ais.md)
    usv-formation train leader --obstacles 10 --steps 4000000     G-PPO for the virtual leader
    usv-formation train followers --followers 6 --obstacles 5     MHA-MAPPO (--algorithm mappo: MAPPO)
    usv-formation train leader --algorithm sac --steps 800000     SAC (or ddpg) baseline, stable-baselines3
    usv-formation evaluate --policy gppo --obstacles 1-10         success, time, reward on fresh seeds
    usv-formation evaluate --policy mha_mappo --followers 6 --obstacles 5,10
    usv-formation benchmark --budget smoke --out out/bench        the paper's Figs. 7-12 into one folder (benchmark.py)

Learned policies default to the models shipped in usv_formation/models (docs/learning.md).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from .version import code_version


# the nodes' policy values (leader_node / follower_node registries), checked here before any process starts
ROS_LEADER_POLICIES = ["gppo", "los", "sac", "ddpg", "apf", "dwa"]
ROS_FOLLOWER_POLICIES = ["mha_mappo", "mappo", "forca", "fapf", "mpc"]


def _cmd_run(args) -> int:
    from tqdm import tqdm

    from .analysis.rollout import run_episode, summarize
    from .core.scenario import load_scenario
    from .analysis.plots import plot_run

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
    from .analysis.ros_run import run_ros_scenario

    s = run_ros_scenario(args.scenario, args.out, seed=args.seed, disturbance=args.disturbance or "",
                         timeout_s=args.timeout, leader_policy=args.leader_policy, follower_policy=args.follower_policy,
                         lockstep_timeout_s=args.lockstep_timeout, respawn=args.respawn,
                         respawn_delay_s=args.respawn_delay, dead_after_misses=args.dead_after_misses,
                         realtime_hz=args.realtime_hz, pace_hz=args.pace_hz)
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
    if summary.get("final_follower_speed_mps"):
        print("  final speed per follower: " + ", ".join(f"{x:.2f}" for x in summary["final_follower_speed_mps"]) + " m/s")
    print(f"  max speed {summary['max_speed_mps']:.2f} m/s, max rudder {summary['max_rudder_deg']:.1f} deg")


# what ``train WHO --algorithm`` accepts per WHO; the first is the default
TRAIN_ALGORITHMS = {"leader": ("gppo", "sac", "ddpg"), "followers": ("mha_mappo", "mappo")}


def _leader_reward_overrides(args) -> dict:
    """``train leader``'s reward overrides, the same for G-PPO, SAC and DDPG; the berth term
    (core/rewards.py) only when asked for, so that the sidecars of runs without it read as before."""
    overrides = {"safety_form": args.safety_form, "safety_weight": args.safety_weight,
                 "distance_weight": args.distance_weight, "yaw_weight": args.yaw_weight}
    for flag, value in (("--berth-distance", args.berth_distance), ("--berth-weight", args.berth_weight)):
        if not (value >= 0.0 and value < float("inf")):
            raise ValueError(f"argument {flag}: {value}: must be a number >= 0")
    if args.berth_weight != 0.0 or args.berth_distance != 0.0:
        overrides.update(berth_distance=args.berth_distance, berth_weight=args.berth_weight)
    return overrides


def _cmd_train_sb3_leader(args) -> int:
    """``train leader --algorithm sac|ddpg``: stable-baselines3 on the same leader task and rewards as G-PPO."""
    from .learn.sb3_leader import train_sb3_leader

    for flag, value in (("--init", args.init), ("--resume", args.resume)):
        if value:
            print(f"usv-formation: error: {flag} is not supported with --algorithm {args.algorithm} "
                  "(it is for G-PPO and the followers)", file=sys.stderr)
            return 2
    out = args.out or f"out/{args.algorithm}_leader.zip"
    if Path(out).suffix != ".zip":
        print(f"usv-formation: error: --out {out!r}: a {args.algorithm} model is an SB3 .zip", file=sys.stderr)
        return 2
    overrides = _leader_reward_overrides(args)
    tb = args.tensorboard or str(Path(out).with_suffix("")) + "_tb"
    reproduce = "usv-formation " + " ".join(sys.argv[1:]) if argv_is_cli() else None
    res = train_sb3_leader(args.algorithm, args.steps, args.seed, out, n_dynamic_obstacles=args.obstacles,
                           n_envs=args.envs or 16, tensorboard=tb, reward_overrides=overrides, learning_rate=args.lr,
                           command=reproduce, max_episodes=args.episodes)
    last = res["history"][-1]
    print(f"saved {out} (+ .json sidecar, .history.json): {last['steps']} steps, {last['episodes']} episodes, "
          f"success {last['success_rate']:.3f} over the last 200, {last['wall_s']:.0f} s; "
          f"TensorBoard: tensorboard --logdir {tb}")
    return 0


def _cmd_train(args) -> int:
    import torch

    torch.set_num_threads(1)  # deterministic under the seed; on 2 cores the engine is the bottleneck anyway
    allowed = TRAIN_ALGORITHMS[args.who]
    if args.algorithm is None:
        args.algorithm = allowed[0]
    elif args.algorithm not in allowed:
        print(f"usv-formation: error: argument --algorithm: {args.algorithm!r} is not an algorithm for "
              f"'train {args.who}'; allowed: {list(allowed)}", file=sys.stderr)
        return 2
    if args.episodes is not None:
        if not (args.who == "leader" and args.algorithm in ("sac", "ddpg")):
            print(f"usv-formation: error: argument --episodes: only for 'train leader --algorithm sac|ddpg' "
                  f"(got 'train {args.who} --algorithm {args.algorithm}'; G-PPO and the followers train --steps)",
                  file=sys.stderr)
            return 2
        if args.episodes < 1:
            print(f"usv-formation: error: argument --episodes: {args.episodes}: must be an integer >= 1",
                  file=sys.stderr)
            return 2
    elif args.steps is None:
        args.steps = 4_000_000
    if args.steps is not None and args.steps < 1:
        print(f"usv-formation: error: argument --steps: {args.steps}: must be an integer >= 1", file=sys.stderr)
        return 2
    if args.who == "leader" and args.algorithm in ("sac", "ddpg"):
        return _cmd_train_sb3_leader(args)
    if args.resume and args.init:
        print("usv-formation: error: --resume and --init exclude each other", file=sys.stderr)
        return 2
    if args.who == "leader":
        from .learn.gppo import GPPOConfig, GPPOTrainer

        overrides = _leader_reward_overrides(args)
        cfg = GPPOConfig(n_dynamic_obstacles=args.obstacles, n_envs=args.envs or 128, total_steps=args.steps, seed=args.seed,
                         reward_overrides=overrides, actor_lr=args.lr, critic_lr=args.lr, gamma=args.gamma,
                         lr_schedule=args.lr_schedule)
        trainer = GPPOTrainer(cfg)
        out = args.out or "out/gppo_leader.pt"
    else:
        from .learn.mappo import MAPPOConfig, MAPPOTrainer

        if args.reset_log_std is not None and not args.init:
            print(f"usv-formation: error: --reset-log-std {args.reset_log_std:g} acts on the model of --init, "
                  "and no --init was given", file=sys.stderr)
            return 2

        cfg = MAPPOConfig(n_followers=args.followers, critic="mha" if args.algorithm == "mha_mappo" else "concat",
                          leader=args.leader, leader_model=args.leader_model or "", n_dynamic_obstacles=args.obstacles,
                          n_envs=args.envs or 64, total_steps=args.steps, seed=args.seed, actor_lr=args.lr,
                          critic_lr=args.lr, pretrain_iterations=args.pretrain, entropy_coef=args.entropy,
                          teacher=args.teacher, pretrain_steps=args.pretrain_steps,
                          gamma=args.gamma, lr_schedule=args.lr_schedule, features=args.features,
                          gather_fraction=args.gather_fraction, static_fraction=args.static_fraction,
                          bootstrap_timeouts=args.bootstrap_timeouts,
                          success_hold_s=args.success_hold, park_error=args.park_error,
                          park_speed=args.park_speed, park_at_goal=args.park_at_goal,
                          mean_bound_coef=args.mean_bound, reset_log_std=args.reset_log_std,
                          restart_coef=args.restart_teacher, restart_label=args.restart_label,
                          restart_until_formed=args.restart_until_formed, critic_inputs=args.critic_inputs,
                          park_teacher=args.park_teacher or "", park_teacher_coef=args.park_teacher_weight,
                          park_teacher_radius=args.park_teacher_radius,
                          park_teacher_clearance=args.park_teacher_clearance,
                          shield_teacher_coef=args.shield_teacher, shield_horizon=args.shield_horizon)
        if args.success_reward:  # ours, not the paper's (core.rewards.FollowerRewardParams.success_reward)
            cfg.reward_overrides = {**cfg.reward_overrides, "success_reward": args.success_reward}
        for flag, value, low_ok in (("--collision-course", args.collision_course, True),
                                    ("--collision-course-horizon", args.collision_course_horizon, False)):
            if not (value < float("inf") and (value >= 0.0 if low_ok else value > 0.0)):
                raise ValueError(f"argument {flag}: {value}: must be a number {'>=' if low_ok else '>'} 0")
        if args.fellow_weight:  # ours, not the paper's (core.rewards.fellow_proximity_penalty)
            cfg.reward_overrides = {**cfg.reward_overrides, "fellow_weight": args.fellow_weight,
                                    "fellow_clearance": args.fellow_clearance}
        if args.collision_course:  # ours, not the paper's (core.rewards.collision_course_penalty)
            cfg.reward_overrides = {**cfg.reward_overrides, "collision_course_weight": args.collision_course,
                                    "collision_course_horizon": args.collision_course_horizon}
        trainer = MAPPOTrainer(cfg)
        out = args.out or f"out/{args.algorithm}_{args.followers}_followers.pt"
    if args.resume:
        trainer.resume(args.resume)
    elif args.init:
        state = torch.load(args.init, map_location="cpu", weights_only=True)
        if args.who == "followers":
            from .policies.checkpoints import sidecar_features

            side = Path(args.init).with_suffix(".json")
            meta = json.loads(side.read_text()) if side.exists() else {}  # a bare .pt: the default features
            try:
                loaded = trainer.load_init(state, sidecar_features(meta))
            except ValueError as exc:
                print(f"usv-formation: error: {exc}", file=sys.stderr)
                return 2
            print(f"--init {args.init}: " + ", ".join(loaded))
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


# learned leader policies of ``evaluate --policy`` -> their shipped model in usv_formation/models
LEARNED_LEADERS = {"gppo": "gppo_leader.pt", "sac": "sac_leader.zip", "ddpg": "ddpg_leader.zip"}


def _cmd_evaluate(args) -> int:
    from .learn.evaluate import FOLLOWER_POLICIES, evaluate_followers, evaluate_leader, sidecar_summary

    import torch

    torch.set_num_threads(1)
    rows = []
    for n in _obstacle_list(args.obstacles):
        if args.policy in FOLLOWER_POLICIES:
            model = args.model
            if model is None and args.policy not in ("forca", "fapf", "mpc"):  # the model-free ones have none
                from .policies.checkpoints import shipped_follower_model

                model = str(shipped_follower_model(args.followers, args.policy))
            r = evaluate_followers(args.policy, model=model, n_followers=args.followers, obstacles=n,
                                   episodes=args.episodes, seed=args.seed, leader=args.leader,
                                   disturbance=args.disturbance)
            label = f"{args.policy} x{args.followers}"
        else:
            model = args.model
            if model is None and args.policy in LEARNED_LEADERS:
                from .policies.checkpoints import shipped_model

                model = str(shipped_model(LEARNED_LEADERS[args.policy]))
            r = evaluate_leader(args.policy, model=model, obstacles=n, episodes=args.episodes, seed=args.seed,
                                disturbance=args.disturbance)
            label = args.policy
        rows.append(r)
        nav = "-" if r["navigation_time_s"] is None else f"{r['navigation_time_s']:.1f} s"
        extra = f"  formation error {r['mean_formation_error_m']:.2f} m" if "mean_formation_error_m" in r else ""
        print(f"{label:5s} {r['disturbance']} obstacles {n:2d}: success {r['success_rate']:.3f}  collisions {r['collision_rate']:.3f}"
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
        alone = args.policy in LEARNED_LEADERS  # a leader evaluated on its own
        key = "evaluation" if alone else f"evaluation_{args.followers}_followers"
        if rows[0].get("disturbance") not in (None, "calm"):
            key += "_" + rows[0]["disturbance"]
        meta[key] = {"command": "usv-formation " + " ".join(sys.argv[1:]) if argv_is_cli() else None,
                     "deterministic": True, "leader": None if alone else args.leader,
                     "code_version": code_version(),
                     "per_obstacle_count": {str(r["obstacles"]): sidecar_summary(r) for r in rows}}
        side.write_text(json.dumps(meta, indent=2))
        print(f"recorded the evaluation in {side}")
    return 0


def argv_is_cli() -> bool:
    return Path(sys.argv[0]).name in ("usv-formation", "cli.py", "__main__.py")


def _cmd_benchmark(args) -> int:
    """``benchmark``: the paper's comparisons (Figs. 7-12) into one folder (usv_formation/analysis/benchmark.py)."""
    from .analysis import benchmark as bm

    if args.write_results:
        path = bm.write_results(args.out, args.write_results)
        print(f"wrote {path} (figures in {Path(path).parent / 'figures' / 'benchmark'}) from {args.out}")
        return 0
    if args.budget not in bm.BUDGETS:
        raise bm.BenchmarkError(f"--budget {args.budget!r} is unknown; allowed: {list(bm.BUDGETS)}")
    if args.episodes is not None and args.episodes < 1:
        raise bm.BenchmarkError(f"--episodes must be >= 1, got {args.episodes}")
    parts = bm.parse_only(args.only)
    import shlex

    command = "usv-formation " + shlex.join(sys.argv[1:] if args.raw_argv is None else args.raw_argv)
    run = bm.Benchmark(bm.BUDGETS[args.budget], Path(args.out), seed=args.seed, parts=parts,
                       fig9_episodes=args.episodes, fig9_models=args.fig9_models, resume=args.resume,
                       leader_seed=args.fig9_leader_seed, follower_seed=args.fig9_follower_seed, command=command,
                       progress=not args.no_progress)
    rc = run.run()
    print(f"wrote {args.out}/manifest.json and {args.out}/summary.md"
          + (f"; {run.errors} method(s) failed, see manifest.json 'skipped'" if rc else ""))
    return rc


def _cmd_scenarios(args) -> int:
    from .core.scenario import available_scenarios, load_scenario

    for name in available_scenarios():
        print(f"{name:18s} {load_scenario(name).description}")
    return 0


def _cmd_ais_import(args) -> int:
    """``ais-import``: AIS CSV / NMEA -> a scenario YAML with the ships as timed target-ship tracks (docs/ais.md)."""
    from . import ais

    keep = ais.AisFilter(
        start=ais.parse_utc(args.start, "--start") if args.start else None,
        end=ais.parse_utc(args.end, "--end") if args.end else None,
        bbox=tuple(ais.parse_numbers(args.bbox, "--bbox", 4, "LAT_MIN,LON_MIN,LAT_MAX,LON_MAX")) if args.bbox else None,
        mmsi=ais.parse_mmsi_list(args.mmsi),
    )
    origin = tuple(ais.parse_numbers(args.origin, "--origin", 2, "LAT,LON")) if args.origin else None
    origin = ais.resolve_origin(origin, args.template)  # a template's geo_origin fixes the frame
    size = tuple(ais.parse_numbers(args.default_size, "--default-size", 2, "LENGTH,BEAM in m")) if args.default_size else None
    if args.max_issues < 0:
        raise ValueError(f"--max-issues {args.max_issues}: must be >= 0")
    result = ais.import_ais(args.inputs, fmt=args.format, keep=keep, origin=origin, resample_s=args.resample,
                            max_gap_s=args.max_gap, max_speed_kn=args.max_speed, default_size=size)
    out = ais.write_scenario(result, args.out, template=args.template, name=args.name)
    if args.report:
        Path(args.report).parent.mkdir(parents=True, exist_ok=True)
        Path(args.report).write_text(json.dumps(ais.report_dict(result, out), indent=2))
    for line in ais.summary_lines(result, out, max_issues=args.max_issues, template=args.template):
        print(line)
    if args.report:
        print(f"  report: {args.report}")
    return 0


def _cmd_report(args) -> int:
    """``report BAG``: Table 4, Fig. 13-style snapshots and the run's figures, from a bag alone."""
    from .analysis.report import print_report, report_from_bag

    bag = Path(args.bag)
    if not bag.exists():
        raise FileNotFoundError(f"bag {str(bag)!r} does not exist (a rosbag2 directory or an .mcap file)")
    bag_dir = bag if bag.is_dir() else bag.parent
    out = Path(args.out) if args.out else bag_dir.parent / "report"
    r = report_from_bag(bag, out, scenario=args.scenario)
    print_report(r)
    print(f"  wrote {out / 'table4.md'}, {out / 'table4.csv'}, {r['snapshots']}, {r['plot']} and {out / 'report.json'}")
    return 0


def _cmd_panama(args) -> int:
    """``panama``: the README's main job, the Fig. 13 run as ROS processes, recorded, then reported from its bag."""
    from .analysis.report import print_report, report_from_bag
    from .analysis.ros_run import launch_lines, launch_section
    from .ros.bag_reader import BagError
    from .ros.launch import RunInterrupted, record_ros_scenario

    out = Path(args.out)

    def report(s, interrupted):
        extra = {k: s[k] for k in ("seed", "disturbance", "controllers")}
        extra.update(interrupted=interrupted, launch=launch_section(s))
        return report_from_bag(s["bag"], out / "report", extra=extra)

    try:
        s = record_ros_scenario(args.scenario, out, seed=args.seed, disturbance=args.disturbance or "",
                                timeout_s=args.timeout, leader_policy=args.leader_policy,
                                follower_policy=args.follower_policy, lockstep_timeout_s=args.lockstep_timeout,
                                respawn=args.respawn, respawn_delay_s=args.respawn_delay,
                                dead_after_misses=args.dead_after_misses, tag="[panama]",
                                realtime_hz=args.realtime_hz, pace_hz=args.pace_hz)
    except RunInterrupted as exc:  # write what the bag holds, then exit 128 + signal in main()
        try:
            r = report(exc.run, True)
            print(f"[panama] interrupted after {r['time_s']:.1f} s of sim time; partial report in {out / 'report'}")
        except (BagError, OSError, ValueError) as err:
            print(f"[panama] interrupted; no report: {err}")
        raise
    print(f"[panama] recorded {s['bag']} in {s['wall_time_s']:.1f} s of wall time; the report, from the bag:")
    r = report(s, False)
    print_report(r)
    for line in launch_lines(r["launch"], tag="[panama]"):
        print(line)
    print(f"  wrote {out / 'report' / 'table4.md'} (and .csv), {r['snapshots']}, {r['plot']}")
    print(f"  replay: replay_node --ros-args -p bag:={s['bag']}   (or `ros2 bag play {s['bag']}` where rosbag2 is installed)")
    return 0 if r["success"] or not args.require_success else 1


def _ros_run_arguments(p: argparse.ArgumentParser, *, scenario: str, out: str, timeout: float) -> None:
    """The options of a scenario run as ROS processes (``ros-run``, ``panama``)."""
    p.add_argument("--scenario", default=scenario, help=f"scenario name or YAML path (default {scenario}; "
                   "e.g. one made by ais-import)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--disturbance", choices=["calm", "verification"], default=None,
                   help="verification: the wind and waves of section 4.1 (default: the scenario's, calm)")
    p.add_argument("--out", default=out)
    p.add_argument("--timeout", type=float, default=timeout, help="wall-clock limit in seconds")
    p.add_argument("--leader-policy", choices=ROS_LEADER_POLICIES, default="gppo",
                   help="leader_node policy (default: the shipped G-PPO leader; sac, ddpg: the shipped SB3 leaders)")
    p.add_argument("--follower-policy", choices=ROS_FOLLOWER_POLICIES, default="mha_mappo",
                   help="follower_node policy (default: the shipped MHA-MAPPO followers for the scenario's count)")
    p.add_argument("--require-success", action="store_true", help="exit 1 unless the run succeeds")
    p.add_argument("--respawn", action="store_true",
                   help="start a leader_node or follower_node that dies again (a new process, same parameters), "
                        "as ros2 launch's respawn=True; the report counts the respawns and the sim's missed steps")
    p.add_argument("--respawn-delay", type=float, default=1.0, metavar="S",
                   help="with --respawn: seconds between a node's death and its new start (default 1.0)")
    p.add_argument("--dead-after-misses", type=int, default=None, metavar="N",
                   help="sim_node's dead_after_misses: consecutive missed steps after which a node is no longer "
                        "waited for (default: the sim's, 3); a large N keeps the sim stepping at --lockstep-timeout "
                        "while a respawned node starts")
    p.add_argument("--realtime-hz", type=float, default=None, metavar="HZ",
                   help="run the sim in real time, HZ steps per second of wall time (sim_node mode:=realtime), "
                        "instead of lockstep; a node that is late misses the tick")
    p.add_argument("--pace-hz", type=float, default=None, metavar="HZ",
                   help="lockstep, but at most HZ steps per second of wall time (sim_node max_rate_hz): a run to "
                        "watch that still ends as the in-process run does (misses only at --lockstep-timeout)")
    p.add_argument("--lockstep-timeout", type=float, default=1.0,
                   help="sim_node's lockstep_timeout_s: seconds it waits for every answer before it counts a miss "
                        "and applies a fallback command (default 1.0; raise it on a loaded machine when the run "
                        "must be the in-process run exactly)")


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
    _ros_run_arguments(rr, scenario="triangle_static", out="out/ros_run", timeout=600.0)
    rr.set_defaults(func=_cmd_ros_run)
    t = sub.add_parser("train", help="train a policy in-process on the batched engine")
    t.add_argument("who", choices=["leader", "followers"])
    t.add_argument("--obstacles", type=int, default=10, help="dynamic obstacles per arena (1..10)")
    t.add_argument("--steps", type=int, default=None,
                   help="environment steps (default 4,000,000; with --episodes only a cap, default: as many as "
                        "that many episodes can take)")
    t.add_argument("--episodes", type=int, default=None, metavar="N",
                   help="leader sac/ddpg: stop after N ended episodes (rounded up to a multiple of --envs), "
                        "Fig. 7's budget")
    t.add_argument("--envs", type=int, default=None,
                   help="parallel environments (default 128 leader, 16 leader sac/ddpg, 64 followers)")
    t.add_argument("--followers", type=int, default=6, help="followers: number of followers (2..12)")
    t.add_argument("--algorithm", choices=sorted({a for v in TRAIN_ALGORITHMS.values() for a in v}), default=None,
                   help="leader: gppo (default), sac, ddpg (stable-baselines3); followers: mha_mappo (default), mappo")
    t.add_argument("--leader", choices=["gppo", "los"], default="gppo", help="followers: who drives the virtual leader")
    t.add_argument("--leader-model", default=None, help="followers: G-PPO leader model (default: the shipped one)")
    t.add_argument("--pretrain", type=int, default=4, help="followers: DAgger iterations imitating the teacher first (0: none)")
    t.add_argument("--teacher", choices=["forca", "mpc"], default="forca",
                   help="followers: the DAgger teacher, F-ORCA (the paper's) or our model-predictive follower")
    t.add_argument("--pretrain-steps", type=int, default=128, help="followers: environment steps per DAgger iteration")
    t.add_argument("--gather-fraction", type=float, default=0.0,
                   help="followers: share of training episodes that are gatherings (the leader holds at its start, "
                        "the followers start 40-90 m out and must park; Fig. 10's task)")
    t.add_argument("--static-fraction", type=float, default=0.0,
                   help="followers: share of the arena's obstacles that lie still on the start-goal line "
                        "(every shipped one moves; a bank or a moored hull does not)")
    t.add_argument("--features", choices=["lidar_orca", "lidar_orca_motion_fellows"], default="lidar_orca",
                   help="followers: the actor's features, the 36 of lidar, place and ORCA, or those with each beam's "
                        "range rate and the two nearest fellows' shared states (70; docs/followers.md)")
    t.add_argument("--critic-inputs", choices=["observations", "true_state"], default="observations",
                   help="followers: what the centralised critic sees, the followers' observations, or those and the "
                        "nearest circles' true motion (ours, training only; core/critic_state.py)")
    t.add_argument("--entropy", type=float, default=0.0, help="followers: entropy bonus (eq. 15's alpha)")
    t.add_argument("--success-reward", type=float, default=0.0,
                   help="followers: reward paid to every follower when the formation succeeds (ours; 0: the paper's eqs. 18-23 alone)")
    t.add_argument("--collision-course", type=float, default=0.0, metavar="W",
                   help="followers: a penalty of up to W a step for a course that meets an obstacle circle within "
                        "--collision-course-horizon s, from the true states (ours; 0: off; docs/followers.md)")
    t.add_argument("--collision-course-horizon", type=float, default=10.0, metavar="S",
                   help="followers: the horizon of --collision-course, s")
    t.add_argument("--fellow-weight", type=float, default=0.0, metavar="W",
                   help="followers: a penalty of up to W a step for a hull within --fellow-clearance m (rim to rim) "
                        "of another vessel of the formation (ours; 0: off; eq. 22 counts obstacles only)")
    t.add_argument("--fellow-clearance", type=float, default=6.0, metavar="M",
                   help="followers: with --fellow-weight, the gap in m below which the penalty grows")
    t.add_argument("--success-hold", type=float, default=0.0,
                   help="followers: seconds the formation must stay formed before a training episode ends as a "
                        "success (0: the moment it forms, as evaluation counts it)")
    t.add_argument("--park-error", type=float, default=0.0, metavar="M",
                   help="followers: a gathering (the leader holding station) succeeds only once every follower is "
                        "within M m of its place and below --park-speed (ours; 0: within d_e^2, as evaluation counts it)")
    t.add_argument("--park-speed", type=float, default=0.2, metavar="MPS",
                   help="followers: the speed below which a follower counts as parked (with --park-error)")
    t.add_argument("--mean-bound", type=float, default=0.0, metavar="W",
                   help="followers: weight of a penalty on the actor's mean outside the action box, "
                        "W E[max(|mu| - 1, 0)^2] (ours; 0: off, the paper's loss)")
    t.add_argument("--reset-log-std", type=float, default=None, metavar="X",
                   help="followers: with --init, set the actor's log standard deviation to X (in the unit "
                        "action box) instead of the model's")
    t.add_argument("--restart-teacher", type=float, default=0.0, metavar="W",
                   help="followers: weight of an imitation loss toward the MPC's nominal law on the states where a "
                        "follower stands still out of its place while the leader is stopped (ours; 0: off)")
    t.add_argument("--restart-label", choices=["law", "mpc"], default="law",
                   help="followers: with --restart-teacher, label with the MPC's nominal law alone (law) or its "
                        "plan against the fellows' shared states and the present scan (mpc)")
    t.add_argument("--restart-until-formed", action="store_true",
                   help="followers: with --restart-teacher, label a follower once stuck on its whole way back "
                        "(until within d_e^2, the leader moving on or the episode's end), not at the stop only")
    t.add_argument("--park-teacher", default=None, metavar="MODEL",
                   help="followers: a follower model (.pt with its sidecar), or 'law' (the MPC's nominal law), "
                        "whose actions label the park, the "
                        "states where the leader holds station and a follower is within --park-teacher-radius of "
                        "its place (ours; needs --park-teacher-weight)")
    t.add_argument("--park-teacher-weight", type=float, default=0.0, metavar="W",
                   help="followers: weight of an imitation loss toward --park-teacher's actions on those states "
                        "(ours; 0: off; excludes --restart-teacher)")
    t.add_argument("--park-teacher-radius", type=float, default=10.0, metavar="M",
                   help="followers: with --park-teacher, label a follower within M m of its place")
    t.add_argument("--park-teacher-clearance", type=float, default=0.0, metavar="M",
                   help="followers: with --park-teacher, label only where the follower's nearest lidar return is "
                        "at least M m off (0: everywhere within the radius)")
    t.add_argument("--shield-teacher", type=float, default=0.0, metavar="W",
                   help="followers: weight of an imitation loss toward a speed that keeps clear, from the true "
                        "states, where a follower's straight run at its speed would hit an obstacle circle within "
                        "--shield-horizon s (training only; ours; 0: off; excludes --restart-teacher and --park-teacher)")
    t.add_argument("--shield-horizon", type=float, default=5.0, metavar="S",
                   help="followers: with --shield-teacher, the look-ahead of the straight runs, s")
    t.add_argument("--park-at-goal", action="store_true",
                   help="followers: the random arena's episodes too succeed only on the park (--park-error, "
                        "--park-speed) once the leader is at its goal (ours; training only, evaluation counts d_e^2)")
    t.add_argument("--bootstrap-timeouts", action="store_true",
                   help="followers: bootstrap an episode cut by the time limit with the critic's value instead of counting it as an end")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--safety-form", choices=["paper", "shaped"], default="shaped")
    t.add_argument("--safety-weight", type=float, default=0.01)
    t.add_argument("--distance-weight", type=float, default=1.0)
    t.add_argument("--yaw-weight", type=float, default=0.2)
    t.add_argument("--berth-distance", type=float, default=0.0, metavar="M",
                   help="leader: with --berth-weight, a penalty -w (M - d_m) for obstacles closer than M m (ours; the "
                        "formation's half-width plus a margin, so that the leader leaves room for its ring; 0: off)")
    t.add_argument("--berth-weight", type=float, default=0.0, metavar="W", help="leader: weight of the berth term")
    t.add_argument("--lr", type=float, default=3e-4, help="actor and critic learning rate (Table 1: 3e-4)")
    t.add_argument("--lr-schedule", choices=["constant", "linear"], default="constant",
                   help="constant, or linear from --lr to 0 at --steps")
    t.add_argument("--gamma", type=float, default=0.95,
                   help="G-PPO / MAPPO discount factor (Table 1: 0.95, a 10 s horizon at the 0.5 s control period)")
    t.add_argument("--init", default=None, help="start from this model's weights (fine-tuning; followers: the actor, and the critic where it fits)")
    t.add_argument("--resume", default=None, help="continue a run from its checkpoint (needs its .train_state.pt)")
    t.add_argument("--tensorboard", default=None, help="TensorBoard log directory (default: next to --out)")
    t.add_argument("--out", default=None, help="checkpoint path (default out/<algorithm>...pt)")
    t.set_defaults(func=_cmd_train)
    ev = sub.add_parser("evaluate", help="success rate, navigation time, reward, collisions on fresh seeds")
    ev.add_argument("--policy", choices=["gppo", "los", "sac", "ddpg", "apf", "dwa", "mha_mappo", "mappo", "forca", "fapf", "mpc"],
                    required=True, help="leader: gppo, los, sac, ddpg, apf, dwa; followers: mha_mappo, mappo, forca, fapf, mpc")
    ev.add_argument("--model", default=None,
                    help="checkpoint (.pt, or .zip for sac/ddpg, with its .json sidecar); default: the shipped one")
    ev.add_argument("--followers", type=int, default=6, help="followers: number of followers")
    ev.add_argument("--leader", choices=["gppo", "los"], default="gppo", help="followers: who drives the virtual leader")
    ev.add_argument("--obstacles", default="10", help="N, a list '1,5,10' or a range '1-10'")
    ev.add_argument("--episodes", type=int, default=500)
    ev.add_argument("--seed", type=int, default=10_000, help="episode k uses seed + k")
    ev.add_argument("--disturbance", choices=["calm", "verification"], default=None,
                    help="wind and waves of params/disturbance.yaml (default: the scenario's, calm; "
                         "'verification' is the paper's verification sea)")
    ev.add_argument("--json", default=None)
    ev.add_argument("--record-in-sidecar", action="store_true",
                    help="write the figures (and this command) into the model's JSON sidecar")
    ev.set_defaults(func=_cmd_evaluate)
    s = sub.add_parser("scenarios", help="list the shipped scenarios")
    s.set_defaults(func=_cmd_scenarios)
    rp = sub.add_parser("report", help="Table 4, Fig. 13 snapshots and the run's figures, recomputed from a bag alone")
    rp.add_argument("bag", help="a recorded run: rosbag2 directory (with metadata.yaml) or .mcap file")
    rp.add_argument("--scenario", default=None, help="scenario name or YAML (default: the one the bag's sim/status names)")
    rp.add_argument("--out", default=None, help="output folder (default: 'report' beside the bag)")
    rp.set_defaults(func=_cmd_report)
    pa = sub.add_parser("panama", help="main job: the Panama Canal run (Fig. 13) as ROS 2 processes, bag, Table 4 report")
    _ros_run_arguments(pa, scenario="panama", out="out/panama", timeout=1800.0)
    pa.set_defaults(func=_cmd_panama)
    ai = sub.add_parser("ais-import", help="AIS data (MarineCadastre CSV or NMEA AIVDM/AIVDO) -> a scenario's target ships",
                        description="Read AIS files, filter, project to ENU metres, split at gaps, resample, and write "
                                    "a scenario YAML whose target_ships are the tracks (docs/ais.md).")
    ai.add_argument("inputs", nargs="+", metavar="INPUT", help="AIS files: .csv (MarineCadastre layout) or NMEA text")
    ai.add_argument("--out", required=True, help="scenario YAML to write")
    ai.add_argument("--format", choices=["auto", "csv", "nmea"], default="auto",
                    help="input format (default: told from each file's first line)")
    ai.add_argument("--start", default=None, help="window start, ISO 8601 (UTC unless a zone is given); scenario t = 0")
    ai.add_argument("--end", default=None, help="window end, ISO 8601 (UTC unless a zone is given)")
    ai.add_argument("--bbox", default=None, metavar="LAT_MIN,LON_MIN,LAT_MAX,LON_MAX", help="keep fixes inside this box")
    ai.add_argument("--mmsi", nargs="+", default=None, help="keep only these ships (space- or comma-separated)")
    ai.add_argument("--origin", default=None, metavar="LAT,LON",
                    help="ENU origin (default: the template's geo_origin, else the --bbox centre, else the median "
                         "of the kept fixes)")
    ai.add_argument("--resample", type=float, default=10.0, metavar="S",
                    help="sample period of the tracks in s (default 10; 0: keep the AIS fixes' own times)")
    ai.add_argument("--max-gap", type=float, default=120.0, metavar="S",
                    help="longest time between fixes that is interpolated; a longer gap splits the track (default 120)")
    ai.add_argument("--max-speed", type=float, default=50.0, metavar="KN",
                    help="faster implied motion between fixes is a jump: stray fix dropped or track split (default 50; 0: off)")
    ai.add_argument("--default-size", default=None, metavar="LENGTH,BEAM",
                    help="size (m) for ships whose AIS data has none (default: such ships are left out)")
    ai.add_argument("--template", default=None,
                    help="scenario (YAML path or shipped name) to keep, replacing only its target_ships")
    ai.add_argument("--name", default=None, help="scenario name (default: the template's, else --out's file name)")
    ai.add_argument("--report", default=None, metavar="FILE.json", help="write settings, counts, ships and all issues")
    ai.add_argument("--max-issues", type=int, default=20, help="issues printed (all go to --report; default 20)")
    ai.set_defaults(func=_cmd_ais_import)
    from .analysis.benchmark import BUDGETS, LEADER_SEED_BASE, FOLLOWER_SEED_BASE, PARTS, budget_table

    bmp = sub.add_parser("benchmark", help="the paper's comparisons (Figs. 7-12): curves, tables, ROS scenario bags",
                         description="Training curves (Figs. 7-8), success and navigation time against obstacles "
                         "(Fig. 9, CSV/Markdown/PNG) and the scripted scenarios over ROS 2 (Figs. 10-12), with "
                         "manifest.json and summary.md, into --out. Budgets (per method and seed):\n" + budget_table(),
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    bmp.add_argument("--budget", default="smoke", help=f"one of {list(BUDGETS)} (table above; default smoke)")
    bmp.add_argument("--out", default="out/benchmark", help="output folder")
    bmp.add_argument("--seed", type=int, default=0, help="first training seed (the budget's seeds: seed, seed+1, ...)")
    bmp.add_argument("--only", default=None, help=f"comma-separated parts of {','.join(PARTS)} (default: all)")
    bmp.add_argument("--episodes", type=int, default=None, help="Fig. 9 episodes per cell (default: the budget's)")
    bmp.add_argument("--fig9-models", choices=["shipped", "trained"], default="shipped",
                     help="Fig. 9 evaluates the shipped models, or those fig7/fig8 trained into --out")
    bmp.add_argument("--fig9-leader-seed", type=int, default=LEADER_SEED_BASE, help="Fig. 9 leader cells: episode k on this + k")
    bmp.add_argument("--fig9-follower-seed", type=int, default=FOLLOWER_SEED_BASE, help="Fig. 9 follower cells: this + k")
    bmp.add_argument("--resume", action="store_true", help="reuse the finished runs and cells in --out (same settings)")
    bmp.add_argument("--no-progress", action="store_true", help="no progress bars")
    bmp.add_argument("--write-results", default=None, metavar="DOC.md",
                     help="only write this Markdown document (e.g. docs/results.md) from --out's CSVs and manifest")
    bmp.set_defaults(func=_cmd_benchmark, raw_argv=list(argv) if argv is not None else None)
    args = ap.parse_args(argv)
    from .core.params import ParameterError
    from .ros.launch import LaunchError

    try:
        return args.func(args)
    except (ParameterError, ValueError, FileNotFoundError) as exc:
        print(f"usv-formation: error: {exc}", file=sys.stderr)
        return 2
    except LaunchError as exc:  # the run's processes are stopped already; one line, no traceback
        print(f"usv-formation: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:  # Ctrl-C: the launcher stopped its processes and wrote what it could
        signum = getattr(exc, "signum", signal.SIGINT)
        print(f"usv-formation: interrupted ({signal.Signals(signum).name})", file=sys.stderr)
        return 128 + int(signum)


if __name__ == "__main__":
    sys.exit(main())
