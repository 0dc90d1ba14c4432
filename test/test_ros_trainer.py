"""``trainer_node``: G-PPO learning from sim_nodes over ROS 2 topics.

The DDS tests start real processes (two ``sim_node`` worlds in ``/w1`` and ``/w2``, lockstep,
and one ``trainer_node``) on a domain of this module's own (215..232) with discovery limited
to this host; the ``processes`` fixture ends every one of them, also on failure. The pure
tests check, without DDS, that what the trainer computes from messages is what the
in-process leader task computes from the world.
"""

from __future__ import annotations

from ros_domains import module_domain  # noqa: E402  (test/ is on sys.path)
import json
import os
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
torch = pytest.importorskip("torch")

from std_msgs.msg import String  # noqa: E402

from conftest import wait_for  # noqa: E402
from usv_formation.core.gym_env import unit_to_command  # noqa: E402
from usv_formation.core.observations import leader_features  # noqa: E402
from usv_formation.core.rewards import load_reward_params  # noqa: E402
from usv_formation.core.tasks import LEADER_OBS, LeaderTask  # noqa: E402
from usv_formation.learn.topic_rollouts import (  # noqa: E402
    TrainerConfigError, leader_terms, leader_transition, normalise_namespaces)
from usv_formation.policies.networks import GRUActorCritic  # noqa: E402
from usv_formation.policies.checkpoints import GPPOLeaderNet  # noqa: E402
from usv_formation.ros import convert  # noqa: E402
from usv_formation.ros.bag_reader import read_bag  # noqa: E402
from usv_formation.ros.senses import leader_senses_from_msgs  # noqa: E402
from usv_formation.ros.trainer_node import CHECKPOINT_QOS  # noqa: E402

DOMAIN = module_domain(215 + os.getpid() % 18)  # this module's own range (215..232, valid ROS 2 domain ids on Linux)
PROCESS_ENV = {"NUMBA_NUM_THREADS": "1"}  # for the processes the tests start (conftest ros_env)
SIM = "usv_formation.ros.sim_node"
TRAINER = "usv_formation.ros.trainer_node"

SMALL_ARENA = """\
/**:
  ros__parameters:
    scenario:
      name: small_arena
      kind: random
      description: "a short random arena for the trainer test"
      duration: 6.0            # 12 steps: every sim passes episode boundaries within a rollout
      control_period: 0.5
      disturbance: calm
      leader:
        start: [0.0, 0.0, 0.0]
        goal: [250.0, 0.0]
        goal_radius: 10.0
        cruise_speed: 4.0
      formation:
        layout: ring
        n_followers: 2
        spacing: 20.0
      random_arena:
        n_dynamic_obstacles: 2
        start_goal_distance: 250.0
        obstacle_radius: [3.0, 8.0]
        obstacle_speed: [0.5, 2.0]
        lateral_spread: 40.0
        nominal_speed: 4.0
        spawn_clear_radius: 40.0
"""


def _args(ns: str | None = None, **params) -> list[str]:
    args = ["--ros-args"] + (["-r", f"__ns:={ns}"] if ns else [])
    for k, v in params.items():
        args += ["-p", f"{k}:={v}"]
    return args


# ----------------------------------------------------------------------- pure parts (no DDS)

