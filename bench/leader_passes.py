"""On which side, and how close, the virtual leader passes the obstacles in formation episodes.

    python bench/leader_passes.py --obstacles 10 --episodes 200 --seed 900000 [--leader-model M] \\
        [--policy mha_mappo --model F] [--json out.json]

For every obstacle circle of every episode it records the leader's closest approach (distance
from the leader's position to the circle's rim) and the side it was on then, port (left, the
body frame's +y) or starboard. The places of a ring of ``spacing`` metres lie across that
width, so a pass closer than about the spacing goes through the places on that side; the
followers on the port side of the ring (2 and 3 of 6) take most of the collisions under way
(``bench/follower_failures.py``, docs/followers.md). The followers are driven by ``--policy``
as in ``usv-formation evaluate``; they do not change what the leader does (it acts on its own
senses), only how long an episode lasts.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from usv_formation.learn.evaluate import FOLLOWER_POLICIES  # noqa: E402

BANDS_M = (10.0, 15.0, 20.0, 25.0)


def leader_passes(policy: str = "mha_mappo", model: str | None = None, n_followers: int = 6, obstacles: int = 10,
                  episodes: int = 200, seed: int = 900_000, leader_model: str | None = None) -> dict:
    from usv_formation.learn.mappo import make_formation_task
    from usv_formation.policies import FOLLOWER_POLICIES as REGISTRY, FollowerContext
    from usv_formation.policies.checkpoints import shipped_follower_model
    from usv_formation.policies.engine import EngineFollowers

    cfg = SimpleNamespace(reward_overrides={}, scenario="random_arena", n_dynamic_obstacles=obstacles, layout="ring",
                          n_followers=n_followers, spacing=20.0, leader="gppo", leader_model=leader_model or "")
    task = make_formation_task(cfg, episodes, seed, auto_reset=False, observations=False)
    task.reset(seeds=seed + np.arange(episodes))
    w = task.world
    options = {}
    if policy in ("mha_mappo", "mappo"):
        options["model"] = model or str(shipped_follower_model(n_followers, policy))
    follow = EngineFollowers(REGISTRY.get(policy)(FollowerContext.from_world(w), episodes, **options), w)
    C = w.circles.shape[1]
    closest = np.full((episodes, C), np.inf)
    side = np.zeros((episodes, C))
    done = np.zeros(episodes, dtype=bool)
    success = np.zeros(episodes, dtype=bool)
    max_steps = int(np.ceil(w.scenario.duration / w.dt)) + 1
    for _ in range(max_steps):
        _, _, term, trunc, info = task.step(follow())
        lead = w.vessels.eta[:, 0]
        d = w.circles[..., :2] - lead[:, None, :2]
        c, s = np.cos(lead[:, 2])[:, None], np.sin(lead[:, 2])[:, None]
        lateral = -s * d[..., 0] + c * d[..., 1]  # body-frame y of the circle's centre: + is port
        rim = np.hypot(d[..., 0], d[..., 1]) - w.circles[..., 2]
        nearer = (w.circles[..., 2] > 0) & ~done[:, None] & (rim < closest)
        closest[nearer] = rim[nearer]
        side[nearer] = np.sign(lateral[nearer])
        new = (term | trunc) & ~done
        success |= new & info["success"]
        done |= new
        if done.all():
            break
    seen = np.isfinite(closest)
    bands = {f"within_{b:g}_m": {"port": int((seen & (closest < b) & (side > 0)).sum()),
                                 "starboard": int((seen & (closest < b) & (side < 0)).sum())} for b in BANDS_M}
    return {"policy": policy, "model": options.get("model"), "leader_model": leader_model or "shipped",
            "n_followers": n_followers, "obstacles": obstacles, "episodes": episodes, "seed": seed,
            "success_rate": float(success.mean()), "passes": bands, "circles": int(seen.sum()),
            "closest_m_median": float(np.median(closest[seen])) if seen.any() else None}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", choices=FOLLOWER_POLICIES, default="mha_mappo")
    p.add_argument("--model", help="follower .pt (default for mha_mappo / mappo: the shipped one)")
    p.add_argument("--followers", type=int, default=6)
    p.add_argument("--obstacles", type=int, default=10)
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=900_000, help="episode k runs on seed + k")
    p.add_argument("--leader-model", help="G-PPO leader .pt (default: the shipped one)")
    p.add_argument("--json", help="write the result here")
    a = p.parse_args(argv)
    for name, v, low in (("--followers", a.followers, 1), ("--obstacles", a.obstacles, 1), ("--episodes", a.episodes, 1)):
        if v < low:
            p.error(f"{name} must be >= {low}, got {v}")
    import torch

    torch.set_num_threads(1)
    res = leader_passes(a.policy, a.model, a.followers, a.obstacles, a.episodes, a.seed, a.leader_model)
    print(f"leader {res['leader_model']}, {a.followers} followers ({a.policy}), {a.obstacles} obstacles, "
          f"{a.episodes} episodes from seed {a.seed}: formation success {res['success_rate']:.3f}")
    print(f"  {'closest pass':14s} {'port':>6s} {'starboard':>10s}")
    for band, n in res["passes"].items():
        print(f"  {band.replace('_', ' '):14s} {n['port']:6d} {n['starboard']:10d}")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
