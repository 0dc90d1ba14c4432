"""bench/policy_noise_ceiling.py and the actor's draw it uses (FollowerActorNet.sampler):
docs/followers.md, "The actor's own noise"."""

import numpy as np
import pytest
import torch
from conftest import load_script  # test/ is on sys.path under pytest

from usv_formation.policies.checkpoints import FollowerActorNet, shipped_follower_model


def _obs(rng, steps, envs=3, followers=6):
    return [rng.normal(0.0, 0.5, (envs, followers, 36)).astype(np.float32) for _ in range(steps)]


def test_the_draw_is_off_by_default_and_seeded_draws_repeat():
    path = shipped_follower_model(6, "mha_mappo")
    obs = _obs(np.random.default_rng(3), 5)
    mean_a, mean_b, draw_a, draw_b = (FollowerActorNet(path, n_envs=3) for _ in range(4))
    assert mean_a.sampler is None
    draw_a.sampler, draw_b.sampler = torch.Generator().manual_seed(11), torch.Generator().manual_seed(11)
    for o in obs:
        m = mean_a.act_unit(o)
        np.testing.assert_array_equal(m, mean_b.act_unit(o))  # the mean is deterministic
        da, db = draw_a.act_unit(o), draw_b.act_unit(o)
        np.testing.assert_array_equal(da, db)  # same generator seed, same draw
        assert np.all(np.abs(da) <= 1.0)
        assert np.abs(da - m).max() > 1e-3  # a draw is not the mean


def test_the_draw_has_the_actors_trained_spread_around_its_mean():
    path = shipped_follower_model(6, "mha_mappo")
    net = FollowerActorNet(path, n_envs=400)
    std = net.actor.log_std.exp().detach().numpy()
    o = np.zeros((400, 6, 36), np.float32)
    mean = FollowerActorNet(path, n_envs=400).act_unit(o)
    for scale in (1.0, 0.5):
        net = FollowerActorNet(path, n_envs=400)
        net.sampler, net.noise_scale = torch.Generator().manual_seed(5), scale
        d = net.act_unit(o) - mean
        inside = np.abs(mean) < 1.0 - 4 * std  # where the clamp cannot touch a draw within 4 std
        for j in range(2):
            sample = d[..., j][inside[..., j]]
            assert sample.size > 1000
            assert abs(sample.std() / (scale * std[j]) - 1.0) < 0.05
            assert abs(sample.mean()) < 0.01


def test_summary_counts_the_never_solved_and_the_draws_rescues_by_the_means_failure():
    mod = load_script("bench/policy_noise_ceiling.py")
    # runs x episodes: row 0 the mean's run
    outcomes = np.array([[1, 0, 0, 1, 0],
                         [1, 0, 1, 0, 0],
                         [1, 0, 0, 1, 1]], dtype=bool)
    kinds = {1: "timeout_unformed", 2: "follower_follower", 4: "follower_obstacle_underway"}
    s = mod.summarise(outcomes, kinds)
    assert s["success_mean"] == pytest.approx(0.4)
    assert s["success_draws"] == pytest.approx([0.4, 0.6])
    assert s["best_of_first_k"] == pytest.approx([0.4, 0.6, 0.8])
    assert s["runs_solving_an_episode_histogram"] == [1, 2, 1, 1]
    assert s["runs_solving_each_episode"] == [3, 0, 1, 2, 1]
    assert s["never_solved"] == 1 and s["never_solved_mean_failure"] == {"timeout_unformed": 1}
    assert s["solved_only_by_a_draw"] == 2
    assert s["solved_only_by_a_draw_mean_failure"] == {"follower_follower": 1, "follower_obstacle_underway": 1}


def test_the_command_refuses_bad_arguments_by_name(capsys):
    mod = load_script("bench/policy_noise_ceiling.py")
    for argv, name in ((["--draws", "0"], "--draws"), (["--noise-scale", "-1"], "--noise-scale"),
                       (["--obstacles", "five"], "--obstacles"), (["--episodes", "0"], "--episodes")):
        with pytest.raises(SystemExit):
            mod.main(argv)
        assert name in capsys.readouterr().err


def test_the_command_runs_and_its_mean_run_is_evaluates_run(tmp_path):
    """The mean's run is usv-formation evaluate's run of the same episodes."""
    from usv_formation.learn.evaluate import evaluate_followers

    mod = load_script("bench/policy_noise_ceiling.py")
    out = tmp_path / "c.json"
    assert mod.main(["--obstacles", "2", "--episodes", "6", "--seed", "910000", "--draws", "1", "--json", str(out)]) == 0
    import json
    cell = json.loads(out.read_text())["cells"]["2"]
    ref = evaluate_followers("mha_mappo", model=str(shipped_follower_model(6, "mha_mappo")), n_followers=6,
                             obstacles=2, episodes=6, seed=910000)
    assert cell["success_mean"] == pytest.approx(ref["success_rate"])
    assert len(cell["best_of_first_k"]) == 2 and cell["best_of_first_k"][1] >= cell["best_of_first_k"][0]