def test_leader_features_and_rewards_from_messages_equal_the_leader_task():
    """The trainer's leader observation, reward and episode end, computed from the messages a sim
    publishes, equal LeaderTask's for the same world and actions."""
    lp, _ = load_reward_params()
    task = LeaderTask("random_arena", 1, seed=5, auto_reset=False, overrides={"n_dynamic_obstacles": 4})
    w = task.world
    rng = np.random.default_rng(0)

    def messages():
        st = convert.stamp_from_seconds(float(w.t[0]))
        odom = convert.odom_msg(st, "leader", w.vessels.eta[0, 0], w.vessels.nu[0, 0])
        scan = convert.scan_msg(st, "leader", w.obs["leader_scan"][0])
        goal = convert.goal_msg(st, w.goal[0])
        js = convert.joint_state_msg(st, "leader", float(w.vessels.rudder[0, 0]))
        return odom, scan, goal, js

    odom, scan, goal, js = messages()
    prev = leader_terms(leader_senses_from_msgs(odom, scan, w.goal[0], js))
    checked = 0
    for _ in range(60):
        x = leader_features(leader_senses_from_msgs(odom, scan, w.goal[0], js))[0]
        np.testing.assert_allclose(x, task.observe()[0], atol=1e-6)
        a = unit_to_command(rng.uniform(-1, 1, size=(1, 2)), task.rudder_limit, task.speed_limit)
        _, rew, term, trunc, info = task.step(a)
        odom, scan, goal, js = messages()
        now = leader_terms(leader_senses_from_msgs(odom, scan, [goal.pose.position.x, goal.pose.position.y], js))
        r, success, terminated = leader_transition(prev["d_goal"], now, bool(info["collision"][0]),
                                                   w.scenario.goal_radius, lp)
        assert r == pytest.approx(float(rew[0]), abs=1e-3)
        assert success == bool(info["success"][0]) and terminated == bool(term[0])
        checked += 1
        if term[0] or trunc[0]:
            break
        prev = now
    assert checked >= 10


def test_namespaces_parameter_is_checked():
    assert normalise_namespaces(["/w1", "w2", "/a/b/"]) == ["/w1", "/w2", "/a/b"]
    assert normalise_namespaces("/w1,/w2") == ["/w1", "/w2"]
    assert normalise_namespaces(["/"]) == ["/"]
    for bad in ([], ["/w1", "/w1"], ["/1w"], ["/w-1"], [3]):
        with pytest.raises(TrainerConfigError, match="parameter 'namespaces'"):
            normalise_namespaces(bad)


# ----------------------------------------------------------------------- over DDS

