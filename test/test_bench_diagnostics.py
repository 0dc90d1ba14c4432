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
