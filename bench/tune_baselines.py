"""Grid search of the classical baselines' key parameters on training seeds; vessel limits for DWA.

    .venv/bin/python bench/tune_baselines.py [--methods apf dwa fapf] [--episodes 100] [--obstacles 5]
                                             [--seed 0] [--json FILE]
    .venv/bin/python bench/tune_baselines.py --measure      # DWA's acceleration and turning constants
    .venv/bin/python bench/tune_baselines.py --methods dwa --set dwa.horizon_s=2,3,4 ...   # another grid

Tuning: each method runs every point of its grid on the same ``episodes`` random arenas
(episode k on seed ``seed + k``, default seeds 0..99, the training range: evaluation uses
100000+ for the leader and 200000+ for the followers, so no tuning seed is an evaluation
seed) with ``obstacles`` dynamic obstacles. Every parameter not in the grid keeps its value of
``params/baselines.yaml``. The leaders run alone (``evaluate_leader``); F-APF runs 6 followers
behind the shipped G-PPO leader (``evaluate_followers``, as in the Fig. 9 evaluation). The best
point has the highest success rate; ties go to the lower collision rate, then the shorter mean
navigation time. The table (one row per point) and the best points are printed and, with
``--json``, written to a file. The chosen values are then copied by hand into
``params/baselines.yaml``, with the command and date beside them.

Measure: on the vessel model of ``params/vessel.yaml``, (a) the steady yaw rate for a grid of
speeds and rudder angles (after 100 s at a constant command), from which the tightest turn
radius ``u / r`` at the action limit (20 deg) and the steady-turn length ``L = u delta / r`` follow;
(b) from steady states at several speeds and rudder angles, the change of surge speed and yaw rate
within one control period (0.5 s) under the extreme commands (speed 5 or 0 m/s, rudder +-20 deg),
divided by the period: the accelerations the dynamic window may assume.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import sys
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _json_out import write_json  # noqa: E402

from usv_formation.policies.apf import APFParams  # noqa: E402
from usv_formation.policies.dwa import DWAParams  # noqa: E402
from usv_formation.policies.fapf import FAPFParams  # noqa: E402

GRIDS = {
    "apf": {"repulsion_gain": [2000.0, 8000.0, 32000.0, 64000.0, 128000.0],
            "influence_distance": [30.0, 45.0, 60.0],
            "turn_speed_fraction": [0.4, 0.7, 1.0]},
    "dwa": {"safety_distance": [10.0, 14.0, 18.0],
            "speed_weight": [1.0, 3.0, 6.0],
            "clearance_weight": [1.0, 2.0, 4.0],
            "horizon_s": [3.0, 4.0, 6.0]},
    "fapf": {"consensus_gain": [0.25, 0.5, 1.0],
             "repulsion_gain": [5.0, 10.0, 20.0, 40.0, 160.0],
             "influence_distance": [12.0, 24.0]},
}
PARAMS = {"apf": APFParams, "dwa": DWAParams, "fapf": FAPFParams}
KEYS = ("success_rate", "collision_rate", "timeout_rate", "navigation_time_s", "average_reward")


def run_point(method: str, params, episodes: int, obstacles: int, seed: int) -> dict:
    from usv_formation.learn.evaluate import evaluate_followers, evaluate_leader

    if method == "fapf":
        r = evaluate_followers("fapf", n_followers=6, obstacles=obstacles, episodes=episodes, seed=seed,
                               baseline_params=params)
        return {k: r[k] for k in KEYS + ("follower_collision_rate", "mean_formation_error_m")}
    r = evaluate_leader(method, obstacles=obstacles, episodes=episodes, seed=seed, baseline_params=params)
    return {k: r[k] for k in KEYS}


def rank_key(row: dict):
    nav = row["navigation_time_s"]
    return (-row["success_rate"], row["collision_rate"], math.inf if nav is None else nav)


def tune(method: str, episodes: int, obstacles: int, seed: int) -> dict:
    base = PARAMS[method].from_file()
    grid = GRIDS[method]
    names = list(grid)
    rows = []
    t0 = time.time()
    print(f"== {method}: {' x '.join(f'{n} {grid[n]}' for n in names)} ({episodes} episodes, seeds {seed}.."
          f"{seed + episodes - 1}, {obstacles} obstacles)", flush=True)
    for values in itertools.product(*(grid[n] for n in names)):
        point = dict(zip(names, values))
        res = run_point(method, replace(base, **point), episodes, obstacles, seed)
        rows.append({**point, **res})
        nav = "-" if res["navigation_time_s"] is None else f"{res['navigation_time_s']:.1f}"
        print("  " + "  ".join(f"{n}={v:g}" for n, v in point.items())
              + f"  | success {res['success_rate']:.2f}  collisions {res['collision_rate']:.2f}"
                f"  timeouts {res['timeout_rate']:.2f}  time {nav} s", flush=True)
    best = min(rows, key=rank_key)
    print(f"   best {method}: " + ", ".join(f"{n} = {best[n]:g}" for n in names)
          + f" (success {best['success_rate']:.2f}); {time.time() - t0:.0f} s", flush=True)
    return {"grid": grid, "fixed": {k: v for k, v in asdict(base).items() if k not in grid}, "rows": rows,
            "best": best, "wall_s": time.time() - t0}


def measure(dt: float = 0.5) -> dict:
    from usv_formation.core.vessel import VesselBatch, VesselParams

    vp = VesselParams.from_file()
    rmax = vp.action_rudder_max
    speeds = np.array([1.0, 2.0, 3.0, 4.0])
    rudders = np.radians([5.0, 10.0, 15.0, 20.0])
    U, D = np.meshgrid(speeds, rudders, indexing="ij")
    n = U.size
    vb = VesselBatch(vp, n, 1)
    vb.reset(np.zeros((n, 1, 3)), np.stack([U.ravel(), np.zeros(n), np.zeros(n)], -1)[:, None])
    for _ in range(int(100.0 / dt)):
        vb.step(D.reshape(n, 1), U.reshape(n, 1), dt)
    u_ss, r_ss = vb.nu[:, 0, 0].reshape(U.shape), vb.nu[:, 0, 2].reshape(U.shape)
    length = D * u_ss / r_ss  # L = u delta / r
    radius_full = (u_ss / r_ss)[:, -1]
    print("steady turns (after 100 s): rows speed command", speeds.tolist(), "m/s, columns rudder",
          np.degrees(rudders).round(1).tolist(), "deg")
    print("  yaw rate r (rad/s):\n", np.round(r_ss, 4))
    print("  steady-turn length L = u delta / r (m):\n", np.round(length, 2))
    print("  turn radius u / r at 20 deg (m):", np.round(radius_full, 2))
    rows = []
    for u0 in (0.0, 1.0, 2.0, 3.0, 4.0):
        for d0 in (-rmax, 0.0, rmax):
            vb = VesselBatch(vp, 2, 1)
            vb.reset(np.zeros((2, 1, 3)), np.tile([u0, 0.0, 0.0], (2, 1))[:, None])
            for _ in range(120):
                vb.step(np.full((2, 1), d0), np.full((2, 1), u0), dt)
            nu0 = vb.nu.copy()
            # full ahead with the rudder swung to the other side (or to port from amidships), and stop
            swing = -rmax if d0 > 0 else rmax
            vb.step(np.array([[swing], [swing]]), np.array([[5.0], [0.0]]), dt)
            du = (vb.nu[:, 0, 0] - nu0[:, 0, 0]) / dt
            dr = (vb.nu[:, 0, 2] - nu0[:, 0, 2]) / dt
            rows.append({"u0": float(nu0[0, 0, 0]), "rudder0_deg": math.degrees(d0), "r0": float(nu0[0, 0, 2]),
                         "surge_accel": float(du[0]), "surge_decel": float(-du[1]), "yaw_accel": float(abs(dr[0]))})
            print(f"  from u {nu0[0, 0, 0]:.2f} m/s, rudder {math.degrees(d0):+.0f} deg: accel {du[0]:.2f}, "
                  f"decel {-du[1]:.2f} m/s^2, yaw accel {abs(dr[0]):.3f} rad/s^2 (rudder to {math.degrees(swing):+.0f})")
    return {"speeds": speeds.tolist(), "rudders_deg": np.degrees(rudders).tolist(), "yaw_rate": r_ss.tolist(),
            "turn_length": length.tolist(), "turn_radius_full_rudder": radius_full.tolist(), "one_period": rows}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--methods", nargs="+", choices=list(GRIDS), default=list(GRIDS))
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--obstacles", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0, help="episode k uses seed + k; keep below 100000 (evaluation)")
    ap.add_argument("--measure", action="store_true", help="only measure DWA's vessel constants")
    ap.add_argument("--json", default=None, help="write the table here")
    ap.add_argument("--set", action="append", default=[], metavar="METHOD.PARAM=V1,V2,...",
                    help="replace one grid axis (or pin a parameter: one value), e.g. dwa.horizon_s=2,3,4; repeatable")
    args = ap.parse_args()
    for item in args.set:
        try:
            key, values = item.split("=", 1)
            method, name = key.split(".", 1)
            vals = [float(v) for v in values.split(",")]
        except ValueError:
            print(f"tune_baselines: --set {item!r} must read METHOD.PARAM=V1,V2,...", file=sys.stderr)
            return 2
        if method not in GRIDS or name not in PARAMS[method].__dataclass_fields__:
            print(f"tune_baselines: --set {item!r}: unknown method or parameter", file=sys.stderr)
            return 2
        GRIDS[method][name] = vals
    if args.measure:
        out = {"measure": measure()}
    else:
        if args.seed + args.episodes > 100_000:
            print("tune_baselines: the tuning seeds would reach the evaluation seeds (100000+)", file=sys.stderr)
            return 2
        import torch

        torch.set_num_threads(1)
        out = {"command": "bench/tune_baselines.py " + " ".join(sys.argv[1:]),
               "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
               "episodes": args.episodes, "obstacles": args.obstacles, "seed": args.seed,
               "numba_threads": os.environ.get("NUMBA_NUM_THREADS")}
        for m in args.methods:
            out[m] = tune(m, args.episodes, args.obstacles, args.seed)
    write_json(args.json, out, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
