"""The learning code: loss terms against hand-worked values, the critics' structure
(attention over the others only, permutation equivariance), determinism under a seed,
resuming, imitation of F-ORCA, and the trained leader driving a formation."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from usv_formation.core.tasks import FOLLOWER_OBS  # noqa: E402
from usv_formation.learn.imitation import command_to_unit  # noqa: E402
from usv_formation.learn.mappo import MAPPOConfig, MAPPOTrainer  # noqa: E402
from usv_formation.policies.networks import AttentionCritic, ConcatCritic, make_critic  # noqa: E402
from usv_formation.policies.checkpoints import FollowerActorNet, shipped_model  # noqa: E402
from usv_formation.policies.leaders import GPPOPolicy  # noqa: E402
from usv_formation.learn.ppo_losses import (  # noqa: E402
    clipped_surrogate, clipped_value_loss, gae, masked_imitation_loss, mean_bound_penalty)


def small_cfg(**kw) -> MAPPOConfig:
    base = dict(n_followers=3, n_envs=4, rollout_steps=16, seq_len=8, minibatches=2, epochs=1,
                n_dynamic_obstacles=2, pretrain_iterations=0, leader="los")
    base.update(kw)
    return MAPPOConfig(**base)


def test_clipped_surrogate_hand_values():
    # ratio 1.5 with A = +1 is clipped to 1.2; ratio 0.5 with A = -1 is clipped to 0.8 (min picks -0.8)
    ratio = torch.tensor([1.5, 0.5, 1.1])
    adv = torch.tensor([1.0, -1.0, 2.0])
    expected = -(1.2 + -0.8 + 2.2) / 3
    assert clipped_surrogate(ratio, adv, 0.2).item() == pytest.approx(expected)


def test_clipped_value_loss_hand_values():
    # eq. 13: V = 2, V_old = 1, y = 3, eps 0.2: unclipped (2-3)^2 = 1, clipped (1.2-3)^2 = 3.24 -> 3.24
    # V = 0.9, V_old = 1, y = 0: unclipped 0.81, clipped V stays 0.9 (within eps) -> 0.81
    loss = clipped_value_loss(torch.tensor([2.0, 0.9]), torch.tensor([1.0, 1.0]), torch.tensor([3.0, 0.0]), 0.2)
    assert loss.item() == pytest.approx((3.24 + 0.81) / 2)


def test_gae_hand_values_and_no_bootstrap_across_an_episode_end():
    # gamma 0.9, lambda 0.8; step 1 ends the episode, so V(s_2) = last_val = 3 is not used:
    # delta_1 = 2 - 1 = 1, A_1 = 1; delta_0 = 1 + 0.9 * 1.0 - 0.5 = 1.4, A_0 = 1.4 + 0.72 * 1 = 2.12
    rew = torch.tensor([[1.0], [2.0]])
    val = torch.tensor([[0.5], [1.0]])
    done = torch.tensor([[0.0], [1.0]])
    adv, ret = gae(rew, val, done, torch.tensor([3.0]), 0.9, 0.8)
    assert adv[:, 0].tolist() == pytest.approx([2.12, 1.0])
    assert ret[:, 0].tolist() == pytest.approx([2.62, 2.0])
    # followers: one value per agent, the episode ends for all of them together
    adv2, _ = gae(rew[..., None].expand(2, 1, 3), val[..., None].expand(2, 1, 3), done, torch.full((1, 3), 3.0), 0.9, 0.8)
    assert torch.allclose(adv2, adv[..., None].expand(2, 1, 3))
    # without the episode end, step 1 bootstraps from last_val: delta_1 = 2 + 2.7 - 1 = 3.7
    adv3, _ = gae(rew, val, torch.zeros(2, 1), torch.tensor([3.0]), 0.9, 0.8)
    assert adv3[1, 0].item() == pytest.approx(3.7)


def test_attention_critic_attends_over_the_others_only():
    torch.manual_seed(0)
    c = AttentionCritic(FOLLOWER_OBS, 4)
    obs = torch.randn(5, 4, FOLLOWER_OBS)
    c(obs)
    w = c.last_weights  # (B, N, N), averaged over the 4 heads
    assert w.shape == (5, 4, 4)
    assert torch.allclose(torch.diagonal(w, dim1=1, dim2=2), torch.zeros(5, 4))
    assert torch.allclose(w.sum(-1), torch.ones(5, 4), atol=1e-6)


def test_critics_are_permutation_equivariant():
    torch.manual_seed(1)
    obs = torch.randn(3, 4, FOLLOWER_OBS)
    perm = torch.tensor([2, 0, 3, 1])
    mha = AttentionCritic(FOLLOWER_OBS, 4)
    assert torch.allclose(mha(obs)[:, perm], mha(obs[:, perm]), atol=1e-5)
    # the concatenation critic sees the joint observation in slot order: not equivariant,
    # but each follower's value still depends on the others' observations
    cc = ConcatCritic(FOLLOWER_OBS, 4)
    other = obs.clone()
    other[:, 3] += 1.0
    assert not torch.allclose(cc(obs)[:, 0], cc(other)[:, 0])


def test_make_critic_rejects_unknown_kind():
    with pytest.raises(ValueError, match="allowed"):
        make_critic("transformer", FOLLOWER_OBS, 3)
    with pytest.raises(ValueError, match="at least 2"):
        AttentionCritic(FOLLOWER_OBS, 1)


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="critic"):
        small_cfg(critic="gnn").validate()
    with pytest.raises(ValueError, match="n_followers"):
        small_cfg(n_followers=1).validate()
    for bad in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match=r"gamma must be in \(0, 1\), got " + str(bad)):
            small_cfg(gamma=bad).validate()


def test_command_to_unit_inverts_unit_to_command():
    from usv_formation.core.gym_env import unit_to_command

    a = np.array([[0.3, -0.4], [-1.0, 1.0]])
    assert np.allclose(command_to_unit(unit_to_command(a, 0.349, 5.0), 0.349, 5.0), a)


@pytest.mark.parametrize("critic", ["mha", "concat"])
def test_mappo_update_is_deterministic_under_a_seed(critic):
    torch.set_num_threads(1)
    weights = []
    for _ in range(2):
        tr = MAPPOTrainer(small_cfg(critic=critic, seed=3))
        stats = tr.update(tr.collect())
        assert all(np.isfinite(v) for v in stats.values())
        weights.append(torch.cat([p.detach().flatten() for p in tr.model.parameters()]))
    assert torch.equal(weights[0], weights[1])
    fresh = MAPPOTrainer(small_cfg(critic=critic, seed=3))
    assert not torch.equal(weights[0], torch.cat([p.detach().flatten() for p in fresh.model.parameters()]))


def test_mappo_buffer_shapes_and_returns():
    tr = MAPPOTrainer(small_cfg())
    buf = tr.collect()
    T, E, N = 16, 4, 3
    assert buf["obs"].shape == (T, E, N, FOLLOWER_OBS)
    assert buf["h"].shape == (T, E, N, 128)
    # GAE with lambda: the return of the last step is r + gamma V(s') unless the episode ended
    assert torch.allclose(buf["ret"], buf["adv"] + buf["val"])
    assert tr.steps == T * E


def test_resume_continues_steps_and_optimiser(tmp_path):
    torch.set_num_threads(1)
    cfg = small_cfg(total_steps=64)
    tr = MAPPOTrainer(cfg)
    tr.train(progress=False, checkpoint=tmp_path / "m.pt", checkpoint_every=1)
    assert (tmp_path / "m.train_state.pt").exists()
    side = json.loads((tmp_path / "m.json").read_text())
    assert side["algorithm"] == "MHA-MAPPO" and side["steps"] == 64
    tr2 = MAPPOTrainer(small_cfg(total_steps=128, actor_lr=1e-4, critic_lr=2e-4))
    tr2.resume(tmp_path / "m.pt")
    assert tr2.steps == 64 and len(tr2.history) == 1
    assert len(tr2.episodes) == len(tr.episodes)  # the episode count goes on from where it was
    assert tr2.opt.state_dict()["state"]  # Adam moments came back
    assert [g["lr"] for g in tr2.opt.param_groups] == [1e-4, 2e-4]  # the new run's rates, not the saved ones
    hist = tr2.train(progress=False, checkpoint=tmp_path / "m.pt", checkpoint_every=1)
    assert [h["steps"] for h in hist] == [64, 128]


def test_gppo_training_is_deterministic_under_its_seed(tmp_path):
    """The leader's training command (gamma, linear schedule) gives the same weights twice
    under one seed, and other weights under another."""
    from usv_formation.learn.gppo import GPPOConfig, GPPOTrainer

    torch.set_num_threads(1)

    def run(seed):
        cfg = GPPOConfig(n_dynamic_obstacles=3, n_envs=4, rollout_steps=16, seq_len=8, minibatches=2, epochs=1,
                         total_steps=128, seed=seed, gamma=0.98, lr_schedule="linear")
        tr = GPPOTrainer(cfg)
        tr.train(progress=False)
        return torch.cat([p.detach().flatten() for p in tr.model.parameters()])

    a, b, c = run(5), run(5), run(6)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_linear_lr_schedule_falls_to_zero_and_a_resumed_run_continues_it(tmp_path):
    from usv_formation.learn.training import scheduled_lr

    assert scheduled_lr(3e-4, "constant", 50, 100) == 3e-4
    assert scheduled_lr(3e-4, "linear", 0, 100) == 3e-4
    assert scheduled_lr(3e-4, "linear", 25, 100) == pytest.approx(2.25e-4)
    assert scheduled_lr(3e-4, "linear", 100, 100) == 0.0
    assert scheduled_lr(3e-4, "linear", 130, 100) == 0.0  # never negative past the end
    with pytest.raises(ValueError, match="lr_schedule must be one of"):
        small_cfg(lr_schedule="cosine").validate()
    torch.set_num_threads(1)
    # 2 updates of 64 steps: they use base * (1, 1/2)
    tr = MAPPOTrainer(small_cfg(total_steps=128, actor_lr=4e-4, critic_lr=8e-4, lr_schedule="linear"))
    hist = tr.train(progress=False, checkpoint=tmp_path / "m.pt", checkpoint_every=1)
    assert [h["actor_lr"] for h in hist] == pytest.approx([4e-4, 2e-4])
    assert [g["lr"] for g in tr.opt.param_groups] == pytest.approx([2e-4, 4e-4])
    tr2 = MAPPOTrainer(small_cfg(total_steps=256, actor_lr=4e-4, critic_lr=8e-4, lr_schedule="linear"))
    tr2.resume(tmp_path / "m.pt")
    hist = tr2.train(progress=False)
    # resumed at step 128 of 256: the schedule goes on from 1/2, not from the start
    assert [h["actor_lr"] for h in hist[2:]] == pytest.approx([2e-4, 1e-4])


def test_resume_without_state_is_a_clear_error(tmp_path):
    tr = MAPPOTrainer(small_cfg())
    torch.save(tr.model.state_dict(), tmp_path / "w.pt")
    with pytest.raises(FileNotFoundError, match="train_state"):
        tr.resume(tmp_path / "w.pt")


def _imitation_error(tr, teacher="forca", steps=32) -> float:
    """Mean squared distance of the actor's mean to the teacher's command along the teacher's rollout."""
    from usv_formation.policies.engine import engine_followers

    task, E, N = tr.task, tr.cfg.n_envs, tr.N
    expert = engine_followers(teacher, task.world)
    obs = task.reset(seeds=500 + np.arange(E))
    h, start, err = tr.model.actor.initial_state(E * N), torch.ones(E * N), []
    for _ in range(steps):
        cmd = expert()  # once per step: the MPC's scan tracker has memory
        label = command_to_unit(cmd, task.rudder_limit, task.speed_limit)
        with torch.no_grad():
            a, h = tr.model.actor.act_deterministic(torch.as_tensor(obs).view(E * N, -1), h, start)
        err.append(np.mean((a.numpy().reshape(E, N, 2) - label) ** 2))
        obs, _, term, trunc, _ = task.step(cmd)
        start = torch.as_tensor(np.repeat(term | trunc, N).astype(np.float32))
    return float(np.mean(err))


