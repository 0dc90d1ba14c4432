"""The learned policies on ROS: observations from messages, the G-PPO leader node, the
MHA-MAPPO / MAPPO follower nodes.

Pure parts run in-process. The node tests start real processes (``processes`` fixture: own
process groups, always ended, also on failure) on a DDS domain of this module's own (81..100)
with discovery limited to this host. A shipped follower model need not exist: a tiny,
untrained MHA-MAPPO checkpoint is written to a temporary directory for them (its actor is a
GRU like the trained one; what it steers like does not matter here).
"""

from __future__ import annotations

from ros_domains import module_domain  # noqa: E402  (test/ is on sys.path)
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
torch = pytest.importorskip("torch")

from rclpy.serialization import deserialize_message  # noqa: E402

from conftest import first_answer, wait_for  # noqa: E402
from usv_formation.core.guidance import SteeringParams  # noqa: E402
from usv_formation.core.rewards import load_reward_params  # noqa: E402
from usv_formation.core.scenario import load_scenario  # noqa: E402
from usv_formation.core.tasks import FormationTask, LeaderTask  # noqa: E402
from usv_formation.core.vessel import VesselParams  # noqa: E402
from usv_formation.core.world import FormationParams, World  # noqa: E402
from usv_formation.core.observations import leader_features  # noqa: E402
from usv_formation.core.senses import LeaderSenses  # noqa: E402
from usv_formation.policies import LEADER_POLICIES, LeaderContext  # noqa: E402
from usv_formation.policies.checkpoints import shipped_follower_model, shipped_model  # noqa: E402
from usv_formation.policies.engine import EngineLeader  # noqa: E402
from usv_formation.policies.leaders import GPPOPolicy  # noqa: E402
from usv_formation.ros import convert as cv  # noqa: E402
from usv_formation.ros.bag_reader import read_bag_raw  # noqa: E402
from usv_formation.policies import FOLLOWER_POLICIES, FollowerContext  # noqa: E402
from usv_formation.ros.follower_node import follower_offset, make_follower_policy  # noqa: E402
from usv_formation.ros.leader_node import make_leader_policy  # noqa: E402
from usv_formation.ros.senses import follower_senses_from_msgs, leader_senses_from_msgs  # noqa: E402
from usv_formation.core.observations import RUDDER_NORM, assemble_follower_features  # noqa: E402
from usv_formation.policies.engine import engine_followers  # noqa: E402

DOMAIN = module_domain(81 + os.getpid() % 20)  # this module's own range (81..100)
PROCESS_ENV = {"NUMBA_NUM_THREADS": "1"}  # for the processes the tests start (conftest ros_env)
REPO = Path(__file__).resolve().parents[1]
LEADER_MODEL = shipped_model("gppo_leader.pt")
VP = VesselParams.from_file()
FP = FormationParams.from_file()
EMERGENCY = load_reward_params()[1].emergency_distance
LEADER_CTX = LeaderContext(FP, VP, 0.5)  # a leader_node's context without a scenario
# the engine's features against the ones from messages: float32 rounding (a LaserScan carries
# float32 ranges), i.e. a float32 ulp or two
F32 = dict(rtol=2.5e-7, atol=1.2e-7)


@pytest.fixture(scope="module")
def follower_model(tmp_path_factory):
    """A tiny, untrained MHA-MAPPO checkpoint (+ sidecar) for 3 followers."""
    from usv_formation.learn.mappo import MAPPOConfig, MAPPOTrainer

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("follower_model") / "mha_mappo_tiny.pt"
    tr = MAPPOTrainer(MAPPOConfig(n_followers=3, n_envs=4, rollout_steps=16, seq_len=16, minibatches=1,
                                  pretrain_iterations=0))
    tr.save(path)
    return path


def leader_observation_from_msgs(odom, scan, goal_xy, rudder: float, goal_scale: float = 250.0) -> np.ndarray:
    """The leader's 31 features from its messages, as leader_node's learned policies build them:
    senses from the messages (its joint_states carrying ``rudder``), then the engine's features."""
    js = cv.joint_state_msg(odom.header.stamp, "leader", rudder)
    return leader_features(leader_senses_from_msgs(odom, scan, goal_xy, js), goal_scale)[0]


