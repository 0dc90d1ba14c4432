"""The SAC / DDPG leader baselines (stable-baselines3): the VecEnv adapter against LeaderEnv,
a tiny training run end to end, the CLI's --algorithm check, the shipped models, and the
leader_node ``sac`` / ``ddpg`` policies against the engine-side policy. No ROS process is
started (the node policies run in-process)."""

from __future__ import annotations

from ros_domains import module_domain  # noqa: E402  (test/ is on sys.path)
import json
import math
from dataclasses import replace

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")

from usv_formation.core.gym_env import LeaderEnv  # noqa: E402
from usv_formation.core.rewards import load_reward_params  # noqa: E402
from usv_formation.core.tasks import LeaderTask  # noqa: E402
from usv_formation.policies.checkpoints import SB3LeaderNet, shipped_model  # noqa: E402
from usv_formation.learn.sb3_leader import (DEFAULT_REWARD_OVERRIDES, make_leader_vec_env,  # noqa: E402
                                            train_sb3_leader)

DOMAIN = module_domain(73)  # no ROS process is started here; set for the conftest fixtures all the same
HISTORY_KEYS = {"steps", "wall_s", "obstacles", "episodes", "success_rate", "collision_rate", "return", "time"}


def test_vec_env_matches_leader_env():
    """Environment i of the adapter seeded with s is LeaderEnv(seed=s + i): same observations,
    rewards and ends (terminal observation, success, truncation flag) over its first episode."""
    n, seed, obstacles = 3, 500, 4
    venv = make_leader_vec_env(n, n_dynamic_obstacles=obstacles, seed=7, reward_scale=1.0)
    venv.seed(seed)
    obs = venv.reset()
    lp = replace(load_reward_params()[0], **DEFAULT_REWARD_OVERRIDES)
    envs = []
    for i in range(n):
        env = LeaderEnv(overrides={"n_dynamic_obstacles": obstacles})
        env.task.rp = lp  # LeaderEnv takes no reward parameters: G-PPO's are set here
        o, _ = env.reset(seed=seed + i)
        np.testing.assert_array_equal(obs[i], o)
        envs.append(env)
    rng = np.random.default_rng(0)
    live = np.ones(n, dtype=bool)
    ended = 0
    for k in range(400):
        a = rng.uniform(-1, 1, size=(n, 2)).astype(np.float32)
        a[:, 1] = np.abs(a[:, 1])  # mostly forward, so that episodes reach their ends of all kinds
        obs, rew, done, infos = venv.step(a)
        for i in np.flatnonzero(live):
            o, r, term, trunc, info = envs[i].step(a[i])
            assert rew[i] == pytest.approx(r, rel=1e-6, abs=1e-6), f"reward env {i} step {k}"
            assert bool(done[i]) == (term or trunc)
            if done[i]:
                np.testing.assert_array_equal(infos[i]["terminal_observation"], o)
                assert infos[i]["TimeLimit.truncated"] == (trunc and not term)
                assert infos[i]["success"] == info["success"] and infos[i]["collision"] == info["collision"]
                live[i] = False
                ended += 1
            else:
                np.testing.assert_array_equal(obs[i], o)
        if not live.any():
            break
    assert ended == n
    assert len(venv.episodes) == n and {"success", "collision", "return", "time", "steps"} <= set(venv.episodes[0])


