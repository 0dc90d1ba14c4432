"""Follower policies: the node path equals the engine path, step by step, with obstacles in range.

Engine path: one batched policy on :func:`usv_formation.core.senses.follower_senses` of the
world (what ``usv-formation evaluate`` runs). Node path: one policy per follower, built as
``follower_node`` builds it (:func:`usv_formation.ros.follower_node.make_follower_policy` with
that follower's context), fed from the messages ``sim_node`` publishes for the same state
(``convert.odom_msg`` / ``scan_msg`` / ``joint_state_msg``, serialised and deserialised as a
subscriber gets them) through the node's adapter (:func:`usv_formation.ros.senses.follower_senses_from_msgs`).
Senses, observation vectors (learned policies) and commands must agree at every step of whole
episodes; the world is driven by the engine path's commands.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("torch")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from usv_formation.core.senses import follower_senses  # noqa: E402
from usv_formation.core.tasks import FormationTask  # noqa: E402
from usv_formation.policies import FOLLOWER_POLICIES, FollowerContext  # noqa: E402
from usv_formation.ros import convert  # noqa: E402
from usv_formation.ros.follower_node import make_follower_policy  # noqa: E402
from usv_formation.ros.senses import follower_senses_from_msgs  # noqa: E402

CASES = [("six_dynamic", {}, 0), ("random_arena", {"n_dynamic_obstacles": 10}, 5003)]


def _wire(msg):
    return deserialize_message(serialize_message(msg), type(msg))


def _node_msgs(world, i: int, fellows: bool = True):
    """What follower ``i`` (1-based) receives from sim_node for the world's current state; with
    ``fellows``, the other followers' odometry as well (in index order)."""
    stamp = convert.stamp_from_seconds(float(world.t[0]))
    eta, nu, rudder = world.vessels.eta[0], world.vessels.nu[0], world.vessels.rudder[0]
    v = f"follower_{i}"
    others = [_wire(convert.odom_msg(stamp, f"follower_{j}", eta[j], nu[j]))
              for j in range(1, world.n_followers + 1) if j != i] if fellows else None
    return (_wire(convert.odom_msg(stamp, v, eta[i], nu[i])),
            _wire(convert.scan_msg(stamp, v, world.obs["follower_scan"][0, i - 1])),
            _wire(convert.odom_msg(stamp, "leader", eta[0], nu[0])),
            _wire(convert.joint_state_msg(stamp, v, rudder[i])), others)


@pytest.mark.parametrize("scenario,overrides,seed", CASES)
@pytest.mark.parametrize("name", ["forca", "fapf", "mha_mappo", "mappo", "mpc"])
def test_follower_policy_node_path_equals_engine_path(name, scenario, overrides, seed):
    task = FormationTask(scenario, 1, seed=seed, overrides=overrides, auto_reset=False)
    w = task.world
    task.reset(seeds=np.array([seed]))
    ctx = FollowerContext.from_world(w)
    F = w.n_followers
    engine = FOLLOWER_POLICIES.get(name)(ctx, 1)
    nodes = [make_follower_policy(name, ctx.only((ctx.offsets_d[i], ctx.offsets_theta[i]))) for i in range(F)]
    seen_returns = steps = 0
    for k in range(int(w.scenario.duration / w.dt)):
        s = follower_senses(w)
        cmd = engine.act(s)
        for i in range(F):
            # a node subscribes to the fellows' odometry only for a policy that uses it
            ns = follower_senses_from_msgs(*_node_msgs(w, i + 1, nodes[i].needs_fellows))
            fields = ("eta", "nu", "rudder", "ranges") + (("fellow_eta", "fellow_nu") if nodes[i].needs_fellows else ())
            for field in fields:
                np.testing.assert_allclose(getattr(ns, field)[0, 0], getattr(s, field)[0, i], rtol=0, atol=1e-9,
                                           err_msg=f"{name}: sense {field} of follower {i + 1} at step {k}")
            np.testing.assert_allclose(ns.leader_eta[0], s.leader_eta[0], rtol=0, atol=1e-9)
            np.testing.assert_allclose(ns.leader_nu[0], s.leader_nu[0], rtol=0, atol=0)
            got = nodes[i].act(ns)[0, 0]
            if hasattr(engine, "last_observation"):
                np.testing.assert_allclose(nodes[i].last_observation[0, 0], engine.last_observation[0, i],
                                           rtol=0, atol=1e-5, err_msg=f"{name}: observation of follower {i + 1}, step {k}")
            np.testing.assert_allclose(got, cmd[0, i], rtol=0, atol=1e-5,
                                       err_msg=f"{name}: command of follower {i + 1} at step {k}")
        seen_returns += int((s.ranges < 60.0 - 1e-6).any(axis=-1).sum())
        steps += 1
        _, _, term, trunc, _ = task.step(cmd[0][None])
        if term[0] or trunc[0]:
            break
    # obstacles, ships or other hulls were in lidar range for a good part of the run: not open water alone
    assert seen_returns > steps, (seen_returns, steps)
    assert steps > 20
