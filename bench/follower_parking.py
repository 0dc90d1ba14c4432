"""Fig. 10's skill on many starts: followers parking around a leader that holds station.

    python bench/follower_parking.py --policy mha_mappo [--model M] --followers 6 \\
        --episodes 200 --seed 900000 [--obstacles 1] [--park-error 1.0] [--park-speed 0.2] [--json out.json]

Every episode is a random-arena *gathering* (``core.scenario.RandomArena.gather_fraction`` 1):
the leader holds station at its start and the followers start 40-90 m out, near their places'
bearings, heading back in, with ``--obstacles`` of the arena's moving obstacles about. Two
ends are counted on the same episodes (the same policy, the same seeds):

- *formed*: every follower within d_e^2 = 2 m of its place (the paper's end, evaluation's);
- *parked*: every follower within ``--park-error`` m of its place and below ``--park-speed`` m/s
  (the issue's "within 1 m below 0.2 m/s"; ``core.tasks.FormationTask``'s ``park_error``),
  within the scenario's 150 s.

The same policy class as ``usv-formation evaluate`` and the nodes (``learn.evaluate.evaluate_followers``).
Per end: the success rate and, for the parked end, the followers' final distance and speed in
the episodes that did not park (median and worst), so that "stopped 1.5 m off" and "still under
way" are told apart.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from usv_formation.learn.evaluate import FOLLOWER_POLICIES, evaluate_followers  # noqa: E402


def measure(policy: str, model: str | None, followers: int, episodes: int, seed: int, obstacles: int,
            park_error: float, park_speed: float) -> dict:
    if model is None and policy in ("mha_mappo", "mappo"):
        from usv_formation.policies.checkpoints import shipped_follower_model

        model = str(shipped_follower_model(followers, policy))
    common = dict(model=model, n_followers=followers, obstacles=obstacles, episodes=episodes, seed=seed,
                  gather_fraction=1.0)
    formed = evaluate_followers(policy, park_error=0.0, **common)
    parked = evaluate_followers(policy, park_error=park_error, park_speed=park_speed, **common)
    out = {"policy": policy, "model": model, "followers": followers, "episodes": episodes,
           "seed": seed, "obstacles": obstacles, "park_error_m": park_error, "park_speed_mps": park_speed}
    for name, r in (("formed", formed), ("parked", parked)):
        out[name] = {k: round(r[k], 3) for k in ("success_rate", "collision_rate", "timeout_rate")}
        out[name]["time_s"] = None if r["navigation_time_s"] is None else round(r["navigation_time_s"], 1)
    timeouts = [f for f in parked["failures"] if f["outcome"] == "timeout"]
    if timeouts:
        err = np.array([f["follower_error_m"] for f in timeouts])
        spd = np.array([f["follower_speed_mps"] for f in timeouts])
        out_of_park = (err >= park_error) | (spd >= park_speed)
        out["parked"]["not_parked_followers"] = {
            "count": int(out_of_park.sum()),
            "error_m_median": round(float(np.median(err[out_of_park])), 2),
            "error_m_max": round(float(err[out_of_park].max()), 2),
            "speed_mps_median": round(float(np.median(spd[out_of_park])), 2),
            "stopped_share": round(float((spd[out_of_park] < park_speed).mean()), 3)}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", default="mha_mappo", choices=list(FOLLOWER_POLICIES))
    ap.add_argument("--model", default=None, help="follower checkpoint (default: the shipped one)")
    ap.add_argument("--followers", type=int, default=6)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=900000, help="episode k on seed + k")
    ap.add_argument("--obstacles", type=int, default=1, help="moving obstacles of the arena (1..10)")
    ap.add_argument("--park-error", type=float, default=1.0, help="m")
    ap.add_argument("--park-speed", type=float, default=0.2, help="m/s")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if not a.park_error > 0:
        ap.error(f"argument --park-error: {a.park_error}: must be > 0 m")
    r = measure(a.policy, a.model, a.followers, a.episodes, a.seed, a.obstacles, a.park_error, a.park_speed)
    print(json.dumps(r))
    if a.json:
        Path(a.json).write_text(json.dumps(r, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