def follower_observation_from_msgs(odom, scan, leader_odom, expected_xy, spacing, rudder, v_new_world,
                                   emergency_distance):
    """One follower's 36 features from its messages (its joint_states carrying ``rudder``), with the
    expected position and ORCA's v_new given: the assembly step of core.observations.follower_features."""
    js = cv.joint_state_msg(odom.header.stamp, "follower_1", rudder)
    s = follower_senses_from_msgs(odom, scan, leader_odom, js)
    lead_eta, lead_nu = s.leader_eta[0], s.leader_nu[0]
    lead_v = np.array([math.cos(lead_eta[2]) * lead_nu[0] - math.sin(lead_eta[2]) * lead_nu[1],
                       math.sin(lead_eta[2]) * lead_nu[0] + math.cos(lead_eta[2]) * lead_nu[1]])
    return assemble_follower_features(s, np.asarray(expected_xy, dtype=float)[None, None], lead_v[None],
                                      np.asarray(v_new_world, dtype=float)[None, None], spacing, emergency_distance)[0, 0]


def _follower_senses(odom, scan, leader_odom, js):
    return follower_senses_from_msgs(odom, scan, leader_odom, js)


def _msgs(w, e, v, k):
    """Odometry and LaserScan of vessel index ``v`` of environment ``e`` at step ``k``."""
    st = cv.stamp_from_ns(k * 500_000_000)
    name = cv.vessel_names(w.n_followers)[v] if v else "leader"
    ranges = w.obs["leader_scan"][e] if v == 0 else w.obs["follower_scan"][e, v - 1]
    return cv.odom_msg(st, name, w.vessels.eta[e, v], w.vessels.nu[e, v]), cv.scan_msg(st, name, ranges)


# ----------------------------------------------------------------------- observations (no DDS)

def test_rudder_normaliser_is_the_vessels():
    assert RUDDER_NORM == pytest.approx(VP.rudder_max, abs=1e-15)


def test_leader_observation_from_msgs_equals_engine():
    task = LeaderTask("random_arena", 4, seed=1, overrides={"n_dynamic_obstacles": 10})
    w = task.world
    rng = np.random.default_rng(0)
    hits = 0
    for k in range(80):
        ref = task.observe()
        for e in range(w.n_envs):
            odom, scan = _msgs(w, e, 0, k)
            x = leader_observation_from_msgs(odom, scan, w.goal[e], float(w.vessels.rudder[e, 0]))
            assert x.dtype == np.float32 and x.shape == (31,)
            np.testing.assert_allclose(x, ref[e], **F32, err_msg=f"env {e} step {k}")
            hits += int((x[:24] < 1.0).any())
        task.step(np.stack([rng.uniform(-0.34, 0.34, 4), rng.uniform(0.0, 5.0, 4)], axis=-1))
    assert hits > 20  # obstacles were in lidar range, not only open water
    assert np.abs(w.vessels.rudder).max() > 0.05  # and the rudder feature is not all zero


def test_follower_observation_from_msgs_equals_engine():
    task = FormationTask("random_arena", 2, seed=3, overrides={"n_dynamic_obstacles": 10})
    w = task.world
    drive = engine_followers("forca", w)
    sp = w.scenario.spacing
    flags = []
    for k in range(60):
        ref = task.observe()
        for e in range(w.n_envs):
            lead, _ = _msgs(w, e, 0, k)
            for i in range(w.n_followers):
                odom, scan = _msgs(w, e, i + 1, k)
                # the expected position and v_new the engine's features were built from (v_new: ORCA on
                # the own lidar returns, core.scan_orca; the engine's true-state ORCA is for rewards only)
                x = follower_observation_from_msgs(odom, scan, lead, task.last_scan_orca.expected[e, i], sp,
                                                   float(w.vessels.rudder[e, i + 1]), task.last_scan_orca.v_new[e, i],
                                                   task.rp.emergency_distance)
                assert x.dtype == np.float32 and x.shape == (36,)
                np.testing.assert_allclose(x, ref[e, i], **F32, err_msg=f"env {e} follower {i} step {k}")
                flags.append(x[35])
        task.step(drive(w))
    assert 0.0 < np.mean(flags) < 1.0  # both values of the emergency flag occurred