@pytest.mark.parametrize("teacher", ["forca", "mpc"])
def test_dagger_fits_the_teacher(teacher):
    torch.set_num_threads(1)
    from usv_formation.learn.imitation import dagger

    tr = MAPPOTrainer(small_cfg(n_envs=8))
    before = _imitation_error(tr, teacher)
    losses = dagger(tr, iterations=3, steps_per_iteration=64, epochs=25, progress=False, teacher=teacher)
    after = _imitation_error(tr, teacher)
    assert len(losses) == 3 and all(np.isfinite(losses))
    assert after < 0.5 * before, (before, after)


def test_dagger_teacher_is_checked():
    from usv_formation.learn.imitation import dagger

    with pytest.raises(ValueError, match="teacher"):
        MAPPOTrainer(small_cfg(teacher="apf"))
    with pytest.raises(ValueError, match="'teacher'"):
        dagger(MAPPOTrainer(small_cfg()), iterations=1, steps_per_iteration=8, teacher="los", progress=False)


def test_follower_policy_resets_memory_per_environment(tmp_path):
    tr = MAPPOTrainer(small_cfg())
    tr.save(tmp_path / "m.pt")
    pol = FollowerActorNet(tmp_path / "m.pt", n_envs=2)
    obs = np.random.default_rng(0).normal(size=(2, 3, FOLLOWER_OBS)).astype(np.float32)
    first = pol.act_unit(obs)
    second = pol.act_unit(obs)  # memory now non-zero
    pol.reset(np.array([True, False]))
    third = pol.act_unit(obs)
    assert np.allclose(third[0], first[0], atol=1e-6)  # env 0 starts over: same as its first step
    assert not np.allclose(second, first)


