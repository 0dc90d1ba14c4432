"""Engine throughput: vessel-steps per second of the batched formation task, beside VMAS.

    .venv/bin/python bench/engine_throughput.py [--envs 1024] [--steps 100] [--no-vmas] [--json FILE]

The measured step is the whole formation-task step: commands checked, vessel dynamics
(0.5 s control period in physics sub-steps), obstacles moved, 24-beam lidar for all 7
vessels, clearances and collisions, formation errors, ORCA v_new for the 6 followers,
rewards and auto-reset, for 1024 environments x 7 vessels (1 leader + 6 followers) x 10
dynamic obstacles. One vessel-step = one vessel advanced one control step. Actions are
uniform random within the action space; the leader runs its LOS controller.

VMAS 1.5.2 (navigation scenario, 7 agents, 24 lidar rays, 1024 envs) runs in the same
process afterwards (requirements-bench.txt), and the ratio is reported. Memory per
environment is the growth of the resident set between two world sizes, divided by the
difference in environments.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import platform
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from usv_formation.core.lidar import scan  # noqa: E402
from usv_formation.core.tasks import FormationTask  # noqa: E402


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def make_task(n_envs: int, seed: int = 0) -> FormationTask:
    return FormationTask("random_arena", n_envs, seed=seed, overrides={"n_dynamic_obstacles": 10}, auto_reset=True)


def time_it(fn, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


def measure_engine(n_envs: int, steps: int, seed: int = 0) -> dict:
    task = make_task(n_envs, seed)
    w = task.world
    E, F = n_envs, task.n_followers
    V = F + 1
    rng = np.random.default_rng(seed)
    acts = np.empty((16, E, F, 2))
    acts[..., 0] = rng.uniform(-task.rudder_limit, task.rudder_limit, size=(16, E, F))
    acts[..., 1] = rng.uniform(0.0, task.speed_limit, size=(16, E, F))
    for k in range(5):  # JIT warm-up and caches
        task.step(acts[k % 16])
    counter = iter(range(10**9))
    per_step = time_it(lambda: task.step(acts[next(counter) % 16]), steps)
    # components, each on the same state
    rud = np.zeros((E, V))
    spd = np.full((E, V), 3.0)
    dyn = time_it(lambda: w.vessels.step(rud, spd, w.dt, active=w.active), max(5, steps // 4))
    eta = w.vessels.eta
    lid = time_it(lambda: scan(eta[:, 1:], w.circles, w.segments, w.boxes, w.follower_self_box), max(5, steps // 4))
    sense = time_it(w.sense, max(5, steps // 4))
    exp = w.obs["expected"]
    orca = time_it(lambda: w._orca(slice(None), exp, w.obs["velocity"]), max(5, steps // 4))
    return {
        "n_envs": E, "n_vessels": V, "n_dynamic_obstacles": 10, "steps_timed": steps,
        "vessel_steps_per_s": E * V / per_step,
        "env_steps_per_s": E / per_step,
        "ms_per_step": per_step * 1e3,
        "components_ms": {"dynamics_all_vessels": dyn * 1e3, "lidar_followers": lid * 1e3,
                          "orca_followers": orca * 1e3, "sense_total": sense * 1e3},
    }


def memory_per_env(small: int = 64, large: int = 1024) -> dict:
    gc.collect()
    base = rss_mb()
    t_small = make_task(small)
    t_small.step(np.zeros((small, t_small.n_followers, 2)))
    mid = rss_mb()
    t_large = make_task(large)
    t_large.step(np.zeros((large, t_large.n_followers, 2)))
    top = rss_mb()
    del t_small, t_large
    per_env_kb = (top - mid) * 1024 / (large - small) if top > mid else float("nan")
    return {"rss_growth_mb_small": mid - base, "rss_growth_mb_large": top - mid,
            "kib_per_env": per_env_kb, "envs_small": small, "envs_large": large}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--envs", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=3, help="engine and VMAS are each measured this many times, alternating; medians reported")
    ap.add_argument("--no-vmas", action="store_true")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    import numba

    out = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__,
                       "numba": numba.__version__, "numba_threads": numba.get_num_threads()}}
    out["memory"] = memory_per_env(64, args.envs)
    vmas_fn = None
    if not args.no_vmas:
        try:
            from vmas_reference import measure_vmas
            vmas_fn = measure_vmas
        except ImportError as exc:  # pragma: no cover - depends on requirements-bench.txt
            print(f"VMAS not measured ({exc}); pip install -r requirements-bench.txt", file=sys.stderr)
    engine_runs, vmas_runs = [], []
    for r in range(args.repeats):
        engine_runs.append(measure_engine(args.envs, args.steps, seed=r))
        print(f"[{r + 1}/{args.repeats}] engine: {engine_runs[-1]['vessel_steps_per_s']:,.0f} vessel-steps/s", flush=True)
        if vmas_fn:
            vmas_runs.append(vmas_fn(n_envs=args.envs, n_agents=7, n_lidar_rays=24, steps=args.steps, warmup=10, seed=r))
            print(f"[{r + 1}/{args.repeats}] VMAS:   {vmas_runs[-1]['agent_steps_per_s']:,.0f} agent-steps/s", flush=True)
    med = float(np.median([e["vessel_steps_per_s"] for e in engine_runs]))
    out["engine_runs"] = engine_runs
    out["engine_vessel_steps_per_s_median"] = med
    if vmas_runs:
        vm = float(np.median([v["agent_steps_per_s"] for v in vmas_runs]))
        out["vmas_runs"] = vmas_runs
        out["vmas_agent_steps_per_s_median"] = vm
        out["ratio_engine_over_vmas"] = med / vm
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        Path(args.json).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