def test_observation_features_by_hand():
    st = cv.stamp_from_seconds(1.0)
    ranges = np.full(24, 60.0)
    ranges[6] = 15.0  # beam 6: 90 deg to port
    # leader at the origin heading east, goal 100 m due north: bearing +90 deg in the body frame
    odom = cv.odom_msg(st, "leader", [0.0, 0.0, 0.0], [2.0, -0.5, 0.1])
    x = leader_observation_from_msgs(odom, cv.scan_msg(st, "leader", ranges), [0.0, 100.0], 0.2)
    assert x[0] == 1.0 and x[6] == pytest.approx(0.25)  # no return reads 1, 15 m reads 15/60
    assert x[24] == pytest.approx(100.0 / 250.0)
    assert (x[25], x[26]) == (pytest.approx(1.0), pytest.approx(0.0, abs=1e-7))  # sin, cos of the bearing
    np.testing.assert_allclose(x[27:], [0.4, -0.1, 0.1, 0.2 / math.radians(25.0)], rtol=1e-6)
    assert leader_observation_from_msgs(odom, cv.scan_msg(st, "leader", ranges), [0.0, 100.0], 0.2,
                                        goal_scale=100.0)[24] == pytest.approx(1.0)

    # follower heading north at the origin; its expected position 10 m east, i.e. 10 m to starboard
    f_odom = cv.odom_msg(st, "follower_1", [0.0, 0.0, math.pi / 2], [1.0, 0.0, 0.0])
    l_odom = cv.odom_msg(st, "leader", [0.0, 10.0, 0.0], [3.0, 0.0, 0.0])  # leader heading east at 3 m/s
    y = follower_observation_from_msgs(f_odom, cv.scan_msg(st, "follower_1", ranges), l_odom, [10.0, 0.0], 20.0,
                                       -0.1, [0.0, 4.0], 20.7)
    np.testing.assert_allclose(y[24:27], [0.0, -0.5, 0.5], atol=1e-7)  # body-frame (fwd, left) / spacing; error
    np.testing.assert_allclose(y[27:31], [0.2, 0.0, 0.0, -0.1 / math.radians(25.0)], atol=1e-7)
    np.testing.assert_allclose(y[31:33], [0.0, -0.6], atol=1e-7)  # east at 3 m/s = to starboard, / 5
    np.testing.assert_allclose(y[33:35], [0.8, 0.0], atol=1e-7)  # v_new north at 4 m/s = straight ahead
    assert y[35] == 1.0  # 15 m < S_2 = 20.7 m
    ranges[6] = 25.0
    assert follower_observation_from_msgs(f_odom, cv.scan_msg(st, "follower_1", ranges), l_odom, [10.0, 0.0], 20.0,
                                          -0.1, [0.0, 4.0], 20.7)[35] == 0.0


def test_joint_state_message_round_trip():
    m = cv.joint_state_msg(cv.stamp_from_seconds(2.5), "follower_2", -0.123, 0.4)
    assert list(m.name) == ["rudder"] and m.header.frame_id == "follower_2/base_link"
    assert list(m.velocity) == [0.4] and list(m.effort) == [0.0]
    assert cv.rudder_from_joint_state(m) == -0.123
    m.position = [float("nan")]
    with pytest.raises(ValueError, match="not finite"):
        cv.rudder_from_joint_state(m)
    m.name = ["surge"]
    with pytest.raises(ValueError, match="no joint 'rudder'"):
        cv.rudder_from_joint_state(m)


# ----------------------------------------------------------------------- node policies in-process (no DDS)

def test_policy_registries_list_the_learned_policies():
    # sac, ddpg: test_sb3_leader.py; apf, dwa, fapf (classical baselines): test_ros_baselines.py
    assert LEADER_POLICIES.names() == ["apf", "ddpg", "dwa", "gppo", "los", "sac"]
    assert FOLLOWER_POLICIES.names() == ["fapf", "forca", "mappo", "mha_mappo", "mpc"]  # mpc: test_follower_skills.py


def test_gppo_node_policy_drives_like_the_in_process_controller():
    """The node's policy, fed from messages, against the in-process leader on the world itself,
    for a whole triangle_static episode: to the goal, then the hold."""
    sc = load_scenario("triangle_static")
    w_ref, w_ros = World(sc, 1, seed=0), World(sc, 1, seed=0)
    ctrl = GPPOPolicy(LeaderContext.from_world(w_ref), 1, model=str(LEADER_MODEL))
    drive = EngineLeader(ctrl, w_ref)  # the formation task's leader in-process
    pol = make_leader_policy("gppo", LEADER_CTX, cruise_speed=sc.cruise_speed, goal_radius=sc.goal_radius)
    still = np.zeros((1, 3))
    cmds = []
    for k in range(240):
        odom, scan = _msgs(w_ros, 0, 0, k)
        js = cv.joint_state_msg(odom.header.stamp, "leader", w_ros.vessels.rudder[0, 0])
        got = pol.act(leader_senses_from_msgs(odom, scan, w_ros.goal[0], js))[0]
        want = drive(w_ref)[0]
        np.testing.assert_allclose(got, want, atol=1e-5, err_msg=f"command at step {k}")
        cmds.append(got)
        w_ref.step(np.c_[want[None, :1], still], np.c_[want[None, 1:], still])
        w_ros.step(np.c_[[[got[0]]], still], np.c_[[[got[1]]], still])
        np.testing.assert_allclose(w_ros.vessels.eta[0, 0, :2], w_ref.vessels.eta[0, 0, :2], atol=1e-5)
    cmds = np.array(cmds)
    assert pol.arrived and ctrl.arrived[0] and not w_ros.obs["collided"][0, 0]
    k_arr = int(np.argmax(np.all(cmds == 0.0, axis=1)))
    assert 40 < k_arr < 200 and np.all(cmds[k_arr:] == 0.0)  # holds at the goal
    assert cmds[:k_arr, 1].max() <= sc.cruise_speed + 1e-12 and cmds[:k_arr, 1].max() > 3.0
    # reset: a new episode starts from zero memory and no hold
    pol.reset()
    assert not pol.arrived and pol.steps == 0