class _Recorder:
    """Wraps a leader controller (an EngineLeader) and keeps what it commanded and whether it had arrived."""

    def __init__(self, inner):
        self.inner, self.log = inner, []

    def __call__(self, world=None):
        cmd = self.inner(world)
        self.log.append((cmd.copy(), self.inner.policy.arrived.copy()))
        return cmd

    def reset(self, env_mask=None):
        self.inner.reset(env_mask)


def test_trained_leader_drives_the_formation_task_and_holds_at_its_goal():
    from usv_formation.policies.engine import engine_followers
    from usv_formation.learn.mappo import make_formation_task

    assert shipped_model("gppo_leader.pt").exists()
    task = make_formation_task(small_cfg(leader="gppo", n_dynamic_obstacles=1), 4, seed=11, auto_reset=False)
    assert isinstance(task.leader.policy, GPPOPolicy)
    # the hold alone: its run from things closing in while it holds has a test of its own
    # (test_a_still_leader_runs_across_a_thing_closing_on_it)
    task.leader.policy.hold_evade_m = 0.0
    task.leader = rec = _Recorder(task.leader)
    task.reset(seeds=11 + np.arange(4))
    forca = engine_followers("forca", task.world)
    for _ in range(300):
        task.step(forca())
    cmds = np.stack([c for c, _ in rec.log])
    arrived = np.stack([a for _, a in rec.log])
    assert np.all(cmds[..., 1] <= task.world.scenario.cruise_speed + 1e-9)  # 4 m/s, not the 5 m/s top speed
    assert cmds[..., 1].max() > 3.5  # and it does use it
    assert arrived[-1].sum() >= 3  # the shipped leader reaches its goal past one obstacle
    # then holds there: rudder amidships, the speed ramped down from its arrival value at
    # hold_decel (0.3 m/s^2) to a standstill that lasts
    assert np.all(cmds[arrived][:, 0] == 0.0)
    dt, decel = task.world.dt, rec.inner.policy.hold_decel
    for e in range(4):
        held = cmds[arrived[:, e], e, 1]
        if len(held) < 2:
            continue
        assert held[0] <= 4.0 * 10.0 / 30.0 + 1e-9  # the slow-down's speed at the goal radius, at most
        steps = np.diff(held)
        assert np.all((np.abs(steps + decel * dt) < 1e-9) | ((held[1:] == 0.0) & (steps <= 0.0))), held[:12]
        assert held[-1] == 0.0 and len(held) * dt > held[0] / decel + dt
    speed_after = np.array([task.world.vessels.nu[e, 0, 0] for e in np.flatnonzero(arrived[-1])])
    assert np.all(np.abs(speed_after) < 0.5)


