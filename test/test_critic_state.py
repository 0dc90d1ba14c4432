"""The true-state critic features (core.critic_state) and the trainer's critic on them."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from usv_formation.core.critic_state import N_CIRCLES, PER_CIRCLE, circle_features, critic_state_size
from usv_formation.core.tasks import FormationTask
from usv_formation.learn.mappo import MAPPOConfig, MAPPOTrainer


def one(eta, vel, circles, circle_vel):
    return circle_features(np.array([[eta]], float), np.array([[vel]], float), np.array([circles], float),
                           np.array([circle_vel], float))[0, 0].reshape(N_CIRCLES, PER_CIRCLE)


def test_a_crossing_circle_by_hand():
    # hull at the origin heading east at 4 m/s; a circle of 5 m at (20, 10) going south at 2 m/s.
    # Relative: p = (20, 10), v = (-4, -2); closest approach at t = -(p.v)/|v|^2 = 100 / 20 = 5 s,
    # where p + v t = (0, 0): a hit (rim distance clipped to 0). Rim now: sqrt(500) - 5.
    f = one([0.0, 0.0, 0.0], [4.0, 0.0], [[20.0, 10.0, 5.0]], [[0.0, -2.0]])
    np.testing.assert_allclose(f[0], [1, 20 / 60, 10 / 60, -4 / 5, -2 / 5, 0.5, 5 / 30, 0.0], atol=1e-6)
    assert not f[1:].any()  # no more circles: rows of zeros


def test_the_body_frame_turns_with_the_heading():
    # heading north (yaw 90 deg): world (20, 10) is 10 m ahead and 20 m to starboard, (10, -20);
    # a circle at rest seen from a hull going north at 4 m/s closes at (-4, 0) in the body frame
    f = one([0.0, 0.0, math.pi / 2], [0.0, 4.0], [[20.0, 10.0, 5.0]], [[0.0, 0.0]])
    np.testing.assert_allclose(f[0, 1:5], [10 / 60, -20 / 60, -4 / 5, 0.0], atol=1e-6)
    # closest approach: t = 2.5 s, when the circle is 20 m abeam: rim 15 m
    np.testing.assert_allclose(f[0, 6:8], [2.5 / 30, 15 / 60], atol=1e-6)


def test_nearest_rim_first_padding_and_range_left_out():
    circles = [[50.0, 0.0, 2.0],    # rim 48 m
               [30.0, 0.0, 8.0],    # rim 22 m: first
               [0.0, 0.0, 0.0],     # padding (radius 0)
               [150.0, 0.0, 5.0]]   # rim 145 m: beyond RANGE_M
    f = one([0.0, 0.0, 0.0], [0.0, 0.0], circles, [[0.0, 0.0]] * 4)
    np.testing.assert_allclose(f[0, :2], [1, 30 / 60])
    np.testing.assert_allclose(f[1, :2], [1, 50 / 60])
    assert not f[2:].any()
    # still water and a still hull: no closest approach ahead, time 0, rim as now
    np.testing.assert_allclose(f[0, 6:8], [0.0, 22 / 60])


def test_critic_inputs_are_checked_by_name():
    assert critic_state_size("observations") == 0 and critic_state_size("true_state") == N_CIRCLES * PER_CIRCLE
    with pytest.raises(ValueError, match="critic_inputs must be one of .*'observations', 'true_state'.*'truth'"):
        MAPPOConfig(critic_inputs="truth").validate()


def test_the_task_keeps_the_ended_episodes_true_state_for_the_bootstrap():
    from dataclasses import replace

    task = FormationTask("random_arena", 2, seed=5, overrides={"n_dynamic_obstacles": 3,
                                                            "formation": {"layout": "ring", "n_followers": 3,
                                                                          "spacing": 20.0}}, critic_state=True)
    task.world.scenario = replace(task.world.scenario, duration=1.0)  # two steps, then cut
    a = np.zeros((2, 3, 2))
    before = task.critic_state()
    assert before.shape == (2, 3, N_CIRCLES * PER_CIRCLE) and before.dtype == np.float32
    _, _, _, _, info = task.step(a)
    assert "final_critic_state" not in info
    w = task.world
    last = circle_features(w.vessels.eta[:, 1:], w.obs["velocity"][:, 1:], w.circles, w.circle_vel)
    _, _, _, trunc, info = task.step(a)
    assert trunc.all()
    final = info["final_critic_state"]
    assert final.shape == before.shape and final[:, :, 0].any()  # circles were there to see
    # not the state after the reset: the new episodes start elsewhere
    assert not np.allclose(final, task.critic_state())
    assert not np.allclose(final, last)  # one step later than the step before


@pytest.mark.parametrize("critic", ["mha", "concat"])
def test_a_critic_of_observations_starts_the_true_state_one_with_the_same_values(critic):
    cfg = dict(n_followers=3, n_envs=4, rollout_steps=16, seq_len=8, minibatches=2, epochs=1,
               n_dynamic_obstacles=2, pretrain_iterations=0, leader="los", critic=critic)
    old = MAPPOTrainer(MAPPOConfig(seed=3, **cfg))
    new = MAPPOTrainer(MAPPOConfig(seed=4, critic_inputs="true_state", **cfg))
    loaded = new.load_init(old.model.state_dict(), "lidar_orca")
    assert loaded == ["actor", "critic input widened 36 -> 68 (true state)", "critic"]
    obs = torch.as_tensor(new.task.observe())
    cobs = torch.as_tensor(new.task.critic_state())
    assert cobs[..., 0].any()  # the arena's circles are in it, and weigh nothing yet
    assert torch.allclose(old.model.critic(obs), new.value(obs, cobs), atol=1e-5)
    buf = new.collect()
    assert buf["cobs"].shape == (16, 4, 3, N_CIRCLES * PER_CIRCLE) and buf["cobs"][..., 0].any()
    new.update(buf)  # trains on them: the new columns move
    first = new.model.critic.embed[0].weight if critic == "mha" else new.model.critic.net[0].weight
    assert first[:, 36:68].abs().sum() > 0