def test_gppo_node_policy_needs_the_rudder_and_refuses_bad_parameters(tmp_path):
    from usv_formation.core.params import ParameterError

    pol = make_leader_policy("gppo", LEADER_CTX)
    obs = LeaderSenses(np.zeros(1), np.zeros((1, 3)), np.zeros((1, 3)), np.full(1, math.nan), np.full((1, 24), 60.0),
                       np.array([[100.0, 0.0]]))  # no joint_states: the rudder angle is NaN
    with pytest.raises(ValueError, match="joint_states"):
        pol.act(obs)
    with pytest.raises(ParameterError, match=r"parameter 'model'.*no_such\.pt.*does not exist"):
        make_leader_policy("gppo", LEADER_CTX, model=str(tmp_path / "no_such.pt"))
    with pytest.raises(ParameterError, match="parameter 'speed_limit'"):
        make_leader_policy("gppo", LEADER_CTX, speed_limit=7.0)
    with pytest.raises(ParameterError, match="parameter 'speed_limit'"):
        make_leader_policy("gppo", LEADER_CTX, speed_limit=-1.0)


def test_gppo_leader_with_cruise_speed_zero_keeps_still_in_the_node_and_in_process():
    """Fig. 10's hexagon forms around a stationary virtual leader (cruise_speed 0)."""
    sc = load_scenario("hexagon")
    assert sc.cruise_speed == 0.0
    w = World(sc, 1, seed=0)
    ctrl = EngineLeader(GPPOPolicy(LeaderContext.from_world(w), 1, model=str(LEADER_MODEL)), w)
    pol = make_leader_policy("gppo", LEADER_CTX, cruise_speed=sc.cruise_speed, goal_radius=sc.goal_radius)
    for k in range(5):
        odom, scan = _msgs(w, 0, 0, k)
        js = cv.joint_state_msg(odom.header.stamp, "leader", w.vessels.rudder[0, 0])
        assert tuple(pol.act(leader_senses_from_msgs(odom, scan, w.goal[0], js))[0]) == (0.0, 0.0)
        np.testing.assert_array_equal(ctrl(w), [[0.0, 0.0]])


class _OneFollower:
    """A follower_node's policy for one follower (make_follower_policy, as the node builds it),
    acting on one observation's messages: ``act(msgs) -> (rudder, speed)``."""

    def __init__(self, model, fid, scenario, name):
        sc = load_scenario(scenario)
        ctx = FollowerContext(np.array([0.0]), np.array([0.0]), float(sc.spacing), FP, VP, float(sc.control_period),
                              0.5, sc).only(follower_offset(sc, fid))
        self.policy = make_follower_policy(name, ctx, model=str(model))
        self.spacing, self.emergency_distance = self.policy.spacing, self.policy.emergency_distance

    def reset(self):
        self.policy.reset()

    def observation(self, senses):
        return self.policy.observation(senses)[0, 0]

    def act(self, senses):
        return tuple(float(x) for x in self.policy.act(senses)[0, 0])


def _follower_policy(model, fid=1, scenario="triangle_static", name="mha_mappo"):
    return _OneFollower(model, fid, scenario, name)


def test_learned_follower_policy_carries_and_resets_its_memory(follower_model):
    from usv_formation.policies.checkpoints import FollowerActorNet as LearnedActor

    pol = _follower_policy(follower_model)
    assert pol.spacing == 20.0 and pol.emergency_distance == EMERGENCY
    w = World(load_scenario("triangle_static"), 1, seed=0)
    lead, _ = _msgs(w, 0, 0, 0)
    odom, scan = _msgs(w, 0, 1, 0)
    obs = _follower_senses(odom, scan, lead, cv.joint_state_msg(odom.header.stamp, "follower_1", 0.05))
    x = pol.observation(obs)
    ref = LearnedActor(follower_model, n_envs=1, n_followers=1)
    want = ref.act_unit(x[None, None])[0, 0]
    first = pol.act(obs)
    assert first == (pytest.approx(want[0] * VP.action_rudder_max, abs=1e-9),
                     pytest.approx((want[1] + 1.0) * 2.5, abs=1e-9))
    second = pol.act(obs)  # the same observation, with memory now
    assert max(abs(first[0] - second[0]), abs(first[1] - second[1])) > 1e-6
    pol.reset()
    assert pol.act(obs) == pytest.approx(first, abs=1e-9)
    # mappo is registered too and runs the same kind of actor
    assert isinstance(_follower_policy(follower_model, name="mappo").act(obs)[0], float)


