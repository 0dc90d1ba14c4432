"""The senses contract: exactly what each vessel's decision maker receives, and nothing else.

A policy (``usv_formation.policies``) maps senses to a command ``[rudder rad, speed m/s]``.
Both paths build the same values:

- the engine, here, from a :class:`~usv_formation.core.world.World` (:func:`leader_senses`,
  :func:`follower_senses`), rounding every value the way its ROS message carries it;
- a node, from the messages (``usv_formation.ros.senses``).

Leader (``leader_node``), per vessel:

=============  ==============================================  ==============================
field          what                                            ROS source
=============  ==============================================  ==============================
``t``          time of the observation, s                      ``header.stamp`` (sim time)
``eta``        own pose ``[x, y, psi]``, map frame (ENU)        ``leader/odom`` pose
``nu``         own body velocity ``[u, v, r]``                  ``leader/odom`` twist
``rudder``     own *actual* rudder angle, rad                  ``leader/joint_states``
``ranges``     own lidar, 24 beams, m (float32 values)          ``leader/scan``
``goal``       goal ``[x, y]``, map frame                       ``leader/goal``
=============  ==============================================  ==============================

Follower ``i`` (``follower_node``): ``t``, ``eta``, ``nu``, ``rudder``, ``ranges`` of its own
(``follower_<i>/odom``, ``/joint_states``, ``/scan``), the virtual leader's odometry
``leader_eta``, ``leader_nu`` (``leader/odom``, broadcast to the formation) and the states the
formation shares: ``fellow_eta``, ``fellow_nu``, the odometry of every *other* follower
(``follower_<j>/odom``, j != i, in index order), as the paper's followers share their states
(DESIGN.md, Senses and policies). A policy that uses them says so (``needs_fellows``); a node
of one that does not subscribes to none. The follower's place in the formation, its offset
``(d_i, theta_i)``, is configuration (the scenario), not a sense.

Not sensed, hence in no policy's input: obstacle and ship positions and velocities (a lidar
return is a range only), the true ORCA velocity of the engine
(``World.obs["orca_velocity"]``), clearances and collision flags. Those feed the rewards,
the episode's outcome and, in training, the centralised critic.

Beam layout (fixed by the contract, checked by the node on every scan): beam ``k`` at
``2 pi k / 24`` counter-clockwise from the bow, range 0-60 m, a beam without a return reads
the maximum range. A ``LaserScan`` carries ranges as float32; the engine rounds its float64
ranges to float32 for the same reason, so both paths see identical numbers. Yaw is wrapped to
[-pi, pi), as an odometry quaternion gives it.

Arrays are batched: leader fields ``(E, ...)``, follower fields ``(E, F, ...)`` with the
leader's odometry ``(E, 3)`` and the fellows' ``(E, F, G, 3)`` (``G = F - 1`` in the engine, the
formation's followers less one in a node); a node holds ``E = F = 1``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .lidar import MAX_RANGE, N_BEAMS, beam_angles

__all__ = ["BEAM_ANGLES", "LeaderSenses", "FollowerSenses", "leader_senses", "follower_senses", "as_scan_ranges",
           "wrap_yaw", "fellow_index"]

BEAM_ANGLES = beam_angles(N_BEAMS)  # rad in the body frame, counter-clockwise from the bow


def as_scan_ranges(ranges) -> np.ndarray:
    """Ranges as a ``LaserScan`` carries them: float32 values, held as float64."""
    return np.asarray(ranges, dtype=np.float64).astype(np.float32).astype(np.float64)


def wrap_yaw(psi) -> np.ndarray:
    """Yaw wrapped to [-pi, pi)."""
    return (np.asarray(psi, dtype=float) + math.pi) % (2 * math.pi) - math.pi


@dataclass
class LeaderSenses:
    """What the (virtual) leader senses; arrays over ``E`` vessels (module docstring)."""

    t: np.ndarray  # (E,)
    eta: np.ndarray  # (E, 3)
    nu: np.ndarray  # (E, 3)
    rudder: np.ndarray  # (E,)
    ranges: np.ndarray  # (E, B)
    goal: np.ndarray  # (E, 2)
    range_max: float = MAX_RANGE

    @property
    def n(self) -> int:
        return self.eta.shape[0]


@dataclass
class FollowerSenses:
    """What the followers sense; arrays over ``E`` environments x ``F`` followers (module docstring)."""

    t: np.ndarray  # (E,)
    eta: np.ndarray  # (E, F, 3)
    nu: np.ndarray  # (E, F, 3)
    rudder: np.ndarray  # (E, F)
    ranges: np.ndarray  # (E, F, B)
    leader_eta: np.ndarray  # (E, 3)
    leader_nu: np.ndarray  # (E, 3)
    range_max: float = MAX_RANGE
    fellow_eta: np.ndarray | None = None  # (E, F, G, 3) the other followers' poses; None: not received
    fellow_nu: np.ndarray | None = None  # (E, F, G, 3) their body velocities

    @property
    def shape(self) -> tuple[int, int]:
        return self.eta.shape[:2]


def leader_senses(world, goal: np.ndarray | None = None) -> LeaderSenses:
    """The leader's senses in every environment of ``world``; ``goal`` (E, 2) replaces the
    world's goal (a route's pure-pursuit point, which the leader's guidance publishes as its goal)."""
    eta = world.vessels.eta[:, 0].copy()
    eta[:, 2] = wrap_yaw(eta[:, 2])
    return LeaderSenses(world.t.copy(), eta, world.vessels.nu[:, 0].copy(), world.vessels.rudder[:, 0].copy(),
                        as_scan_ranges(world.obs["leader_scan"]),
                        np.array(world.goal if goal is None else goal, dtype=float))


def follower_senses(world) -> FollowerSenses:
    """The followers' senses in every environment of ``world``."""
    eta = world.vessels.eta.copy()
    eta[..., 2] = wrap_yaw(eta[..., 2])
    nu = world.vessels.nu
    F = eta.shape[1] - 1
    others = fellow_index(F)
    return FollowerSenses(world.t.copy(), eta[:, 1:], nu[:, 1:].copy(), world.vessels.rudder[:, 1:].copy(),
                          as_scan_ranges(world.obs["follower_scan"]), eta[:, 0], nu[:, 0].copy(),
                          fellow_eta=eta[:, 1:][:, others], fellow_nu=nu[:, 1:][:, others])


def fellow_index(n_followers: int) -> np.ndarray:
    """(F, F - 1): for follower i (0-based), the other followers' indices in order."""
    F = int(n_followers)
    return np.array([[j for j in range(F) if j != i] for i in range(F)], dtype=np.int64).reshape(F, max(F - 1, 0))
