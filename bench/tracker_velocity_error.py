"""How well the scan tracker knows how things move: its velocity against the truth, per disc.

    python bench/tracker_velocity_error.py --episodes 8 --steps 200 --seed 900000 --obstacles 5 [--json out.json]

Formation episodes are driven by the model-predictive follower (``mpc``, which runs its own
tracker); beside it a second :class:`~usv_formation.policies.scan_tracker.ScanTracker` reads
the same senses, and every disc it reports within ``--near`` metres of a follower is matched
to the true thing (circle or fellow follower) whose surface is nearest its centre, if within
3 m. Reported: the velocity error (m/s, median and 90th percentile), split into circles and
hulls, and by whether the disc's velocity came from an accepted constant-velocity fit. The
true states are used for scoring only.

By default the tracker is fed as the planner feeds it: the fellows' shared positions leave
their returns out (so no hull is scored) and no formation velocity is given.
``--no-shared-fellows`` feeds it as a follower without shared states would be (the fellows'
hulls tracked from scans, a small cluster without a fit taken to move with the leader).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from mpc_perception_gap import nearest_true_thing  # noqa: E402

from usv_formation.core.scan_orca import place_from_leader  # noqa: E402
from usv_formation.core.senses import follower_senses  # noqa: E402
from usv_formation.learn.mappo import make_formation_task  # noqa: E402
from usv_formation.policies import FOLLOWER_POLICIES, FollowerContext  # noqa: E402
from usv_formation.policies.engine import EngineFollowers  # noqa: E402
from usv_formation.policies.scan_tracker import ScanTracker  # noqa: E402


def _stats(e: np.ndarray) -> dict:
    if e.size == 0:
        return {"n": 0}
    return {"n": int(e.size), "median_mps": round(float(np.median(e)), 3), "p90_mps": round(float(np.percentile(e, 90)), 3)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--steps", type=int, default=200, help="control steps per episode (0.5 s each)")
    ap.add_argument("--seed", type=int, default=900_000)
    ap.add_argument("--obstacles", type=int, default=5)
    ap.add_argument("--followers", type=int, default=6)
    ap.add_argument("--near", type=float, default=30.0, help="m; discs farther from the follower are not scored")
    ap.add_argument("--warmup", type=int, default=20, help="steps not scored at the start")
    ap.add_argument("--no-shared-fellows", action="store_true",
                    help="track the fellows' hulls from scans (no shared states), as before they were shared")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    n = a.episodes
    cfg = SimpleNamespace(reward_overrides={}, scenario="random_arena", n_dynamic_obstacles=a.obstacles, layout="ring",
                          n_followers=a.followers, spacing=20.0, leader="gppo", leader_model="")
    task = make_formation_task(cfg, n, a.seed, auto_reset=False, observations=False)
    task.reset(seeds=a.seed + np.arange(n))
    ctx = FollowerContext.from_world(task.world)
    follow = EngineFollowers(FOLLOWER_POLICIES.get("mpc")(ctx, n), task.world)
    tracker = ScanTracker((n, ctx.n_followers), task.world.dt)
    C = task.world.n_circles
    parts = {"circle": [], "hull": [], "fitted": [], "not fitted": []}
    for k in range(a.steps):
        s = follower_senses(task.world)
        _, _, lead_v = place_from_leader(s.leader_eta, s.leader_nu, ctx.offsets_d, ctx.offsets_theta,
                                         ctx.fp.min_course_speed)
        if a.no_shared_fellows:
            cen, rad, vel, on = tracker.update(s.eta, s.ranges, s.range_max, formation_velocity=lead_v)
        else:
            cen, rad, vel, on = tracker.update(s.eta, s.ranges, s.range_max, known_xy=s.fellow_eta[..., :2])
        j, surface, true_v = nearest_true_thing(task.world, s.eta, cen)
        dist = np.hypot(cen[..., 0] - s.eta[..., None, 0], cen[..., 1] - s.eta[..., None, 1])
        scored = on & (surface < 3.0) & (dist < a.near)
        if k >= a.warmup:
            err = np.hypot(*(vel - true_v)[scored].T)
            fitted = tracker.fitted.reshape(scored.shape)[scored]
            hull = (j >= C)[scored]
            parts["circle"].append(err[~hull])
            parts["hull"].append(err[hull])
            parts["fitted"].append(err[fitted])
            parts["not fitted"].append(err[~fitted])
        task.step(follow())
    out = {k: _stats(np.concatenate(v)) for k, v in parts.items()}
    for k, v in out.items():
        print(f"{k:>11}: " + (f"n {v['n']}, median {v['median_mps']:.2f} m/s, p90 {v['p90_mps']:.2f} m/s" if v["n"] else "none"))
    if a.json:
        Path(a.json).write_text(json.dumps({"command": "python bench/tracker_velocity_error.py " + " ".join(sys.argv[1:]),
                                            **out}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
