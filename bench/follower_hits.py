"""Where and how the followers are hit under way: the geometry of each hit and what a straight run would have done.

    python bench/follower_hits.py --policy mha_mappo --followers 6 --obstacles 10 --episodes 200 \\
        --seed 900000 [--model M] [--json out.json]

Runs ``usv-formation evaluate``'s episodes (``learn.evaluate.evaluate_followers``) and, for every
episode that ``classify_failure`` calls ``follower_obstacle_underway`` and whose follower touched
an obstacle circle, reports from the true states (a diagnostic, nothing a vessel senses):

- the circle's bearing from the hit follower's heading (0 ahead, +-90 abeam, 180 astern), its
  speed and radius, and who closed the gap at the hit (the follower's velocity toward the circle
  against the circle's toward the follower);
- the follower's distance to its place and its speed at the hit and 2, 5 and 10 s before;
- how long the circle's rim had been within 15 m;
- the leader's speed and its clearance to that circle at the hit;
- **straight runs**: from 3, 5 and 10 s before the hit, the follower's centre carried straight
  on along its heading of then at 0-5 m/s, the circle at its velocity of then, and whether the
  circle's rim would have stayed more than the hull radius + 1 m off for 15 s. A point that
  changes speed at once, not the hull: what the geometry allowed, not what the vessel could do.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter, deque
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _json_out import write_json  # noqa: E402

from usv_formation.learn.evaluate import FOLLOWER_POLICIES, evaluate_followers  # noqa: E402

LOOKBACK_S = (0.0, 2.0, 5.0, 10.0)  # the follower's error and speed at the hit and before it
RUN_FROM_S = (3.0, 5.0, 10.0)  # straight runs from these many seconds before the hit
RUN_SPEEDS = (0.0, 1.0, 2.0, 3.0, 4.0, 5.0)
RUN_HORIZON_S = 15.0
CLEAR_MARGIN_M = 1.0
NEAR_M = 15.0


def relative_bearing_deg(position: np.ndarray, heading: float, target: np.ndarray) -> float:
    """Bearing of ``target`` from a vessel at ``position`` with ``heading`` (rad, ENU), in deg
    in (-180, 180]: 0 dead ahead, positive to port (counter-clockwise)."""
    d = np.asarray(target, float) - np.asarray(position, float)
    a = (np.degrees(np.arctan2(d[1], d[0]) - heading) + 180.0) % 360.0 - 180.0
    return 180.0 if a == -180.0 else float(a)


def straight_run_clearance(position, heading: float, speed: float, centre, radius: float, velocity,
                           horizon_s: float = RUN_HORIZON_S, dt: float = 0.1) -> float:
    """Smallest distance (m) from a point run straight along ``heading`` at ``speed`` to the rim
    of a circle moving at constant ``velocity``, over ``horizon_s``."""
    t = np.arange(0.0, horizon_s + 1e-9, dt)[:, None]
    own = np.asarray(position, float)[None, :2] + speed * np.array([np.cos(heading), np.sin(heading)])[None] * t
    other = np.asarray(centre, float)[None, :2] + np.asarray(velocity, float)[None] * t
    return float((np.hypot(*(other - own).T) - radius).min())


class HitRecorder:
    """The ``on_step`` hook of ``evaluate_followers``: keeps the last seconds of the true states
    and, when an episode ends in a follower's collision with a circle, measures it (module docstring)."""

    def __init__(self, dt: float, slow_speed: float):
        self.dt = dt
        self.slow = slow_speed
        self.back = {s: int(round(s / dt)) for s in (*LOOKBACK_S, *RUN_FROM_S)}
        self.history: deque = deque(maxlen=max(self.back.values()) + 1)
        self.hits: dict[int, dict] = {}  # episode -> record

    def __call__(self, world, ended: np.ndarray) -> None:
        o = world.obs
        self.history.append({"eta": world.vessels.eta.copy(), "vel": o["velocity"].copy(),
                             "circles": world.circles.copy(), "circle_vel": world.circle_vel.copy(),
                             "error": o["follower_error"].copy(), "speed": o["speed"].copy()})
        r_hull = world.fp.vessel_radius
        for e in np.flatnonzero(ended & o["collided"].any(axis=1) & ~o["collided"][:, 0]):
            k = int(np.flatnonzero(o["collided"][e, 1:])[0])
            if o["speed"][e, 1 + k] < self.slow or o["follower_obstacle_clearance"][e, k] >= r_hull:
                continue  # a slow hit, or another USV's hull: not this bench's
            c = world.circles[e]
            p = world.vessels.eta[e, 1 + k]
            rim = np.hypot(c[:, 0] - p[0], c[:, 1] - p[1]) - c[:, 2]
            j = int(np.argmin(rim))
            if rim[j] >= r_hull:
                continue  # a ship or the coast, not a circle
            self.hits[int(e)] = self._measure(world, e, k, j, r_hull)

    def _at(self, seconds: float) -> dict:
        return self.history[max(0, len(self.history) - 1 - self.back[seconds])]

    def _measure(self, world, e: int, k: int, j: int, r_hull: float) -> dict:
        o = world.obs
        p, c, vo, vf = world.vessels.eta[e, 1 + k], world.circles[e, j], world.circle_vel[e, j], o["velocity"][e, 1 + k]
        u = (c[:2] - p[:2]) / max(float(np.hypot(*(c[:2] - p[:2]))), 1e-9)
        near_steps = 0
        for h in reversed(self.history):  # how long the rim has been within NEAR_M of the follower
            q, cc = h["eta"][e, 1 + k], h["circles"][e, j]
            if np.hypot(cc[0] - q[0], cc[1] - q[1]) - cc[2] >= NEAR_M:
                break
            near_steps += 1
        runs = {}
        for s in RUN_FROM_S:
            h = self._at(s)
            q = h["eta"][e, 1 + k]
            runs[str(s)] = [straight_run_clearance(q[:2], q[2], v, h["circles"][e, j, :2], h["circles"][e, j, 2],
                                                   h["circle_vel"][e, j]) > r_hull + CLEAR_MARGIN_M for v in RUN_SPEEDS]
        lead = world.vessels.eta[e, 0]
        return {"follower": k + 1, "t": float(world.t[e]),
                "bearing_deg": relative_bearing_deg(p[:2], p[2], c[:2]),
                "circle_speed_mps": float(np.hypot(*vo)), "circle_radius_m": float(c[2]),
                "closing_by_follower_mps": float(vf @ u), "closing_by_circle_mps": float(-vo @ u),
                "error_m": {str(s): float(self._at(s)["error"][e, k]) for s in LOOKBACK_S},
                "speed_mps": {str(s): float(self._at(s)["speed"][e, 1 + k]) for s in LOOKBACK_S},
                "near_s": near_steps * self.dt,
                "leader_speed_mps": float(o["speed"][e, 0]),
                "leader_clearance_m": float(np.hypot(c[0] - lead[0], c[1] - lead[1]) - c[2]),
                "straight_run_clears": runs}


