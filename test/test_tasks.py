"""Batched tasks, the gymnasium and PettingZoo interfaces, classical controllers, bad input."""

import math

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

from usv_formation.core.guidance import LOSLeader
from usv_formation.policies.engine import engine_followers
from usv_formation.core.gym_env import LeaderEnv
from usv_formation.core.pettingzoo_env import FormationParallelEnv
from usv_formation.analysis.rollout import run_episode, summarize
from usv_formation.core.tasks import FOLLOWER_OBS, LEADER_OBS, FormationTask, LeaderTask
from formation_states import followers_beside_places  # test/ is on sys.path under pytest


def test_gymnasium_check_env():
    env = LeaderEnv("random_arena", overrides={"n_dynamic_obstacles": 3})
    check_env(env, skip_render_check=True)
    obs, _ = env.reset(seed=3)
    assert obs.shape == (LEADER_OBS,) and np.all(np.isfinite(obs))


def test_pettingzoo_parallel_api_test():
    env = FormationParallelEnv("random_arena", overrides={"n_dynamic_obstacles": 2})
    parallel_api_test(env, num_cycles=60)
    obs, _ = env.reset(seed=1)
    assert set(obs) == {f"follower_{i}" for i in range(1, 7)}
    assert env.state().shape == (6 * FOLLOWER_OBS,)


def test_leader_task_batched_and_deterministic():
    a = LeaderTask("random_arena", 4, seed=5)
    b = LeaderTask("random_arena", 4, seed=5)
    act = np.tile([[0.1, 3.0]], (4, 1))
    for _ in range(20):
        oa, ra, *_ = a.step(act)
        ob, rb, *_ = b.step(act)
    np.testing.assert_array_equal(oa, ob)
    np.testing.assert_array_equal(ra, rb)
    assert oa.shape == (4, LEADER_OBS) and np.all(np.isfinite(oa))
    # different environments hold different random episodes
    assert not np.allclose(a.world.goal[0], a.world.goal[1])


def test_auto_reset_keeps_the_collision_report():
    task = LeaderTask("triangle_static", 2, auto_reset=True)
    task.world.vessels.eta[0, 0] = [100.0, 14.0, 0.0]  # inside the obstacle at (100, 14)
    task.world.sense()
    _, r, term, _, info = task.step(np.array([[0.0, 1.0], [0.0, 1.0]]))
    assert term[0] and info["collision"][0] and not info["success"][0] and r[0] == -1000.0
    assert not info["collision"][1]
    assert task.world.obs["collided"][0, 0] == False  # noqa: E712 - the restarted episode is clear


def test_leader_reaching_goal_is_success():
    task = LeaderTask("triangle_static", 1, auto_reset=False)
    ctrl = LOSLeader(task.world)
    for _ in range(400):
        _, r, term, trunc, info = task.step(ctrl(task.world))
        if term[0] or trunc[0]:
            break
    assert term[0] and info["success"][0] and not info["collision"][0]
    assert task.world.obs["leader_goal_distance"][0] < task.world.scenario.goal_radius


def test_collision_terminates_with_penalty():
    # drive the leader straight into the triangle scenario's obstacle at (100, 14), r = 6
    task = LeaderTask("triangle_static", 1, auto_reset=False)
    task.world.vessels.eta[0, 0] = [80.0, 14.0, 0.0]
    task.world.sense()
    for _ in range(100):
        _, r, term, trunc, info = task.step(np.array([[0.0, 5.0]]))
        if term[0]:
            break
    assert info["collision"][0] and not info["success"][0]
    assert r[0] == -1000.0


def test_classical_controllers_triangle_scenario_forms_up_without_collision():
    traj = run_episode("triangle_static", seed=0)
    s = summarize(traj)
    assert s["outcome"] == "success", s
    assert min(s["min_clearance_followers_m"]) > 2.425
    assert max(s["final_follower_error_m"]) < 2.0


def test_auto_reset_reports_final_observation():
    task = FormationTask("random_arena", 3, seed=2, overrides={"n_dynamic_obstacles": 1})
    task.world.vessels.eta[1, 1, :2] = task.world.vessels.eta[1, 2, :2] + 1.0  # two followers overlap
    task.world.sense()
    ctrl = engine_followers("forca", task.world)
    _, rew, term, _, info = task.step(ctrl())
    assert term[1] and info["collision"][1] and info["done_mask"][1]
    assert info["follower_collision"][1, :2].all()  # still reported after the restart
    assert "final_observation" in info
    assert task.lengths[1] == 0 and task.world.t[1] == 0.0  # restarted
    assert task.world.t[0] == task.world.dt


