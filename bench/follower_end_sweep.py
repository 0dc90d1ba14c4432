"""Where the followers' failures fall: episodes whose parked ring a circle sweeps, and the rest.

    python bench/follower_end_sweep.py [--policy mha_mappo] [--model M] --obstacles 5,10 \\
        --episodes 1000 --seed 2000000 [--near-m 8] [--from-s 50] [--reset-stuck-memory S] [--json out.json]

A diagnostic of the random arena and of a follower policy, with ``usv-formation evaluate``'s
episodes and counting (:func:`usv_formation.learn.evaluate.run_formation_episodes`, episode k
on seed + k, the shipped G-PPO leader).

*Swept* (:func:`ring_swept`): an episode in which some obstacle circle comes within
``--near-m`` of the hull of the leader or of a follower parked at its place, with the leader
at its goal heading along the start-goal line, at some time from ``--from-s`` to the episode's
end. The circles move in straight lines at constant velocity (as ``World`` moves them), so this
is read from the episode's draw before it is run. The earliest arrival is at about 48 s (240 m
at the hull's 5 m/s), the nominal one at 62.5 s (4 m/s). For each class the failure shares of
:func:`usv_formation.learn.evaluate.failure_shares` are over that class's episodes.

*Clear moment* (:func:`ring_clear_moment`): whether at some time after the earliest arrival
the leader's hull and every place's hull (same pose) are clear of every circle, a necessary
condition for the success of that pose; it says whether the arena's end ever rules success out.

``--reset-stuck-memory S`` (learned followers only, a diagnostic no node runs): a follower that
has been stopped (below 0.2 m/s) more than d_e^2 = 2 m from its place, with the leader home,
for S seconds has its GRU memory started afresh (as at an episode's start), and the count starts
again. It asks whether what holds a stopped follower is its memory.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _json_out import write_json  # noqa: E402

from usv_formation.core import formation as fm  # noqa: E402
from usv_formation.learn.evaluate import (  # noqa: E402
    FOLLOWER_POLICIES, failure_shares, formation_evaluation, run_formation_episodes)

STUCK_SPEED = 0.2  # m/s: "stopped", as the park's speed


def _parked_ring(world) -> np.ndarray:
    """(E, 1 + F, 2): the leader at its goal, heading along the start-goal line, and its places."""
    goal = world.goal
    d = goal - world.start[:, :2]
    chi = np.arctan2(d[:, 1], d[:, 0])
    sc = world.scenario
    places = fm.expected_positions(goal, chi, sc.offsets_d, sc.offsets_theta)
    return np.concatenate([goal[:, None], places], axis=1)


def _circle_gaps(world, pts: np.ndarray, t: float) -> np.ndarray:
    """(E, P, C): each point's hull rim to each circle's rim at time t (inf for an empty slot)."""
    c = world.circles
    centre = c[..., :2] + world.circle_vel * t
    gap = np.linalg.norm(pts[:, :, None] - centre[:, None], axis=-1) - c[:, None, :, 2] - world.fp.vessel_radius
    return np.where(c[:, None, :, 2] > 0, gap, np.inf)


def ring_swept(world, near_m: float, from_s: float, dt: float = 0.5) -> np.ndarray:
    """(E,) bool: a circle within ``near_m`` of the parked ring's hulls at some t in [from_s, duration].
    Read from the world's circles and velocities as they are now (call it right after the reset)."""
    pts = _parked_ring(world)
    swept = np.zeros(world.n_envs, dtype=bool)
    for t in np.arange(from_s, world.scenario.duration + 1e-9, dt):
        swept |= (_circle_gaps(world, pts, t) < near_m).any(axis=(1, 2))
    return swept


def ring_clear_moment(world, top_speed: float, dt: float = 0.5) -> np.ndarray:
    """(E,) bool: at some t after the earliest arrival (the goal's rim reached at ``top_speed``) the
    parked ring's hulls all clear every circle."""
    pts = _parked_ring(world)
    dist = np.linalg.norm(world.goal - world.start[:, :2], axis=-1) - world.scenario.goal_radius
    t0 = dist / top_speed
    ok = np.zeros(world.n_envs, dtype=bool)
    for t in np.arange(0.0, world.scenario.duration + 1e-9, dt):
        ok |= (t >= t0) & (_circle_gaps(world, pts, t) >= 0.0).all(axis=(1, 2))
    return ok


class StuckMemoryReset:
    """Starts a stuck follower's GRU memory afresh (module docstring); ``resets`` counts them."""

    def __init__(self, task, net, seconds: float, max_error: float):
        self.task, self.net, self.seconds, self.max_error = task, net, float(seconds), float(max_error)
        self.stuck_s = np.zeros((task.world.n_envs, task.n_followers))
        self.resets = 0

    def __call__(self) -> None:
        import torch

        w = self.task.world
        stuck = (self.task.leader_reached[:, None] & (w.obs["speed"][:, 1:] < STUCK_SPEED)
                 & (w.obs["follower_error"] > self.max_error))
        self.stuck_s = np.where(stuck, self.stuck_s + w.dt, 0.0)
        fire = self.stuck_s >= self.seconds
        if fire.any():
            self.net.start[torch.as_tensor(fire.reshape(-1))] = 1.0  # the net's (env, follower) order
            self.resets += int(fire.sum())
            self.stuck_s[fire] = 0.0


