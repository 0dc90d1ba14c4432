"""MHA-MAPPO against MAPPO: the same budget, seeds and warm start; only the critic differs.

    .venv/bin/python bench/mha_vs_mappo.py --followers 3 --obstacles 3 --steps 150000 --seeds 0 1 2 --out out/mha_vs_mappo

For each critic ("mha": attention over the other followers, eqs. 8-12; "concat": MAPPO's
concatenated global state) and each seed, a run is trained in-process and its history is kept.
Reported per run: environment steps until the training success rate (last 200 episodes,
stochastic policy) first reaches ``--target`` (0.9 unless given; "not reached" otherwise),
the final training success rate, and the deterministic success rate of the final actor on
``--eval-episodes`` fresh seeds. A plot of training success against steps, mean and spread
over seeds, goes beside the JSON summary (with navigation time and average reward:
``usv_formation.analysis.benchmark.plot_training``, the figure of ``usv-formation benchmark``'s Fig. 8).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def steps_to(history: list[dict], target: float) -> int | None:
    for row in history:
        if row["success_rate"] == row["success_rate"] and row["success_rate"] >= target:
            return int(row["steps"])
    return None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--followers", type=int, default=3)
    ap.add_argument("--obstacles", type=int, default=3)
    ap.add_argument("--steps", type=int, default=150_000)
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--pretrain", type=int, default=4, help="DAgger iterations from F-ORCA before MAPPO (0: none)")
    ap.add_argument("--target", type=float, default=0.9)
    ap.add_argument("--also", type=float, nargs="*", default=[0.25, 0.5], help="further thresholds to report")
    ap.add_argument("--eval-episodes", type=int, default=200)
    ap.add_argument("--out", default="out/mha_vs_mappo")
    args = ap.parse_args(argv)

    import torch

    from usv_formation.analysis.benchmark import history_rows
    from usv_formation.learn.evaluate import evaluate_followers
    from usv_formation.learn.mappo import MAPPOConfig, MAPPOTrainer

    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = []
    rows = []  # every history row, for the plot (usv_formation.analysis.benchmark's, as `usv-formation benchmark` fig8)
    for seed in args.seeds:  # alternate the critics so that machine load falls on both alike
        for critic in ("mha", "concat"):
            cfg = MAPPOConfig(n_followers=args.followers, n_dynamic_obstacles=args.obstacles, critic=critic,
                              total_steps=args.steps, n_envs=args.envs, seed=seed, pretrain_iterations=args.pretrain)
            tr = MAPPOTrainer(cfg)
            t0 = time.time()
            ckpt = out / f"{critic}_seed{seed}.pt"
            hist = tr.train(progress=True, checkpoint=ckpt, tensorboard=out / "tb" / f"{critic}_seed{seed}")
            wall = time.time() - t0
            rows += history_rows("mha_vs_mappo", critic, cfg.algorithm, seed, args.followers, hist)
            ev = evaluate_followers("mha_mappo" if critic == "mha" else "mappo", model=str(ckpt),
                                    n_followers=args.followers, obstacles=args.obstacles,
                                    episodes=args.eval_episodes, seed=900_000 + 1000 * seed)
            runs.append({"critic": critic, "algorithm": cfg.algorithm, "seed": seed, "wall_s": wall,
                         "steps_to_target": steps_to(hist, args.target),
                         "steps_to": {str(x): steps_to(hist, x) for x in [*args.also, args.target]},
                         "final_training_success": hist[-1]["success_rate"],
                         "eval_success": ev["success_rate"], "eval_collision": ev["collision_rate"],
                         "curve": [(h["steps"], h["success_rate"]) for h in hist]})
            print(f"{cfg.algorithm:9s} seed {seed}: steps to " + ", ".join(f"{float(k):.0%} {v}" for k, v in runs[-1]["steps_to"].items())
                  + ", "
                  f"final training success {hist[-1]['success_rate']:.3f}, eval success {ev['success_rate']:.3f} "
                  f"({wall:.0f} s)", flush=True)
            (out / "summary.json").write_text(json.dumps({"args": vars(args), "runs": runs}, indent=2, default=float))
    from usv_formation.analysis.benchmark import plot_training

    plot_training(rows, out / "training_success.png", f"{args.followers} followers, {args.obstacles} dynamic obstacles",
                  x="steps", target=args.target)
    for critic in ("mha", "concat"):
        rs = [r for r in runs if r["critic"] == critic]
        parts = []
        for x in [*args.also, args.target]:
            reached = [r["steps_to"][str(x)] for r in rs if r["steps_to"][str(x)] is not None]
            parts.append(f"{x:.0%} in {len(reached)}/{len(rs)} seeds"
                         + (f" (median {int(np.median(reached))} steps)" if reached else ""))
        print(f"{rs[0]['algorithm']:9s}: reached " + "; ".join(parts)
              + f"; final training success {np.mean([r['final_training_success'] for r in rs]):.3f}"
              f", eval success {np.mean([r['eval_success'] for r in rs]):.3f} (mean over seeds)")
    print(f"wrote {out / 'summary.json'} and {out / 'training_success.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
