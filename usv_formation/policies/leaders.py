"""The leader policies: each maps :class:`~usv_formation.core.senses.LeaderSenses` to ``(E, 2)``
commands ``[rudder rad, speed m/s]``, batched over ``E`` vessels, memory reset per vessel.

==========  ===================================================================================
``los``     line-of-sight waypoint guidance (:class:`usv_formation.core.guidance.LOSGuidance`)
``apf``     artificial potential field (:class:`usv_formation.policies.apf.APFPolicy`)
``dwa``     dynamic window approach (:class:`usv_formation.policies.dwa.DWAPolicy`)
``gppo``    the trained G-PPO leader (GRU actor; shipped ``models/gppo_leader.pt``)
``sac``     the SAC leader (stable-baselines3; shipped ``models/sac_leader.zip``)
``ddpg``    the DDPG leader (stable-baselines3; shipped ``models/ddpg_leader.zip``)
==========  ===================================================================================

One class per name, for the engine (``E`` environments: ``usv-formation evaluate``, the
formation task's virtual leader through :class:`usv_formation.policies.engine.EngineLeader`)
and for ``leader_node`` (``E = 1``) alike. The constructor is ``Policy(ctx, n_envs=1, **options)``
with the options named as the node's parameters; options a policy does not use are ignored.

The learned leaders (:class:`LearnedLeaderPolicy`) act deterministically on the 31 features
of :func:`usv_formation.core.observations.leader_features`, which need the actual rudder
angle (``needs_rudder``). Driving the virtual leader (the default configuration):

- the speed range is scaled to [0, ``speed_limit``], by default the cruise speed (the
  scenario's, 4 m/s): a virtual leader at the followers' own top speed (5 m/s) leaves them
  nothing to catch up with (measured: F-ORCA followers 27 m behind on average, no success),
  while the leader alone keeps its success rate at 4 m/s (93.0% vs 93.3% on 300 arenas with
  10 obstacles); ``speed_limit`` 0 keeps it still (Fig. 10's hexagon);
- near the goal it slows down as the LOS leader does (speed at most ``speed_limit`` x
  distance / ``slow_down_distance``), and once within ``goal_radius`` of the goal it holds
  there until the episode ends: rudder 0, the speed ramped down from its arrival value at
  ``hold_decel`` (0.3 m/s^2) to 0. The policy was trained on episodes that end at the goal
  and would otherwise circle it, dragging the formation around; a leader braking from 4 m/s
  to 0 at the goal, or from its 1.3 m/s at the goal radius to 0 at once, makes the followers
  overshoot their places (a fixed place overshot is a loop of the turning circle to regain);
  while it holds, or whenever it is still (the network stops short of the goal at times), a
  lidar return within ``hold_evade_m`` (20 m) whose range shrinks by more than ``CLOSING_MPS``
  (a thing closing on it: the leader is still, so a range rate is the thing's own motion)
  makes it run across the nearest such return's line of approach at
  ``hold_evade_speed`` (3 m/s), and ramp down again once nothing closes. Holding still, it was
  run down in 6 % (5 obstacles) and 13 % (10) of the formation episodes on fresh seeds, the
  first cause of failure the followers could do nothing about; the formation succeeds
  wherever it forms once the leader has reached its goal;
- a scenario with a waypoint path ending at the sensed goal (Panama) is followed by pure
  pursuit: the goal the network observes is the path point ``route_lookahead`` metres ahead
  (:mod:`usv_formation.core.route`); slowing down and the hold refer to the true goal.

:meth:`LearnedLeaderPolicy.for_leader_task` is the leader task's configuration (``evaluate_leader``,
the benchmark's Fig. 9): the network driven raw, speed range the action space's [0, 5] m/s, no
slow-down, no hold, no route. A feature that is not finite (a missing rudder angle, a NaN in
the senses) raises :class:`ValueError` before the GRU memory could be poisoned.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..core.guidance import LOSGuidance, heading_rudder, wrap_angle
from ..core.gym_env import unit_to_command
from ..core.observations import LEADER_OBS, leader_features
from ..core.params import ParameterError
from ..core.route import RouteTracker, scenario_route
from ..core.senses import BEAM_ANGLES, LeaderSenses
from .apf import APFPolicy, goal_defaults
from .base import LeaderContext, LeaderPolicy
from .dwa import DWAPolicy
from .registry import register_leader_policy

__all__ = ["LOSPolicy", "APFPolicy", "DWAPolicy", "LearnedLeaderPolicy", "GPPOPolicy", "SACPolicy", "DDPGPolicy",
           "CLOSING_MPS"]

CLOSING_MPS = 0.2  # m/s; a return whose range shrinks faster than this is a thing closing on a still leader
STILL_MPS = 0.5  # m/s; a leader slower than this is still (its range rates are the things' own motion)
EVADE_RUN_S = 6.0  # s; a run from a closing thing lasts this long (18 m at 3 m/s: clear of a 5 m disc)


def _learned_options(what: str, model_file: str) -> dict:
    """A learned leader's node parameters (``LeaderPolicy.options``)."""
    return {"model": ("", str, f"{what} checkpoint ({Path(model_file).suffix} with its .json sidecar; "
                               f"default the shipped models/{model_file})"),
            "speed_limit": (math.nan, float, "m/s; the policy's speed range is scaled to [0, speed_limit] "
                                             "(default cruise_speed)"),
            "hold_decel": (0.3, float, "m/s^2; at the goal the speed ramps down from its arrival value at this "
                                        "rate (inf: stop at once)"),
            "hold_evade_m": (20.0, float, "m; while holding at the goal, a return this close and closing makes the "
                                          "leader run from it (0: never)"),
            "hold_evade_speed": (3.0, float, "m/s; the speed of that run")}