@pytest.mark.parametrize("bad, word", [
    (np.array([[math.nan, 1.0]]), "finite"),
    (np.array([[0.0, math.inf]]), "finite"),
    (np.array([[0.5, 1.0]]), "rudder"),
    (np.array([[0.0, 5.5]]), "speed"),
    (np.array([[0.0, -0.1]]), "speed"),
    (np.zeros((2, 2)), "shape"),
])
def test_bad_leader_actions_raise(bad, word):
    task = LeaderTask("triangle_static", 1)
    with pytest.raises(ValueError, match=word):
        task.step(bad)
    assert np.all(np.isfinite(task.world.vessels.eta))


def test_bad_follower_actions_raise():
    task = FormationTask("triangle_static", 1)
    bad = np.zeros((1, 3, 2))
    bad[0, 2, 0] = math.nan
    with pytest.raises(ValueError, match=r"follower actions.*\(0, 2, 0\)"):
        task.step(bad)
    env = FormationParallelEnv("triangle_static")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action space"):
        env.step({a: np.array([2.0, 0.0]) for a in env.agents})
    with pytest.raises(ValueError, match="missing"):
        env.step({"follower_1": np.zeros(2)})


def test_follower_reward_ignores_fellow_usvs_for_the_emergency_distance():
    """d_m of eqs. 18/21/22 is the distance to obstacles, not to the other followers: a tight
    ring whose neighbours are inside S_2 still earns the formation reward in open water."""
    from usv_formation.core.tasks import FormationTask

    overrides = {"n_dynamic_obstacles": 1, "formation": {"layout": "ring", "n_followers": 6, "spacing": 20.0}}
    task = FormationTask("random_arena", 2, seed=3, overrides=overrides, auto_reset=False)
    task.reset(seeds=[3, 4])
    w = task.world
    # park the single obstacle far away so that nothing but the fellow USVs is near
    w.circles[:, :, :2] = 1.0e4
    w.circle_vel[:] = 0.0
    w.sense()
    assert np.all(w.obs["follower_obstacle_clearance"] == 60.0)
    hold = np.zeros((2, 6, 2))
    _, rew, _, _, info = task.step(hold)
    close = w.obs["follower_scan"].min(axis=-1) < task.rp.emergency_distance  # a neighbour inside S_2
    assert close.sum() >= 6
    assert np.all(info["reward_terms"]["collision"] == 0.0)  # no proximity penalty from the neighbours
    assert np.all(info["reward_terms"]["formation"][close] != 0.0)  # eq. 18 is active for them


def test_the_success_reward_is_paid_to_every_follower_in_the_step_the_formation_succeeds():
    """``success_reward`` (ours, 0 by default): two identical triangle runs differ only in the
    success step, by the bonus, for each of the three followers."""
    from dataclasses import replace

    from usv_formation.core.rewards import load_reward_params

    rp = load_reward_params()[1]
    assert rp.success_reward == 0.0
    tasks = [FormationTask("triangle_static", 1, auto_reset=False, reward_params=replace(rp, success_reward=b))
             for b in (0.0, 250.0)]
    ctrls = [engine_followers("forca", t.world) for t in tasks]
    for _ in range(600):
        (_, r0, term, trunc, info0), (_, r1, _, _, info1) = (t.step(c()) for t, c in zip(tasks, ctrls))
        if info0["success"][0]:
            np.testing.assert_allclose(r1 - r0, 250.0)
            np.testing.assert_allclose(info1["reward_terms"]["success"], 250.0)
            break
        np.testing.assert_array_equal(r0, r1)
        assert not (term[0] or trunc[0]), info0
    else:
        raise AssertionError("the triangle did not form in 300 s")


def test_a_success_hold_ends_the_episode_only_after_the_formation_stayed_formed_that_long():
    """``success_hold_s`` (a training option): the same triangle run succeeds 5 s (10 steps)
    later than without it, and every step in between had the formation formed."""
    runs = []
    for hold in (0.0, 5.0):
        task = FormationTask("triangle_static", 1, auto_reset=False, success_hold_s=hold)
        ctrl = engine_followers("forca", task.world)
        errs = []
        for k in range(700):
            _, _, term, trunc, info = task.step(ctrl())
            errs.append(task.world.obs["follower_error"][0].max())
            if term[0] or trunc[0]:
                break
        assert info["success"][0], info
        runs.append((k, errs))
    (k0, errs0), (k1, errs1) = runs
    assert k1 == k0 + 10
    np.testing.assert_array_equal(errs1[:k0 + 1], errs0)  # the same run up to the first success
    assert max(errs1[k0:]) < 2.0  # formed (d_e^2) all the while
    with pytest.raises(ValueError, match="success_hold_s"):
        FormationTask("triangle_static", 1, success_hold_s=-1.0)