def test_learned_follower_policy_refuses_missing_models(tmp_path, monkeypatch):
    from usv_formation.core.params import ParameterError
    from usv_formation.policies import checkpoints as policies

    with pytest.raises(ParameterError, match=r"parameter 'model'.*nope\.pt.*does not exist"):
        _follower_policy(tmp_path / "nope.pt")
    # an installation without the model for this follower count: models looked up in an empty folder
    monkeypatch.setattr(policies, "MODELS_DIR", tmp_path / "models")
    default = shipped_follower_model(3, "mha_mappo")
    assert not default.exists()
    with pytest.raises(ParameterError) as err:
        _follower_policy("")
    msg = str(err.value)
    assert "parameter 'model'" in msg and str(default) in msg and "usv-formation train followers --followers 3" in msg


# ----------------------------------------------------------------------- nodes over DDS

def _args(**params):
    out = ["--ros-args"]
    for k, v in params.items():
        out += ["-p", f"{k}:={v}"]
    return out


def _short_scenario(tmp_path, duration: float) -> Path:
    src = (REPO / "params" / "scenarios" / "triangle_static.yaml").read_text()
    assert "duration: 120.0" in src
    path = tmp_path / "triangle_short.yaml"
    path.write_text(src.replace("duration: 120.0", f"duration: {duration}"))
    return path


def _read_run(bag: Path) -> dict:
    """{topic: {stamp_ns: rclpy message}} of a recording (one message per topic and stamp)."""
    import importlib

    out: dict = {}
    for topic, msgtype, _t, raw, _c in read_bag_raw(bag):
        pkg, _, name = msgtype.split("/")  # pkg/msg/Name
        msg = deserialize_message(raw, getattr(importlib.import_module(f"{pkg}.msg"), name))
        if topic.endswith("/sim/status"):
            key = json.loads(msg.data)["stamp_ns"]
        elif hasattr(msg, "header"):
            key = cv.ns_from_stamp(msg.header.stamp)
        else:  # /clock, markers
            continue
        out.setdefault(topic, {})[key] = msg
    return out