def run(policy: str, model: str | None, n_followers: int, obstacles: int, episodes: int, seed: int,
        near_m: float, from_s: float, reset_stuck_memory: float | None) -> dict:
    from usv_formation.core.rewards import load_reward_params

    if model is None and policy in ("mha_mappo", "mappo"):
        from usv_formation.policies.checkpoints import shipped_follower_model

        model = str(shipped_follower_model(n_followers, policy))
    task, follow = formation_evaluation(policy, model=model, n_followers=n_followers, obstacles=obstacles,
                                        episodes=episodes, seed=seed)
    w, pol = task.world, follow.policy
    swept = ring_swept(w, near_m, from_s)
    clear = ring_clear_moment(w, w.max_speed)  # the speed command's top, 5 m/s
    reset = None
    if reset_stuck_memory is not None:
        if not hasattr(pol, "net"):
            raise SystemExit(f"--reset-stuck-memory: policy {policy!r} has no GRU memory (learned followers only)")
        reset = StuckMemoryReset(task, pol.net, reset_stuck_memory, load_reward_params()[1].max_error)

    def act(_obs):
        if reset is not None:
            reset()
        return follow()

    r = run_formation_episodes(task, act, None, seed, 0.5)
    out = np.array(r["episode_outcomes"])
    by_episode = {f["seed"] - seed: f for f in r["failures"]}
    split = {}
    for name, mask in (("swept", swept), ("not_swept", ~swept)):
        idx = np.flatnonzero(mask)
        split[name] = {"episodes": int(mask.sum()),
                       "success_rate": float(np.mean(out[idx] == "success")) if idx.size else None,
                       "failure_classes": failure_shares([by_episode[i] for i in idx if i in by_episode], int(idx.size))
                       if idx.size else {}}
    return {"policy": policy, "model": model, "obstacles": obstacles, "episodes": episodes, "seed": seed,
            "near_m": near_m, "from_s": from_s, "reset_stuck_memory_s": reset_stuck_memory,
            "memory_resets": reset.resets if reset is not None else 0,
            "success_rate": r["success_rate"], "swept_share": float(swept.mean()), "clear_moment_share": float(clear.mean()),
            "failure_classes": failure_shares(r["failures"], episodes), "split": split}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default="mha_mappo", choices=sorted(FOLLOWER_POLICIES))
    ap.add_argument("--model", help="the policy's model (default: the shipped one)")
    ap.add_argument("--followers", type=int, default=6)
    ap.add_argument("--obstacles", default="5,10")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=2_000_000)
    ap.add_argument("--near-m", type=float, default=8.0, help="m between hull rims that counts as a sweep")
    ap.add_argument("--from-s", type=float, default=50.0, help="s: sweeps from this time on count")
    ap.add_argument("--reset-stuck-memory", type=float, default=None, metavar="S",
                    help="s a follower may stand stopped out of place (leader home) before its memory is reset")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    if args.near_m < 0 or args.from_s < 0:
        ap.error(f"--near-m {args.near_m} and --from-s {args.from_s} must be >= 0")
    if args.reset_stuck_memory is not None and not args.reset_stuck_memory > 0:
        ap.error(f"--reset-stuck-memory {args.reset_stuck_memory}: must be > 0 s")
    import torch

    torch.set_num_threads(1)
    rows = []
    kinds = ("follower_obstacle_underway", "follower_obstacle_slow", "follower_follower", "leader_collision",
             "timeout_unformed")
    print("| obstacles | episodes | class | share of episodes | success | hit under way | hit, slow | "
          "follower-follower | leader hit | timeout, not formed |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for n in (int(x) for x in args.obstacles.split(",")):
        row = run(args.policy, args.model, args.followers, n, args.episodes, args.seed, args.near_m, args.from_s,
                  args.reset_stuck_memory)
        rows.append(row)
        for name in ("swept", "not_swept"):
            s = row["split"][name]
            share = s["episodes"] / args.episodes
            fc = s["failure_classes"]
            print(f"| {n} | {args.episodes} | {name.replace('_', ' ')} | {share:.3f} | "
                  + (f"{s['success_rate']:.3f}" if s["success_rate"] is not None else "-") + " | "
                  + " | ".join(f"{fc.get(k, 0.0):.3f}" for k in kinds) + " |", flush=True)
        print(f"| {n} | {args.episodes} | all | 1 | {row['success_rate']:.3f} | "
              + " | ".join(f"{row['failure_classes'].get(k, 0.0):.3f}" for k in kinds)
              + f" |  (a clear moment for the parked ring in {row['clear_moment_share']:.3f}; "
              f"memory resets {row['memory_resets']})", flush=True)
    write_json(args.json, rows, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
