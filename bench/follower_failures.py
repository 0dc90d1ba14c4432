"""Failure table of a follower policy on fresh seeds: per failed episode, which vessel failed and how.

    python bench/follower_failures.py --policy mha_mappo --followers 6 --obstacles 5,10 \\
        --episodes 500 --seed 700000 [--model M] [--json out.json]

Kinds (``usv_formation.learn.evaluate.classify_failure``): leader collision; a follower hit an
obstacle, ship or coast while slow (< ``--slow-speed``) or under way; follower-follower; a
timeout with the leader short of its goal, or home with a follower not formed (its distance
to its place and speed at the end are reported). Rates are over all episodes.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from usv_formation.learn.evaluate import FAILURE_KINDS, FOLLOWER_POLICIES, evaluate_followers  # noqa: E402


def table(res: dict, rp=None) -> dict:
    """Rates per failure kind; ``rp`` (``FollowerRewardParams``, default ``params/training.yaml``'s)
    gives d_e^2 and S_2 for the out-of-place followers of the timeouts."""
    if rp is None:
        from usv_formation.core.rewards import load_reward_params

        rp = load_reward_params()[1]
    max_error, emergency_distance = rp.max_error, rp.emergency_distance
    n = res["episodes"]
    fails = res["failures"]
    rows = {}
    for kind in FAILURE_KINDS:
        fk = [f for f in fails if f["kind"] == kind]
        row = {"rate": len(fk) / n, "count": len(fk)}
        if fk and kind.startswith("timeout"):
            row["worst_error_m_median"] = float(np.median([f["worst_error_m"] for f in fk]))
            row["worst_speed_mps_median"] = float(np.median([f["worst_speed_mps"] for f in fk]))
            row["leader_goal_distance_m_median"] = float(np.median([f["leader_goal_distance_m"] for f in fk]))
            # every follower out of place at the end (not just the worst): how near an obstacle it
            # waits; inside S_2 eqs. 18 and 21 pay it nothing either way, outside it eq. 18 costs -10
            out = [(c, v) for f in fk for e, v, c in zip(f["follower_error_m"], f["follower_speed_mps"],
                                                       f.get("follower_clearance_m", [])) if e >= max_error]
            if out:
                row["unformed_followers"] = len(out)
                row["unformed_within_S2_share"] = float(np.mean([c < emergency_distance for c, _ in out]))
                row["unformed_clearance_m_median"] = float(np.median([c for c, _ in out]))
                row["unformed_speed_mps_median"] = float(np.median([v for _, v in out]))
        elif fk:
            row["speed_mps_median"] = float(np.median([f["speed_mps"] for f in fk]))
            row["step_median"] = float(np.median([f["step"] for f in fk]))
            row["by_vessel"] = {str(v): sum(f["vessel"] == v for f in fk) for v in sorted({f["vessel"] for f in fk})}
        rows[kind] = row
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", default="mha_mappo", choices=FOLLOWER_POLICIES)
    ap.add_argument("--model", default=None, help="follower .pt (default for mha_mappo / mappo: the shipped one)")
    ap.add_argument("--followers", type=int, default=6)
    ap.add_argument("--obstacles", default="5,10", help="comma-separated obstacle counts")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--seed", type=int, default=700_000, help="episode k runs on seed + k (fresh: not a training seed)")
    ap.add_argument("--leader", default="gppo", choices=("gppo", "los"))
    ap.add_argument("--leader-model", default=None, help="G-PPO leader .pt (default: the shipped one)")
    ap.add_argument("--slow-speed", type=float, default=0.5, help="m/s below which a follower counts as slow")
    ap.add_argument("--disturbance", choices=("calm", "verification"), default=None,
                    help="wind and waves (default: the scenario's, calm)")
    ap.add_argument("--json", default=None, help="write the table and every failure record here")
    a = ap.parse_args(argv)
    model = a.model
    if model is None and a.policy in ("mha_mappo", "mappo"):
        from usv_formation.policies.checkpoints import shipped_model

        model = str(shipped_model(f"{a.policy}_{a.followers}_followers.pt"))
    out = {"command": " ".join(["python", "bench/follower_failures.py"] + list(argv if argv is not None else sys.argv[1:])),
           "cells": []}
    for n_obs in [int(x) for x in a.obstacles.split(",")]:
        res = evaluate_followers(a.policy, model=model, n_followers=a.followers, obstacles=n_obs, episodes=a.episodes,
                                 seed=a.seed, leader=a.leader, leader_model=a.leader_model, slow_speed=a.slow_speed,
                                 disturbance=a.disturbance)
        rows = table(res)
        print(f"\n{a.policy}, {a.followers} followers, {n_obs} obstacles, {res['disturbance']}, {a.episodes} episodes from seed {a.seed}: "
              f"success {res['success_rate']:.3f}")
        print(f"  {'kind':28s} {'rate':>6s}  details")
        for kind, row in rows.items():
            det = {k: (round(v, 2) if isinstance(v, float) else v) for k, v in row.items() if k not in ("rate", "count")}
            print(f"  {kind:28s} {row['rate']:6.3f}  {det if row['count'] else ''}")
        out["cells"].append({"obstacles": n_obs, "success_rate": res["success_rate"], "table": rows,
                             "failures": res["failures"], "model": model, "policy": a.policy,
                             "followers": a.followers, "episodes": a.episodes, "seed": a.seed,
                             "disturbance": res["disturbance"]})
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
