"""Policies: the node path equals the engine path, step by step, over whole episodes.

Engine path: one batched policy over ``E`` environments on the senses
:mod:`usv_formation.core.senses` builds from the world (what ``usv-formation evaluate`` and
the formation task run). Node path: one policy per vessel, built as the node builds it, fed
from the messages ``sim_node`` publishes for the same state (``convert.odom_msg`` /
``scan_msg`` / ``joint_state_msg`` / ``goal_msg``, serialised and deserialised as a subscriber
gets them) through the node's adapter (:mod:`usv_formation.ros.senses`). Senses, features
(learned policies) and commands must agree at every step to float32 tolerance (a LaserScan
carries float32 ranges, an Odometry its yaw as a quaternion); the world is driven by the
engine path's commands.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("torch")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from usv_formation.core.scenario import load_scenario  # noqa: E402
from usv_formation.core.senses import leader_senses  # noqa: E402
from usv_formation.core.vessel import VesselParams  # noqa: E402
from usv_formation.core.world import FormationParams, World  # noqa: E402
from usv_formation.policies import LEADER_POLICIES, LeaderContext  # noqa: E402
from usv_formation.ros import convert  # noqa: E402
from usv_formation.ros.leader_node import make_leader_policy  # noqa: E402
from usv_formation.ros.senses import leader_senses_from_msgs  # noqa: E402

# (scenario, overrides, seed of environment 0); two environments each, so that the engine path is batched
LEADER_CASES = [("six_dynamic", {}, 0), ("random_arena", {"n_dynamic_obstacles": 10}, 5003)]
LEADER_ENVS = 2
F32 = dict(rtol=2.5e-7, atol=1.2e-7)  # a float32 ulp or two (features are float32)
COMMAND_ATOL = 1e-5  # rad, m/s: float32 feature noise through the networks


def _wire(msg):
    """The message as a subscriber gets it (serialised and back)."""
    return deserialize_message(serialize_message(msg), type(msg))


def _leader_msgs(world, e: int):
    """What leader_node receives from sim_node for environment ``e``'s current state: odom, scan,
    the goal (x, y) of ``leader/goal`` and joint_states."""
    stamp = convert.stamp_from_seconds(float(world.t[e]))
    eta, nu, rudder = world.vessels.eta[e, 0], world.vessels.nu[e, 0], world.vessels.rudder[e, 0]
    goal = _wire(convert.goal_msg(stamp, world.goal[e]))
    return (_wire(convert.odom_msg(stamp, "leader", eta, nu)),
            _wire(convert.scan_msg(stamp, "leader", world.obs["leader_scan"][e])),
            np.array([goal.pose.position.x, goal.pose.position.y]),
            _wire(convert.joint_state_msg(stamp, "leader", rudder)))


def _node_leader(name: str, sc):
    """The policy as leader_node builds it for ``-p policy:=NAME -p scenario:=...`` (its defaults)."""
    ctx = LeaderContext(FormationParams.from_file(), VesselParams.from_file(), float(sc.control_period), sc)
    return make_leader_policy(name, ctx, cruise_speed=float(sc.cruise_speed), goal_radius=float(sc.goal_radius),
                              acceptance_radius=15.0, slow_down_distance=30.0)


@pytest.mark.parametrize("scenario,overrides,seed", LEADER_CASES)
@pytest.mark.parametrize("name", ["gppo", "sac", "ddpg", "apf", "dwa", "los"])
def test_leader_policy_node_path_equals_engine_path(name, scenario, overrides, seed):
    if name in ("sac", "ddpg"):
        pytest.importorskip("stable_baselines3")
    sc = load_scenario(scenario, overrides)
    E = LEADER_ENVS
    w = World(sc, E, with_followers=False, seed=seed)
    w.reset(seeds=seed + np.arange(E))
    engine = LEADER_POLICIES.get(name)(LeaderContext.from_world(w), E)
    nodes = [_node_leader(name, sc) for _ in range(E)]
    live = np.ones(E, dtype=bool)
    returns = steps = 0
    for k in range(int(round(sc.duration / w.dt))):
        s = leader_senses(w)
        cmd = engine.act(s)
        for e in np.flatnonzero(live):
            ns = leader_senses_from_msgs(*_leader_msgs(w, e))
            where = f"{name}, {scenario} env {e}, step {k}"
            assert ns.n == 1
            np.testing.assert_allclose(ns.t[0], s.t[e], rtol=0, atol=1e-9, err_msg=f"{where}: t")
            np.testing.assert_allclose(ns.eta[0, :2], s.eta[e, :2], rtol=0, atol=0, err_msg=f"{where}: position")
            assert abs(math.remainder(ns.eta[0, 2] - s.eta[e, 2], 2 * math.pi)) < 1e-12, f"{where}: yaw"
            for field in ("nu", "rudder", "ranges", "goal"):
                np.testing.assert_array_equal(getattr(ns, field)[0], getattr(s, field)[e], err_msg=f"{where}: {field}")
            assert ns.range_max == s.range_max
            got = nodes[e].act(ns)[0]
            if hasattr(engine, "last_features"):
                np.testing.assert_allclose(nodes[e].last_features[0], engine.last_features[e], **F32,
                                           err_msg=f"{where}: features")
            np.testing.assert_allclose(got, cmd[e], rtol=0, atol=COMMAND_ATOL, err_msg=f"{where}: command")
        returns += int((s.ranges[live] < s.range_max).any(axis=-1).sum())
        steps += int(live.sum())
        w.step(cmd[:, :1], cmd[:, 1:])
        live &= ~w.obs["collided"][:, 0]
        if not live.any():
            break
    # obstacles or ships were in lidar range for a good part of the run (30 s of each vessel's,
    # at least): not open water alone. An absolute count, not a share: a leader that keeps
    # further off (the shipped G-PPO at discount 0.98 sees the ships in 84 of 600 vessel-steps
    # of six_dynamic) must not make the comparison look thinner than it is
    assert returns >= 60 * E // 2, (returns, steps)
    assert steps > 100 * E // 2
    arrived = w.obs["leader_goal_distance"] < sc.goal_radius
    print(f"{name} {scenario}: {steps} vessel-steps, {returns} with lidar returns; at the goal at the end: "
          f"{arrived.tolist()}, collided: {(~live).tolist()}")


@pytest.mark.parametrize("name", ["gppo", "los"])
def test_leader_policy_reset_clears_only_the_masked_environments(name):
    """``reset(env_mask)`` starts a new episode where the mask is set (GRU memory, hold, route,
    waypoint index) and nowhere else: after it, environment 0 acts as a fresh policy does on the
    same senses, environment 1 as the policy that was never reset."""
    if name == "los":  # a waypoint path: the index is the memory
        sc = load_scenario("triangle_static", {"leader": {"start": [0.0, 0.0, 0.0], "goal": [200.0, 0.0],
                                                          "goal_radius": 5.0, "cruise_speed": 4.0,
                                                          "waypoints": [50.0, 30.0, 110.0, -30.0]}})
    else:
        sc = load_scenario("random_arena", {"n_dynamic_obstacles": 10})
    w = World(sc, 2, with_followers=False, seed=7)
    w.reset(seeds=np.array([7, 8]))
    ctx = LeaderContext.from_world(w)
    pol, twin = LEADER_POLICIES.get(name)(ctx, 2), LEADER_POLICIES.get(name)(ctx, 2)
    for _ in range(60):
        s = leader_senses(w)
        cmd = pol.act(s)
        np.testing.assert_array_equal(twin.act(s), cmd)
        w.step(cmd[:, :1], cmd[:, 1:])
    if name == "los":
        assert np.all(pol.wp_index > 0)
    pol.reset(np.array([True, False]))
    s = leader_senses(w)
    fresh = LEADER_POLICIES.get(name)(ctx, 2)
    got, never_reset, new = pol.act(s), twin.act(s), fresh.act(s)
    np.testing.assert_array_equal(got[0], new[0])
    np.testing.assert_array_equal(got[1], never_reset[1])
    assert np.abs(got[0] - never_reset[0]).max() > 1e-6  # the memory mattered: the check can fail
