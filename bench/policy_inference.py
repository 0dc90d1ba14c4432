"""Per-step inference time of the learned policies as the policy nodes run them.

    NUMBA_NUM_THREADS=1 .venv/bin/python bench/policy_inference.py [--steps 2000] [--follower-model PATH] [--json FILE]

One step is what ``leader_node policy:=gppo`` / ``follower_node policy:=mha_mappo`` do per
observation once its messages are in: the messages turned into the node's observation
(``ros.senses.leader_senses_from_msgs`` / ``follower_senses_from_msgs``), the 31 / 36 features
built (for the follower including ORCA on its own lidar returns, ``core.scan_orca``), the
GRU forward pass (torch, one thread, as in the nodes) and the command. DDS transport and the
executor are not included (see ``bench/ros_lockstep.py`` for whole lockstep steps).

The messages come from an engine run of ``random_arena`` with 10 dynamic obstacles (LOS
leader, F-ORCA followers, auto-reset), so the lidar has returns and ORCA has neighbours.
Reported: median and 99th percentile over ``--steps`` steps (after a warm-up), as wall time
and as the thread's CPU time (which leaves out time the process waited for a core: on a busy
machine the wall-time p99 measures the scheduler), and the split into observation building
and forward pass. The follower model is the shipped
``mha_mappo_<F>_followers.pt`` if there is one, else an untrained checkpoint of the same
architecture written to a temporary directory (the same cost per step).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _json_out import write_json  # noqa: E402

from usv_formation.core.tasks import FormationTask  # noqa: E402
from usv_formation.core.vessel import VesselParams  # noqa: E402
from usv_formation.core.world import FormationParams  # noqa: E402
from usv_formation.policies.checkpoints import shipped_follower_model  # noqa: E402
from usv_formation.ros import convert as cv  # noqa: E402
from usv_formation.policies import FollowerContext  # noqa: E402
from usv_formation.policies.engine import engine_followers  # noqa: E402
from usv_formation.ros.follower_node import follower_offset, make_follower_policy  # noqa: E402
from usv_formation.policies import LeaderContext  # noqa: E402
from usv_formation.ros.leader_node import make_leader_policy  # noqa: E402
from usv_formation.ros.senses import follower_senses_from_msgs, leader_senses_from_msgs  # noqa: E402

WARMUP = 50


def recorded_messages(n_steps: int, seed: int = 0):
    """Per step: (leader odom, scan, joint_states, goal) and (follower_1 odom, scan, joint_states, leader odom)."""
    task = FormationTask("random_arena", 1, seed=seed, overrides={"n_dynamic_obstacles": 10})
    w = task.world
    fol = engine_followers("forca", w)  # the task's own LOS controller drives the leader
    out = []
    for k in range(n_steps):
        st = cv.stamp_from_ns(k * 500_000_000)
        eta, nu, rud = w.vessels.eta[0], w.vessels.nu[0], w.vessels.rudder[0]
        l_odom = cv.odom_msg(st, "leader", eta[0], nu[0])
        leader = (l_odom, cv.scan_msg(st, "leader", w.obs["leader_scan"][0]), cv.joint_state_msg(st, "leader", rud[0]),
                  w.goal[0].copy())
        follower = (cv.odom_msg(st, "follower_1", eta[1], nu[1]),
                    cv.scan_msg(st, "follower_1", w.obs["follower_scan"][0, 0]),
                    cv.joint_state_msg(st, "follower_1", rud[1]), l_odom)
        out.append((leader, follower))
        task.step(fol(w))
    return out, w.scenario


def timed(fn, items):
    """Wall time and this thread's CPU time (ms) per call, warm-up dropped."""
    wall = np.empty(len(items))
    cpu = np.empty(len(items))
    for i, it in enumerate(items):
        c0 = time.thread_time_ns()
        t0 = time.perf_counter_ns()
        fn(it)
        wall[i] = time.perf_counter_ns() - t0
        cpu[i] = time.thread_time_ns() - c0
    return wall[WARMUP:] * 1e-6, cpu[WARMUP:] * 1e-6


