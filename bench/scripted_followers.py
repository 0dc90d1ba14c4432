"""The paper's scripted formation scenarios in the engine, with a follower policy behind the G-PPO leader.

    python bench/scripted_followers.py --policy mha_mappo [--model M] \\
        --scenarios hexagon,triangle_static,six_dynamic [--after-s 30] [--disturbance calm|verification] [--json out.json]

The same policy classes as ``usv-formation ros-run`` (the policy layer; the nodes are thin
adapters), on the engine, seed 0, calm water (or ``--disturbance verification``), so a change
is tried in seconds before it is tried over ROS. Per scenario: the outcome and its time (success:
the leader home and every follower within d_e^2 = 2 m), each follower's distance to its place,
speed and clearance then, and, with
``--after-s``, the same ``--after-s`` seconds later with the run continued: Fig. 10 asks for
followers that park (within 1 m, below 0.2 m/s), which the episode's end does not test unless the
scenario's ``formation.park_error`` (or ``--park-error``) makes the park its end.

``--scenarios panama --after-s 0`` with a 3-follower ``--model`` is the check to make before
shipping one (``test/test_panama.py`` runs it with the shipped model): the random training
arenas have no banks, and a model can stop beside one for good (speed 0, a few metres of
clearance, a timeout), as docs/learning.md reports. The exit status is 1 if a scenario did
not succeed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from usv_formation.core.senses import follower_senses  # noqa: E402
from usv_formation.core.tasks import FormationTask  # noqa: E402
from usv_formation.policies import FOLLOWER_POLICIES, FollowerContext, LeaderContext  # noqa: E402
from usv_formation.policies.engine import EngineLeader  # noqa: E402
from usv_formation.policies.leaders import GPPOPolicy  # noqa: E402


def run(scenario: str, policy: str, model: str | None, after_s: float, seed: int = 0,
        disturbance: str | None = None, park_error: float | None = None) -> dict:
    task = FormationTask(scenario, 1, seed=seed, auto_reset=False, observations=False, disturbance=disturbance,
                         park_error=park_error)  # acts only where the leader holds station
    w = task.world
    task.leader = EngineLeader(GPPOPolicy(LeaderContext.from_world(w), 1), w)
    task.reset(seeds=np.array([seed]))
    opts = {"model": model} if model else {}
    fol = FOLLOWER_POLICIES.get(policy)(FollowerContext.from_world(w), 1, **opts)
    out: dict = {"scenario": scenario, "policy": policy, "model": model or "shipped",
                 "disturbance": disturbance or "the scenario's"}
    end_t = None
    while True:
        _, _, term, trunc, info = task.step(fol.act(follower_senses(w)))
        if end_t is None and (term[0] or trunc[0]):
            out["outcome"] = "success" if info["success"][0] else "collision" if info["collision"][0] else "timeout"
            out["t_s"] = float(w.t[0])
            out["errors_m"] = [round(float(e), 2) for e in w.obs["follower_error"][0]]
            out["speeds_mps"] = [round(float(s), 2) for s in w.obs["speed"][0, 1:]]
            out["clearances_m"] = [round(float(c), 1) for c in w.obs["follower_clearance"][0]]
            end_t = float(w.t[0])
            if out["outcome"] != "success" or after_s <= 0:
                return out
        if end_t is not None and w.t[0] >= end_t + after_s - 1e-9:
            errs, speeds = w.obs["follower_error"][0], w.obs["speed"][0, 1:]
            out[f"after_{after_s:g}_s"] = {
                "errors_m": [round(float(e), 2) for e in errs], "speeds_mps": [round(float(s), 2) for s in speeds],
                "parked": bool(np.all(errs <= 1.0) and np.all(speeds < 0.2)),
                "collision_since": bool(w.obs["collided"][0].any())}
            return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", default="mha_mappo", choices=FOLLOWER_POLICIES.names())
    ap.add_argument("--model", default=None, help="follower checkpoint (default: the shipped one)")
    ap.add_argument("--scenarios", default="hexagon,triangle_static,six_dynamic")
    ap.add_argument("--after-s", type=float, default=30.0, help="s to go on after a success (0: stop there)")
    ap.add_argument("--disturbance", default=None, choices=["calm", "verification"],
                    help="the sea (default: the scenario's own, calm for the shipped ones)")
    ap.add_argument("--park-error", type=float, default=None, metavar="M",
                    help="end a scenario whose leader holds station (hexagon) only once every follower is within M m "
                         "of its place and below 0.2 m/s (default: the scenario's formation.park_error)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    rows = [run(s, a.policy, a.model, a.after_s, disturbance=a.disturbance, park_error=a.park_error)
            for s in a.scenarios.split(",")]
    for r in rows:
        print(json.dumps(r))
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=2))
    return 0 if all(r["outcome"] == "success" for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
