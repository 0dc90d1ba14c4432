"""How much of the model-predictive follower's shortfall is perception: the same planner on its
scan tracker (what a vessel senses), on the tracker's discs with the true velocities, and on
the true obstacle and fellow-follower states.

    python bench/mpc_perception_gap.py --episodes 40 --seed 900000 --obstacles 5 [--safety-m 8] [--json out.json]

The second and third runs are diagnostics, not policies: they hand the planner what no node
could have (the true velocity of the nearest true thing to each tracked disc; the world's
circles at their true positions and velocities), so that the failure table separates what the
tracker's positions, its velocities, and the planner and the task cost. The other followers
come from their shared states in every run, as in the policy.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from follower_failures import table  # noqa: E402

from usv_formation.learn import evaluate as ev  # noqa: E402
from usv_formation.policies import mpc  # noqa: E402


class TrueDiscs:
    """Stands in for ScanTracker: every circle and every other follower's hull (radius 2.4 m)
    at its true position and velocity, for every follower of the world it is bound to
    (:meth:`update`; the planner, which has the fellows from their shared states, gets the
    circles only)."""

    world = None

    def __init__(self, *args, **kwargs):
        pass

    def reset(self, env_mask=None):
        pass

    def update(self, eta, ranges, range_max, formation_velocity=None, known_xy=None, **_):
        cen, rad, vel, on = self.everything(eta)
        if known_xy is not None:  # the planner knows the fellows from their shared states
            C = TrueDiscs.world.n_circles
            return cen[:, :, :C], rad[:, :, :C], vel[:, :, :C], on[:, :, :C]
        return cen, rad, vel, on

    def everything(self, eta):
        w = TrueDiscs.world
        E, F = eta.shape[:2]
        C = w.n_circles
        cen = np.zeros((E, F, C + F, 2))
        rad = np.zeros((E, F, C + F))
        vel = np.zeros((E, F, C + F, 2))
        on = np.zeros((E, F, C + F), dtype=bool)
        cen[:, :, :C] = w.circles[:, None, :, :2]
        rad[:, :, :C] = w.circles[:, None, :, 2]
        vel[:, :, :C] = w.circle_vel[:, None]
        on[:, :, :C] = w.circles[:, None, :, 2] > 0
        cen[:, :, C:] = w.vessels.eta[:, None, 1:, :2]
        rad[:, :, C:] = 2.4
        vel[:, :, C:] = w.obs["velocity"][:, None, 1:, :2]
        on[:, :, C:] = True
        on[:, np.arange(F), C + np.arange(F)] = False
        return cen, rad, vel, on


def nearest_true_thing(world, eta, centres):
    """For tracked disc ``centres`` (E, F, C, 2): the true thing (circle or other follower of
    ``world``) whose surface is nearest each, as its index (circles first, then followers), the
    distance to its surface (m) and its true velocity (E, F, C, 2)."""
    TrueDiscs.world = world
    tc, tr, tv, ton = TrueDiscs().everything(eta)
    d = np.hypot(centres[:, :, :, None, 0] - tc[:, :, None, :, 0], centres[:, :, :, None, 1] - tc[:, :, None, :, 1]) \
        - tr[:, :, None, :]
    d = np.where(ton[:, :, None, :], d, np.inf)
    j = d.argmin(axis=-1)
    return j, d.min(axis=-1), np.take_along_axis(tv, j[..., None].repeat(2, axis=-1), axis=2)


class TrueVelocities(mpc.ScanTracker):
    """The scan tracker's discs, each given the true velocity of the true thing (circle or other
    follower) whose surface is nearest its centre."""

    world = None

    def update(self, eta, ranges, range_max, formation_velocity=None, **kwargs):
        cen, rad, vel, on = super().update(eta, ranges, range_max, formation_velocity, **kwargs)
        true_v = nearest_true_thing(TrueVelocities.world, eta, cen)[2]
        return cen, rad, np.where(on[..., None], true_v, vel), on


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--followers", type=int, default=6)
    ap.add_argument("--obstacles", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--seed", type=int, default=900_000)
    ap.add_argument("--safety-m", type=float, default=8.0, help="the planner's safety_m in every run (mpc's default)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    out = {}
    real_tracker = mpc.ScanTracker
    from usv_formation.learn import mappo

    orig = mappo.make_formation_task
    seen_as = {"scan tracker": None, "tracker discs, true velocities": TrueVelocities, "true states": TrueDiscs}
    for label, tracker in seen_as.items():
        if tracker is not None:
            mpc.ScanTracker = tracker

            def bound(*args, _tracker=tracker, **kwargs):
                task = orig(*args, **kwargs)
                _tracker.world = task.world  # the diagnostic trackers read the true states of this world
                return task

            mappo.make_formation_task = bound
        try:
            res = ev.evaluate_followers("mpc", n_followers=a.followers, obstacles=a.obstacles, episodes=a.episodes,
                                        seed=a.seed, policy_options={"safety_m": a.safety_m})
        finally:
            mpc.ScanTracker, mappo.make_formation_task = real_tracker, orig
        rows = table(res)
        out[label] = {"success_rate": res["success_rate"], "table": rows}
        print(f"mpc on {label}: success {res['success_rate']:.3f}; " +
              ", ".join(f"{k} {v['rate']:.3f}" for k, v in rows.items() if v["count"]), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps({"command": "python bench/mpc_perception_gap.py " + " ".join(sys.argv[1:]),
                                            **out}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