def _mask(env_mask):
    return slice(None) if env_mask is None else np.asarray(env_mask, dtype=bool)


@register_leader_policy("los")
class LOSPolicy(LeaderPolicy):
    """Line-of-sight guidance along the scenario's waypoint path when it ends at the sensed goal,
    else straight for the goal (:class:`~usv_formation.core.guidance.LOSGuidance`). Memory: the
    waypoint index. Options ``cruise_speed``, ``goal_radius`` (NaN: the scenario's),
    ``acceptance_radius``, ``slow_down_distance``."""

    def __init__(self, ctx: LeaderContext, n_envs: int = 1, *, cruise_speed: float = math.nan,
                 goal_radius: float = math.nan, acceptance_radius: float = 15.0, slow_down_distance: float = 30.0,
                 **_ignored):
        cruise, radius = goal_defaults(ctx, cruise_speed, goal_radius)
        self.guidance = LOSGuidance(ctx.steering, ctx.scenario, n_envs, cruise, radius, acceptance_radius,
                                    slow_down_distance)

    @property
    def wp_index(self) -> np.ndarray:
        return self.guidance.wp_index

    def reset(self, env_mask=None) -> None:
        self.guidance.reset(env_mask)

    def act(self, senses: LeaderSenses) -> np.ndarray:
        return self.guidance.act(senses)