def test_vec_env_refuses_bad_actions_and_settings():
    venv = make_leader_vec_env(2, seed=0)
    venv.reset()
    with pytest.raises(ValueError, match="outside the action space"):
        venv.step(np.array([[0.0, 1.5], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="n_dynamic_obstacles must be in 1..10"):
        make_leader_vec_env(2, n_dynamic_obstacles=11)
    with pytest.raises(ValueError, match=r"algorithm 'ppo' is unknown; allowed: \['sac', 'ddpg'\]"):
        train_sb3_leader("ppo", 10, out=None, progress=False)
    with pytest.raises(ValueError, match="unknown SAC hyper-parameter"):
        train_sb3_leader("sac", 10, out=None, progress=False, batchsize=3)


@pytest.mark.parametrize("algorithm", ["sac", "ddpg"])
def test_tiny_training_end_to_end(algorithm, tmp_path):
    out = tmp_path / f"{algorithm}_leader.zip"
    res = train_sb3_leader(algorithm, 300, seed=1, out=out, n_dynamic_obstacles=3, n_envs=4, progress=False,
                           tensorboard=tmp_path / "tb", log_every=100, learning_starts=100, batch_size=32)
    hist = res["history"]
    assert len(hist) >= 3 and all(HISTORY_KEYS <= set(r) for r in hist)
    assert [r["steps"] for r in hist] == sorted(r["steps"] for r in hist) and hist[-1]["steps"] >= 300
    assert out.exists() and out.stat().st_size < 5e6
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["algorithm"] == algorithm.upper() and meta["config"]["reward_overrides"] == DEFAULT_REWARD_OVERRIDES
    assert meta["config"]["hyper"]["gamma"] == 0.95 and meta["config"]["hyper"]["buffer_size"] == 50_000
    assert meta["steps"] == hist[-1]["steps"] and math.isfinite(meta["train_wall_s"])
    saved = json.loads(out.with_suffix(".history.json").read_text())
    assert len(saved) == len(hist) and saved[-1]["steps"] == hist[-1]["steps"]
    assert any((tmp_path / "tb").rglob("events.out.tfevents*"))
    pol = SB3LeaderNet(out, n_envs=5)
    obs = LeaderTask("random_arena", 5, seed=3, overrides={"n_dynamic_obstacles": 3}).reset()
    a1, a2 = pol.act_unit(obs), pol.act_unit(obs)
    np.testing.assert_array_equal(a1, a2)  # deterministic
    assert a1.shape == (5, 2) and np.all(np.abs(a1) <= 1.0)
    # the model trained in-process acts as the one loaded back
    want, _ = res["model"].predict(obs, deterministic=True)
    np.testing.assert_allclose(a1, want, atol=1e-6)


def test_an_episode_budget_stops_training_after_that_many_episodes(tmp_path):
    # Fig. 7's budget: SB3's StopTrainingOnMaxEpisodes counts per environment, so 6 episodes on
    # 4 environments is 2 each, 8 in all; environments that end in the same step may add up to 3
    out = tmp_path / "sac.zip"
    res = train_sb3_leader("sac", None, seed=2, out=out, n_dynamic_obstacles=10, n_envs=4, progress=False,
                           max_episodes=6, learning_starts=10**9, log_every=10**6, checkpoint_every=0)
    n = len(res["episodes"])
    assert 8 <= n <= 11
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["episodes"] == n and meta["config"]["max_episodes"] == 8
    # the cap (every episode at the scenario's full duration) was not what stopped it
    assert meta["steps"] < meta["config"]["total_steps"]
    assert res["history"][-1]["episodes"] == n
    with pytest.raises(ValueError, match="max_episodes must be >= 1"):
        train_sb3_leader("sac", None, out=None, progress=False, max_episodes=0)
    with pytest.raises(ValueError, match="total_steps must be given"):
        train_sb3_leader("sac", None, out=None, progress=False)


def test_cli_trains_with_g_ppo_rewards_and_checks_the_algorithm(tmp_path, capsys):
    from usv_formation.cli import main

    out = tmp_path / "sac.zip"
    # 200 steps stay within learning_starts: no update, just the CLI's path and its defaults
    assert main(["train", "leader", "--algorithm", "sac", "--steps", "200", "--envs", "4", "--out", str(out)]) == 0
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["config"]["reward_overrides"] == DEFAULT_REWARD_OVERRIDES  # the CLI's defaults for G-PPO too
    assert meta["config"]["hyper"]["learning_rate"] == 3e-4
    assert main(["train", "followers", "--algorithm", "sac"]) == 2
    err = capsys.readouterr().err
    assert "--algorithm" in err and "'sac'" in err and "['mha_mappo', 'mappo']" in err
    assert main(["train", "leader", "--algorithm", "ddpg", "--steps", "10", "--out", str(tmp_path / "d.pt")]) == 2
    assert ".zip" in capsys.readouterr().err


def test_cli_episode_budget_for_sac_and_ddpg_only(tmp_path, capsys):
    from usv_formation.cli import main

    out = tmp_path / "sac.zip"
    # 4 episodes on 4 environments: at most 4 x 300 steps, within learning_starts (no update)
    assert main(["train", "leader", "--algorithm", "sac", "--episodes", "4", "--envs", "4", "--out", str(out),
                 "--berth-distance", "30", "--berth-weight", "0.5"]) == 0
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["config"]["max_episodes"] == 4 and 4 <= meta["episodes"] <= 7
    assert meta["config"]["reward_overrides"] == {**DEFAULT_REWARD_OVERRIDES, "berth_distance": 30.0,
                                                  "berth_weight": 0.5}
    assert meta["steps"] < meta["config"]["total_steps"]  # the episodes stopped it, not the steps
    assert main(["train", "leader", "--algorithm", "sac", "--episodes", "0", "--out", str(out)]) == 2
    assert "--episodes: 0: must be an integer >= 1" in capsys.readouterr().err
    assert main(["train", "leader", "--algorithm", "sac", "--episodes", "4", "--berth-weight", "-1",
                 "--out", str(out)]) == 2
    assert "--berth-weight: -1.0: must be a number >= 0" in capsys.readouterr().err
    for argv in (["train", "leader", "--episodes", "5"], ["train", "followers", "--episodes", "5"]):
        assert main(argv) == 2
        assert "--episodes: only for 'train leader --algorithm sac|ddpg'" in capsys.readouterr().err


# ----------------------------------------------------------------------- shipped models

@pytest.mark.parametrize("algorithm", ["sac", "ddpg"])
def test_shipped_model_loads_and_evaluates(algorithm):
    from usv_formation.learn.evaluate import evaluate_leader

    path = shipped_model(f"{algorithm}_leader.zip")
    assert path.exists() and path.stat().st_size < 5e6
    meta = json.loads(path.with_suffix(".json").read_text())
    assert meta["algorithm"] == algorithm.upper() and meta["reproduce"].startswith("usv-formation train leader")
    r = evaluate_leader(algorithm, obstacles=1, episodes=5, seed=100)
    assert r["model"] == str(path) and r["episodes"] == 5
    for k in ("success_rate", "collision_rate", "timeout_rate", "average_reward"):
        assert math.isfinite(r[k]), k
    assert r["navigation_time_s"] is None or math.isfinite(r["navigation_time_s"])


@pytest.mark.parametrize("name", ["sac", "ddpg"])
def test_node_policy_gives_the_engine_side_command(name):
    """leader_node's policy, fed from messages, against SB3LeaderNet on the leader task's own
    observation, over the first 50 steps of an arena (far from the goal, where the node's
    slow-down does not apply), with the node's speed range set to the task's full one."""
    pytest.importorskip("rclpy")
    from usv_formation.core.vessel import VesselParams
    from usv_formation.core.world import FormationParams
    from usv_formation.policies import LeaderContext
    from usv_formation.ros import convert as cv
    from usv_formation.ros.leader_node import make_leader_policy
    from usv_formation.ros.senses import leader_senses_from_msgs

    vp = VesselParams.from_file()
    ctx = LeaderContext(FormationParams.from_file(), vp, 0.5)
    task = LeaderTask("random_arena", 1, seed=0, auto_reset=False, overrides={"n_dynamic_obstacles": 2})
    obs = task.reset(seeds=np.array([11]))
    ref = SB3LeaderNet(shipped_model(f"{name}_leader.zip"), 1)
    pol = make_leader_policy(name, ctx, speed_limit=task.speed_limit, goal_radius=task.world.scenario.goal_radius)
    w = task.world
    for k in range(50):
        st = cv.stamp_from_ns(k * 500_000_000)
        odom = cv.odom_msg(st, "leader", w.vessels.eta[0, 0], w.vessels.nu[0, 0])
        scan = cv.scan_msg(st, "leader", w.obs["leader_scan"][0])
        js = cv.joint_state_msg(st, "leader", w.vessels.rudder[0, 0])
        got = pol.act(leader_senses_from_msgs(odom, scan, w.goal[0], js))[0]
        want = ref(task, obs)
        np.testing.assert_allclose(got, want[0], atol=1e-4, err_msg=f"command at step {k}")
        obs, _, term, trunc, _ = task.step(want)
        if term[0] or trunc[0]:
            break
    # by default the node caps the speed at cruise_speed, as the gppo node policy does
    capped = make_leader_policy(name, ctx, cruise_speed=3.0)
    assert capped.speed_limit == 3.0


def test_node_policy_refuses_a_missing_model(tmp_path):
    pytest.importorskip("rclpy")
    from usv_formation.core.params import ParameterError
    from usv_formation.core.vessel import VesselParams
    from usv_formation.core.world import FormationParams
    from usv_formation.policies import LeaderContext
    from usv_formation.ros.leader_node import make_leader_policy

    ctx = LeaderContext(FormationParams.from_file(), VesselParams.from_file(), 0.5)
    with pytest.raises(ParameterError, match=r"parameter 'model': SAC leader model file .*no_such\.zip.*does not exist"):
        make_leader_policy("sac", ctx, model=str(tmp_path / "no_such.zip"))