def test_trainer_node_learns_gppo_from_two_lockstep_sims(processes, probe, tmp_path):
    scenario = tmp_path / "small_arena.yaml"
    scenario.write_text(SMALL_ARENA)
    out = tmp_path / "ckpt" / "gppo_ros.pt"
    bag = tmp_path / "trainer_bag"
    T, seed = 16, 3
    ckpt_msgs = []
    ckpt_sub = probe.create_subscription(String, "/trainer/checkpoint", lambda m: ckpt_msgs.append(m.data),
                                         CHECKPOINT_QOS)

    # the trainer first, and the sims only once the probe has matched its checkpoint publisher:
    # no checkpoint can be saved before the sims run, so both are published to a matched reader
    # (the topic keeps only the last one for a late joiner; with the sims started first, a busy
    # machine once let the first checkpoint go out before the probe had matched, 1 of 10 runs)
    trainer = processes.start("trainer", TRAINER, *_args(
        algorithm="gppo", namespaces="[/w1,/w2]", rollout_steps=T, total_steps=4 * T, seed=seed, out=str(out),
        record=str(bag), scenario=str(scenario), checkpoint_every=1))
    wait_for(lambda: ckpt_sub.get_publisher_count() >= 1 or trainer.poll() is not None, 60.0,
             what="the probe matched with trainer/checkpoint's publisher")
    assert trainer.poll() is None, processes.log("trainer")
    sim_bags = {ns: tmp_path / f"sim{ns.replace('/', '_')}_bag" for ns in ("/w1", "/w2")}
    sims = {ns: processes.start(f"sim{ns.replace('/', '_')}", SIM, *_args(ns, scenario=str(scenario), seed=s,
                                                                            record=str(sim_bags[ns])))
            for ns, s in (("/w1", 0), ("/w2", 100))}
    try:
        rc = trainer.wait(timeout=120)
    except Exception:
        raise AssertionError(f"trainer did not finish:\n{processes.log('trainer')[-4000:]}") from None
    log = processes.log("trainer")
    assert rc == 0, log[-4000:]
    for ns, proc in sims.items():
        assert proc.poll() is None, f"sim {ns} exited:\n{processes.log('sim' + ns.replace('/', '_'))}"
    assert "update 2: steps 64/64" in log, log[-3000:]

    # (a) the expected transitions from each sim: the summary, and the bag of what the trainer got and sent
    summary = json.loads(out.with_suffix(".ros_summary.json").read_text())
    assert summary["steps"] == 4 * T and summary["updates"] == 2 and summary["exit_reason"] == "total_steps"
    for ns in ("/w1", "/w2"):
        per = summary["per_namespace"][ns]
        assert per["transitions"] == 2 * T, summary
        assert per["dropped_transitions"] == 0, summary
        assert per["episodes"] >= 1, summary  # a 6 s scenario: at least one episode boundary in 16 s
        # one answer per vessel for every observation acted on (the observations that completed a
        # transition, minus episode ends, plus each episode's first one)
        assert per["commands_sent"] >= 3 * 2 * T, summary
    msgs = read_bag(bag)
    for ns in ("/w1", "/w2"):
        n_status = len(msgs[f"{ns}/sim/status"])
        assert n_status >= 2 * T + 1
        for v in ("leader", "follower_1", "follower_2"):
            assert len(msgs[f"{ns}/{v}/odom"]) >= 2 * T + 1 and len(msgs[f"{ns}/{v}/scan"]) >= 2 * T + 1
            cmds = [m for _, m in msgs[f"{ns}/{v}/cmd"]]
            assert len(cmds) == summary["per_namespace"][ns]["commands_sent"] // 3
            # every command answers an observation the sim published (same stamp)
            obs_stamps = {convert.ns_from_stamp(m.header.stamp) for _, m in msgs[f"{ns}/{v}/odom"]}
            assert {convert.ns_from_stamp(c.header.stamp) for c in cmds} <= obs_stamps
    assert len(msgs["/trainer/checkpoint"]) == 2  # checkpoint_every 1: one per update

    # (a') attribution: what the trainer took in under each namespace is what that sim sent, and
    # what it sent there is what that sim received (the sims record both; seeds 0 and 100 give
    # different arenas, so the other sim's scans differ)
    for ns, proc in sims.items():
        assert processes.stop(proc) in (0, -2), processes.log("sim" + ns.replace("/", "_"))
    own = {ns: read_bag(b) for ns, b in sim_bags.items()}

    def by_stamp(items):
        return {convert.ns_from_stamp(m.header.stamp): m for _, m in items}

    differ = 0
    for ns, other in (("/w1", "/w2"), ("/w2", "/w1")):
        for v in ("leader", "follower_1", "follower_2"):
            sent, theirs = by_stamp(own[ns][f"{ns}/{v}/scan"]), by_stamp(own[other][f"{other}/{v}/scan"])
            got = by_stamp(msgs[f"{ns}/{v}/scan"])
            assert got.keys() <= sent.keys(), (ns, v)
            for k, m in got.items():
                assert list(m.ranges) == list(sent[k].ranges), (ns, v, k)
                differ += k in theirs and list(m.ranges) != list(theirs[k].ranges)
            cmds_out = [(convert.ns_from_stamp(m.header.stamp), tuple(m.position), tuple(m.velocity))
                        for _, m in msgs[f"{ns}/{v}/cmd"]]
            cmds_in = {(convert.ns_from_stamp(m.header.stamp), tuple(m.position), tuple(m.velocity))
                       for _, m in own[ns][f"{ns}/{v}/cmd"]}
            assert set(cmds_out) <= cmds_in, (ns, v)  # every answer reached its own sim
    assert differ > 10  # the comparison tells the two worlds apart

    # (b) the weights moved away from the initial ones (the same seed gives the same initial network)
    torch.manual_seed(seed)
    init = GRUActorCritic(LEADER_OBS, 2, 128).state_dict()
    trained = torch.load(out, map_location="cpu", weights_only=True)
    assert trained.keys() == init.keys()
    diff = max(float((trained[k] - init[k]).abs().max()) for k in init)
    assert 0.0 < diff < 0.1, diff  # learned, from this initialisation (another one differs by O(1))

    # (c) the checkpoint loads as a leader policy and acts
    pol = GPPOLeaderNet(out, 1)
    assert pol.meta["algorithm"] == "G-PPO" and pol.meta["steps"] == 4 * T
    assert pol.meta["ros"]["transitions"] == {"/w1": 2 * T, "/w2": 2 * T}
    a = pol.act_unit(np.zeros((1, LEADER_OBS), dtype=np.float32))
    assert a.shape == (1, 2) and np.all(np.isfinite(a))

    # (d) trainer/checkpoint was published after each save
    wait_for(lambda: len(ckpt_msgs) >= 2, 5.0, what="two trainer/checkpoint messages")
    last = json.loads(ckpt_msgs[-1])
    assert last == {"path": str(out.resolve()), "steps": 4 * T, "algorithm": "gppo"}
    assert json.loads(ckpt_msgs[0])["steps"] == 2 * T


