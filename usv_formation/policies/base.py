"""The policy interface: a decision maker maps senses to commands, batched, with its memory reset per episode.

- :class:`LeaderPolicy`: :meth:`~LeaderPolicy.act` takes :class:`~usv_formation.core.senses.LeaderSenses`
  over ``E`` vessels and returns ``(E, 2)`` commands ``[rudder rad, speed m/s]``.
- :class:`FollowerPolicy`: :meth:`~FollowerPolicy.act` takes
  :class:`~usv_formation.core.senses.FollowerSenses` over ``(E, F)`` and returns ``(E, F, 2)``.

``reset(env_mask)`` starts a new episode in the environments of ``env_mask`` (all by default):
GRU states, scan histories, trackers and route indices are cleared there.

The engine (``usv-formation evaluate``, training, the benchmark) builds one policy for all its
environments; a node builds the same class for one vessel (``E = 1``, and ``F = 1`` with that
follower's offset). Nothing else differs, so a policy name means one algorithm everywhere.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..core.guidance import SteeringParams
from ..core.senses import FollowerSenses, LeaderSenses

__all__ = ["LeaderContext", "FollowerContext", "LeaderPolicy", "FollowerPolicy", "Registry"]


@dataclass(frozen=True)
class LeaderContext:
    """Configuration a leader policy may need (not senses): vessel and formation parameters,
    the control period, the scenario (cruise speed, goal radius, waypoints, route)."""

    fp: object  # core.world.FormationParams
    vp: object  # core.vessel.VesselParams
    time_step: float
    scenario: object | None = None

    @property
    def steering(self) -> SteeringParams:
        return SteeringParams.from_params(self.fp, self.vp)

    @classmethod
    def from_world(cls, world) -> "LeaderContext":
        return cls(world.fp, world.vp, float(world.dt), world.scenario)


@dataclass(frozen=True)
class FollowerContext:
    """Configuration a follower policy may need (not senses): each follower's offset
    ``(d_i, theta_i)`` (its place, from the scenario), the formation spacing, vessel and
    formation parameters, the control period and the disc radius around a lidar return."""

    offsets_d: np.ndarray  # (F,) m
    offsets_theta: np.ndarray  # (F,) rad
    spacing: float
    fp: object
    vp: object
    time_step: float
    point_radius: float = 0.5
    scenario: object | None = None

    @property
    def steering(self) -> SteeringParams:
        return SteeringParams.from_params(self.fp, self.vp)

    @property
    def n_followers(self) -> int:
        return len(self.offsets_d)

    @classmethod
    def from_world(cls, world, point_radius: float = 0.5) -> "FollowerContext":
        sc = world.scenario
        return cls(np.asarray(sc.offsets_d, dtype=float), np.asarray(sc.offsets_theta, dtype=float), float(sc.spacing),
                   world.fp, world.vp, float(world.dt), float(point_radius), sc)

    def only(self, offset: tuple[float, float]) -> "FollowerContext":
        """The context of one follower with offset ``(d_i, theta_i)`` (a node's)."""
        return replace(self, offsets_d=np.array([float(offset[0])]), offsets_theta=np.array([float(offset[1])]))


class LeaderPolicy:
    """Base of leader decision makers (module docstring). ``options``: the keyword options a node
    declares as parameters, ``{name: (default, type, description)}``; ``needs_rudder``: the
    policy observes its actual rudder angle (a node then waits for ``joint_states``)."""

    name = ""
    options: dict = {}
    needs_rudder = False

    def reset(self, env_mask=None) -> None:
        """Nothing to forget by default."""

    def act(self, senses: LeaderSenses) -> np.ndarray:
        raise NotImplementedError


class FollowerPolicy:
    """Base of follower decision makers (module docstring); ``options`` and ``needs_rudder`` as
    for :class:`LeaderPolicy`; ``needs_fellows``: the policy uses the other followers' shared
    states (``FollowerSenses.fellow_eta`` / ``fellow_nu``; a node then subscribes to their
    odometry and waits for it)."""

    name = ""
    options: dict = {}
    needs_rudder = False
    needs_fellows = False

    def reset(self, env_mask=None) -> None:
        """Nothing to forget by default."""

    def act(self, senses: FollowerSenses) -> np.ndarray:
        raise NotImplementedError


class Registry:
    """Policies by name (``policy:=NAME`` of the nodes, ``--policy NAME`` of ``usv-formation``)."""

    def __init__(self, role: str):
        self.role = role
        self._classes: dict[str, type] = {}

    def register(self, name: str):
        def deco(cls):
            cls.name = name
            self._classes[name] = cls
            return cls
        return deco

    def names(self) -> list[str]:
        return sorted(self._classes)

    def __contains__(self, name: str) -> bool:
        return name in self._classes

    def get(self, name: str) -> type:
        if name not in self._classes:
            raise ValueError(f"{self.role} policy {name!r} is unknown; allowed: {self.names()}")
        return self._classes[name]