def test_gppo_leader_and_mha_mappo_followers_over_ros(processes, tmp_path, follower_model):
    """sim_node (lockstep, recording) + leader_node policy:=gppo + three follower_node
    policy:=mha_mappo, over two episodes.

    - The leader's recorded trajectory equals an in-process engine run of the same scenario and
      seeds with the G-PPO leader policy driving the leader: the virtual leader's lidar and
      collision check see obstacles and target ships only, never the followers, and every
      vessel's dynamics are its own, so the followers cannot move its path (core/world.py).
    - Each follower answered every observation (no misses), and its commands are what its
      policy gives offline on the recorded messages with the memory cleared where episode 2
      starts (and not without that reset).
    """
    scenario = _short_scenario(tmp_path, 20.0)  # 40 steps per episode
    bag = tmp_path / "bag"
    seed, n_steps = 4, 58
    common = dict(scenario=str(scenario))
    leader = processes.start("leader", "usv_formation.ros.leader_node", *_args(policy="gppo", **common))
    followers = [processes.start(f"f{i}", "usv_formation.ros.follower_node",
                                 *_args(policy="mha_mappo", follower_id=i, model=str(follower_model), **common))
                 for i in (1, 2, 3)]

    def ready():
        for name, proc in [("leader", leader)] + [(f"f{i}", p) for i, p in zip((1, 2, 3), followers)]:
            assert proc.poll() is None, f"{name} exited early:\n{processes.log(name)}"
        return ("policy 'gppo'" in processes.log("leader")
                and all("policy 'mha_mappo'" in processes.log(f"f{i}") for i in (1, 2, 3)))

    wait_for(ready, 120.0, what="the policy nodes to load their models")
    sim = processes.start("sim", "usv_formation.ros.sim_node",
                          *_args(seed=seed, record=str(bag), max_steps=n_steps, lockstep_timeout_s=5.0, **common))
    wait_for(lambda: sim.poll() is not None, 240.0, what="the sim to stop after max_steps")
    assert sim.returncode == 0, processes.log("sim")
    run = _read_run(bag)

    statuses = [json.loads(m.data) for _, m in sorted(run["/sim/status"].items())]
    last = statuses[-1]
    assert last["total_steps"] == n_steps
    assert last["misses"] == {v: 0 for v in cv.vessel_names(3)}, last
    assert last["rejected"] == 0 and last["clamped"] == 0, last
    episode_of = {s["stamp_ns"]: s["episode"] for s in statuses}
    episodes = sorted(set(episode_of.values()))
    assert episodes == [1, 2], statuses[-1]

    # every topic of every step went out once, stamped t_k, with the actual rudder angle
    stamps = sorted(episode_of)
    final = {max(s for s in stamps if episode_of[s] == ep) for ep in episodes}
    waited = [s for s in stamps if s not in final]
    for v in cv.vessel_names(3):
        for kind in ("odom", "scan", "joint_states"):
            assert sorted(run[f"/{v}/{kind}"]) == stamps, f"{v}/{kind}"
        # an answer to every observation the sim waited for (not to an episode's last one, which
        # the sim does not wait for, nor to the run's last one, which came after it stopped)
        assert set(waited) <= set(run[f"/{v}/cmd"]), v

    # ---- the leader against the in-process engine, episode by episode
    sc = load_scenario(str(scenario))
    worst = 0.0
    for ep in episodes:
        ks = [s for s in stamps if episode_of[s] == ep]
        w = World(sc, 1, seed=seed + ep - 1)
        ctrl = EngineLeader(GPPOPolicy(LeaderContext.from_world(w), 1, model=str(LEADER_MODEL)), w)
        for j, s in enumerate(ks):
            eta, nu = cv.odom_to_state(run["/leader/odom"][s])
            np.testing.assert_allclose(eta[:2], w.vessels.eta[0, 0, :2], atol=1e-5, err_msg=f"episode {ep} step {j}")
            worst = max(worst, float(np.abs(eta[:2] - w.vessels.eta[0, 0, :2]).max()))
            assert abs(math.remainder(eta[2] - w.vessels.eta[0, 0, 2], 2 * math.pi)) < 1e-6
            np.testing.assert_allclose(nu, w.vessels.nu[0, 0], atol=1e-5)
            assert cv.rudder_from_joint_state(run["/leader/joint_states"][s]) == pytest.approx(
                w.vessels.rudder[0, 0], abs=1e-6)
            cmd = ctrl(w)
            if s in run["/leader/cmd"]:
                np.testing.assert_allclose(cv.parse_cmd(run["/leader/cmd"][s]), cmd[0], atol=1e-5)
            w.step(np.c_[cmd[:, :1], np.zeros((1, 3))], np.c_[cmd[:, 1:], np.zeros((1, 3))])
    assert "new episode (episode 2): policy reset" in processes.log("leader")
    moved = np.hypot(*cv.odom_to_state(run["/leader/odom"][stamps[len(waited) // 2]])[0][:2])
    print(f"leader: {len(stamps)} observations, largest deviation from the engine run {worst:.2e} m "
          f"(moved {moved:.0f} m by mid-run)")

    # ---- the followers: their commands, replayed offline on the recorded messages
    ep2 = min(s for s in stamps if episode_of[s] == 2)
    for i in (1, 2, 3):
        v = f"follower_{i}"
        assert "new episode (episode 2): policy reset" in processes.log(f"f{i}"), processes.log(f"f{i}")
        replay = {}
        for reset_at_episode_2 in (True, False):
            pol = _follower_policy(follower_model, fid=i, scenario=str(scenario))
            out = {}
            for s in stamps:
                if s == ep2 and reset_at_episode_2:
                    pol.reset()
                obs = _follower_senses(run[f"/{v}/odom"][s], run[f"/{v}/scan"][s], run["/leader/odom"][s],
                                       run[f"/{v}/joint_states"][s])
                out[s] = pol.act(obs)
            replay[reset_at_episode_2] = out
        for s in stamps:
            if s in waited or s in run[f"/{v}/cmd"]:
                np.testing.assert_allclose(cv.parse_cmd(run[f"/{v}/cmd"][s]), replay[True][s], atol=1e-6,
                                           err_msg=f"{v} at {s / 1e9} s (episode {episode_of[s]})")
        gap = max(abs(replay[True][ep2][0] - replay[False][ep2][0]), abs(replay[True][ep2][1] - replay[False][ep2][1]))
        print(f"{v}: commands as replayed offline; without the episode-2 reset its first command differs by {gap:.2e}")
        assert gap > 1e-5, "the memory carried into episode 2 made no difference: the reset check proves nothing"


def _node_and_probe(processes, probe, label, module, args, topics, cmd_topic):
    """Start a policy node and connect the probe to it: one publisher per ``topics`` entry
    (``{name: (type, topic, qos)}``), a subscription that keeps every message on ``cmd_topic``;
    returns ``(process, publishers, received)`` once the node's readers and its command writer
    are seen."""
    from sensor_msgs.msg import JointState

    from usv_formation.ros.node_common import CMD_QOS

    proc = processes.start(label, module, *args)
    pubs = {name: probe.create_publisher(kind, topic, qos) for name, (kind, topic, qos) in topics.items()}
    box = []
    probe.create_subscription(JointState, cmd_topic, box.append, CMD_QOS)

    def matched():
        assert proc.poll() is None, processes.log(label)
        return all(p.get_subscription_count() > 0 for p in pubs.values()) and probe.count_publishers("/" + cmd_topic) > 0

    wait_for(matched, 120.0, what=f"{module} ({label}) to discover the probe")
    return proc, pubs, box


def test_gppo_leader_node_joins_its_topics_in_any_order(processes, probe):
    """Odometry, scan, joint state, goal and status of one stamp arrive in any order (DDS orders
    per topic only): the node answers when the last of them is in, once, with what the policy
    gives in-process on the same messages, its memory carried from the previous step."""
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import JointState, LaserScan
    from std_msgs.msg import String

    from usv_formation.ros.node_common import LATCHED_QOS, OBS_QOS

    _, pubs, box = _node_and_probe(
        processes, probe, "leader", "usv_formation.ros.leader_node",
        _args(policy="gppo", scenario="triangle_static", status_topic="sim/status"),
        {"odom": (Odometry, "leader/odom", OBS_QOS), "scan": (LaserScan, "leader/scan", OBS_QOS),
         "joint_states": (JointState, "leader/joint_states", OBS_QOS), "goal": (PoseStamped, "leader/goal", LATCHED_QOS),
         "status": (String, "sim/status", LATCHED_QOS)}, "leader/cmd")
    w = World(load_scenario("triangle_static"), 1, seed=0)
    ref = make_leader_policy("gppo", LEADER_CTX, cruise_speed=4.0, goal_radius=5.0)
    orders = [["joint_states", "goal", "status", "scan", "odom"], ["odom", "status", "scan", "goal", "joint_states"],
              ["joint_states", "odom", "status", "scan", "goal"], ["goal", "joint_states", "odom", "scan", "status"]]
    from rclpy.duration import Duration

    def delivered(pub):
        # acknowledged by the node's reader: in its queue before the next message goes out, so
        # the order below is the order of arrival (DDS alone orders only within one topic)
        assert pub.wait_for_all_acked(Duration(seconds=10.0)), f"{pub.topic_name}: not acknowledged"

    for k, order in enumerate(orders):
        odom, scan = _msgs(w, 0, 0, k)
        st = odom.header.stamp
        msgs = {"odom": odom, "scan": scan, "joint_states": cv.joint_state_msg(st, "leader", w.vessels.rudder[0, 0]),
                "goal": cv.goal_msg(st, w.goal[0]),
                "status": String(data=json.dumps({"stamp_ns": cv.ns_from_stamp(st), "episode": 1}))}
        want = ref.act(leader_senses_from_msgs(odom, scan, w.goal[0], msgs["joint_states"]))[0]
        # first a decoy: every message but the last of the order, 0.25 s later, never completed;
        # each topic reaches the node in publication order, so by the time the real observation
        # is answered the node has taken the decoy's messages, and an answer to the decoy (one
        # publisher: DDS keeps its order) would have come before
        d_st = cv.stamp_from_ns(cv.ns_from_stamp(st) + 250_000_000)
        d_odom, d_scan = _msgs(w, 0, 0, k)
        d_odom.header.stamp = d_scan.header.stamp = d_st
        decoy = {"odom": d_odom, "scan": d_scan, "joint_states": cv.joint_state_msg(d_st, "leader", 0.0),
                 "goal": cv.goal_msg(d_st, w.goal[0]),
                 "status": String(data=json.dumps({"stamp_ns": cv.ns_from_stamp(d_st), "episode": 1}))}
        for name in order[:-1]:
            pubs[name].publish(decoy[name])
            delivered(pubs[name])
        def send():
            for name in order:
                pubs[name].publish(msgs[name])
                delivered(pubs[name])

        def answer():
            return [m for m in box if cv.ns_from_stamp(m.header.stamp) == cv.ns_from_stamp(st)]

        if k == 0:  # the handshake (conftest.first_answer): a repeat gets the same command, unstepped
            cmd = first_answer(send, answer, what="leader/cmd of step 0")
        else:
            send()
            cmd = wait_for(answer, 10.0, what=f"leader/cmd of step {k}")
            assert len(cmd) == 1
        assert not [m for m in box if cv.ns_from_stamp(m.header.stamp) == cv.ns_from_stamp(d_st)], \
            f"answered the decoy of step {k}, which never had its {order[-1]}"
        assert len({cv.parse_cmd(m) for m in cmd}) == 1
        assert cv.parse_cmd(cmd[0]) == (pytest.approx(want[0], abs=1e-6), pytest.approx(want[1], abs=1e-6))
        w.step(np.c_[[[want[0]]], np.zeros((1, 3))], np.c_[[[want[1]]], np.zeros((1, 3))])
    assert w.vessels.rudder[0, 0] != 0.0 and len({cv.ns_from_stamp(m.header.stamp) for m in box}) == len(orders)


def test_mpc_follower_node_waits_for_the_fellows_shared_states(processes, probe):
    """``follower_node policy:=mpc`` (a policy with ``needs_fellows``) joins the other followers'
    odometry by stamp: an observation without them is not answered, one with them is, with the
    command the same policy gives in-process on the same messages (the fellows among them)."""
    from nav_msgs.msg import Odometry
    from rclpy.duration import Duration
    from sensor_msgs.msg import JointState, LaserScan

    from usv_formation.ros.node_common import OBS_QOS

    _, pubs, box = _node_and_probe(
        processes, probe, "mpc", "usv_formation.ros.follower_node",
        _args(policy="mpc", scenario="triangle_static", follower_id=1),
        {"odom": (Odometry, "follower_1/odom", OBS_QOS), "scan": (LaserScan, "follower_1/scan", OBS_QOS),
         "joint_states": (JointState, "follower_1/joint_states", OBS_QOS), "leader": (Odometry, "leader/odom", OBS_QOS),
         "fellow_2": (Odometry, "follower_2/odom", OBS_QOS), "fellow_3": (Odometry, "follower_3/odom", OBS_QOS)},
        "follower_1/cmd")
    w = World(load_scenario("triangle_static"), 1, seed=0)
    sc = w.scenario
    ctx = FollowerContext.from_world(w).only((sc.offsets_d[0], sc.offsets_theta[0]))
    ref = make_follower_policy("mpc", ctx)
    assert ref.needs_fellows

    def observation(k):
        st = cv.stamp_from_ns(k * 500_000_000)
        eta, nu = w.vessels.eta[0], w.vessels.nu[0]
        return {"odom": cv.odom_msg(st, "follower_1", eta[1], nu[1]),
                "scan": cv.scan_msg(st, "follower_1", w.obs["follower_scan"][0, 0]),
                "joint_states": cv.joint_state_msg(st, "follower_1", w.vessels.rudder[0, 1]),
                "leader": cv.odom_msg(st, "leader", eta[0], nu[0]),
                "fellow_2": cv.odom_msg(st, "follower_2", eta[2], nu[2]),
                "fellow_3": cv.odom_msg(st, "follower_3", eta[3], nu[3])}

    def publish(msgs, names):
        for name in names:
            pubs[name].publish(msgs[name])
            assert pubs[name].wait_for_all_acked(Duration(seconds=10.0)), f"{name}: not acknowledged"

    def senses(msgs):
        return follower_senses_from_msgs(msgs["odom"], msgs["scan"], msgs["leader"], msgs["joint_states"],
                                         [msgs["fellow_2"], msgs["fellow_3"]])

    def answers(k):
        return [m for m in box if cv.ns_from_stamp(m.header.stamp) == k * 500_000_000]

    # the handshake on a complete observation; then step 2 without follower_3's odometry and a
    # complete step 3: the node's answers come from one writer, in order, so once step 3's is
    # in, an answer to step 2 would have been too
    first = observation(1)
    got = first_answer(lambda: publish(first, list(pubs)), lambda: answers(1), what="follower_1/cmd of step 1")
    want = ref.act(senses(first))[0, 0]
    assert cv.parse_cmd(got[0]) == (pytest.approx(want[0], abs=1e-6), pytest.approx(want[1], abs=1e-6))
    publish(observation(2), ["odom", "scan", "joint_states", "leader", "fellow_2"])
    full = observation(3)
    publish(full, list(pubs))
    got = wait_for(lambda: answers(3), 10.0, what="follower_1/cmd of step 3")
    assert not answers(2), "answered an observation without the fellows' states"
    s = senses(full)
    assert s.fellow_eta.shape == (1, 1, 2, 3)
    want = ref.act(s)[0, 0]
    assert cv.parse_cmd(got[0]) == (pytest.approx(want[0], abs=1e-6), pytest.approx(want[1], abs=1e-6))


@pytest.mark.parametrize("module, policy", [("usv_formation.ros.leader_node", "gppo"),
                                            ("usv_formation.ros.follower_node", "mha_mappo"),
                                            ("usv_formation.ros.follower_node", "mappo")])
def test_policy_nodes_refuse_a_missing_model(processes, tmp_path, module, policy):
    missing = tmp_path / "no_such_model.pt"
    proc = processes.start("node", module, *_args(policy=policy, model=str(missing), scenario="triangle_static"))
    rc = proc.wait(timeout=60)
    log = processes.log("node")
    assert rc == 2, log
    assert "parameter 'model'" in log and str(missing) in log, log