@pytest.mark.parametrize("params, name, allowed", [
    ({"algorithm": "ppo"}, "algorithm", "'gppo', 'mha_mappo', 'mappo'"),
    ({"namespaces": "[/w1,/w1]"}, "namespaces", ""),
    ({"rollout_steps": 0}, "rollout_steps", ">= 1"),
    ({"follower_controller": "los"}, "follower_controller", "'forca', 'stop'"),
])
def test_trainer_node_rejects_bad_parameters(processes, tmp_path, params, name, allowed):
    proc = processes.start("bad", TRAINER, *_args(out=str(tmp_path / "x.pt"), **params))
    rc = proc.wait(timeout=60)
    log = processes.log("bad")
    assert rc == 2, log
    assert f"parameter '{name}'" in log and allowed in log, log
    assert not (tmp_path / "x.pt").exists()


def test_trainer_node_mha_mappo_saves_and_closes_on_sigterm(processes, probe, tmp_path):
    """Followers' training (the shipped G-PPO leader drives): stopped by SIGTERM after its first
    update, it exits cleanly with the last checkpoint saved and the bag complete."""
    import signal

    from usv_formation.policies.checkpoints import FollowerActorNet

    scenario = tmp_path / "small_arena.yaml"
    scenario.write_text(SMALL_ARENA)
    out = tmp_path / "mappo_ros.pt"
    bag = tmp_path / "bag"
    T = 16
    processes.start("sim", SIM, *_args("/m1", scenario=str(scenario), seed=7))
    trainer = processes.start("trainer", TRAINER, *_args(
        algorithm="mha_mappo", namespaces="[/m1]", rollout_steps=T, total_steps=0, out=str(out), record=str(bag),
        scenario=str(scenario), checkpoint_every=100))

    def updated():
        assert trainer.poll() is None, processes.log("trainer")[-4000:]
        return "update 1:" in processes.log("trainer")

    wait_for(updated, 90.0, what="the trainer's first update")
    assert processes.stop(trainer, signal.SIGTERM, timeout=30.0) == 0, processes.log("trainer")[-4000:]
    log = processes.log("trainer")
    assert "checkpoint saved" in log and "recording closed" in log, log[-3000:]
    summary = json.loads(out.with_suffix(".ros_summary.json").read_text())
    assert summary["exit_reason"] == "signal" and summary["steps"] >= T
    assert summary["saved_steps"] == summary["steps"] and summary["per_namespace"]["/m1"]["transitions"] >= T
    pol = FollowerActorNet(out, 1)
    assert pol.meta["algorithm"] == "MHA-MAPPO" and pol.n_followers == 2 and pol.meta["steps"] == summary["steps"]
    a = pol.act_unit(np.zeros((1, 2, 36), dtype=np.float32))
    assert a.shape == (1, 2, 2) and np.all(np.isfinite(a))
    assert (bag / "metadata.yaml").exists()
    msgs = read_bag(bag)
    assert len(msgs["/m1/follower_2/cmd"]) >= T and len(msgs["/m1/leader/cmd"]) >= T
