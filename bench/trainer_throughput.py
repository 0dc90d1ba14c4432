"""Transitions per second that ``trainer_node`` collects from 1, 2, 4 lockstep sims, beside the
in-process collection of the same learner (G-PPO), in one run.

ROS: ``n`` ``sim_node`` processes, each in its own namespace (``/s1`` .. ``/sn``, lockstep, seeds
0, 1000, ...), and one ``trainer_node --ros-args -p algorithm:=gppo -p "namespaces:=[/s1,...]"``
that drives every vessel of every sim (the leader by the G-PPO policy it learns, the followers
by F-ORCA). The trainer's own history (``<out>.history.json``: per update the wall clock and
the time the update took) gives the collection time: from the end of the first update to the
end of the last, minus the updates (the first rollout is left out: it includes discovery,
network start-up and the first JIT compilations).

In-process: :meth:`usv_formation.learn.gppo.GPPOTrainer.collect` with ``n_envs = n`` on the same
scenario (the batched engine; one warm-up rollout, then the timed ones). The leader task
there has no followers (they are no obstacle to the leader; ``topic_rollouts`` docstring), so it
steps less than a sim does: the ratio shows what the topics cost per transition, not a like for
like engine comparison.

Every process runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` on this benchmark's own
``ROS_DOMAIN_ID`` and is ended by its process group at the end, also on failure.

    python bench/trainer_throughput.py --sims 1 2 4 --transitions 2048 --json out.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _json_out import write_json  # noqa: E402

from _ros_procs import REPO, ProcessGroup, exit_on_sigterm, ros_env  # noqa: E402

# a short random arena with two followers: on a 2-core machine, 4 sims + trainer still run
SCENARIO = """\
/**:
  ros__parameters:
    scenario:
      name: bench_arena
      kind: random
      description: "trainer_throughput: a random arena with two followers"
      duration: 30.0
      control_period: 0.5
      disturbance: calm
      leader:
        start: [0.0, 0.0, 0.0]
        goal: [250.0, 0.0]
        goal_radius: 10.0
        cruise_speed: 4.0
      formation:
        layout: ring
        n_followers: 2
        spacing: 20.0
      random_arena:
        n_dynamic_obstacles: 4
        start_goal_distance: 250.0
        obstacle_radius: [3.0, 8.0]
        obstacle_speed: [0.5, 2.0]
        lateral_spread: 40.0
        nominal_speed: 4.0
        spawn_clear_radius: 40.0
"""
N_DYNAMIC = 4


def ros_case(n: int, rollout_steps: int, updates: int, domain: int, work: Path, scenario: Path,
             timeout_s: float) -> dict:
    """``n`` lockstep sims + one trainer; transitions/s from the trainer's history."""
    log_dir = work / f"ros_{n}"
    out = log_dir / "gppo_bench.pt"
    env = ros_env(domain, log_dir)
    env["NUMBA_NUM_THREADS"] = "1"
    namespaces = [f"/s{i + 1}" for i in range(n)]
    with ProcessGroup(env, log_dir) as procs:
        for i, ns in enumerate(namespaces):
            procs.start_py(f"sim{i + 1}", "-m", "usv_formation.ros.sim_node", "--ros-args", "-r", f"__ns:={ns}",
                           "-p", f"scenario:={scenario}", "-p", "mode:=lockstep", "-p", f"seed:={1000 * i}")
        t0 = time.monotonic()
        trainer = procs.start_py("trainer", "-m", "usv_formation.ros.trainer_node", "--ros-args",
                                 "-p", "algorithm:=gppo", "-p", f"namespaces:=[{','.join(namespaces)}]",
                                 "-p", f"rollout_steps:={rollout_steps}",
                                 "-p", f"total_steps:={updates * rollout_steps * n}", "-p", f"out:={out}",
                                 "-p", f"scenario:={scenario}", "-p", "checkpoint_every:=100000")
        try:
            rc = trainer.wait(timeout=timeout_s)
        except Exception:
            raise RuntimeError(f"trainer with {n} sim(s) did not finish in {timeout_s} s:\n"
                               f"{procs.log('trainer')[-3000:]}") from None
        wall = time.monotonic() - t0
        cpu = dict(procs.cpu_snapshot())
        if rc != 0:
            raise RuntimeError(f"trainer with {n} sim(s) exited {rc}:\n{procs.log('trainer')[-3000:]}")
        for i in range(n):
            if procs.procs[i][1].poll() is not None:
                raise RuntimeError(f"sim{i + 1} exited early:\n{procs.log(f'sim{i + 1}')[-3000:]}")
    hist = json.loads(out.with_suffix(".history.json").read_text())
    summary = json.loads(out.with_suffix(".ros_summary.json").read_text())
    if len(hist) < 2:
        raise RuntimeError(f"need >= 2 updates for a timed rollout, got {len(hist)}")
    timed = hist[1:]
    collect_s = sum(b["wall_s"] - a["wall_s"] - b["update_s"] for a, b in zip(hist, timed))
    transitions = timed[-1]["steps"] - hist[0]["steps"]
    per_ns = {ns: v["transitions"] for ns, v in summary["per_namespace"].items()}
    return {"sims": n, "namespaces": namespaces, "transitions_timed": transitions, "collect_s": collect_s,
            "transitions_per_s": transitions / collect_s,
            "update_s_mean": sum(r["update_s"] for r in timed) / len(timed),
            "first_rollout_s": hist[0]["wall_s"] - hist[0]["update_s"], "wall_s": wall,
            "per_namespace_transitions": per_ns,
            "dropped_transitions": sum(v["dropped_transitions"] for v in summary["per_namespace"].values()),
            "cpu_s": cpu}


def inprocess_case(n: int, rollout_steps: int, rollouts: int, scenario: Path) -> dict:
    """The in-process trainer's ``collect()`` with ``n_envs = n``: one warm-up rollout, then timed ones."""
    import torch

    from usv_formation.learn.gppo import GPPOConfig, GPPOTrainer

    torch.set_num_threads(1)  # as trainer_node does
    tr = GPPOTrainer(GPPOConfig(scenario=str(scenario), n_envs=n, rollout_steps=rollout_steps, seed=0,
                                n_dynamic_obstacles=N_DYNAMIC))
    tr.collect()  # warm-up (JIT, first allocations)
    t0 = time.perf_counter()
    for _ in range(rollouts):
        tr.collect()
    dt = time.perf_counter() - t0
    transitions = rollouts * rollout_steps * n
    return {"n_envs": n, "transitions_timed": transitions, "collect_s": dt, "transitions_per_s": transitions / dt}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sims", type=int, nargs="+", default=[1, 2, 4], help="numbers of sims (one case each)")
    ap.add_argument("--rollout-steps", type=int, default=64, help="trainer rollout_steps (rows per sim per update)")
    ap.add_argument("--transitions", type=int, default=2048,
                    help="timed transitions per case (at least); plus one untimed rollout")
    ap.add_argument("--domain", type=int, default=int(os.environ.get("USV_BENCH_DOMAIN", "57")),
                    help="ROS_DOMAIN_ID for the processes (1..101)")
    ap.add_argument("--timeout", type=float, default=600.0, help="seconds per ROS case")
    ap.add_argument("--json", type=Path, help="write the results here")
    args = ap.parse_args(argv)
    if args.rollout_steps < 1 or args.transitions < 1 or any(n < 1 for n in args.sims):
        ap.error("--rollout-steps, --transitions and --sims must be >= 1")
    exit_on_sigterm()
    load = os.getloadavg()
    results = {"ros": {}, "inprocess": {}, "load_before": load, "cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory(prefix="trainer_throughput_") as tmp:
        work = Path(tmp)
        scenario = work / "bench_arena.yaml"
        scenario.write_text(SCENARIO)
        for n in args.sims:
            rollouts = max(1, math.ceil(args.transitions / (args.rollout_steps * n)))
            ip = inprocess_case(n, args.rollout_steps, rollouts, scenario)
            results["inprocess"][str(n)] = ip
            print(f"in-process n_envs={n}: {ip['transitions_per_s']:.0f} transitions/s "
                  f"({ip['transitions_timed']} in {ip['collect_s']:.2f} s)", flush=True)
            r = ros_case(n, args.rollout_steps, rollouts + 1, args.domain, work, scenario, args.timeout)
            results["ros"][str(n)] = r
            print(f"trainer_node, {n} sim(s): {r['transitions_per_s']:.1f} transitions/s "
                  f"({r['transitions_timed']} in {r['collect_s']:.1f} s of collection; updates "
                  f"{r['update_s_mean']:.2f} s each; per namespace {r['per_namespace_transitions']})", flush=True)
    one = results["ros"].get("1", {}).get("transitions_per_s")
    results["summary"] = {
        str(n): {"ros_transitions_per_s": results["ros"][str(n)]["transitions_per_s"],
                 "inprocess_transitions_per_s": results["inprocess"][str(n)]["transitions_per_s"],
                 "ros_over_inprocess": results["ros"][str(n)]["transitions_per_s"]
                 / results["inprocess"][str(n)]["transitions_per_s"],
                 "ros_over_one_sim": (results["ros"][str(n)]["transitions_per_s"] / one) if one else None}
        for n in args.sims}
    results["load_after"] = os.getloadavg()
    print("sims  trainer_node/s  in-process/s  ros/in-process  ros/(1 sim)")
    for n, s in results["summary"].items():
        rel = f"{s['ros_over_one_sim']:.2f}" if s["ros_over_one_sim"] is not None else "-"
        print(f"{n:>4}  {s['ros_transitions_per_s']:14.1f}  {s['inprocess_transitions_per_s']:12.0f}  "
              f"{s['ros_over_inprocess']:14.4f}  {rel:>11}")
    print(f"load average before {load[0]:.2f}, after {results['load_after'][0]:.2f} ({os.cpu_count()} CPUs)")
    write_json(args.json, results, indent=2, default=float)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    sys.exit(main())