def test_cli_refuses_bad_training_and_evaluation_input(capsys):
    from usv_formation.cli import main

    assert main(["train", "followers", "--followers", "1", "--steps", "10"]) == 2
    assert "n_followers must be >= 2" in capsys.readouterr().err
    assert main(["evaluate", "--policy", "mha_mappo", "--followers", "5", "--obstacles", "1", "--episodes", "2"]) == 2
    assert "mha_mappo_5_followers.pt does not exist" in capsys.readouterr().err
    assert main(["train", "followers", "--steps", "10", "--reset-log-std", "-1.5"]) == 2
    assert "--reset-log-std -1.5 acts on the model of --init" in capsys.readouterr().err
    assert main(["train", "followers", "--steps", "10", "--park-at-goal"]) == 2
    assert "park_at_goal needs park_error > 0" in capsys.readouterr().err
    assert main(["train", "followers", "--steps", "10", "--mean-bound", "-1"]) == 2
    assert "mean_bound_coef must be a finite number >= 0" in capsys.readouterr().err
    assert main(["train", "followers", "--steps", "10", "--restart-teacher", "-1"]) == 2
    assert "restart_coef must be a finite number >= 0" in capsys.readouterr().err


def test_a_still_leader_runs_across_a_thing_closing_on_it():
    """The shipped G-PPO leader holding at its goal: a return 15 m dead ahead that closes at
    1 m/s makes it run across that line at hold_evade_speed (to starboard: the smaller turn
    for a thing at 0 deg), for EVADE_RUN_S; a return that keeps its range does not."""
    from usv_formation.core.senses import LeaderSenses
    from usv_formation.core.vessel import VesselParams
    from usv_formation.core.world import FormationParams
    from usv_formation.policies import LeaderContext
    from usv_formation.policies.leaders import EVADE_RUN_S

    vp, fp = VesselParams.from_file(), FormationParams.from_file()
    pol = GPPOPolicy(LeaderContext(fp, vp, 0.5), 2, cruise_speed=4.0, goal_radius=10.0)

    def senses(k, ahead):
        ranges = np.full((2, 24), 60.0)
        ranges[:, 0] = ahead
        return LeaderSenses(np.full(2, 0.5 * k), np.zeros((2, 3)), np.zeros((2, 3)), np.zeros(2), ranges,
                            np.array([[3.0, 0.0], [3.0, 0.0]]))  # within the goal radius: holding

    cmds = []
    for k in range(4 + int(EVADE_RUN_S / 0.5)):
        closing = 15.0 - 0.5 * k  # env 0: closing at 1 m/s; env 1: standing off at 15 m
        cmds.append(pol.act(senses(k, np.array([closing, 15.0]))))
    cmds = np.array(cmds)
    assert np.all(cmds[:, 1] == [0.0, 0.0])  # env 1 holds: rudder amidships, speed 0
    assert cmds[0, 0, 1] == 0.0  # first scan: no range rate yet
    run = cmds[1:1 + int(EVADE_RUN_S / 0.5), 0]
    assert np.all(run[:, 1] == pol.hold_evade_speed)
    assert np.all(run[:, 0] < 0)  # to starboard, towards -90 deg


def test_a_time_limit_cut_is_bootstrapped_with_the_critics_value_only_when_asked():
    """``bootstrap_timeouts``: at a step the time limit cuts (truncated, not terminated), the
    scaled reward gains gamma V(final observation); every other step's reward is unchanged."""
    from dataclasses import replace

    runs = []
    for boot in (False, True):
        tr = MAPPOTrainer(small_cfg(bootstrap_timeouts=boot, gamma=0.9))
        w = tr.task.world
        w.scenario = replace(w.scenario, duration=3.0)  # cut after 6 of the rollout's 16 steps
        steps = []
        step = tr.task.step

        def spy(a, step=step, steps=steps):
            out = step(a)
            steps.append(out)
            return out

        tr.task.step = spy
        runs.append((tr, tr.collect(), steps))
    (_, plain, _), (tr, boot, steps) = runs
    n_cut = 0
    for t, (_, _, term, trunc, info) in enumerate(steps):
        cut = trunc & ~term
        expected = plain["rew"][t].clone()
        if cut.any():
            with torch.no_grad():
                v = tr.model.critic(torch.as_tensor(info["final_observation"][cut]))
            expected[torch.as_tensor(cut)] += 0.9 * v
            n_cut += int(cut.sum())
        torch.testing.assert_close(boot["rew"][t], expected)
    assert n_cut >= 2  # the test saw cuts


