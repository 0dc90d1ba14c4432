"""What perfect perception of the circles would buy the learned followers: a diagnostic, not a policy.

    python bench/privileged_actor_ceiling.py --out out/priv --steps 1600000 [--control] [--seed 0] [--shield-teacher W]
    python bench/privileged_actor_ceiling.py --evaluate out/priv/actor.pt [--privileged] \\
        --obstacles 5,10 --episodes 2000 --eval-seed 2000000 [--json out.json]

Every try at the followers since the MPC warm start has landed within about 3 points of the
shipped model (docs/followers.md). Before anyone builds a perception front end for the actor
(e.g. the scan tracker's circles as features), this asks what such a front end could buy at
best: the shipped recipe's last stage is run once more from the shipped MHA-MAPPO, with the
actor given, beside its 36 features, the 32 true-state features of the four nearest circles
that the training critic may have (:mod:`usv_formation.core.critic_state`: relative position
and velocity in the body frame, radius, time and distance of the closest approach of straight
runs). No node can have them: the model this writes is a diagnostic and its sidecar says so
(its 68 inputs do not load as a follower policy). ``--control`` runs the same stage on the 36
features alone, so that the two differ only in what the actor sees.

Training: the shipped model's input layers are widened with zero weights
(:func:`usv_formation.learn.mappo.widen_inputs`), so the run starts acting exactly as the shipped
model; then the sixth stage's recipe (``train followers --obstacles 10 --lr 1.5e-4 --gamma 0.99
--success-reward 1000 --bootstrap-timeouts --gather-fraction 0.25 --park-error 1.0 --park-speed 0.2``).

Evaluation: the random arena, the shipped G-PPO leader, episode k on seed + k, the actor's mean
action, success as ``usv-formation evaluate`` counts it (the leader home and every follower within
d_e^2 of its place, no collision). ``--evaluate`` of a 36-feature model gives the same figures as
``usv-formation evaluate`` on the same seeds (the engine's features are the senses' features), which
is how the loop is checked.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _json_out import write_json  # noqa: E402

import torch  # noqa: E402

import usv_formation.learn.mappo as mappo  # noqa: E402
from usv_formation.core.critic_state import critic_state_size  # noqa: E402
from usv_formation.core.gym_env import unit_to_command  # noqa: E402
from usv_formation.policies.checkpoints import shipped_follower_model  # noqa: E402

EXTRA = critic_state_size("true_state")  # the four nearest circles' 8 features each


class PrivilegedTask:
    """A FormationTask whose follower observations carry the true-state circle features too
    (36 + 32); everything else is the wrapped task's."""

    def __init__(self, task):
        self.inner = task
        task.keep_critic_state = True  # the ended episodes' true features, for the timeout bootstrap

    def __getattr__(self, name):
        return getattr(self.inner, name)

    @property
    def observation_size(self) -> int:
        return self.inner.observation_size + EXTRA

    def _with(self, obs: np.ndarray) -> np.ndarray:
        return np.concatenate([obs, self.inner.critic_state()], axis=-1).astype(np.float32)

    def reset(self, *args, **kwargs):
        return self._with(self.inner.reset(*args, **kwargs))

    def step(self, cmd):
        obs, rew, term, trunc, info = self.inner.step(cmd)
        if "final_observation" in info:
            info["final_observation"] = np.concatenate([info["final_observation"], info["final_critic_state"]],
                                                       axis=-1).astype(np.float32)
        return self._with(obs), rew, term, trunc, info


def stage_config(steps: int, seed: int, obstacles: int = 10, shield_teacher: float = 0.0) -> mappo.MAPPOConfig:
    """The shipped sixth stage's recipe (its sidecar's ``reproduce``), ``steps`` long; ``shield_teacher``:
    ``train followers --shield-teacher``'s weight (0: off, the recipe)."""
    cfg = mappo.MAPPOConfig(n_followers=6, critic="mha", leader="gppo", n_dynamic_obstacles=obstacles, n_envs=64,
                            total_steps=steps, seed=seed, actor_lr=1.5e-4, critic_lr=1.5e-4, gamma=0.99,
                            bootstrap_timeouts=True, gather_fraction=0.25, park_error=1.0, park_speed=0.2,
                            pretrain_iterations=0, shield_teacher_coef=shield_teacher)
    cfg.reward_overrides = {**cfg.reward_overrides, "success_reward": 1000.0}
    return cfg


def make_trainer(cfg, privileged: bool) -> mappo.MAPPOTrainer:
    if not privileged:
        return mappo.MAPPOTrainer(cfg)
    plain = mappo.make_formation_task
    mappo.make_formation_task = lambda *a, **k: PrivilegedTask(plain(*a, **k))
    try:
        return mappo.MAPPOTrainer(cfg)
    finally:
        mappo.make_formation_task = plain


def start_from_shipped(trainer: mappo.MAPPOTrainer) -> None:
    """The shipped model's weights, the input layers widened with zero columns where the trainer's
    observation is wider: it then acts and values exactly as the shipped model."""
    state = torch.load(shipped_follower_model(6, "mha_mappo"), map_location="cpu", weights_only=True)
    loaded = trainer.load_widened(state, 36)
    if "critic" not in loaded:  # the comparison needs both runs to start from the shipped values too
        raise SystemExit(f"the shipped critic did not load into the trainer's: {loaded}")


