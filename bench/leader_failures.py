"""Why the leader collides: every collision of the leader task (Fig. 9), with the thing it hit.

    python bench/leader_failures.py --policy gppo --obstacles 10 --episodes 500 --seed 700000 [--json out.json]

Runs the episodes of ``usv-formation evaluate --policy gppo`` (the leader task's configuration:
the network's raw commands, no slow-down or hold; episode k on seed + k) and, for every episode
that ends in a collision, finds the obstacle hit (the circle whose surface is nearest the
leader at impact) and reports:

- the obstacle's speed and its **crossing angle**, the angle between its velocity and the
  leader's heading at impact (0 deg: it came from behind, overtaking; 90: crossing; 180: head on);
- its **bearing when first seen** (from the bow, deg, +port) and the **time to impact when first
  seen** (s): first seen = the first step a lidar return lay within 0.5 m of its surface;
- the leader's speed and rudder when it first saw it and at impact, and its least speed over
  the last 5 s (a leader that stopped for it shows ~0).

The true states are used only to attribute a collision; the policy sees what it always sees.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from usv_formation.core.senses import BEAM_ANGLES, leader_senses  # noqa: E402
from usv_formation.core.tasks import LeaderTask  # noqa: E402
from usv_formation.core.guidance import wrap_angle  # noqa: E402

SEEN_M = 0.5  # m; a return this close to a circle's surface is a sighting of it


def _bins(values, edges, labels):
    v = np.asarray(values, dtype=float)
    return {lab: int(((v >= lo) & (v < hi)).sum()) for lab, lo, hi in zip(labels, edges[:-1], edges[1:])}


def analyse(policy: str = "gppo", obstacles: int = 10, episodes: int = 500, seed: int = 700_000,
            model: str | None = None) -> dict:
    from usv_formation.policies import LEADER_POLICIES, LeaderContext
    from usv_formation.policies.checkpoints import shipped_model
    from usv_formation.policies.leaders import LearnedLeaderPolicy

    task = LeaderTask("random_arena", episodes, seed=seed, auto_reset=False,
                      overrides={"n_dynamic_obstacles": obstacles})
    task.reset(seeds=seed + np.arange(episodes))
    w = task.world
    cls = LEADER_POLICIES.get(policy)
    ctx = LeaderContext.from_world(w)
    if issubclass(cls, LearnedLeaderPolicy):
        lead = cls.for_leader_task(ctx, episodes, model=model or str(shipped_model(cls.model_file)))
    else:
        lead = cls(ctx, episodes)
    E, C = episodes, w.n_circles
    first_seen = np.full((E, C), np.nan)  # s
    seen_bearing = np.full((E, C), np.nan)  # rad from the bow
    seen_speed = np.full((E, C), np.nan)
    seen_rudder = np.full((E, C), np.nan)
    history_speed: list[np.ndarray] = []
    done = np.zeros(E, dtype=bool)
    success = np.zeros(E, dtype=bool)
    records = []
    max_steps = int(np.ceil(w.scenario.duration / w.dt)) + 1
    for _ in range(max_steps):
        s = leader_senses(w)
        # sightings: a return within SEEN_M of a circle's surface
        ang = s.eta[:, 2, None] + BEAM_ANGLES
        pts = np.stack([s.eta[:, 0, None] + s.ranges * np.cos(ang), s.eta[:, 1, None] + s.ranges * np.sin(ang)], -1)
        hit = s.ranges < s.range_max - 1e-3
        d = np.hypot(pts[:, :, None, 0] - w.circles[:, None, :, 0], pts[:, :, None, 1] - w.circles[:, None, :, 1]) \
            - w.circles[:, None, :, 2]
        seen = ((np.abs(d) < SEEN_M) & hit[:, :, None]).any(axis=1) & (w.circles[:, :, 2] > 0)  # (E, C)
        new = seen & np.isnan(first_seen) & ~done[:, None]
        if new.any():
            e, c = np.nonzero(new)
            first_seen[e, c] = w.t[e]
            rel = w.circles[e, c, :2] - s.eta[e, :2]
            seen_bearing[e, c] = wrap_angle(np.arctan2(rel[:, 1], rel[:, 0]) - s.eta[e, 2])
            seen_speed[e, c] = s.nu[e, 0]
            seen_rudder[e, c] = s.rudder[e]
        cmd = lead.act(s)
        _, _, term, trunc, info = task.step(cmd)
        history_speed.append(w.vessels.nu[:, 0, 0].copy())
        new_done = (term | trunc) & ~done
        for e in np.flatnonzero(new_done & info["collision"]):
            p, psi = w.vessels.eta[e, 0, :2], w.vessels.eta[e, 0, 2]
            surf = np.hypot(*(w.circles[e, :, :2] - p).T) - w.circles[e, :, 2]
            surf = np.where(w.circles[e, :, 2] > 0, surf, np.inf)
            c = int(np.argmin(surf))
            v = w.circle_vel[e, c]
            last = np.array(history_speed[-int(round(5.0 / w.dt)):])[:, e]
            rec = {"seed": int(seed + e), "t": float(w.t[e]), "obstacle_speed_mps": round(float(np.hypot(*v)), 3),
                   "obstacle_radius_m": round(float(w.circles[e, c, 2]), 2),
                   "crossing_angle_deg": round(math.degrees(abs(wrap_angle(math.atan2(v[1], v[0]) - psi)))
                                               if np.hypot(*v) > 1e-6 else float("nan"), 1),
                   "leader_speed_mps": round(float(w.vessels.nu[e, 0, 0]), 3),
                   "leader_rudder_deg": round(math.degrees(float(w.vessels.rudder[e, 0])), 1),
                   "least_speed_last_5s_mps": round(float(last.min()), 3)}
            if np.isfinite(first_seen[e, c]):
                rec.update(first_seen_t=float(first_seen[e, c]),
                           time_to_impact_when_seen_s=round(float(w.t[e] - first_seen[e, c]), 2),
                           bearing_when_seen_deg=round(math.degrees(float(seen_bearing[e, c])), 1),
                           leader_speed_when_seen_mps=round(float(seen_speed[e, c]), 3),
                           leader_rudder_when_seen_deg=round(math.degrees(float(seen_rudder[e, c])), 1))
            records.append(rec)
        success |= new_done & info["success"]
        done |= new_done
        if done.all():
            break
    summary = summarise(records, episodes)
    return {"policy": policy, "obstacles": obstacles, "episodes": episodes, "seed": seed,
            "success_rate": float(success.mean()), "collision_rate": len(records) / episodes,
            "summary": summary, "collisions": records}


def summarise(records: list[dict], episodes: int) -> dict:
    if not records:
        return {"n": 0}
    col = {k: np.array([r.get(k, np.nan) for r in records], dtype=float) for k in records[0] if k != "seed"}
    for k in ("time_to_impact_when_seen_s", "bearing_when_seen_deg", "leader_speed_when_seen_mps"):
        col[k] = np.array([r.get(k, np.nan) for r in records], dtype=float)
    med = {k: round(float(np.nanmedian(v)), 2) for k, v in col.items() if np.isfinite(v).any()}
    return {
        "n": len(records),
        "median": med,
        "crossing_angle_deg": _bins(col["crossing_angle_deg"], [0, 45, 135, 180.01],
                                    ["from behind (0-45)", "crossing (45-135)", "head on (135-180)"]),
        "obstacle_speed_mps": _bins(col["obstacle_speed_mps"], [0, 1.0, 1.5, 9.9], ["< 1", "1-1.5", ">= 1.5"]),
        "time_to_impact_when_seen_s": _bins(col["time_to_impact_when_seen_s"], [0, 5, 10, 20, 1e9],
                                            ["< 5", "5-10", "10-20", ">= 20"]),
        "stopped_before_impact": int((col["least_speed_last_5s_mps"] < 0.3).sum()),
        "never_seen": int(np.isnan(col["time_to_impact_when_seen_s"]).sum()),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", default="gppo", choices=("gppo", "sac", "ddpg", "los", "apf", "dwa"))
    ap.add_argument("--model", default=None, help="checkpoint (default the shipped one)")
    ap.add_argument("--obstacles", type=int, default=10)
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--seed", type=int, default=700_000, help="episode k runs on seed + k (fresh: not a training seed)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.episodes < 1 or a.obstacles < 1:
        ap.error(f"--episodes ({a.episodes}) and --obstacles ({a.obstacles}) must be >= 1")
    res = analyse(a.policy, a.obstacles, a.episodes, a.seed, a.model)
    sm = res["summary"]
    print(f"{a.policy}, {a.obstacles} obstacles, {a.episodes} episodes from seed {a.seed}: success "
          f"{res['success_rate']:.3f}, collisions {res['collision_rate']:.3f} ({sm['n']})")
    if sm["n"]:
        for key in ("crossing_angle_deg", "obstacle_speed_mps", "time_to_impact_when_seen_s"):
            print(f"  {key}: " + ", ".join(f"{k} {v}" for k, v in sm[key].items()))
        print(f"  stopped (< 0.3 m/s) in the last 5 s: {sm['stopped_before_impact']}; never seen: {sm['never_seen']}")
        print("  medians: " + ", ".join(f"{k} {v}" for k, v in sm["median"].items()))
    if a.json:
        Path(a.json).write_text(json.dumps({"command": "python bench/leader_failures.py " + " ".join(sys.argv[1:]),
                                            **res}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