@pytest.mark.parametrize("critic", ["mha", "concat"])
def test_init_widened_to_motion_features_acts_and_values_as_the_checkpoint(critic):
    # a 36-feature model started on the 70-feature set: the new inputs weigh zero, so whatever
    # they hold, actions and values equal the checkpoint's on the first 36
    old = MAPPOTrainer(small_cfg(critic=critic, seed=3))
    new = MAPPOTrainer(small_cfg(critic=critic, seed=4, features="lidar_orca_motion_fellows"))
    loaded = new.load_init(old.model.state_dict(), "lidar_orca")
    assert loaded == ["actor", "input layers widened 36 -> 70", "critic"]
    g = torch.Generator().manual_seed(0)
    x36 = torch.randn(2, 3, 36, generator=g)
    x70 = torch.cat([x36, 5.0 * torch.randn(2, 3, 34, generator=g)], dim=-1)
    h, start = old.model.actor.initial_state(6), torch.ones(6)
    d_old, h_old = old.model.actor.step(x36.view(6, -1), h, start)
    d_new, h_new = new.model.actor.step(x70.view(6, -1), h, start)
    assert torch.allclose(d_old.mean, d_new.mean, atol=1e-6) and torch.allclose(h_old, h_new, atol=1e-6)
    assert torch.allclose(d_old.stddev, d_new.stddev)
    assert torch.allclose(old.model.critic(x36), new.model.critic(x70), atol=1e-5)
    # the new columns are there to be trained, not frozen
    assert new.model.actor.trunk.encoder[0].weight.requires_grad


def test_init_refuses_a_feature_set_it_cannot_widen():
    wide = MAPPOTrainer(small_cfg(features="lidar_orca_motion_fellows"))
    narrow = MAPPOTrainer(small_cfg())
    with pytest.raises(ValueError, match="lidar_orca_motion_fellows"):
        narrow.load_init(wide.model.state_dict(), "lidar_orca_motion_fellows")


def test_static_fraction_reaches_the_training_arena_only():
    tr = MAPPOTrainer(small_cfg(static_fraction=0.5, n_dynamic_obstacles=6))
    assert tr.task.world.scenario.random.static_fraction == 0.5
    still = np.all(tr.task.world.circle_vel == 0.0, axis=-1)
    assert still.any() and (~still).any()
    with pytest.raises(ValueError, match="static_fraction"):
        small_cfg(static_fraction=-0.1).validate()


def test_mean_bound_penalty_hand_values_and_its_pull():
    """E[max(|mu| - 1, 0)^2]: nothing inside the box; outside, a gradient back towards it."""
    mu = torch.tensor([0.5, -1.5, 2.0, -1.0], requires_grad=True)
    p = mean_bound_penalty(mu)
    assert p.item() == pytest.approx((0.0 + 0.25 + 1.0 + 0.0) / 4)
    p.backward()
    # d/dmu of (|mu| - 1)^2 / 4 = 2 (|mu| - 1) sign(mu) / 4: zero inside, pointing outwards outside
    np.testing.assert_allclose(mu.grad.numpy(), [0.0, -0.25, 0.5, 0.0], atol=1e-7)


def test_masked_imitation_loss_hand_values_and_nothing_where_nothing_is_marked():
    """The mean over the marked samples of ||mu - label||^2; the unmarked ones get no gradient."""
    mu = torch.tensor([[0.0, -1.2], [0.5, 0.5], [1.0, 0.0]], requires_grad=True)
    label = torch.tensor([[0.0, 0.5], [0.0, 0.0], [0.0, 0.0]])
    mask = torch.tensor([1.0, 0.0, 1.0])
    loss = masked_imitation_loss(mu, label, mask)
    assert loss.item() == pytest.approx((1.7**2 + 1.0**2) / 2)
    loss.backward()
    np.testing.assert_allclose(mu.grad.numpy(), [[0.0, -1.7], [0.0, 0.0], [1.0, 0.0]], atol=1e-6)
    none = masked_imitation_loss(mu, label, torch.zeros(3))
    assert none.item() == 0.0


