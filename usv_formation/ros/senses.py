"""Messages to senses: what ``leader_node`` and ``follower_node`` hand their policy.

The nodes read their messages as :mod:`usv_formation.ros.wire` readings
(:func:`leader_senses_from_readings`, :func:`follower_senses_from_readings`); typed messages go
through the same readings (``*_from_msgs``).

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

from ..core.senses import FollowerSenses, LeaderSenses
from . import wire
from .wire import scan_ranges

__all__ = ["scan_ranges", "leader_senses_from_readings", "follower_senses_from_readings", "leader_senses_from_msgs",
           "follower_senses_from_msgs"]


def _ranges(scan) -> np.ndarray:
    """The ranges of a :class:`~usv_formation.ros.wire.ScanReading`; its refusal as ValueError."""
    if scan.error is not None:
        raise ValueError(scan.error)
    return scan.ranges


def _rudder(joint_states) -> float:
    """The actual rudder angle of a :class:`~usv_formation.ros.wire.RudderReading`; NaN without one
    (a node whose policy does not observe its rudder, ``needs_rudder = False``, does not wait for
    it; one that does refuses NaN). A reading that carries a refusal raises it as ValueError."""
    if joint_states is None:
        return math.nan
    if joint_states.error is not None:
        raise ValueError(joint_states.error)
    return joint_states.rudder


def leader_senses_from_readings(odom, scan, goal_xy, joint_states) -> LeaderSenses:
    """The leader's senses (one vessel) from the readings (:mod:`usv_formation.ros.wire`) of
    ``leader/odom``, ``leader/scan`` and ``leader/joint_states`` (or None) and the goal (x, y)."""
    goal = np.asarray(goal_xy, dtype=float).reshape(1, 2)
    return LeaderSenses(np.array([odom.t]), odom.eta[None], odom.nu[None], np.array([_rudder(joint_states)]),
                        _ranges(scan)[None], goal, float(scan.range_max))


def follower_senses_from_readings(odom, scan, leader_odom, joint_states, fellow_odoms=None) -> FollowerSenses:
    """One follower's senses (``E = F = 1``) from the readings (:mod:`usv_formation.ros.wire`) of its
    ``odom``, ``scan``, ``joint_states`` (or None) and ``leader/odom``; ``fellow_odoms``: those of
    the other followers' ``follower_<j>/odom``, in index order (the formation's shared states;
    None: not subscribed)."""
    f_eta = f_nu = None
    if fellow_odoms is not None:
        f_eta = np.array([m.eta for m in fellow_odoms], dtype=float).reshape(1, 1, len(fellow_odoms), 3)
        f_nu = np.array([m.nu for m in fellow_odoms], dtype=float).reshape(1, 1, len(fellow_odoms), 3)
    return FollowerSenses(np.array([odom.t]), odom.eta[None, None], odom.nu[None, None],
                          np.array([[_rudder(joint_states)]]), _ranges(scan)[None, None], leader_odom.eta[None],
                          leader_odom.nu[None], float(scan.range_max), fellow_eta=f_eta, fellow_nu=f_nu)


def leader_senses_from_msgs(odom, scan, goal_xy, joint_states) -> LeaderSenses:
    """:func:`leader_senses_from_readings` from typed messages."""
    return leader_senses_from_readings(wire.odom_reading(odom), wire.scan_reading(scan), goal_xy,
                                       None if joint_states is None else wire.rudder_reading(joint_states))


def follower_senses_from_msgs(odom, scan, leader_odom, joint_states, fellow_odoms=None) -> FollowerSenses:
    """:func:`follower_senses_from_readings` from typed messages."""
    return follower_senses_from_readings(wire.odom_reading(odom), wire.scan_reading(scan),
                                         wire.odom_reading(leader_odom),
                                         None if joint_states is None else wire.rudder_reading(joint_states),
                                         None if fellow_odoms is None else [wire.odom_reading(m) for m in fellow_odoms])
