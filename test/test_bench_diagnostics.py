"""The two follower diagnostics of the twelfth session: bench/arena_timing.py and
bench/privileged_actor_ceiling.py (docs/followers.md, "Two diagnostics")."""

import argparse
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import load_script  # test/ is on sys.path under pytest

from usv_formation.learn.evaluate import evaluate_followers, failure_shares
from usv_formation.policies.checkpoints import shipped_follower_model


def test_failure_shares_are_counts_over_all_episodes():
    fails = [{"kind": "timeout_unformed"}, {"kind": "follower_follower"}, {"kind": "timeout_unformed"}]
    assert failure_shares(fails, 10) == {"follower_follower": 0.1, "timeout_unformed": 0.2}
    assert failure_shares([], 10) == {}


def test_arena_timing_refuses_bad_factor_ranges_by_name():
    mod = load_script("bench/arena_timing.py")
    assert mod.factor_range("0.5-1.5") == (0.5, 1.5)
    for bad in ("1.5-1.0", "fast", "-1-2"):
        with pytest.raises(argparse.ArgumentTypeError, match="--factors"):
            mod.factor_range(bad)


def _task(n_envs, seed, auto_reset):
    from usv_formation.learn.mappo import make_formation_task

    cfg = SimpleNamespace(reward_overrides={}, scenario="random_arena", n_dynamic_obstacles=3, layout="ring",
                          n_followers=6, spacing=20.0, leader="los", leader_model="", gather_fraction=0.0,
                          park_error=None, park_speed=None, park_at_goal=False)
    return make_formation_task(cfg, n_envs, seed, auto_reset=auto_reset, observations=True)


def test_privileged_task_appends_the_true_circle_features_also_to_final_observations():
    mod = load_script("bench/privileged_actor_ceiling.py")
    plain, priv = _task(3, 4, True), mod.PrivilegedTask(_task(3, 4, True))
    assert priv.observation_size == plain.observation_size + 32 == 68
    o_plain, o_priv = plain.reset(), priv.reset()
    np.testing.assert_array_equal(o_priv[..., :36], o_plain)
    np.testing.assert_array_equal(o_priv[..., 36:], priv.inner.critic_state())
    cmd = np.zeros((3, 6, 2))
    cmd[..., 1] = 5.0  # full speed, rudder amidships: some followers run into their neighbours' places
    for _ in range(400):
        a, _, term_a, trunc_a, info_a = plain.step(cmd)
        b, _, term_b, trunc_b, info_b = priv.step(cmd)
        np.testing.assert_array_equal(term_a, term_b)
        np.testing.assert_array_equal(b[..., :36], a)
        if (term_b | trunc_b).any():
            fo = info_b["final_observation"]
            assert fo.shape[-1] == 68
            np.testing.assert_array_equal(fo[..., :36], info_a["final_observation"])
            np.testing.assert_array_equal(fo[..., 36:], info_b["final_critic_state"])
            return
    pytest.fail("no episode ended in 400 steps")


def test_the_diagnostic_loop_counts_as_usv_formation_evaluate_does():
    mod = load_script("bench/privileged_actor_ceiling.py")
    model = str(shipped_follower_model(6, "mha_mappo"))
    mine = mod.evaluate(model, False, obstacles=5, episodes=6, seed=2_000_000)
    ref = evaluate_followers("mha_mappo", model=model, obstacles=5, episodes=6, seed=2_000_000)
    for key in ("success_rate", "collision_rate", "timeout_rate"):
        assert mine[key] == pytest.approx(ref[key])
    assert mine["failure_classes"] == pytest.approx(failure_shares(ref["failures"], 6))
    with pytest.raises(SystemExit, match="68"):
        mod.evaluate(model, True, obstacles=5, episodes=2, seed=2_000_000)  # a 36-input model on 68 inputs


def test_the_diagnostic_starts_from_the_shipped_weights_with_zero_columns_and_no_warm_start():
    import torch

    mod = load_script("bench/privileged_actor_ceiling.py")
    cfg = mod.stage_config(steps=4096, seed=0)
    cfg.n_envs = 2
    trainer = mod.make_trainer(cfg, privileged=True)
    mod.start_from_shipped(trainer)
    shipped = torch.load(shipped_follower_model(6, "mha_mappo"), map_location="cpu", weights_only=True)
    w = trainer.model.actor.trunk.encoder[0].weight
    assert w.shape[1] == 68
    torch.testing.assert_close(w[:, :36], shipped["actor.trunk.encoder.0.weight"])
    assert torch.all(w[:, 36:] == 0)
    assert trainer.cfg.pretrain_iterations == 0


def _empty_arena_world():
    task = _task(1, 7, False)
    task.reset(seeds=[7])
    w = task.world
    w.circles[:] = 0.0
    w.circle_vel[:] = 0.0
    return w


def test_end_sweep_finds_a_circle_crossing_a_parked_place_when_and_only_when_it_passes():
    mod = load_script("bench/follower_end_sweep.py")
    w = _empty_arena_world()
    ring = mod._parked_ring(w)[0]
    place = ring[1]
    out = (place - ring[0]) / np.linalg.norm(place - ring[0])  # away from the leader and the ring
    r_hull = w.fp.vessel_radius
    # a circle of 3 m leaving the place outwards at 1 m/s: the rims are within 8 m until t = 11 + r_hull
    w.circles[0, 0] = [place[0], place[1], 3.0]
    w.circle_vel[0, 0] = out
    assert mod.ring_swept(w, near_m=8.0, from_s=11.0 + r_hull - 1.0)[0]
    assert not mod.ring_swept(w, near_m=8.0, from_s=11.0 + r_hull + 1.0)[0]
    assert mod.ring_clear_moment(w, top_speed=5.0)[0]  # it has left by the earliest arrival
    w.circle_vel[0, 0] = 0.0
    w.circles[0, 0] = [place[0], place[1], 3.0]  # a still circle on the place: never clear
    assert not mod.ring_clear_moment(w, top_speed=5.0)[0]
    assert mod.ring_swept(w, near_m=0.0, from_s=0.0)[0]


def test_stuck_memory_reset_fires_for_a_follower_stopped_out_of_place_after_its_seconds_only():
    import torch

    mod = load_script("bench/follower_end_sweep.py")
    obs = {"speed": np.array([[3.0, 0.0, 0.0]]), "follower_error": np.array([[5.0, 0.5]])}
    task = SimpleNamespace(world=SimpleNamespace(n_envs=1, dt=0.5, obs=obs), n_followers=2,
                           leader_reached=np.array([True]))
    net = SimpleNamespace(start=torch.zeros(2))
    reset = mod.StuckMemoryReset(task, net, seconds=10.0, max_error=2.0)
    for _ in range(19):
        reset()
    assert reset.resets == 0 and net.start.sum() == 0  # 9.5 s stopped
    reset()
    assert reset.resets == 1 and net.start.tolist() == [1.0, 0.0]  # follower 2 is within d_e^2
    task.leader_reached[:] = False  # a leader under way: the places move, nobody is stuck
    net.start[:] = 0.0
    for _ in range(40):
        reset()
    assert reset.resets == 1 and net.start.sum() == 0