def test_restart_teacher_labels_only_followers_stopped_out_of_place_behind_a_stopped_leader():
    """The stuck states: leader stopped, follower below 0.3 m/s and beyond d_e^2 of its place. There
    the MPC's nominal law commands a move (speed above the box's stop, -1 in the unit box)."""
    from formation_states import followers_beside_places
    from usv_formation.core.tasks import FormationTask
    from usv_formation.learn.imitation import RestartTeacher

    over = {"n_dynamic_obstacles": 1, "formation": {"layout": "ring", "n_followers": 3, "spacing": 20.0}}
    task = FormationTask("random_arena", 1, seed=3, overrides=over, auto_reset=False)
    task.reset()
    teacher = RestartTeacher(task.world, max_error=task.rp.max_error, rudder_limit=task.rudder_limit,
                             speed_limit=task.speed_limit)

    def place(offset_m, surge, leader_surge=0.0, by=teacher, new_episode=None):
        followers_beside_places(task, (0.0, 0.0, 0.3), offset_m, surge, leader_surge)
        return by.labels(task.world, new_episode)

    stuck, label = place(4.0, 0.0)
    assert stuck.shape == (1, 3) and stuck.all()
    assert label.shape == (1, 3, 2) and (label[..., 1] > -1.0).all()  # a move, not the stop
    assert np.isfinite(label).all() and (np.abs(label) <= 1.0).all()
    # the law is the MPC's own nominal modification: its first command in the MPC's plan
    from usv_formation.core.senses import follower_senses

    senses = follower_senses(task.world)
    cmd, _ = teacher.law.nominal_command(senses)
    first = teacher.law.plan(senses)["first"][:, teacher.law.nominal]
    np.testing.assert_allclose(cmd.reshape(-1, 2), first, atol=1e-12)
    # the MPC's whole plan as the label (fellows at their shared states, the scan's discs at rest)
    planned = RestartTeacher(task.world, max_error=task.rp.max_error, rudder_limit=task.rudder_limit,
                             speed_limit=task.speed_limit, label="mpc")
    stuck_p, label_p = planned.labels(task.world)
    np.testing.assert_array_equal(stuck_p, stuck)
    assert np.isfinite(label_p).all() and (np.abs(label_p) <= 1.0).all() and (label_p[..., 1] > -1.0).all()
    with pytest.raises(ValueError, match="parameter 'label' must be one of"):
        RestartTeacher(task.world, label="forca")
    assert not place(1.5, 0.0)[0].any()  # within d_e^2 = 2 m: formed, not stuck
    assert not place(4.0, 1.0)[0].any()  # under way: not stuck
    assert not place(4.0, 0.0, leader_surge=2.0)[0].any()  # the leader under way: its place moves
    # until_formed: once stuck, labelled on the way back under way too, until within d_e^2 again or
    # a new episode
    back = RestartTeacher(task.world, max_error=task.rp.max_error, rudder_limit=task.rudder_limit,
                          speed_limit=task.speed_limit, until_formed=True)
    assert not place(4.0, 1.0, by=back)[0].any()  # under way, never stuck: not on a way back
    assert place(4.0, 0.0, by=back)[0].all()
    assert place(4.0, 1.0, by=back)[0].all()  # now under way, still on its way back
    assert not place(4.0, 1.0, by=back, new_episode=np.array([True]))[0].any()
    place(4.0, 0.0, by=back)
    assert not place(1.5, 1.0, by=back)[0].any()  # back within d_e^2: done
    assert not place(4.0, 1.0, by=back)[0].any()


def test_restart_coef_adds_its_loss_in_training_and_is_checked():
    tr = MAPPOTrainer(small_cfg(restart_coef=1.0))
    buf = tr.collect()
    assert buf["stuck"].shape == buf["rew"].shape and buf["label"].shape == buf["act"].shape
    stats = tr.update(buf)
    assert 0.0 <= stats["stuck_fraction"] <= 1.0 and math.isfinite(stats["restart_loss"])
    plain = MAPPOTrainer(small_cfg())
    assert "restart_loss" not in plain.update(plain.collect())
    for bad in (-1.0, math.nan):
        with pytest.raises(ValueError, match="restart_coef must be a finite number >= 0"):
            small_cfg(restart_coef=bad).validate()
    with pytest.raises(ValueError, match="restart_label must be one of"):
        small_cfg(restart_coef=1.0, restart_label="forca").validate()