def _hexagon_at_rest(task, offset_m: float, surge: float = 0.0):
    """The hexagon's followers ``offset_m`` beside their places, heading north at ``surge`` m/s,
    the leader at rest on its start (which is its goal)."""
    followers_beside_places(task, task.world.scenario.leader_start, offset_m, surge)


@pytest.mark.parametrize("offset_m, surge, park_error, succeeds", [
    (1.5, 0.0, 0.0, True),   # within d_e^2 = 2 m: the paper's end
    (1.5, 0.0, 1.0, False),  # not within the park's 1 m
    (0.5, 0.0, 1.0, True),   # parked
    (0.5, 1.0, 1.0, False),  # in place but still under way at 1 m/s
])
def test_a_station_keeping_episode_with_park_error_succeeds_only_once_every_follower_is_parked(
        offset_m, surge, park_error, succeeds):
    """``park_error`` / ``park_speed`` (a training option): where the leader holds station
    (Fig. 10's hexagon, cruise_speed 0), formed means within park_error m and below park_speed."""
    task = FormationTask("hexagon", 1, auto_reset=False, park_error=park_error, park_speed=0.2)
    task.reset()
    _hexagon_at_rest(task, offset_m, surge)
    _, _, term, _, info = task.step(np.zeros((1, 6, 2)))  # rudder 0, speed 0: a hull at rest stays put
    assert bool(info["success"][0]) is succeeds
    assert bool(term[0]) is succeeds


