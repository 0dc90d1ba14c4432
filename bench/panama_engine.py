"""The Panama run (3 followers, paper 4.4) in-process with a candidate follower model, calm and disturbed.

    python bench/panama_engine.py --model out/run/mha_mappo_3.pt [--disturbance calm verification] [--json F]

The same run as ``test/test_panama.py``'s in-process one (the shipped G-PPO leader, seed 0),
with any 3-follower MAPPO / MHA-MAPPO checkpoint in place of the shipped one: the check to make
before shipping a 3-follower model, since the random training arenas have no banks. Per
disturbance: the outcome, the end time, whether every follower is within d_e^2 at the end, the
excursions beyond it after the first minute (start, end or None, largest error), and, for a
run that did not succeed, each follower's last speed and clearance (a hull stopped by a bank
shows as speed 0 a few metres from it).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def panama_engine(model: str, disturbance: str = "calm") -> dict:
    import torch

    from usv_formation.analysis.encounters import formation_excursions
    from usv_formation.core.tasks import FormationTask
    from usv_formation.policies import LeaderContext
    from usv_formation.policies.checkpoints import FollowerActorNet, shipped_model
    from usv_formation.policies.engine import EngineLeader
    from usv_formation.policies.leaders import GPPOPolicy

    torch.set_num_threads(1)
    task = FormationTask("panama", 1, seed=0, auto_reset=False, disturbance=None if disturbance == "calm" else disturbance)
    w = task.world
    task.leader = EngineLeader(GPPOPolicy(LeaderContext.from_world(w), 1, model=shipped_model("gppo_leader.pt")), w)
    obs = task.reset(seeds=np.array([0]))
    act = FollowerActorNet(model, 1, 3)
    t, err = [], []
    while True:
        obs, _, term, trunc, info = task.step(act(task, obs))
        t.append(float(w.t[0]))
        err.append(w.obs["follower_error"][0].copy())
        if term[0] or trunc[0]:
            outcome = "success" if info["success"][0] else ("collision" if info["collision"][0] else "timeout")
            break
    ex = formation_excursions(np.array(t), np.array(err), 2.0)
    out = {"disturbance": disturbance, "outcome": outcome, "t_end_s": t[-1],
           "within_tolerance_at_end": bool(ex["within_tolerance_at_end"]),
           "excursions_after_60_s": [[round(e["start_s"], 1), None if e["end_s"] is None else round(e["end_s"], 1),
                                      round(e["max_error_m"], 1)] for e in ex["excursions"] if e["start_s"] > 60.0]}
    if outcome != "success":
        nu = w.vessels.nu[0]
        out["final_follower_speed_mps"] = [round(float(v), 2) for v in np.hypot(nu[1:, 0], nu[1:, 1])]
        out["final_follower_clearance_m"] = [round(float(c), 1) for c in w.obs["follower_clearance"][0]]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", required=True, help="a 3-follower MAPPO / MHA-MAPPO checkpoint (.pt with its sidecar)")
    ap.add_argument("--disturbance", nargs="+", default=["calm", "verification"], choices=["calm", "verification"])
    ap.add_argument("--json", default=None)
    args = ap.parse_args()
    if not Path(args.model).is_file():
        ap.error(f"--model {args.model!r}: no such file")
    results = []
    for d in args.disturbance:
        r = panama_engine(args.model, d)
        print(json.dumps(r), flush=True)
        results.append(r)
    if args.json:
        Path(args.json).write_text(json.dumps({"model": args.model, "runs": results}, indent=1))
    sys.exit(0 if all(r["outcome"] == "success" for r in results) else 1)


if __name__ == "__main__":
    main()
