"""The followers' motion-and-fellows features (core.observations): range rates and the fellows'
shared states against hand-worked values, and one feature path for the engine's task and the policy."""

import math
from dataclasses import replace

import numpy as np
import pytest

from usv_formation.core.observations import (FOLLOWER_FEATURE_SETS, MOTION_GATE_M, FollowerFeatureConfig,
                                             FollowerObservation, fellow_features, range_rates)
from usv_formation.core.senses import FollowerSenses
from usv_formation.core.tasks import FormationTask

B = 24
STEP = 2 * math.pi / B


def _scan(**returns):
    r = np.full(B, 60.0)
    for k, v in returns.items():
        r[int(k[1:])] = v
    return r


def test_range_rate_is_the_closing_speed_on_each_beam():
    # beam 0 from 22 m to 20 m in 0.5 s: closing at 4 m/s; beam 3 opening at 1 m/s
    now, before = _scan(b0=20.0, b3=30.5), _scan(b0=22.0, b3=30.0)
    rate = range_rates(now, 0.0, before, 0.0, 0.5, 60.0)
    assert rate[0] == pytest.approx(-4.0)
    assert rate[3] == pytest.approx(1.0)
    assert np.count_nonzero(rate) == 2


def test_range_rate_follows_the_hull_turning_between_scans():
    # a static scene, the hull turned one beam (15 deg) counter-clockwise: beam k now sees what
    # beam k + 1 saw, so nothing closes in
    before = _scan(b5=20.0, b6=21.0, b12=40.0)
    now = np.roll(before, -1)
    assert np.all(range_rates(now, 0.3 + STEP, before, 0.3, 0.5, 60.0) == 0.0)
    # without the turn taken into account the same scans would look like motion
    assert np.count_nonzero(range_rates(now, 0.3, before, 0.3, 0.5, 60.0)) > 0
    # a turn of 0.4 beam rounds to the same beam
    assert range_rates(_scan(b5=19.0), 0.4 * STEP, _scan(b5=20.0), 0.0, 0.5, 60.0)[5] == pytest.approx(-2.0)


def test_range_rate_is_zero_without_a_comparable_return():
    before = _scan(b0=20.0, b1=20.0, b2=30.0)
    now = _scan(b0=20.0 - MOTION_GATE_M - 0.1, b2=60.0, b4=10.0)  # another thing; gone; new
    assert np.all(range_rates(now, 0.0, before, 0.0, 0.5, 60.0) == 0.0)
    # the first scan of an episode: no previous one
    assert np.all(range_rates(_scan(b0=10.0), 0.0, _scan(b0=12.0), np.nan, np.nan, 60.0) == 0.0)
    assert np.all(range_rates(_scan(b0=10.0), 0.0, _scan(b0=12.0), 0.0, -0.5, 60.0) == 0.0)


def _senses(eta, nu, fellow_eta=None, fellow_nu=None, t=0.0, ranges=None):
    E, F = eta.shape[:2]
    return FollowerSenses(np.full(E, t), eta, nu, np.zeros((E, F)), np.full((E, F, B), 60.0) if ranges is None
                          else ranges, np.zeros((E, 3)), np.zeros((E, 3)), fellow_eta=fellow_eta, fellow_nu=fellow_nu)


def test_fellow_features_by_hand():
    # own hull at the origin heading north (+y, psi 90 deg) at 2 m/s; fellows at (0, 12) still
    # and at (-6, 0) sailing north at 3 m/s, and one far off
    eta = np.array([[[0.0, 0.0, math.pi / 2]]])
    nu = np.array([[[2.0, 0.0, 0.0]]])
    f_eta = np.array([[[[0.0, 12.0, 0.0], [-6.0, 0.0, math.pi / 2], [100.0, 0.0, 0.0]]]])
    f_nu = np.array([[[[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 0.0, 0.0]]]])
    x = fellow_features(_senses(eta, nu, f_eta, f_nu))[0, 0]
    # nearest first: (-6, 0) is 6 m off on the port beam (body y +6), 1 m/s faster ahead
    np.testing.assert_allclose(x[:5], [1.0, 0.0, 6.0 / 60.0, 1.0 / 5.0, 0.0], atol=1e-12)
    # then (0, 12): dead ahead 12 m, closing at the own 2 m/s
    np.testing.assert_allclose(x[5:], [1.0, 12.0 / 60.0, 0.0, -2.0 / 5.0, 0.0], atol=1e-12)


def test_fellow_features_pad_a_small_formation_and_need_the_shared_states():
    eta = np.zeros((1, 2, 3))
    eta[0, 1, :2] = (0.0, 10.0)
    nu = np.zeros((1, 2, 3))
    f_eta, f_nu = eta[:, [1, 0]][:, :, None], nu[:, [1, 0]][:, :, None]  # each one's single fellow
    x = fellow_features(_senses(eta, nu, f_eta, f_nu))
    assert x.shape == (1, 2, 10)
    np.testing.assert_allclose(x[0, 0, :5], [1.0, 0.0, 10.0 / 60.0, 0.0, 0.0], atol=1e-12)
    assert np.all(x[..., 5:] == 0.0)
    with pytest.raises(ValueError, match="shared states"):
        fellow_features(_senses(eta, nu))


