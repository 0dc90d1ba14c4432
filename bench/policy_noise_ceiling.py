"""How far the learned followers' own action noise reaches: the best of K draws per episode (a diagnostic).

    python bench/policy_noise_ceiling.py [--policy mha_mappo] [--model M] --obstacles 5,10 \\
        --episodes 500 --seed 910000 --draws 8 [--noise-scale 1.0] [--json out.json]

Each episode of ``usv-formation evaluate`` (:func:`usv_formation.learn.evaluate.formation_evaluation`,
episode k on seed + k) is run once as evaluate runs it, on the actor's mean, and then ``--draws``
times more with the actions drawn from the actor's own Gaussian (mean + noise-scale x the
trained standard deviation, clamped to [-1, 1]; ``FollowerActorNet.sampler``), each draw with
its own torch generator. The draws change nothing else: the same leader, arena and senses.

Per obstacle count it reports the success of the mean and of each draw, the share of the episodes
that at least one of the first k runs ends as a success (k = 1 .. draws + 1: how fast the curve
flattens says how much more draws would find), the histogram of how many of the draws + 1 runs
succeed per episode, and how the mean run failed in the episodes that no run solves and in those
that only a draw solves (``classify_failure``'s kinds). This is a ceiling for anything that
improves the actor by its own successes (self-imitation, more PPO on the same arena): an episode
no draw ever solves is out of the reach of the actor's neighbourhood.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _json_out import write_json  # noqa: E402

from usv_formation.learn.evaluate import formation_evaluation, run_formation_episodes  # noqa: E402


def run_episodes(policy: str, model: str | None, obstacles: int, episodes: int, seed: int,
                 draw_seed: int | None, noise_scale: float) -> dict:
    """One run of the episodes: on the actor's mean (``draw_seed`` None) or drawn with that seed."""
    import torch

    task, follow = formation_evaluation(policy, model=model, n_followers=6, obstacles=obstacles,
                                        episodes=episodes, seed=seed)
    net = follow.policy.net
    if draw_seed is not None:
        net.sampler = torch.Generator().manual_seed(int(draw_seed))
        net.noise_scale = float(noise_scale)
    return run_formation_episodes(task, lambda _obs: follow(), None, seed)


def summarise(outcomes: np.ndarray, kinds_of_mean: dict[int, str]) -> dict:
    """``outcomes`` (runs, episodes) bool, row 0 the mean's run; ``kinds_of_mean``: episode index ->
    the mean run's failure kind."""
    runs, episodes = outcomes.shape
    solved = outcomes.sum(0)
    never = np.flatnonzero(solved == 0)
    only_drawn = np.flatnonzero(~outcomes[0] & (solved > 0))
    return {
        "success_mean": float(outcomes[0].mean()),
        "success_draws": [float(x) for x in outcomes[1:].mean(1)],
        "best_of_first_k": [float(outcomes[:k].any(0).mean()) for k in range(1, runs + 1)],
        "runs_solving_an_episode_histogram": np.bincount(solved, minlength=runs + 1).tolist(),
        "never_solved": int(len(never)),
        "never_solved_mean_failure": dict(Counter(kinds_of_mean[int(e)] for e in never)),
        "solved_only_by_a_draw": int(len(only_drawn)),
        "solved_only_by_a_draw_mean_failure": dict(Counter(kinds_of_mean[int(e)] for e in only_drawn)),
        "runs_solving_each_episode": solved.tolist(),  # episode k (seed + k): how many of the runs succeeded
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", default="mha_mappo", choices=["mha_mappo", "mappo"])
    ap.add_argument("--model", default=None, help="checkpoint (.pt with its .json sidecar); default the shipped one")
    ap.add_argument("--obstacles", default="5,10", help="comma-separated obstacle counts")
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--seed", type=int, default=910_000)
    ap.add_argument("--draws", type=int, default=8, help="runs with drawn actions per episode, beside the mean's")
    ap.add_argument("--noise-scale", type=float, default=1.0, help="times the actor's trained standard deviation")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {args.episodes}")
    if args.draws < 1:
        ap.error(f"--draws must be >= 1, got {args.draws}")
    if not (np.isfinite(args.noise_scale) and args.noise_scale > 0):
        ap.error(f"--noise-scale must be a number > 0, got {args.noise_scale}")
    try:
        counts = [int(x) for x in args.obstacles.split(",")]
    except ValueError:
        ap.error(f"--obstacles: {args.obstacles!r} is not a comma-separated list of integers")
    from tqdm import tqdm

    model = args.model
    if model is None:
        from usv_formation.policies.checkpoints import shipped_follower_model
        model = str(shipped_follower_model(6, args.policy))
    report = {"command": "python bench/policy_noise_ceiling.py " + " ".join(sys.argv[1:] if argv is None else argv),
              "model": model, "cells": {}}
    for n in counts:
        rows, kinds = [], {}
        for k in tqdm(range(args.draws + 1), desc=f"{n} obstacles", unit="run"):
            r = run_episodes(args.policy, model, n, args.episodes, args.seed,
                             None if k == 0 else 7919 * n + k, args.noise_scale)
            rows.append([o == "success" for o in r["episode_outcomes"]])
            if k == 0:
                kinds = {int(f["seed"]) - args.seed: f["kind"] for f in r["failures"]}
        cell = summarise(np.array(rows, dtype=bool), kinds)
        report["cells"][str(n)] = cell
        print(f"{n} obstacles: mean {cell['success_mean']:.3f}, draws "
              f"{min(cell['success_draws']):.3f}-{max(cell['success_draws']):.3f}, best of "
              f"{args.draws + 1} {cell['best_of_first_k'][-1]:.3f} (curve "
              f"{' '.join(f'{x:.3f}' for x in cell['best_of_first_k'])}); never solved "
              f"{cell['never_solved']} {cell['never_solved_mean_failure']}; only by a draw "
              f"{cell['solved_only_by_a_draw']} {cell['solved_only_by_a_draw_mean_failure']}", flush=True)
    write_json(args.json, report, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
