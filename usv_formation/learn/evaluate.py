"""Evaluation of leader policies on the Fig. 9 family: success, navigation time, reward, collisions.

Every episode has its own seed (``seed + k`` for episode k), so two policies evaluated with
the same seed meet exactly the same arenas. Episodes run batched (one environment each).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..core.senses import leader_senses
from ..core.tasks import LeaderTask

LEADER_EVAL_POLICIES = ("gppo", "los", "apf", "dwa", "sac", "ddpg")
SB3_LEADER_POLICIES = ("sac", "ddpg")  # stable-baselines3 baselines (usv_formation.learn.sb3_leader)


def evaluate_leader(policy: str, *, model: str | None = None, obstacles: int = 10, episodes: int = 500,
                    seed: int = 10_000, scenario: str = "random_arena", baseline_params=None,
                    disturbance: str | None = None) -> dict:
    """Run ``episodes`` episodes of ``policy`` ('gppo' with ``model``, 'sac' / 'ddpg' with ``model``
    or the shipped one, or 'los', 'apf', 'dwa').

    The leader policy is the one the nodes run (:mod:`usv_formation.policies.leaders`), on the
    senses a node receives; a learned one in the leader task's configuration
    (:meth:`~usv_formation.policies.leaders.LearnedLeaderPolicy.for_leader_task`: the network's
    raw commands, up to 5 m/s, no slow-down or hold). ``baseline_params``: an ``APFParams`` /
    ``DWAParams`` for 'apf' / 'dwa' (default: the shipped ``params/baselines.yaml``; the tuning
    script passes its grid points). ``disturbance``: a set of ``params/disturbance.yaml``
    ('calm', 'verification'); default the scenario's (calm)."""
    from ..policies import LEADER_POLICIES, LeaderContext
    from ..policies.leaders import LearnedLeaderPolicy

    if policy not in LEADER_EVAL_POLICIES:
        raise ValueError(f"policy {policy!r} is unknown; allowed: {list(LEADER_EVAL_POLICIES)}")
    if policy == "gppo" and not model:
        raise ValueError("policy 'gppo' needs --model PATH (a .pt with its .json sidecar)")
    task = LeaderTask(scenario, episodes, seed=seed, auto_reset=False, overrides={"n_dynamic_obstacles": obstacles},
                      disturbance=disturbance)
    task.reset(seeds=seed + np.arange(episodes))
    cls = LEADER_POLICIES.get(policy)
    ctx = LeaderContext.from_world(task.world)
    if issubclass(cls, LearnedLeaderPolicy):
        if model is None:  # SAC / DDPG: the shipped model
            from ..policies.checkpoints import shipped_model

            model = str(shipped_model(cls.model_file))
        lead = cls.for_leader_task(ctx, episodes, model=model)
    else:
        lead = cls(ctx, episodes, **({} if baseline_params is None else {"params": baseline_params}))
    done = np.zeros(episodes, dtype=bool)
    success = np.zeros(episodes, dtype=bool)
    collision = np.zeros(episodes, dtype=bool)
    ret = np.zeros(episodes)
    t_end = np.full(episodes, np.nan)
    max_steps = int(np.ceil(task.world.scenario.duration / task.world.dt)) + 1
    for _ in range(max_steps):
        _, rew, term, trunc, info = task.step(lead.act(leader_senses(task.world)))
        live = ~done
        ret[live] += rew[live]
        new = (term | trunc) & live
        success |= new & info["success"]
        collision |= new & info["collision"]
        t_end[new] = task.world.t[new]
        done |= new
        if done.all():
            break
    return {"policy": policy, "model": model, "obstacles": obstacles, "episodes": episodes, "seed": seed,
            "disturbance": task.world.disturbance.params.name,
            "success_rate": float(success.mean()), "collision_rate": float(collision.mean()),
            "timeout_rate": float((done & ~success & ~collision).mean()),
            "navigation_time_s": float(np.nanmean(np.where(success, t_end, np.nan))) if success.any() else None,
            "average_reward": float(ret.mean())}


FOLLOWER_POLICIES = ("mha_mappo", "mappo", "forca", "fapf", "mpc")

# per-episode records of an evaluation row: they belong in its --json output, not in a model's
# sidecar, which every node reads at start-up (500 failure records a count made one ~1.2 MB)
EPISODE_RECORDS = ("episode_outcomes", "episode_steps", "failures")