def test_a_feature_set_outside_the_known_ones_is_refused():
    with pytest.raises(ValueError, match="parameter 'features'"):
        FollowerFeatureConfig(np.zeros(1), np.zeros(1), 20.0, 20.0, None, 5.0, 0.5, features="lidar_only")
    with pytest.raises(ValueError, match="parameter 'features'"):
        FormationTask("triangle_static", 1, features="lidar")


def test_the_motion_features_see_a_scan_once_and_forget_it_on_reset():
    task = FormationTask("six_dynamic", 2, features="lidar_orca_motion_fellows", auto_reset=False)
    assert task.observation_size == FOLLOWER_FEATURE_SETS["lidar_orca_motion_fellows"] == 70
    o0 = task.observe()
    assert o0.shape == (2, 6, 70)
    assert np.all(o0[..., 36:60] == 0.0)  # the first scan: no rates
    cmd = np.tile([[0.0, 4.0]], (2, 6, 1))
    for _ in range(6):
        task.step(cmd)
    o1 = task.observe()
    assert np.count_nonzero(o1[..., 36:60]) > 0  # six_dynamic's ships are in sight and moving
    np.testing.assert_array_equal(task.observe(), o1)  # the same scan again: the same features
    np.testing.assert_array_equal(task.state(), o1.reshape(2, -1))
    task.reset(env_mask=np.array([True, False]))
    o2 = task.observe()
    assert np.all(o2[0, :, 36:60] == 0.0)
    np.testing.assert_array_equal(o2[1], o1[1])


def test_the_range_rate_of_a_static_thing_ahead_is_minus_the_own_speed():
    # a follower sailing straight at 4 m/s; every return of a still thing closes at its speed
    # projected on the beam: on the bow beam, -u
    cfg = FormationTask("triangle_static", 1, features="lidar_orca_motion_fellows", auto_reset=False).feature_config
    obs = FollowerObservation(replace(cfg, offsets_d=cfg.offsets_d[:1], offsets_theta=cfg.offsets_theta[:1]))
    eta = np.array([[[0.0, 0.0, 0.0]]])
    nu = np.array([[[4.0, 0.0, 0.0]]])
    f_eta, f_nu = np.zeros((1, 1, 0, 3)), np.zeros((1, 1, 0, 3))
    r0 = _scan(b0=30.0)
    obs(_senses(eta, nu, f_eta, f_nu, t=10.0, ranges=r0[None, None]))
    x, _ = obs(_senses(eta + [2.0, 0.0, 0.0], nu, f_eta, f_nu, t=10.5, ranges=_scan(b0=28.0)[None, None]))
    assert x[0, 0, 36] == pytest.approx(-4.0 / 5.0)
    assert np.all(x[0, 0, 37:60] == 0.0)
    assert np.all(x[0, 0, 60:] == 0.0)  # no fellows


def test_a_motion_and_fellows_model_acts_on_the_features_the_task_trains_it_on(tmp_path):
    """One feature path: a checkpoint trained on the 70 features, run by the policy layer (what
    ``evaluate`` and ``follower_node`` run), builds the features the training task built, step by
    step, and says it needs the fellows' shared states."""
    import torch

    from usv_formation.core.senses import follower_senses
    from usv_formation.learn.mappo import MAPPOConfig, MAPPOTrainer
    from usv_formation.policies import FOLLOWER_POLICIES, FollowerContext

    torch.manual_seed(0)
    cfg = MAPPOConfig(n_followers=3, n_envs=2, rollout_steps=16, seq_len=8, minibatches=1, epochs=1,
                      total_steps=32, pretrain_iterations=0, features="lidar_orca_motion_fellows")
    tr = MAPPOTrainer(cfg)
    assert tr.obs.shape == (2, 3, 70)
    tr.train(progress=False, checkpoint=tmp_path / "m.pt")
    task = FormationTask("random_arena", 2, features="lidar_orca_motion_fellows", observations=False, seed=3,
                         overrides={"n_dynamic_obstacles": 5,
                                    "formation": {"layout": "ring", "n_followers": 3, "spacing": 20.0}})
    pol = FOLLOWER_POLICIES.get("mha_mappo")(FollowerContext.from_world(task.world), 2, model=str(tmp_path / "m.pt"))
    assert pol.needs_fellows and pol.net.n_obs == 70
    moved = 0
    for _ in range(12):
        s = follower_senses(task.world)
        a = pol.act(s)
        np.testing.assert_array_equal(pol.last_observation, task.observe())
        moved += np.count_nonzero(pol.last_observation[..., 36:60])
        task.step(a)
    assert moved > 0
    s = follower_senses(task.world)
    s.fellow_eta = s.fellow_nu = None
    with pytest.raises(ValueError, match="shared states"):
        pol.act(s)