def stats(times) -> dict:
    wall, cpu = times
    return {"median_ms": float(np.median(wall)), "p99_ms": float(np.percentile(wall, 99)), "mean_ms": float(wall.mean()),
            "cpu_median_ms": float(np.median(cpu)), "cpu_p99_ms": float(np.percentile(cpu, 99)), "steps": int(wall.size)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=2000, help="timed steps per policy (>= 1000)")
    ap.add_argument("--follower-model", default=None, help="MHA-MAPPO checkpoint (default: shipped, else untrained)")
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args()
    if args.steps < 1000:
        ap.error("--steps must be >= 1000")
    torch.set_num_threads(1)  # as in the nodes
    n = args.steps + WARMUP
    print(f"recording {n} steps of random_arena (10 dynamic obstacles) ...", flush=True)
    steps, sc = recorded_messages(n)

    vp, fp = VesselParams.from_file(), FormationParams.from_file()
    leader = make_leader_policy("gppo", LeaderContext(fp, vp, sc.control_period), cruise_speed=4.0,
                                goal_radius=sc.goal_radius)

    tmp = None
    model = Path(args.follower_model) if args.follower_model else shipped_follower_model(sc.n_followers, "mha_mappo")
    if not model.exists():
        from usv_formation.learn.mappo import MAPPOConfig, MAPPOTrainer

        tmp = tempfile.TemporaryDirectory()
        model = Path(tmp.name) / "mha_mappo_untrained.pt"
        MAPPOTrainer(MAPPOConfig(n_followers=sc.n_followers, n_envs=4, rollout_steps=16, seq_len=16, minibatches=1,
                                 pretrain_iterations=0)).save(model)
        print(f"no shipped follower model: timing an untrained one of the same architecture ({model.name})")
    ctx = FollowerContext(sc.offsets_d, sc.offsets_theta, float(sc.spacing), fp, vp, float(sc.control_period), 0.5, sc)
    follower = make_follower_policy("mha_mappo", ctx.only(follower_offset(sc, 1)), model=str(model))

    def lead_step(m):
        odom, scan, js, goal = m[0]
        return leader.act(leader_senses_from_msgs(odom, scan, goal, js))[0]

    def lead_obs(m):
        odom, scan, js, goal = m[0]
        return leader.features(leader_senses_from_msgs(odom, scan, goal, js))[0]

    def fol_step(m):
        odom, scan, js, lodom = m[1]
        return follower.act(follower_senses_from_msgs(odom, scan, lodom, js))[0, 0]

    def fol_obs(m):
        odom, scan, js, lodom = m[1]
        return follower.observation(follower_senses_from_msgs(odom, scan, lodom, js))[0, 0]

    x_lead = np.stack([lead_obs(m) for m in steps])
    x_fol = np.stack([fol_obs(m) for m in steps])
    hits = float(np.mean((x_fol[:, :24] < 1.0).any(axis=1)))
    res = {
        "leader_gppo": {"step": stats(timed(lead_step, steps)), "observation": stats(timed(lead_obs, steps)),
                        "forward": stats(timed(lambda x: leader.net.act_unit(x[None]), list(x_lead)))},
        "follower_mha_mappo": {"step": stats(timed(fol_step, steps)), "observation": stats(timed(fol_obs, steps)),
                               "forward": stats(timed(lambda x: follower.net.act_unit(x[None, None]), list(x_fol)))},
        "follower_steps_with_lidar_returns": hits,
        "machine": {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                    "python": platform.python_version(), "torch": torch.__version__, "torch_threads": 1},
    }
    print(f"per-step inference over {args.steps} steps (after {WARMUP} warm-up), ms, median / p99; wall time, "
          "and in [] the thread's CPU time (the same without time lost to other processes on a busy machine)")
    for name, r in (("leader gppo", res["leader_gppo"]), ("follower mha_mappo", res["follower_mha_mappo"])):
        def f(x):
            return f"{x['median_ms']:.3f} / {x['p99_ms']:.3f} [{x['cpu_median_ms']:.3f} / {x['cpu_p99_ms']:.3f}]"

        print(f"  {name:19s} step {f(r['step'])}\n{'':23s}observation {f(r['observation'])}, forward {f(r['forward'])}")
    print(f"  follower steps with lidar returns (ORCA neighbours): {100 * hits:.0f} %")
    write_json(args.json, res, indent=2)
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