def sidecar_summary(row: dict) -> dict:
    """An evaluation row as a model's sidecar records it: without the model and policy (the
    sidecar is the model's) and without :data:`EPISODE_RECORDS`."""
    return {k: v for k, v in row.items() if k not in ("model", "policy") + EPISODE_RECORDS}

FAILURE_KINDS = ("leader_collision", "follower_obstacle_slow", "follower_obstacle_underway",
                 "follower_follower", "timeout_leader_short", "timeout_unformed")


def classify_failure(world, e: int, seed: int, step: int, slow_speed: float = 0.5,
                     leader_reached: bool | None = None) -> dict:
    """Which vessel failed formation episode ``e`` of ``world`` (at its last step) and how.

    Collisions, in this order (the first that holds names the episode):
    ``leader_collision`` (the leader's hull within the vessel radius of an obstacle, ship or
    coast); ``follower_obstacle_slow`` / ``follower_obstacle_underway`` (a follower within the
    vessel radius of an obstacle, ship or coast, at a speed below / at least ``slow_speed``);
    ``follower_follower`` (a follower's hull touched only by another USV). Timeouts:
    ``timeout_leader_short`` (the leader never reached its goal; ``leader_reached``: whether it
    ever did, e.g. the formation task's flag, else judged from its final distance) or ``timeout_unformed`` (it did,
    but a follower was not within d_e^2 of its place). Every record carries each follower's
    final distance to its place (m), speed (m/s) and clearance to the nearest obstacle, ship or
    coast (m), and the worst of them."""
    o = world.obs
    r = world.fp.vessel_radius
    collided = o["collided"][e]
    rec = {"seed": seed, "step": step, "t": float(world.t[e])}
    err = o["follower_error"][e] if world.n_followers else np.zeros(0)
    speed = o["speed"][e, 1:]
    rec["follower_error_m"] = [round(float(x), 3) for x in err]
    rec["follower_speed_mps"] = [round(float(x), 3) for x in speed]
    if world.n_followers:  # nearest obstacle, ship or coast: eqs. 18 and 21 are off inside S_2 of one
        rec["follower_clearance_m"] = [round(float(x), 3) for x in o["follower_obstacle_clearance"][e]]
    if collided.any():
        rec["outcome"] = "collision"
        if collided[0]:
            rec.update(kind="leader_collision", vessel=0, speed_mps=float(o["speed"][e, 0]))
            return rec
        k = int(np.flatnonzero(collided[1:])[0])
        obstacle_hit = o["follower_obstacle_clearance"][e, k] < r
        kind = ("follower_obstacle_slow" if speed[k] < slow_speed else "follower_obstacle_underway") \
            if obstacle_hit else "follower_follower"
        rec.update(kind=kind, vessel=k + 1, speed_mps=float(speed[k]))
        return rec
    rec["outcome"] = "timeout"
    leader_home = bool(o["leader_goal_distance"][e] < world.scenario.goal_radius) if leader_reached is None \
        else bool(leader_reached)
    k = int(np.argmax(err))
    rec.update(kind="timeout_unformed" if leader_home else "timeout_leader_short", vessel=k + 1,
               leader_goal_distance_m=float(o["leader_goal_distance"][e]), worst_error_m=float(err[k]),
               worst_speed_mps=float(speed[k]))
    return rec


def failure_shares(failures: list[dict], episodes: int) -> dict[str, float]:
    """Share of all ``episodes`` per failure kind of :func:`classify_failure`'s records."""
    kinds = [f["kind"] for f in failures]
    return {k: kinds.count(k) / episodes for k in sorted(set(kinds))}


