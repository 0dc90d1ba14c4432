"""How much of the random arena's difficulty is its obstacles' timing (a diagnostic of the arena).

    python bench/arena_timing.py [--policy mha_mappo] [--model M] --factors 0.8-1.2 0.5-1.5 0-2 \\
        --obstacles 5,10 --episodes 2000 --seed 2000000 [--json out.json]

The shipped random arena (params/scenarios/random_arena.yaml) times every circle to cross the
start-goal line when a vessel cruising at 4 m/s gets there, within a factor drawn from
[0.8, 1.2] of that time: each circle is an encounter for the formation. The paper says only
"randomly dynamic obstacles ranging from 1 to 10" (section 4.3). This runs the same follower
policy, with ``usv-formation evaluate``'s episodes and counting
(:func:`usv_formation.learn.evaluate.evaluate_followers`), on arenas that differ only in that
factor's range (``random_arena.crossing_time_factor``): a wider range spreads the crossings
over the episode, so fewer circles meet the formation. Per range and obstacle count: success,
collisions (any vessel), the leader's own hits, follower hits and timeouts. The targets of the
issues are on the shipped arena; this says what the timing alone costs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _json_out import write_json  # noqa: E402

from usv_formation.learn.evaluate import FOLLOWER_POLICIES, evaluate_followers, failure_shares  # noqa: E402


def factor_range(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(x) for x in text.split("-", 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--factors: {text!r} is not LO-HI (e.g. 0.8-1.2)") from None
    if not (0.0 <= lo <= hi):
        raise argparse.ArgumentTypeError(f"--factors: {text!r}: needs 0 <= LO <= HI")
    return lo, hi


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default="mha_mappo", choices=sorted(FOLLOWER_POLICIES))
    ap.add_argument("--model", help="the policy's model (default: the shipped one)")
    ap.add_argument("--followers", type=int, default=6)
    ap.add_argument("--factors", type=factor_range, nargs="+", default=[(0.8, 1.2), (0.5, 1.5), (0.0, 2.0)])
    ap.add_argument("--obstacles", default="5,10")
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=2_000_000)
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    model = args.model
    if model is None and args.policy in ("mha_mappo", "mappo"):
        from usv_formation.policies.checkpoints import shipped_follower_model

        model = str(shipped_follower_model(args.followers, args.policy))
    import torch

    torch.set_num_threads(1)
    rows = []
    print("| crossing time factor | obstacles | episodes | success | collisions | leader hit | follower hit | "
          "follower-follower | timeouts |")
    print("|---|---|---|---|---|---|---|---|---|")
    for lo, hi in args.factors:
        for n in (int(x) for x in args.obstacles.split(",")):
            r = evaluate_followers(args.policy, model=model, n_followers=args.followers, obstacles=n,
                                   episodes=args.episodes, seed=args.seed,
                                   arena={"crossing_time_factor": [lo, hi]})
            share = failure_shares(r["failures"], args.episodes)
            follower_hit = share.get("follower_obstacle_slow", 0.0) + share.get("follower_obstacle_underway", 0.0)
            row = {"crossing_time_factor": [lo, hi], "obstacles": n, "episodes": args.episodes, "seed": args.seed,
                   "policy": args.policy, "model": model, "success_rate": r["success_rate"],
                   "collision_rate": r["collision_rate"], "timeout_rate": r["timeout_rate"],
                   "failure_classes": share}
            rows.append(row)
            print(f"| {lo:g}-{hi:g} | {n} | {args.episodes} | {r['success_rate']:.3f} | {r['collision_rate']:.3f} | "
                  f"{share.get('leader_collision', 0.0):.3f} | {follower_hit:.3f} | {share.get('follower_follower', 0.0):.3f} | "
                  f"{r['timeout_rate']:.3f} |", flush=True)
    write_json(args.json, rows, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