def train(args) -> Path:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    privileged = not args.control
    trainer = make_trainer(stage_config(args.steps, args.seed, shield_teacher=args.shield_teacher), privileged)
    ckpt = out / "actor.pt"
    if args.resume and ckpt.with_suffix(".train_state.pt").exists():
        trainer.resume(str(ckpt))
        print(f"resumed at {trainer.steps} steps", flush=True)
    else:
        start_from_shipped(trainer)
    save = trainer.save
    what = ("DIAGNOSTIC, not a policy: the actor sees the 36 features and the 32 true-state circle features "
            "(core.critic_state), which no node has" if privileged else "control: the 36 features")
    trainer.save = lambda path, extra=None: save(path, {**(extra or {}), "diagnostic": what,
                                                         "privileged": privileged, "made_by": " ".join(sys.argv)})
    t0 = time.time()
    trainer.train(progress=True, checkpoint=str(ckpt))
    print(f"trained {trainer.steps} steps in {time.time() - t0:.0f} s -> {ckpt}", flush=True)
    return ckpt


@torch.no_grad()
def evaluate(model: str, privileged: bool, obstacles: int, episodes: int, seed: int,
             duration: float | None = None) -> dict:
    from usv_formation.learn.evaluate import failure_shares, formation_evaluation_task, run_formation_episodes
    from usv_formation.policies.networks import GaussianGRUActor

    task, obs = formation_evaluation_task(obstacles=obstacles, episodes=episodes, seed=seed, observations=True,
                                          arena=None if duration is None else {"duration": float(duration)})
    if privileged:
        task = PrivilegedTask(task)
        obs = task._with(obs)  # the true circle features of the first step too
    state = torch.load(model, map_location="cpu", weights_only=True)
    n_obs = state["actor.trunk.encoder.0.weight"].shape[1]
    if n_obs != obs.shape[-1]:
        raise SystemExit(f"{model} has {n_obs} inputs, the task gives {obs.shape[-1]} (--privileged: 68)")
    net = GaussianGRUActor(n_obs, 2, 128)
    net.load_state_dict({k[6:]: v for k, v in state.items() if k.startswith("actor.")})
    net = net.double()  # as the policies infer (policies.checkpoints.INFERENCE_DTYPE)
    E, F = episodes, 6
    memory = {"h": net.initial_state(E * F).double(), "start": torch.ones(E * F, dtype=torch.float64)}

    def act(o: np.ndarray) -> np.ndarray:  # the actor's mean action, its GRU memory carried
        a, memory["h"] = net.act_deterministic(torch.as_tensor(o.reshape(E * F, -1), dtype=torch.float64),
                                               memory["h"], memory["start"])
        memory["start"] = torch.zeros_like(memory["start"])
        return unit_to_command(a.numpy().reshape(E, F, 2), task.rudder_limit, task.speed_limit)

    r = run_formation_episodes(task, act, obs, seed)
    return {"model": model, "privileged": privileged, "obstacles": obstacles, "episodes": episodes, "seed": seed,
            "duration_s": float(task.world.scenario.duration),
            "success_rate": r["success_rate"], "collision_rate": r["collision_rate"],
            "timeout_rate": r["timeout_rate"], "failure_classes": failure_shares(r["failures"], E),
            "timeout_worst_error_m_median": median_worst_error(r["failures"])}


def median_worst_error(failures: list[dict]) -> float | None:
    """The median, over the timeouts with the leader home, of the worst follower's distance to its place (m)."""
    errs = [f["worst_error_m"] for f in failures if f["kind"] == "timeout_unformed"]
    return round(float(np.median(errs)), 1) if errs else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", help="training: the folder for actor.pt (+ sidecar, history, train state)")
    ap.add_argument("--steps", type=int, default=1_600_000)
    ap.add_argument("--seed", type=int, default=0, help="the training seed")
    ap.add_argument("--eval-seed", type=int, default=2_000_000, help="the first evaluation episode's seed")
    ap.add_argument("--control", action="store_true", help="train on the 36 features alone (the control run)")
    ap.add_argument("--resume", action="store_true", help="go on from --out's checkpoint")
    ap.add_argument("--shield-teacher", type=float, default=0.0, metavar="W",
                    help="training: train followers --shield-teacher's weight (speed labels from the true states "
                         "where a straight run would hit a circle soon; 0: off)")
    ap.add_argument("--evaluate", metavar="MODEL", help="evaluate MODEL instead of training")
    ap.add_argument("--privileged", action="store_true", help="with --evaluate: the model takes the 68 inputs")
    ap.add_argument("--obstacles", default="5,10")
    ap.add_argument("--episodes", type=int, default=2000)
    ap.add_argument("--duration", type=float, help="evaluation: the episode's time limit in s (a diagnostic; "
                    "default the scenario's 150 s)")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    if args.duration is not None and not (0 < args.duration < float("inf")):
        ap.error(f"--duration {args.duration}: must be a number of seconds > 0")
    torch.set_num_threads(1)
    if args.evaluate is None:
        if not args.out:
            ap.error("--out is needed to train (or give --evaluate MODEL)")
        model, privileged = str(train(args)), not args.control
    else:
        model, privileged = args.evaluate, args.privileged
    seed = args.eval_seed
    rows = []
    for n in (int(x) for x in args.obstacles.split(",")):
        r = evaluate(model, privileged, n, args.episodes, seed, args.duration)
        rows.append(r)
        print(f"{'privileged' if privileged else 'plain'} {model} obstacles {n:2d}: success {r['success_rate']:.3f}  "
              f"collisions {r['collision_rate']:.3f}  timeouts {r['timeout_rate']:.3f}  ({args.episodes} episodes, "
              f"seeds {seed}+, {r['duration_s']:g} s)", flush=True)
        print("   failures (share of all episodes): " + ", ".join(f"{k} {v:.3f}" for k, v in r["failure_classes"].items())
              + f"; worst follower off its place at a timeout, median {r['timeout_worst_error_m_median']} m", flush=True)
    write_json(args.json, rows, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