def run_formation_episodes(task, act, obs, seed: int, slow_speed: float = 0.5, on_step=None) -> dict:
    """Run the formation ``task`` (reset, ``auto_reset`` off, episode k on seed + k) until every
    episode has ended, the followers' commands (E, F, 2) from ``act(obs)``, ``obs`` the task's
    latest observation (the one of its reset first; None for a task without observations), and
    count as :func:`evaluate_followers` reports: the rates, the per-episode outcomes and steps, and
    one :func:`classify_failure` record per failed episode. ``on_step``: evaluate_followers'."""
    n = task.world.n_envs
    done = np.zeros(n, dtype=bool)
    success = np.zeros(n, dtype=bool)
    collision = np.zeros(n, dtype=bool)
    follower_collision = np.zeros(n, dtype=bool)
    ret = np.zeros(n)
    t_end = np.full(n, np.nan)
    err_sum = np.zeros(n)
    n_live = np.zeros(n)
    steps = np.zeros(n, dtype=np.int64)
    max_steps = int(np.ceil(task.world.scenario.duration / task.world.dt)) + 1
    failures: list[dict] = []
    for _ in range(max_steps):
        obs, rew, term, trunc, info = task.step(act(obs))
        live = ~done
        steps[live] += 1
        ret[live] += rew[live].mean(axis=-1)
        err_sum[live] += info["formation_error"][live] if np.ndim(info["formation_error"]) == 1 else info["formation_error"][live].mean(axis=-1)
        n_live[live] += 1
        new = (term | trunc) & live
        if on_step is not None:
            on_step(task.world, new)
        for e in np.flatnonzero(new & ~info["success"]):
            failures.append(classify_failure(task.world, int(e), seed + int(e), int(steps[e]), slow_speed,
                                             bool(task.leader_reached[e])))
        success |= new & info["success"]
        collision |= new & info["collision"]
        follower_collision |= new & info["follower_collision"].any(axis=-1)
        t_end[new] = task.world.t[new]
        done |= new
        if done.all():
            break
    return {"disturbance": task.world.disturbance.params.name,
            "success_rate": float(success.mean()),
            "collision_rate": float(collision.mean()), "follower_collision_rate": float(follower_collision.mean()),
            "timeout_rate": float((done & ~success & ~collision).mean()),
            "navigation_time_s": float(np.nanmean(np.where(success, t_end, np.nan))) if success.any() else None,
            "average_reward": float(ret.mean()), "mean_formation_error_m": float(np.mean(err_sum / np.maximum(n_live, 1))),
            "episode_outcomes": np.where(success, "success", np.where(collision, "collision", "timeout")).tolist(),
            "episode_steps": steps.tolist(), "failures": failures}


def formation_evaluation_task(*, n_followers: int = 6, obstacles: int = 10, episodes: int = 500, seed: int = 10_000,
                              leader: str = "gppo", leader_model: str | None = None, layout: str = "ring",
                              spacing: float = 20.0, scenario: str = "random_arena", disturbance: str | None = None,
                              gather_fraction: float = 0.0, park_error: float | None = None,
                              park_speed: float | None = None, park_at_goal: bool = False, arena: dict | None = None,
                              observations: bool = False):
    """:func:`evaluate_followers`' formation task before its episodes run, reset with episode k on
    seed + k; the arguments are evaluate_followers'. ``observations``: the task also builds its
    followers' features (for a diagnostic that drives an actor of its own on them; the registered
    policies act on the senses, as in their nodes). Returns the task and its first observation
    (None without ``observations``)."""
    from types import SimpleNamespace

    from .mappo import make_formation_task

    cfg = SimpleNamespace(reward_overrides={}, scenario=scenario, n_dynamic_obstacles=obstacles, layout=layout,
                          n_followers=n_followers, spacing=spacing, leader=leader, leader_model=leader_model or "",
                          gather_fraction=float(gather_fraction), park_error=park_error, park_speed=park_speed,
                          park_at_goal=bool(park_at_goal), arena_overrides=dict(arena or {}))
    task = make_formation_task(cfg, episodes, seed, auto_reset=False, observations=observations,
                               disturbance=disturbance)
    obs = task.reset(seeds=seed + np.arange(episodes))
    return task, (obs if observations else None)