def summary(hits: list[dict], episodes: int) -> dict:
    """The table of the module docstring over all hits (medians, shares)."""
    if not hits:
        return {"hits": 0, "episodes": episodes}
    b = np.abs([h["bearing_deg"] for h in hits])
    med = lambda key, s: float(np.median([h[key][str(s)] for h in hits]))  # noqa: E731
    clears = {str(s): np.array([h["straight_run_clears"][str(s)] for h in hits]) for s in RUN_FROM_S}
    return {
        "hits": len(hits), "episodes": episodes, "rate": len(hits) / episodes,
        "bearing_share": {"ahead (<45 deg)": float(np.mean(b < 45)), "abeam (45-135)": float(np.mean((b >= 45) & (b < 135))),
                          "astern (>=135)": float(np.mean(b >= 135))},
        "bearing_abs_quartiles_deg": np.percentile(b, [25, 50, 75]).round(1).tolist(),
        "circle_still_share": float(np.mean([h["circle_speed_mps"] < 0.05 for h in hits])),
        "circle_speed_median_mps": float(np.median([h["circle_speed_mps"] for h in hits])),
        "follower_closing_share": float(np.mean([h["closing_by_follower_mps"] > h["closing_by_circle_mps"] for h in hits])),
        "error_median_m": {str(s): med("error_m", s) for s in LOOKBACK_S},
        "speed_median_mps": {str(s): med("speed_mps", s) for s in LOOKBACK_S},
        "near_s_quartiles": np.percentile([h["near_s"] for h in hits], [25, 50, 75]).tolist(),
        "leader_within_25_m_share": float(np.mean([h["leader_clearance_m"] < 25.0 for h in hits])),
        "by_follower": dict(sorted(Counter(h["follower"] for h in hits).items())),
        "straight_run_clears_share": {s: dict(zip([f"{v:g} m/s" for v in RUN_SPEEDS], c.mean(axis=0).round(3).tolist()))
                                      for s, c in clears.items()},
        "some_speed_clears_share": {s: float(c.any(axis=1).mean()) for s, c in clears.items()},
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policy", default="mha_mappo", choices=list(FOLLOWER_POLICIES))
    ap.add_argument("--model", default=None, help="a .pt with its sidecar (default: the shipped model)")
    ap.add_argument("--followers", type=int, default=6)
    ap.add_argument("--obstacles", type=int, default=10)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=900_000)
    ap.add_argument("--slow-speed", type=float, default=0.5, help="m/s; a hit below it is a slow hit (not counted)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    for name in ("followers", "obstacles", "episodes"):
        if getattr(args, name) < 1:
            ap.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    model = args.model
    if model is None and args.policy in ("mha_mappo", "mappo"):
        from usv_formation.policies.checkpoints import shipped_follower_model

        model = str(shipped_follower_model(args.followers, args.policy))
    from usv_formation.core.scenario import load_scenario

    rec = HitRecorder(load_scenario("random_arena").control_period, args.slow_speed)
    res = evaluate_followers(args.policy, model=model, n_followers=args.followers, obstacles=args.obstacles,
                             episodes=args.episodes, seed=args.seed, slow_speed=args.slow_speed, on_step=rec)
    underway = {f["seed"] - args.seed for f in res["failures"] if f["kind"] == "follower_obstacle_underway"}
    hits = [rec.hits[e] for e in sorted(rec.hits) if e in underway]
    out = {"args": vars(args), "success_rate": res["success_rate"],
           "hits_underway_classified": len(underway), "summary": summary(hits, args.episodes), "hits": hits}
    print(json.dumps(out["summary"], indent=1))
    write_json(args.json, out, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