def test_park_error_leaves_an_episode_with_a_moving_leader_as_it_was():
    """The triangle (the leader cruising at 4 m/s) succeeds in the same step with and without
    ``park_error``: the option acts only where the leader holds station."""
    ends = []
    for park in (0.0, 1.0):
        task = FormationTask("triangle_static", 1, auto_reset=False, park_error=park)
        ctrl = engine_followers("forca", task.world)
        for k in range(700):
            _, _, term, trunc, info = task.step(ctrl())
            if term[0] or trunc[0]:
                break
        assert info["success"][0], info
        ends.append(k)
    assert ends[0] == ends[1]
    for bad in ({"park_error": -1.0}, {"park_speed": math.nan}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            FormationTask("triangle_static", 1, **bad)


def _arena_home(task, offset_m: float, surge: float = 0.0):
    """A random arena's leader at rest on its goal, its followers ``offset_m`` beside their places
    at ``surge`` m/s, the one obstacle moved far off: the end of a cruise."""
    w = task.world
    w.circles[0, :, :2] = w.goal[0] + 1000.0
    followers_beside_places(task, np.r_[w.goal[0], w.vessels.eta[0, 0, 2]], offset_m, surge)


@pytest.mark.parametrize("offset_m, surge, park_at_goal, succeeds", [
    (1.5, 0.0, False, True),  # within d_e^2: the paper's end, park_error or not (no leader holding station)
    (1.5, 0.0, True, False),  # not within the park's 1 m
    (0.5, 0.0, True, True),   # parked
    (0.5, 1.0, True, False),  # in place but still under way at 1 m/s
])
def test_park_at_goal_ends_a_random_arena_episode_on_the_park(offset_m, surge, park_at_goal, succeeds):
    """``park_at_goal`` (a training option): the random arena's episodes, whose leader cruises and
    stops at its goal, end on the park too; without it ``park_error`` acts only on gatherings."""
    over = {"n_dynamic_obstacles": 1, "formation": {"layout": "ring", "n_followers": 3, "spacing": 20.0}}
    task = FormationTask("random_arena", 1, auto_reset=False, overrides=over, park_error=1.0, park_speed=0.2,
                         park_at_goal=park_at_goal)
    task.reset(seeds=[5])
    assert not task.world.gather[0]
    _arena_home(task, offset_m, surge)
    _, _, term, _, info = task.step(np.zeros((1, 3, 2)))
    assert not info["collision"][0]
    assert task.leader_reached[0]
    assert bool(info["success"][0]) is succeeds
    assert bool(term[0]) is succeeds


def test_park_at_goal_needs_a_park_error():
    with pytest.raises(ValueError, match="park_at_goal needs park_error > 0"):
        FormationTask("random_arena", 1, park_at_goal=True)
    from usv_formation.learn.mappo import MAPPOConfig

    with pytest.raises(ValueError, match="park_at_goal needs park_error > 0"):
        MAPPOConfig(park_at_goal=True).validate()


def test_the_world_marks_the_gathering_episodes():
    from usv_formation.core.scenario import sample_random_episodes
    from usv_formation.core.world import World
    from usv_formation.core.scenario import load_scenario

    sc = load_scenario("random_arena", {"gather_fraction": 0.5, "n_dynamic_obstacles": 2,
                                        "formation": {"layout": "ring", "n_followers": 3, "spacing": 20.0}})
    w = World(sc, 8, with_followers=True)
    w.reset(seeds=np.arange(8))
    drawn = np.concatenate([sample_random_episodes(sc.random, np.random.default_rng([s]), 1)["gather"]
                            for s in range(8)])
    np.testing.assert_array_equal(w.gather, drawn)
    assert drawn.any() and not drawn.all()


def test_a_scenario_that_sets_park_error_ends_its_episodes_on_the_park():
    """FormationTask's ``park_error=None`` takes the scenario's ``formation.park_error``."""
    import dataclasses

    from usv_formation.core.scenario import load_scenario

    sc = dataclasses.replace(load_scenario("hexagon"), park_error=1.0)
    for park_error, succeeds in ((None, False), (0.0, True)):  # the scenario's 1 m; 0: d_e^2
        task = FormationTask(sc, 1, auto_reset=False, park_error=park_error)
        task.reset()
        _hexagon_at_rest(task, 1.5)
        _, _, term, _, info = task.step(np.zeros((1, 6, 2)))
        assert bool(info["success"][0]) is succeeds


def test_the_collision_course_penalty_is_off_by_default_and_added_when_on():
    """``collision_course_weight`` (ours, 0 by default): two identical arena runs differ only by
    the term, which is the reward function's value on the world's true states."""
    from dataclasses import replace

    from usv_formation.core.rewards import collision_course_penalty, load_reward_params

    rp = load_reward_params()[1]
    on = replace(rp, collision_course_weight=3.0)
    tasks = [FormationTask("random_arena", 4, seed=77, auto_reset=False, reward_params=p) for p in (rp, on)]
    ctrls = [engine_followers("forca", t.world) for t in tasks]
    seen = 0.0
    for _ in range(40):
        (_, r0, *_, info0), (_, r1, *_, info1) = (t.step(c()) for t, c in zip(tasks, ctrls))
        assert "collision_course" not in info0["reward_terms"]
        w = tasks[1].world
        want = collision_course_penalty(w.circles[:, None, :, :2] - w.vessels.eta[:, 1:, None, :2],
                                        w.circle_vel[:, None] - w.obs["velocity"][:, 1:, None],
                                        w.circles[:, None, :, 2], w.fp.vessel_radius, on)
        np.testing.assert_allclose(info1["reward_terms"]["collision_course"], want)
        np.testing.assert_allclose(r1 - r0, want, atol=1e-9)
        seen = min(seen, want.min())
    assert seen < 0.0  # the arena's crossers did put a follower on a collision course


def test_the_fellow_proximity_penalty_is_off_by_default_and_added_when_on():
    """``fellow_weight`` (ours, 0 by default): two identical runs differ only by the term, the reward
    function's value on the vessels' true positions; followers sent at full speed across the ring meet."""
    from dataclasses import replace

    from usv_formation.core.rewards import fellow_proximity_penalty, load_reward_params

    rp = load_reward_params()[1]
    on = replace(rp, fellow_weight=2.0, fellow_clearance=15.0)
    tasks = [FormationTask("random_arena", 3, seed=78, auto_reset=False, reward_params=p) for p in (rp, on)]
    cmd = np.zeros((3, 6, 2))
    cmd[..., 1] = 5.0
    cmd[..., 0] = 0.3  # full speed, turning to port: the ring's hulls close on one another
    seen = 0.0
    for _ in range(30):
        (_, r0, *_, info0), (_, r1, *_, info1) = (t.step(cmd) for t in tasks)
        assert "fellow_proximity" not in info0["reward_terms"]
        w = tasks[1].world
        want = fellow_proximity_penalty(w.vessels.eta[..., :2], w.fp.vessel_radius, on)
        np.testing.assert_allclose(info1["reward_terms"]["fellow_proximity"], want)
        np.testing.assert_allclose(r1 - r0, want, atol=1e-9)
        seen = min(seen, want.min())
    assert seen < 0.0  # some hull came within 15 m of another