class LearnedLeaderPolicy(LeaderPolicy):
    """A trained leader network on the 31 leader features (module docstring).

    Options: ``model`` (checkpoint with its JSON sidecar; empty: the shipped one), ``speed_limit``
    (m/s, NaN: ``cruise_speed``, itself NaN: the scenario's), ``goal_radius`` (m, NaN: the
    scenario's), ``slow_down_distance`` (m; 0: none), ``route_lookahead`` (m), ``hold`` (stop
    within ``goal_radius``), ``route`` (pure pursuit along the scenario's path)."""

    needs_rudder = True
    what = ""  # in errors, e.g. "G-PPO leader"
    model_file = ""  # the shipped model in usv_formation/models

    def __init__(self, ctx: LeaderContext, n_envs: int = 1, *, model: str | Path | None = None,
                 speed_limit: float = math.nan, cruise_speed: float = math.nan, goal_radius: float = math.nan,
                 slow_down_distance: float = 30.0, route_lookahead: float = 150.0, hold: bool = True,
                 route: bool = True, hold_decel: float = 0.3, hold_evade_m: float = 20.0,
                 hold_evade_speed: float = 3.0, **_ignored):
        from .checkpoints import shipped_model  # noqa: PLC0415 - torch only when used

        vp = ctx.vp
        path = Path(model).expanduser() if model else shipped_model(self.model_file)
        if not path.is_file():
            raise ParameterError(f"parameter 'model': {self.what} model file {str(path)!r} does not exist")
        if not path.with_suffix(".json").is_file():
            raise ParameterError(f"parameter 'model': {self.what} model {str(path)!r} has no JSON sidecar "
                                 f"{str(path.with_suffix('.json'))!r} (written next to it by training)")
        cruise, self.goal_radius = goal_defaults(ctx, cruise_speed, goal_radius)
        top = float(vp.action_speed_max)
        self.speed_limit = cruise if speed_limit is None or math.isnan(speed_limit) else float(speed_limit)
        if not (math.isfinite(self.speed_limit) and 0.0 <= self.speed_limit <= top):
            raise ParameterError(f"parameter 'speed_limit' must be in [0, {top}] m/s, got {self.speed_limit}")
        self.slow_down_distance = float(slow_down_distance)
        if not (math.isfinite(self.slow_down_distance) and self.slow_down_distance >= 0):
            raise ParameterError(f"parameter 'slow_down_distance' must be a number >= 0 m, got {slow_down_distance}")
        self.hold = bool(hold)
        self.hold_decel = float(hold_decel)
        if not (self.hold_decel > 0):  # inf: stop at once
            raise ParameterError(f"parameter 'hold_decel' must be a number > 0 m/s^2 (inf: stop at once), got {hold_decel}")
        self.hold_evade_m = float(hold_evade_m)
        if not (math.isfinite(self.hold_evade_m) and self.hold_evade_m >= 0):
            raise ParameterError(f"parameter 'hold_evade_m' must be a number >= 0 m (0: never), got {hold_evade_m}")
        self.hold_evade_speed = float(hold_evade_speed)
        if not (math.isfinite(self.hold_evade_speed) and 0 < self.hold_evade_speed <= float(vp.action_speed_max)):
            raise ParameterError(f"parameter 'hold_evade_speed' must be in (0, {vp.action_speed_max}] m/s, "
                                 f"got {hold_evade_speed}")
        self.steering = ctx.steering
        self.time_step = float(ctx.time_step)
        self.n = int(n_envs)
        self.prev_ranges = np.full((self.n, len(BEAM_ANGLES)), np.nan)  # the last scan, for range rates
        self.run_left = np.zeros(self.n, dtype=np.int64)  # steps left of a run from a closing thing
        self.run_heading = np.zeros(self.n)  # rad, that run's heading
        try:
            self.net = self._load_net(path, self.n)
        except Exception as exc:  # a wrong or corrupt checkpoint
            raise ParameterError(f"parameter 'model': cannot load {self.what} model {str(path)!r}: {exc}") from None
        self.model_path = path
        self.meta = self.net.meta
        self.goal_scale = float(self.meta.get("goal_scale", 250.0))
        self.rudder_limit = float(vp.action_rudder_max)
        self.rudder_norm = float(vp.rudder_max)
        path_points = scenario_route(ctx.scenario) if (route and ctx.scenario is not None) else None
        self.route = None if path_points is None else RouteTracker(path_points, self.n, route_lookahead)
        self.arrived = np.zeros(self.n, dtype=bool)
        self.hold_speed = np.zeros(self.n)  # m/s commanded while the hold ramps down
        self.steps = np.zeros(self.n, dtype=np.int64)  # senses acted on since the last reset, per vessel
        self.last_features: np.ndarray | None = None
        # warm-up: the first real step should not pay for torch's lazy initialisation
        self.net.act_unit(np.zeros((self.n, LEADER_OBS), dtype=np.float32))
        self.reset()

    @classmethod
    def for_leader_task(cls, ctx: LeaderContext, n_envs: int = 1, **options) -> "LearnedLeaderPolicy":
        """The leader task's configuration (``evaluate_leader``, Fig. 9): the network's raw
        commands, speed range the action space's [0, 5] m/s, no slow-down, no hold, no route."""
        return cls(ctx, n_envs, **{**options, "speed_limit": float(ctx.vp.action_speed_max), "slow_down_distance": 0.0,
                                   "hold": False, "route": False})

    @staticmethod
    def _load_net(path: Path, n_envs: int):
        raise NotImplementedError

    def reset(self, env_mask=None) -> None:
        self.net.reset(env_mask)
        m = _mask(env_mask)
        self.arrived[m] = False
        self.hold_speed[m] = 0.0
        self.steps[m] = 0
        self.prev_ranges[m] = np.nan
        self.run_left[m] = 0
        if self.route is not None:
            self.route.reset(env_mask)

    def observed_goal(self, senses: LeaderSenses) -> np.ndarray:
        """(E, 2) the goal the network is shown: the route's pure-pursuit point where the scenario's
        path ends at the sensed goal, else the sensed goal."""
        if self.route is None:
            return senses.goal
        on_route = np.all(np.abs(senses.goal - self.route.points[-1]) <= 1e-3, axis=-1)
        if not on_route.any():
            return senses.goal
        target = self.route.target(senses.eta[:, :2])
        return np.where(on_route[:, None], target, senses.goal)

    def features(self, senses: LeaderSenses) -> np.ndarray:
        """(E, 31) float32; :class:`ValueError` without the actual rudder angle or with a non-finite feature."""
        if senses.n != self.n:
            raise ValueError(f"the {self.what} policy was built for {self.n} vessels, got senses of {senses.n}")
        if not np.all(np.isfinite(senses.rudder)):
            raise ValueError(f"the {self.what} needs the actual rudder angle (leader/joint_states)")
        obs = LeaderSenses(senses.t, senses.eta, senses.nu, senses.rudder, senses.ranges, self.observed_goal(senses),
                           senses.range_max)
        x = leader_features(obs, self.goal_scale, self.rudder_norm)
        if not np.all(np.isfinite(x)):  # a NaN would poison the GRU memory for good
            raise ValueError(f"non-finite leader observation {x[~np.isfinite(x)][:4].tolist()}...")
        return x

    def act(self, senses: LeaderSenses) -> np.ndarray:
        x = self.last_features = self.features(senses)
        d = senses.goal - senses.eta[:, :2]
        dist = np.hypot(d[:, 0], d[:, 1])
        cmd = unit_to_command(self.net.act_unit(x), self.rudder_limit, self.speed_limit)
        self.steps += 1
        if self.slow_down_distance > 0:
            near = self.speed_limit * np.clip(dist / self.slow_down_distance, 0.0, 1.0)
            cmd[:, 1] = np.minimum(cmd[:, 1], near)
        if self.hold:
            new = ~self.arrived & (dist < self.goal_radius)
            # the hold ramps the speed down from what it is on arrival, rudder amidships: the
            # places stop as gently, so that followers keeping them do not overshoot
            self.hold_speed[new] = np.minimum(cmd[new, 1], np.maximum(senses.nu[new, 0], 0.0))
            held = self.arrived.copy()
            self.hold_speed[held] = np.maximum(self.hold_speed[held] - self.hold_decel * self.time_step, 0.0)
            self.arrived |= new
            cmd[self.arrived, 0] = 0.0
            cmd[self.arrived, 1] = self.hold_speed[self.arrived]
            if self.hold_evade_m > 0:
                self._evade_when_still(senses, cmd)
        self.prev_ranges = np.array(senses.ranges, dtype=float, copy=True)
        if self.speed_limit == 0.0:  # told to keep still
            cmd[:] = 0.0
        return cmd

    def _evade_when_still(self, senses: LeaderSenses, cmd: np.ndarray) -> None:
        """A leader holding at its goal, or still (below ``STILL_MPS``) short of it, runs from the
        nearest return within ``hold_evade_m`` that closes on it (module docstring); ``cmd`` is
        changed in place. A run holds its heading for ``EVADE_RUN_S``, and the threat is looked
        for again only after it: under way the range rates are no longer the things' own, and a
        run handed back to the network at once was stopped again by it (traced: stop, run,
        stop, until hit). The run starts the hold's ramp anew."""
        r = np.asarray(senses.ranges, dtype=float)
        closing = (self.prev_ranges - r) / self.time_step > CLOSING_MPS  # NaN (first scan): False
        still = self.arrived | (senses.nu[:, 0] < STILL_MPS)
        threat = closing & (r < self.hold_evade_m) & (still & (self.run_left == 0))[:, None]
        start = threat.any(axis=1)
        if start.any():
            k = np.argmin(np.where(threat, r, np.inf), axis=1)
            # across the thing's line of approach, to the side that needs the smaller turn: a
            # hull turning on a 20 m circle takes ~20 s to turn its back on it, more than it has
            b = wrap_angle(BEAM_ANGLES[k])
            across = np.where(b >= 0, b - math.pi / 2, b + math.pi / 2)
            self.run_heading[start] = (senses.eta[:, 2] + across)[start]
            self.run_left[start] = int(round(EVADE_RUN_S / self.time_step))
        run = self.run_left > 0
        if not run.any():
            return
        rudder, _ = heading_rudder(senses.eta[:, 2], senses.nu[:, 2], self.run_heading, self.steering)
        cmd[run, 0] = rudder[run]
        cmd[run, 1] = self.hold_evade_speed
        self.hold_speed[run] = self.hold_evade_speed
        self.run_left[run] -= 1