def test_park_teacher_labels_are_its_models_actions_where_a_follower_parks_behind_a_held_leader(tmp_path):
    """ParkTeacher's labels are the teacher model's deterministic actions on its own (here: the first
    36) features, its GRU stepped once a call and reset with a new episode; its mask is the leader
    held and the follower within the radius of its place."""
    from formation_states import followers_beside_places
    from usv_formation.core.tasks import FormationTask
    from usv_formation.learn.imitation import ParkTeacher
    from usv_formation.policies.checkpoints import FollowerActorNet, shipped_follower_model

    over = {"n_dynamic_obstacles": 1, "formation": {"layout": "ring", "n_followers": 3, "spacing": 20.0}}
    task = FormationTask("random_arena", 1, seed=3, overrides=over, auto_reset=False,
                         features="lidar_orca_motion_fellows")
    task.reset()
    model = shipped_follower_model(3, "mha_mappo")
    teacher = ParkTeacher(task.world, model, "lidar_orca_motion_fellows", radius=10.0)
    twin = FollowerActorNet(model, 1, 3)  # the same model run beside it, by hand
    assert teacher.n_cols == 36

    def place(offset_m, surge=0.0, leader_surge=0.0, new_episode=None):
        followers_beside_places(task, (0.0, 0.0, 0.3), offset_m, surge, leader_surge)
        obs = task.observe()
        assert obs.shape == (1, 3, 70)
        return obs, teacher.labels(task.world, new_episode, obs=obs)

    for offset, surge in ((4.0, 0.0), (1.5, 0.5), (6.0, 1.0)):  # three steps of one episode
        obs, (parking, label) = place(offset, surge)
        assert parking.shape == (1, 3) and parking.all()
        np.testing.assert_array_equal(label, twin.act_unit(obs[..., :36]).astype(np.float32))
    assert not np.allclose(label, FollowerActorNet(model, 1, 3).act_unit(obs[..., :36]))  # the GRU state counts
    obs, (_, label) = place(4.0, new_episode=np.array([True]))  # a new episode: the GRU starts over
    np.testing.assert_array_equal(label, FollowerActorNet(model, 1, 3).act_unit(obs[..., :36]).astype(np.float32))
    assert not place(12.0)[1][0].any()  # beyond the radius
    from usv_formation.core.senses import follower_senses

    obs = place(4.0)[0]
    nearest = follower_senses(task.world).ranges.min(axis=-1)  # (1, 3) m, the followers' nearest returns
    for cut, labelled in ((float(nearest.min()), True), (float(nearest.max()) + 0.01, False)):  # at the nearest, past it
        cleared = ParkTeacher(task.world, model, "lidar_orca_motion_fellows", radius=10.0, clearance=cut)
        assert (cleared.labels(task.world, obs=obs)[0] == labelled).all()
    with pytest.raises(ValueError, match="parameter 'clearance' must be a finite number >= 0"):
        ParkTeacher(task.world, model, "lidar_orca_motion_fellows", clearance=-1.0)
    assert not place(4.0, leader_surge=2.0)[1][0].any()  # the leader under way: its place moves
    with pytest.raises(ValueError, match="needs the followers' observations"):
        teacher.labels(task.world)
    with pytest.raises(ValueError, match="parameter 'radius' must be a finite number > 0"):
        ParkTeacher(task.world, model, "lidar_orca_motion_fellows", radius=0.0)
    # model="law": the MPC's nominal law in the unit box, on the same mask
    law = ParkTeacher(task.world, "law", "lidar_orca_motion_fellows", radius=10.0, rudder_limit=task.rudder_limit,
                      speed_limit=task.speed_limit)
    followers_beside_places(task, (0.0, 0.0, 0.3), 4.0, 0.0, 0.0)
    parking, label = law.labels(task.world)  # no observations needed
    from usv_formation.core.senses import follower_senses
    from usv_formation.learn.imitation import command_to_unit

    cmd, _ = law.law.nominal_command(follower_senses(task.world))
    assert parking.all()
    np.testing.assert_array_equal(label, command_to_unit(cmd, task.rudder_limit, task.speed_limit).astype(np.float32))
    with pytest.raises(ValueError, match="needs rudder_limit and speed_limit"):
        ParkTeacher(task.world, "law", "lidar_orca_motion_fellows")
    # a teacher on features the student lacks is refused, by name
    motion = MAPPOTrainer(small_cfg(features="lidar_orca_motion_fellows"))
    motion.save(tmp_path / "motion.pt")
    plain = FormationTask("random_arena", 1, seed=3, overrides=over, auto_reset=False)
    with pytest.raises(ValueError, match="neither the student's .'lidar_orca'. nor 'lidar_orca'"):
        ParkTeacher(plain.world, tmp_path / "motion.pt", "lidar_orca")


def test_park_teacher_coef_adds_its_loss_in_training_and_is_checked(capsys):
    from usv_formation.cli import main
    from usv_formation.policies.checkpoints import shipped_follower_model

    model = str(shipped_follower_model(3, "mha_mappo"))
    tr = MAPPOTrainer(small_cfg(park_teacher=model, park_teacher_coef=1.0, park_teacher_radius=50.0))
    buf = tr.collect()
    assert buf["stuck"].shape == buf["rew"].shape and buf["label"].shape == buf["act"].shape
    stats = tr.update(buf)
    assert 0.0 <= stats["park_teacher_fraction"] <= 1.0 and math.isfinite(stats["park_teacher_loss"])
    assert "restart_loss" not in stats
    law = MAPPOTrainer(small_cfg(park_teacher="law", park_teacher_coef=1.0, park_teacher_radius=50.0))
    assert math.isfinite(law.update(law.collect())["park_teacher_loss"])
    with pytest.raises(ValueError, match="needs park_teacher"):
        small_cfg(park_teacher_coef=1.0).validate()
    with pytest.raises(ValueError, match="exclude each other"):
        small_cfg(park_teacher=model, park_teacher_coef=1.0, restart_coef=0.1).validate()
    with pytest.raises(ValueError, match="park_teacher_clearance must be a finite number >= 0"):
        small_cfg(park_teacher_clearance=-2.0).validate()
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ValueError, match="park_teacher_radius must be a finite number > 0"):
            small_cfg(park_teacher_radius=bad).validate()
    assert main(["train", "followers", "--steps", "10", "--park-teacher-weight", "1"]) == 2
    assert "needs park_teacher" in capsys.readouterr().err
    assert main(["train", "followers", "--steps", "10", "--park-teacher-weight", "-1", "--park-teacher", model]) == 2
    assert "park_teacher_coef must be a finite number >= 0" in capsys.readouterr().err


