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

With ``--lineage ALGO SEED PATH`` (repeated) nothing is trained: the whole six-stage lineages that
``scripts/train_followers.sh ALGO DIR 6 --seed SEED`` left are compared instead,

    .venv/bin/python bench/mha_vs_mappo.py --lineage mha_mappo 1 out/seed1_1224 --lineage mappo 1 out/mappo_seed1_1224 \
        --lineage mha_mappo 0 usv_formation/models/mha_mappo_6_followers.pt ... --eval-seed 700000 --eval-episodes 500

A directory's curve is stage 3's history (stages 1-3 are one resumed run, 0-2.4 M steps) followed
by those of stages 4, 5 and 6 (fine-tunes that count from 0 again), laid end to end; its final
actor is ``stage6/ALGO_6.pt``. A ``.pt`` path is a model with no curve of its whole lineage (the
shipped models: only their last stage's history was kept), evaluated only. The training task
changes between stages (5 obstacles in stage 1, 10 after; gatherings from stage 3), so a
threshold is reached on the task of that stage.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


LINEAGE_STAGES = ("stage3", "stage4", "stage5", "stage6")  # stage 3's history holds stages 1-3 (resumed)
LABELS = {"mha_mappo": "MHA-MAPPO", "mappo": "MAPPO"}
WINDOW = 200  # the trainer's success rate is over its last 200 episodes (learn.training.recent_episodes)


def full_window(history: list[dict]) -> list[dict]:
    """The rows whose success rate is over a full window: before a run has ended ``WINDOW``
    episodes it is that of a few (20 at the first update) and would reach a threshold by chance."""
    return [h for h in history if h["episodes"] >= WINDOW]


def steps_to(history: list[dict], target: float) -> int | None:
    for row in full_window(history):
        if row["success_rate"] == row["success_rate"] and row["success_rate"] >= target:
            return int(row["steps"])
    return None


def lineage_history(directory: Path, algo: str) -> list[dict]:
    """The training history of a whole lineage of ``scripts/train_followers.sh``, its stages end to
    end on one step axis (each row's ``steps`` is cumulative; ``stage`` says which stage it is from),
    each stage's rows over a :func:`full_window` only (a fine-tune's episode count starts again)."""
    rows: list[dict] = []
    offset = 0
    for stage in LINEAGE_STAGES:
        path = directory / stage / f"{algo}_6.history.json"
        if not path.exists():
            raise SystemExit(f"--lineage {algo} ... {directory}: {path} is missing (is the lineage finished?)")
        hist = json.loads(path.read_text())
        rows += [{**h, "steps": offset + int(h["steps"]), "stage": stage} for h in full_window(hist)]
        offset += int(hist[-1]["steps"])
    return rows


def compare_lineages(args) -> int:
    """--lineage mode (module docstring): curves, steps to each threshold, and the final actors'
    deterministic success on ``--eval-episodes`` episodes from ``--eval-seed`` at each count of
    ``--eval-obstacles``."""
    from usv_formation.analysis.benchmark import history_rows, plot_training
    from usv_formation.learn.evaluate import evaluate_followers

    thresholds = sorted({*args.also, args.target})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs, rows = [], []
    for algo, seed, path in args.lineage:
        if algo not in LABELS:
            raise SystemExit(f"--lineage: algorithm {algo!r} is unknown; allowed: {list(LABELS)}")
        path = Path(path)
        if path.suffix == ".pt":
            model, hist = path, None
        else:
            model, hist = path / "stage6" / f"{algo}_6.pt", lineage_history(path, algo)
        if not model.exists():
            raise SystemExit(f"--lineage {algo} {seed} {path}: no model at {model}")
        run = {"algorithm": algo, "seed": int(seed), "path": str(path), "model": str(model),
               "steps_to": {str(x): (steps_to(hist, x) if hist else "no curve") for x in thresholds},  # None: not reached
               "final_training_success": hist[-1]["success_rate"] if hist else None,
               "total_steps": hist[-1]["steps"] if hist else None, "eval": {}}
        if hist:
            rows += history_rows("lineage", algo, LABELS[algo], int(seed), 6, hist)
        for n_obs in args.eval_obstacles:
            ev = evaluate_followers(algo, model=str(model), n_followers=6, obstacles=n_obs,
                                    episodes=args.eval_episodes, seed=args.eval_seed)
            run["eval"][str(n_obs)] = {"success": ev["success_rate"], "collision": ev["collision_rate"],
                                       "timeout": ev["timeout_rate"]}
        runs.append(run)
        print(f"{LABELS[algo]:9s} seed {seed}: steps to " + ", ".join(
            f"{float(k):.0%} {'not reached' if v is None else v}" for k, v in run["steps_to"].items())
              + "; evaluation success " + ", ".join(f"{k} obstacles {v['success']:.3f}" for k, v in run["eval"].items()),
              flush=True)
        (out / "lineages.json").write_text(json.dumps({"args": vars(args), "runs": runs}, indent=2, default=float))
    if rows:
        plot_training(rows, out / "lineage_training.png",
                      "6 followers, the whole lineage of scripts/train_followers.sh (stages end to end)",
                      x="steps", target=args.target)
    se = {}  # (algorithm, obstacles) -> mean, sd over seeds, seeds: for "beyond the seed spread"
    for algo in LABELS:
        rs = [r for r in runs if r["algorithm"] == algo]
        if not rs:
            continue
        for n_obs in args.eval_obstacles:
            vals = np.array([r["eval"][str(n_obs)]["success"] for r in rs])
            se[(algo, n_obs)] = (vals.mean(), vals.std(ddof=1) if len(vals) > 1 else float("nan"), len(vals))
        print(f"{LABELS[algo]:9s}: " + "; ".join(
            f"{n} obstacles mean {se[(algo, n)][0]:.3f} over {se[(algo, n)][2]} seed(s)"
            + (f" (sd {se[(algo, n)][1]:.3f})" if se[(algo, n)][2] > 1 else "")
            for n in args.eval_obstacles))
    print(f"wrote {out / 'lineages.json'}" + (f" and {out / 'lineage_training.png'}" if rows else ""))
    return 0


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
    ap.add_argument("--lineage", nargs=3, action="append", metavar=("ALGO", "SEED", "PATH"),
                    help="compare finished lineages instead of training (module docstring); repeat")
    ap.add_argument("--eval-seed", type=int, default=700_000, help="--lineage: the first evaluation seed")
    ap.add_argument("--eval-obstacles", type=int, nargs="+", default=[5, 10], help="--lineage: obstacle counts")
    args = ap.parse_args(argv)
    if args.lineage:
        return compare_lineages(args)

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