@register_leader_policy("gppo")
class GPPOPolicy(LearnedLeaderPolicy):
    """The trained G-PPO leader: GRU actor, deterministic (the Gaussian's mean), its memory
    carried between steps and cleared per vessel by :meth:`reset`."""

    what = "G-PPO leader"
    model_file = "gppo_leader.pt"
    options = _learned_options(what, model_file)

    @staticmethod
    def _load_net(path: Path, n_envs: int):
        from .checkpoints import GPPOLeaderNet  # noqa: PLC0415 - torch only when used

        return GPPOLeaderNet(path, n_envs)


class _SB3Policy(LearnedLeaderPolicy):
    """A SAC / DDPG leader trained with stable-baselines3 (:class:`usv_formation.policies.checkpoints.SB3LeaderNet`),
    driven exactly as ``gppo`` is; only the network differs (a feed-forward MLP without memory)."""

    @staticmethod
    def _load_net(path: Path, n_envs: int):
        from .checkpoints import SB3LeaderNet  # noqa: PLC0415 - stable-baselines3 only when used

        return SB3LeaderNet(path, n_envs)


@register_leader_policy("sac")
class SACPolicy(_SB3Policy):
    """The SAC leader (shipped ``models/sac_leader.zip``)."""

    what = "SAC leader"
    model_file = "sac_leader.zip"
    options = _learned_options(what, model_file)


@register_leader_policy("ddpg")
class DDPGPolicy(_SB3Policy):
    """The DDPG leader (shipped ``models/ddpg_leader.zip``)."""

    what = "DDPG leader"
    model_file = "ddpg_leader.zip"
    options = _learned_options(what, model_file)