def formation_evaluation(policy: str, *, model: str | None = None, n_followers: int = 6, obstacles: int = 10,
                         episodes: int = 500, seed: int = 10_000, leader: str = "gppo", leader_model: str | None = None,
                         layout: str = "ring", spacing: float = 20.0, scenario: str = "random_arena",
                         baseline_params=None, disturbance: str | None = None, policy_options: dict | None = None,
                         gather_fraction: float = 0.0, park_error: float | None = None, park_speed: float | None = None,
                         park_at_goal: bool = False, arena: dict | None = None):
    """:func:`evaluate_followers`' episodes before they run: the formation task
    (:func:`formation_evaluation_task`) and the followers' driver
    (:class:`~usv_formation.policies.engine.EngineFollowers`: the registered ``policy``, acting on
    the senses). The arguments are evaluate_followers'; a diagnostic that must look at the
    episodes' draws or reach into the policy starts here and runs them with
    :func:`run_formation_episodes`."""
    from ..policies import FOLLOWER_POLICIES as REGISTRY, FollowerContext
    from ..policies.engine import EngineFollowers

    if policy not in FOLLOWER_POLICIES:
        raise ValueError(f"policy {policy!r} is unknown; allowed: {list(FOLLOWER_POLICIES)}")
    if policy in ("mha_mappo", "mappo") and not model:
        raise ValueError(f"policy {policy!r} needs --model PATH (a .pt with its .json sidecar)")
    # every follower policy acts on the senses (as in its node): the task's own features would go unused
    task, _ = formation_evaluation_task(n_followers=n_followers, obstacles=obstacles, episodes=episodes, seed=seed,
                                        leader=leader, leader_model=leader_model, layout=layout, spacing=spacing,
                                        scenario=scenario, disturbance=disturbance, gather_fraction=gather_fraction,
                                        park_error=park_error, park_speed=park_speed, park_at_goal=park_at_goal,
                                        arena=arena)
    options = {"model": model} if model else {}
    options.update(policy_options or {})
    if policy == "fapf" and baseline_params is not None:  # an FAPFParams (the tuning script's grid points)
        options["params"] = baseline_params
    # the policy the nodes run, on the senses the nodes receive
    follow = EngineFollowers(REGISTRY.get(policy)(FollowerContext.from_world(task.world), episodes, **options),
                             task.world)
    return task, follow


def evaluate_followers(policy: str, *, model: str | None = None, n_followers: int = 6, obstacles: int = 10,
                       episodes: int = 500, seed: int = 10_000, leader: str = "gppo", leader_model: str | None = None,
                       layout: str = "ring", spacing: float = 20.0, scenario: str = "random_arena",
                       baseline_params=None, slow_speed: float = 0.5, disturbance: str | None = None,
                       policy_options: dict | None = None, gather_fraction: float = 0.0,
                       park_error: float | None = None, park_speed: float | None = None,
                       park_at_goal: bool = False, on_step=None, arena: dict | None = None) -> dict:
    """Run ``episodes`` formation episodes (episode k on seed + k) with the followers driven by
    ``policy`` ('mha_mappo' / 'mappo' with ``model``, or 'forca', 'fapf') behind the ``leader``
    ('gppo': the shipped or given G-PPO model; 'los'). Success: the leader at its goal and every
    follower within d_e^2 of its place, with no collision (docs/environments.md).

    ``disturbance``: a set of ``params/disturbance.yaml`` ('calm', 'verification'); default the
    scenario's (calm). ``policy_options``: the policy's options (its node parameters, e.g.
    ``{"safety_m": 6.0}`` for 'mpc'). ``failures``: one record per failed episode (:func:`classify_failure`; ``slow_speed`` m/s
    separates a follower hit while nearly stopped from one hit under way).

    ``gather_fraction`` (random arenas; 0 as shipped): that share of the episodes are gatherings,
    the leader holding station among followers 40-90 m out (Fig. 10's task); ``park_error`` /
    ``park_speed``: such an episode succeeds only once every follower is within park_error m of
    its place and below park_speed m/s (:class:`usv_formation.core.tasks.FormationTask`; None: the
    scenario's, 0 off). ``bench/follower_parking.py`` measures the park with them. ``park_at_goal``
    (with ``park_error``): the random arena's episodes too end only on the park once the leader is
    home (the training option of that name; a diagnostic here, the success of the paper is d_e^2).
    ``arena``: keys of the scenario (its top level or its ``random_arena`` section) replaced for
    this evaluation, e.g. ``{"crossing_time_factor": [0.0, 2.0]}`` (``bench/arena_timing.py``) or
    ``{"duration": 300.0}``; None: as shipped.
    ``on_step(world, ended)``: called after every step with the mask of the episodes that ended
    in it, before they are classified (the world still holds their last state); a diagnostic hook
    (``bench/follower_hits.py``)."""
    task, follow = formation_evaluation(policy, model=model, n_followers=n_followers, obstacles=obstacles,
                                        episodes=episodes, seed=seed, leader=leader, leader_model=leader_model,
                                        layout=layout, spacing=spacing, scenario=scenario,
                                        baseline_params=baseline_params, disturbance=disturbance,
                                        policy_options=policy_options, gather_fraction=gather_fraction,
                                        park_error=park_error, park_speed=park_speed, park_at_goal=park_at_goal,
                                        arena=arena)
    return {"policy": policy, "model": model, "n_followers": n_followers, "leader": leader, "obstacles": obstacles,
            "episodes": episodes, "seed": seed,
            **run_formation_episodes(task, lambda _obs: follow(), None, seed, slow_speed, on_step)}
