"""Messages to senses: what ``leader_node`` and ``follower_node`` hand their policy.

The values are those of :mod:`usv_formation.core.senses` (the contract, and the engine's side):
own ``Odometry`` (pose, yaw from the quaternion, body twist), own ``LaserScan`` (float32
ranges), the actual rudder angle of own ``joint_states``, and the goal (leader) or the
leader's ``Odometry`` and, for a policy that uses them, the other followers' (followers). A scan whose layout differs from the contract's (24 beams
from the bow, counter-clockwise, every 15 deg) is refused with :class:`ValueError`: the
policies' features assume it.
"""

from __future__ import annotations

import math

import numpy as np

from ..core.lidar import N_BEAMS
from ..core.senses import FollowerSenses, LeaderSenses
from . import convert

__all__ = ["scan_ranges", "leader_senses_from_msgs", "follower_senses_from_msgs"]


def scan_ranges(scan) -> np.ndarray:
    """The ranges of a ``LaserScan`` (24,) after checking its beam layout against the contract."""
    r = convert.scan_to_ranges(scan)
    if r.shape != (N_BEAMS,):
        raise ValueError(f"scan has {r.shape[0]} ranges, the senses contract has {N_BEAMS} beams")
    inc = 2.0 * math.pi / N_BEAMS
    if abs(float(scan.angle_min)) > 1e-6 or abs(float(scan.angle_increment) - inc) > 1e-6:
        raise ValueError(f"scan layout angle_min = {scan.angle_min}, angle_increment = {scan.angle_increment} rad; "
                         f"the senses contract has 0 and {inc:.6f} rad (24 beams from the bow, counter-clockwise)")
    return r


def _rudder(joint_states) -> float:
    """The actual rudder angle; NaN without ``joint_states`` (a node whose policy does not
    observe its rudder, ``needs_rudder = False``, does not wait for it; one that does refuses NaN)."""
    return math.nan if joint_states is None else convert.rudder_from_joint_state(joint_states)


def leader_senses_from_msgs(odom, scan, goal_xy, joint_states) -> LeaderSenses:
    """The leader's senses (one vessel) from ``leader/odom``, ``leader/scan``, the goal (x, y) and
    ``leader/joint_states``."""
    eta, nu = convert.odom_to_state(odom)
    goal = np.asarray(goal_xy, dtype=float).reshape(1, 2)
    return LeaderSenses(np.array([convert.seconds_from_stamp(odom.header.stamp)]), eta[None], nu[None],
                        np.array([_rudder(joint_states)]), scan_ranges(scan)[None], goal, float(scan.range_max))


def follower_senses_from_msgs(odom, scan, leader_odom, joint_states, fellow_odoms=None) -> FollowerSenses:
    """One follower's senses (``E = F = 1``) from its ``odom``, ``scan``, ``joint_states`` and
    ``leader/odom``; ``fellow_odoms``: the other followers' ``follower_<j>/odom``, in index order
    (the formation's shared states; None: not subscribed)."""
    eta, nu = convert.odom_to_state(odom)
    l_eta, l_nu = convert.odom_to_state(leader_odom)
    f_eta = f_nu = None
    if fellow_odoms is not None:
        states = [convert.odom_to_state(m) for m in fellow_odoms]
        f_eta = np.array([e for e, _ in states], dtype=float).reshape(1, 1, len(states), 3)
        f_nu = np.array([n for _, n in states], dtype=float).reshape(1, 1, len(states), 3)
    return FollowerSenses(np.array([convert.seconds_from_stamp(odom.header.stamp)]), eta[None, None], nu[None, None],
                          np.array([[_rudder(joint_states)]]), scan_ranges(scan)[None, None], l_eta[None],
                          l_nu[None], float(scan.range_max), fellow_eta=f_eta, fellow_nu=f_nu)