def test_reset_log_std_replaces_the_init_models_std_and_mean_bound_is_checked():
    from usv_formation.learn.mappo import MAPPOConfig, MAPPOTrainer

    base = dict(n_followers=2, n_dynamic_obstacles=1, n_envs=2, total_steps=64, rollout_steps=16, seq_len=8,
                pretrain_iterations=0, leader="los")
    src = MAPPOTrainer(MAPPOConfig(**base))
    with torch.no_grad():
        src.model.actor.log_std.fill_(-2.3)
    state = src.model.state_dict()
    kept = MAPPOTrainer(MAPPOConfig(**base))
    kept.load_init(state)
    np.testing.assert_allclose(kept.model.actor.log_std.detach().numpy(), -2.3)
    reset = MAPPOTrainer(MAPPOConfig(**base, reset_log_std=-1.5))
    loaded = reset.load_init(state)
    np.testing.assert_allclose(reset.model.actor.log_std.detach().numpy(), -1.5)
    assert "log std reset to -1.5" in loaded
    # the mean itself is the model's: equal actions in the same state
    obs = torch.randn(3, reset.n_obs)
    h = reset.model.actor.initial_state(3)
    a1, _ = reset.model.actor.act_deterministic(obs, h, torch.ones(3))
    a2, _ = kept.model.actor.act_deterministic(obs, h, torch.ones(3))
    torch.testing.assert_close(a1, a2)
    for bad in ({"mean_bound_coef": -1.0}, {"mean_bound_coef": math.nan}, {"reset_log_std": 3.0}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            MAPPOConfig(**base, **bad).validate()


def test_masked_imitation_loss_weighs_each_component():
    mu = torch.tensor([[0.3, -1.2], [1.0, 0.0]])
    label = torch.tensor([[0.0, 0.5], [0.0, 0.0]])
    # the rudder's error (0.3, 1.0) weighs nothing: only the speed's 1.7 and 0 count, over 2 marked samples
    loss = masked_imitation_loss(mu, label, torch.ones(2), torch.tensor([0.0, 1.0]))
    assert loss.item() == pytest.approx(1.7**2 / 2)


def _shield_world():
    """One environment of 3 followers, every vessel 100 m from the next, heading east and still,
    every circle slot empty."""
    from types import SimpleNamespace

    from usv_formation.learn.mappo import make_formation_task

    cfg = SimpleNamespace(reward_overrides={}, scenario="random_arena", n_dynamic_obstacles=2, layout="ring",
                          n_followers=3, spacing=20.0, leader="los", leader_model="", gather_fraction=0.0,
                          park_error=None, park_speed=None, park_at_goal=False)
    task = make_formation_task(cfg, 1, 3, auto_reset=False, observations=False)
    task.reset(seeds=[3])
    w = task.world
    w.vessels.eta[:] = 0.0
    w.vessels.eta[0, :, 1] = 100.0 * np.arange(4)
    w.obs["velocity"] = np.zeros((1, 4, 2))
    w.circles[:] = 0.0
    w.circle_vel[:] = 0.0
    return w


def test_shield_teacher_labels_the_nearest_speed_that_keeps_clear_where_a_straight_run_hits_a_circle():
    from usv_formation.learn.imitation import ShieldTeacher

    w = _shield_world()
    w.obs["velocity"][0, 1] = [4.0, 0.0]  # follower 1 (vessel 1) at 4 m/s east
    w.circles[0, 0] = [20.0, 100.0, 3.0]  # a still circle of 3 m, 20 m ahead of it
    teacher = ShieldTeacher(w, horizon=5.0, margin=1.0, speed_limit=5.0)
    threatened, label = teacher.labels(w)
    # at 4 m/s its rim reaches the circle's within 5 s; follower 2 and 3 are still and far from it
    assert threatened.tolist() == [[True, False, False]]
    # by hand, the least gap in 5 s at 0-5 m/s: 14.6, 9.6, 4.6, -0.4, -5.4, -10.4 m (20 - 5 s - 3 - 2.425):
    # 2 m/s is the safe speed nearest 4, which is 2 * 2 / 5 - 1 = -0.2 in the unit box
    assert label[0, 0, 1] == pytest.approx(-0.2)
    assert teacher.dim_weights == (0.0, 1.0)
    # a still fellow 8 m ahead leaves only the stop: at 1 m/s the hulls (2.425 m each) meet within 5 s
    w.vessels.eta[0, 2, :2] = [8.0, 100.0]
    threatened, label = teacher.labels(w)
    assert threatened[0, 0] and label[0, 0, 1] == pytest.approx(-1.0)
    # the circle 100 m ahead: nothing within 5 s, nothing labelled
    w.vessels.eta[0, 2, :2] = [0.0, 200.0]
    w.circles[0, 0] = [100.0, 100.0, 3.0]
    threatened, _ = teacher.labels(w)
    assert not threatened.any()
    with pytest.raises(ValueError, match="horizon"):
        ShieldTeacher(w, horizon=0.0)
    with pytest.raises(ValueError, match="speeds"):
        ShieldTeacher(w, speeds=(0.0, 9.0), speed_limit=5.0)


def test_shield_teacher_coef_adds_its_loss_in_training_and_is_checked():
    tr = MAPPOTrainer(small_cfg(shield_teacher_coef=1.0, n_dynamic_obstacles=10))
    stats = tr.update(tr.collect())
    assert 0.0 <= stats["shield_teacher_fraction"] <= 1.0 and math.isfinite(stats["shield_teacher_loss"])
    with pytest.raises(ValueError, match=r"restart_coef \(1.0\) and shield_teacher_coef \(1.0\) exclude each other"):
        small_cfg(shield_teacher_coef=1.0, restart_coef=1.0).validate()
    with pytest.raises(ValueError, match="shield_horizon"):
        small_cfg(shield_teacher_coef=1.0, shield_horizon=-1.0).validate()
