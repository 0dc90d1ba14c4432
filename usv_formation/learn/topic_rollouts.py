"""Learning from rollouts collected over topics: the ROS-free half of ``trainer_node``.

The same learners as the in-process trainers (:class:`usv_formation.learn.gppo.GPPOTrainer`,
:class:`usv_formation.learn.mappo.MAPPOTrainer`: their model, optimiser, ``update(buf)`` and
``save()``), fed by one or more ``sim_node`` worlds that run in lockstep, each in its own
namespace, on this machine or on others of the same DDS domain::

    sim_node --ros-args -r __ns:=/w1 -p scenario:=random_arena -p seed:=0
    sim_node --ros-args -r __ns:=/w2 -p scenario:=random_arena -p seed:=1000
    trainer_node --ros-args -p algorithm:=gppo -p "namespaces:=[/w1,/w2]" -p out:=runs/ros_gppo.pt

:mod:`usv_formation.ros.trainer_node` subscribes, joins one step's messages by stamp, turns
them into senses (:mod:`usv_formation.ros.senses`, the policy nodes' conversion) and hands a
:class:`Step` to :meth:`TopicRollouts.observe`; commands, resets and checkpoints go back
through the node (the ``io`` of :class:`TopicRollouts`). Nothing here imports rclpy or a
message package.

Centralised training: the trainer acts for *every* vessel of every sim. It answers each
observation of each world with one ``cmd`` per vessel (``header.stamp`` = the observation's
stamp), so each sim steps as soon as the trainer has answered (lockstep protocol,
``msg_docs/topics.md``). Run no ``leader_node``/``follower_node`` on those namespaces.

How a transition flows
----------------------
Per namespace the node subscribes ``sim/status``, ``leader/goal``, every vessel's ``odom``,
``scan`` and ``joint_states`` (and ``formation/expected`` for the followers' algorithms) and
joins them by stamp (:class:`usv_formation.ros.node_common.ObservationMatcher`). A
``<vessel>/joint_states`` source is required from the moment the sim is seen to publish it
(its actual rudder angle is an observation feature; before that the rudder reads 0 and a
warning says so). A complete observation of step k

1. completes the pending transition of step k-1 of the same episode: its reward is computed
   here from the messages of step k (below) and the row (observation, action, log-probability,
   value, recurrent state, episode-start flag, reward, done) is written into the rollout buffer
   of that sim, at column ``e`` = the sim's index in ``namespaces``;
2. if the episode has ended there, it is not answered; otherwise it is answered with the
   commands of the current policy (sampling), and the action becomes the pending transition;
3. when a sim has ``rollout_steps`` rows, its next observation is held unanswered (the sim
   waits: with nobody answering, a lockstep sim does not advance and counts no misses). When
   every sim is full, the buffer, which has the keys and shapes of the in-process trainer's
   ``collect()`` (``n_envs`` = the number of sims), gets its GAE advantages and returns and goes
   to the trainer's own ``update(buf)``; then the held observations are answered with the new
   policy.

A repeated observation (the sim republishes while it waits) is answered again only if the
answer may not have reached the sim (a command publisher had no subscriber yet, or it went out
long ago); a sim whose stamps and step count start again was restarted: the transition in
flight is dropped. ``total_steps`` counts transitions summed over the sims, as the in-process
``steps`` does.

Who drives what
---------------
Every observation goes through the functions the nodes and the engine use: leader features
:func:`usv_formation.core.observations.leader_features`, follower features
:func:`usv_formation.core.observations.follower_features` (ORCA from the own lidar, tie-break
off), F-ORCA :class:`usv_formation.policies.forca.FORCAPolicy`, the G-PPO leader
:class:`usv_formation.policies.leaders.GPPOPolicy`.

- ``algorithm:=gppo`` trains the leader on its 31 features. The followers of each sim, not
  learned here, are driven by a fixed controller (``follower_controller``): ``forca``
  (default), F-ORCA from each follower's own odometry, lidar and the leader's odometry, with
  its 20 deg deadlock tie-break, or ``stop`` (rudder 0, speed 0). The leader task of the
  in-process trainer has no followers; in a sim they are no obstacle to the leader (the virtual
  leader is not a hull, and its lidar does not see them), so they do not change its task.
- ``algorithm:=mha_mappo`` / ``mappo`` train the followers' shared actor and centralised
  critic (attention or concatenation) on their 36 features; the leader is driven by a trained
  G-PPO leader (``leader_model``, default the shipped ``gppo_leader.pt``) as the in-process
  formation task drives it (``GPPOPolicy``'s defaults: deterministic, speed range [0, the
  scenario's ``cruise_speed``], slowing down near the goal, holding still (rudder 0, speed 0)
  once within ``goal_radius`` of it). No F-ORCA imitation pre-training is done here (``init``
  can start from the weights of an in-process run).

Rewards and episodes (and where they can differ from the in-process tasks)
--------------------------------------------------------------------------
Leader (eq. 17 and companions, :func:`usv_formation.core.rewards.leader_reward`, the
``rewards.leader`` parameters of ``params/training.yaml``): goal distance before / after from
``leader/odom`` and ``leader/goal``, heading error from the odometry's yaw, the nearest lidar
return of ``leader/scan``, collision from ``sim/status``, success = within the scenario's
``goal_radius`` of the goal. As in :class:`usv_formation.core.tasks.LeaderTask` the episode
ends (done) at success or collision and at the scenario's duration (sim outcome ``timeout``).
When the leader has arrived but the sim's episode goes on (the sim also waits for the
formation), the trainer does not answer and calls the sim's ``reset`` service, so the next
episode starts at once; if the service is not there (or the reset fails), it drives the rest
of that episode with the leader held still and the followers by F-ORCA (gppo: by
``follower_controller``), recording nothing. Differences: (a) the lidar ranges travel as
float32, so ``d_m`` can differ from the engine's float64 by one float32 ulp (micrometres);
(b) the sim reports a collision of *any* vessel, not which one: a ``collided`` list in
``sim/status`` is used if the sim gives one, otherwise the collision counts as the leader's
when its own nearest lidar return is within two vessel radii (the collision test is clearance
< one radius, and a 24-beam scan sees the hit from within about one more), else as a
follower's, which ends the leader's episode like a time-out (done, no collision penalty),
since the sim starts a new world. Otherwise it is the same task: a sim's episode with seed s
has the arena, goal and leader dynamics of the in-process leader task's world with seed s
(the followers are drawn after the arena and do not touch the leader).

Followers (eqs. 18-23, :func:`usv_formation.core.rewards.follower_reward`, ``rewards.follower``):
the own formation error from ``formation/expected`` and the odometry (as the engine's), the
actual speed from the odometry's twist, ``d_m`` from the follower's scan (which includes the
other USVs; the engine's task measures d_m to obstacles only, a second difference), collision
as above (per follower: the ``collided`` list, else nearest return within two vessel radii),
and an episode ends when the sim's does (success = leader arrived and formation within
``max_error``, collision of any vessel, time-out: the same rule as
:class:`usv_formation.core.tasks.FormationTask`). ORCA's v_new (the speed reward's reference
and two observation features) is the one of the follower features, from each follower's own
lidar returns as static discs (plain ORCA, without the tie-break), as the engine's
observations and ``follower_node`` compute it.

Checkpoints and outputs
-----------------------
``out`` (default ``ros_<algorithm>.pt``): the trainer's ``save()``: state_dict, JSON sidecar
(with a ``ros`` entry: namespaces, scenario, follower controller or leader model) and the
optimiser state, every ``checkpoint_every`` updates, at the end and on SIGINT/SIGTERM (if
anything was learned since the last save). After each save the node publishes
``trainer/checkpoint`` (std_msgs/String, transient local, JSON ``{"path", "steps",
"algorithm"}``), so that policy nodes can load it. ``<out>`` with suffix ``.ros_summary.json``
holds the progress: steps, updates, episodes and success rate, and per namespace the
transitions learned from, observations, commands sent, episodes, resets and dropped
transitions; ``<out>`` with suffix ``.history.json`` one row per update.

Parameters (:func:`check_config`; a bad value exits with status 2 and a message naming the
parameter and the allowed values): ``algorithm`` (``gppo`` | ``mha_mappo`` | ``mappo``),
``namespaces`` (string array of the sims' namespaces, default ``['/']``), ``rollout_steps``
(64, rows per sim per update), ``total_steps`` (0 = until stopped), ``seed`` (0: network init
and sampling), ``out``, ``record``, ``checkpoint_every`` (10 updates), ``scenario`` (``''``:
the one each sim names in ``sim/status``; give it when the sims run a scenario file that is not
here), ``seq_len`` and ``minibatches`` (0: automatic, the largest of at most 16 resp. 4 that
divides the rollout), ``epochs`` (4), ``follower_controller`` (``forca`` | ``stop``; gppo),
``leader_model`` (mappo; ``''``: shipped), ``init`` (initial weights, a state_dict of the same
algorithm), ``goal_scale`` (250 m, the leader features' distance scale).
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ..core.guidance import wrap_angle
from ..core.gym_env import unit_to_command
from ..core.lidar import N_BEAMS
from ..core.observations import FOLLOWER_OBS, LEADER_OBS, FollowerFeatureConfig, follower_features, leader_features
from ..core.params import ParameterError, check_new_directory
from ..core.scenario import Scenario, load_scenario
from ..core.senses import FollowerSenses, LeaderSenses
from ..policies.base import FollowerContext, LeaderContext
from ..policies.forca import DEADLOCK_BIAS_DEG, FORCAPolicy

__all__ = ["ALGORITHMS", "FOLLOWER_CONTROLLERS", "PARAMETERS", "TrainerConfigError", "normalise_namespaces", "check_config",
           "leader_terms", "leader_transition", "collided_vessels", "stack_followers", "Step", "SimRollout",
           "RolloutIO", "TopicRollouts", "LeaderLearner", "FollowersLearner"]

ALGORITHMS = ("gppo", "mha_mappo", "mappo")
FOLLOWER_CONTROLLERS = ("forca", "stop")
RUNNING = "running"
WAIT_WARN_S = 10.0
PARAMETERS = (  # (name, default, type, description): the node's parameters
    ("algorithm", "gppo", str, f"one of {list(ALGORITHMS)}"),
    ("namespaces", ["/"], list, "the sims' namespaces, a string array such as ['/w1', '/w2']"),
    ("rollout_steps", 64, int, "rows per sim per update"),
    ("total_steps", 0, int, "transitions summed over sims; 0 = until stopped"),
    ("seed", 0, int, "network initialisation and action sampling"),
    ("out", "", str, "checkpoint path ('': ros_<algorithm>.pt)"),
    ("record", "", str, "new directory for a rosbag2 MCAP bag; '' = off"),
    ("checkpoint_every", 10, int, "updates between checkpoints"),
    ("scenario", "", str, "scenario name or file; '' = the one sim/status names"),
    ("seq_len", 0, int, "GRU training chunk; 0 = automatic"),
    ("minibatches", 0, int, "minibatches per epoch; 0 = automatic"),
    ("epochs", 4, int, "PPO epochs per update"),
    ("follower_controller", "forca", str, f"gppo: followers driven by one of {list(FOLLOWER_CONTROLLERS)}"),
    ("leader_model", "", str, "mappo: G-PPO leader checkpoint ('': shipped)"),
    ("init", "", str, "initial weights (state_dict of the same algorithm)"),
    ("goal_scale", 250.0, float, "m; the leader features' goal distance scale"))
_NS_RE = re.compile(r"^/([A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*)?$")


class TrainerConfigError(ParameterError):
    """A start-up parameter is missing, of the wrong type, out of range or unusable."""


# ---------------------------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------------------------

def _largest_divisor(n: int, at_most: int) -> int:
    return max(d for d in range(1, min(n, at_most) + 1) if n % d == 0)


def normalise_namespaces(value) -> list[str]:
    """The ``namespaces`` parameter as a list of absolute namespaces (``'w1'`` -> ``'/w1'``)."""
    if isinstance(value, str):
        items = [s.strip() for s in value.split(",") if s.strip()]
    elif isinstance(value, (list, tuple)) and all(isinstance(s, str) for s in value):
        items = [s.strip() for s in value]
    else:
        raise TrainerConfigError(f"parameter 'namespaces' must be a string array of namespaces such as "
                                 f"['/w1', '/w2'], got {value!r}")
    if not items:
        raise TrainerConfigError("parameter 'namespaces' is empty: give the sims' namespaces, e.g. ['/w1', '/w2'] "
                                 "(['/'] for one sim without a namespace)")
    out = []
    for s in items:
        ns = s if s.startswith("/") else "/" + s
        if len(ns) > 1:
            ns = ns.rstrip("/")
        if not _NS_RE.match(ns):
            raise TrainerConfigError(f"parameter 'namespaces': {s!r} is not a valid ROS namespace (allowed: '/' or "
                                     "'/name[/name...]' with letters, digits and '_', not starting with a digit)")
        out.append(ns)
    dup = sorted({n for n in out if out.count(n) > 1})
    if dup:
        raise TrainerConfigError(f"parameter 'namespaces' names {dup} more than once; each sim once")
    return out


def check_config(c: dict) -> dict:
    """The parameters as read (module docstring) checked and completed: ``namespaces``
    normalised, ``out`` resolved (its directory created), ``_scenario`` loaded (or None).
    Raises :class:`TrainerConfigError` naming the parameter."""
    c = dict(c)
    if c["algorithm"] not in ALGORITHMS:
        raise TrainerConfigError(f"parameter 'algorithm' = {c['algorithm']!r} is not one of {list(ALGORITHMS)}")
    c["namespaces"] = normalise_namespaces(c["namespaces"])
    for name, low in (("rollout_steps", 1), ("total_steps", 0), ("checkpoint_every", 1), ("seq_len", 0),
                      ("minibatches", 0), ("epochs", 1), ("seed", 0)):
        if c[name] < low:
            raise TrainerConfigError(f"parameter {name!r} = {c[name]} must be an integer >= {low}")
    if c["seq_len"] and c["rollout_steps"] % c["seq_len"]:
        raise TrainerConfigError(f"parameter 'seq_len' = {c['seq_len']} must divide rollout_steps "
                                 f"({c['rollout_steps']})")
    if c["follower_controller"] not in FOLLOWER_CONTROLLERS:
        raise TrainerConfigError(f"parameter 'follower_controller' = {c['follower_controller']!r} is not one of "
                                 f"{list(FOLLOWER_CONTROLLERS)}")
    if not (math.isfinite(c["goal_scale"]) and c["goal_scale"] > 0):
        raise TrainerConfigError(f"parameter 'goal_scale' = {c['goal_scale']} must be a number > 0 m")
    out = Path(c["out"] or f"ros_{c['algorithm']}.pt").expanduser()
    if out.suffix != ".pt":
        raise TrainerConfigError(f"parameter 'out' = {str(out)!r} must end in .pt (the JSON sidecar goes beside it)")
    if out.is_dir():
        raise TrainerConfigError(f"parameter 'out' = {str(out)!r} is a directory; give a file path ending in .pt")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise TrainerConfigError(f"parameter 'out' = {str(out)!r}: cannot create its directory: {exc}") from None
    c["out"] = out.resolve()
    if c["record"]:
        check_new_directory("record", c["record"], TrainerConfigError)
    for name in ("leader_model", "init"):
        if c[name] and not Path(c[name]).expanduser().is_file():
            raise TrainerConfigError(f"parameter {name!r} = {c[name]!r}: no such file")
    if c["leader_model"] and c["algorithm"] == "gppo":
        raise TrainerConfigError("parameter 'leader_model' is for algorithm mha_mappo / mappo (the leader they "
                                 "follow); with gppo the leader is the one being trained")
    c["_scenario"] = None
    if c["scenario"]:
        try:
            c["_scenario"] = load_scenario(c["scenario"])
        except Exception as exc:
            raise TrainerConfigError(f"parameter 'scenario' = {c['scenario']!r}: {exc}") from None
    return c


def _validate_split(cfg) -> None:
    try:
        cfg.validate()
    except ValueError as exc:
        name = "seq_len" if "seq_len" in str(exc) else "minibatches"
        raise TrainerConfigError(f"parameter {name!r}: {exc}") from None


# ---------------------------------------------------------------------------------------------
# rewards and transitions from senses
# ---------------------------------------------------------------------------------------------

def collided_vessels(status: dict, vessels: list[str], min_ranges: np.ndarray, vessel_radius: float) -> np.ndarray:
    """Which vessels collided at this step (module docstring, difference (b))."""
    if status.get("outcome") != "collision":
        return np.zeros(len(vessels), dtype=bool)
    listed = status.get("collided")
    if isinstance(listed, (list, tuple)):
        return np.array([v in listed for v in vessels], dtype=bool)
    return np.asarray(min_ranges, dtype=float) < 2.0 * vessel_radius


def leader_terms(s: LeaderSenses) -> dict:
    """What the leader reward needs from one observation (the senses of one leader, ``E = 1``):
    goal distance ``d_goal`` (m), the heading error ``heading_error`` (bearing to the goal minus
    yaw, rad) and the nearest lidar return ``d_m`` (m), as
    :meth:`usv_formation.core.tasks.LeaderTask.step` takes them from the world."""
    eta = s.eta[0]
    d = np.asarray(s.goal[0], dtype=float) - eta[:2]
    return {"d_goal": float(np.hypot(d[0], d[1])),
            "heading_error": float(wrap_angle(math.atan2(d[1], d[0]) - float(eta[2]))),
            "d_m": float(np.min(s.ranges[0]))}


def leader_transition(d_goal_prev: float, terms: dict, collided: bool, goal_radius: float, rp):
    """``(reward, success, terminated)`` of the leader's step into the observation ``terms``
    (:func:`leader_terms`): :func:`usv_formation.core.rewards.leader_reward` with the leader
    task's rules (success = within ``goal_radius`` and not collided; terminated on success or
    collision)."""
    from ..core.rewards import leader_reward  # noqa: PLC0415

    reached = terms["d_goal"] < goal_radius
    success = bool(reached and not collided)
    r, _ = leader_reward(d_goal_prev, terms["d_goal"], terms["heading_error"], terms["d_m"], bool(collided), success,
                         rp)
    return float(r), success, bool(reached or collided)


def stack_followers(parts: list[FollowerSenses]) -> FollowerSenses:
    """One world's followers, each with ``E = F = 1`` (as :mod:`usv_formation.ros.senses` builds
    them), as one batch ``E = 1``, ``F = len(parts)``."""
    p0 = parts[0]

    def cat(name):
        return np.concatenate([getattr(p, name) for p in parts], axis=1)

    return FollowerSenses(p0.t, cat("eta"), cat("nu"), cat("rudder"), cat("ranges"), p0.leader_eta, p0.leader_nu,
                          p0.range_max)


def forca_warm_up(fp, vp) -> None:
    """One F-ORCA call on made-up senses: the first real observation is not slowed by loading JIT code."""
    ctx = FollowerContext(np.array([10.0]), np.array([0.0]), 20.0, fp, vp, 0.5)
    z = np.zeros((1, 3))
    ranges = np.r_[20.0, np.full(N_BEAMS - 1, 60.0)][None, None]
    FORCAPolicy(ctx).act(FollowerSenses(np.zeros(1), np.array([[[-10.0, 0.0, 0.0]]]), z[None], np.zeros((1, 1)),
                                        ranges, z, z))


@dataclass
class Step:
    """One complete observation of one sim, in senses: its stamp (``key`` in integer ns;
    ``stamp`` is given back with the commands that answer it), the ``sim/status`` dict, the
    leader's senses (``E = 1``, the goal of ``leader/goal``), the followers' (``E = 1``, ``F``;
    None without followers) and ``formation/expected`` (F, 2) (None if not subscribed)."""

    key: int
    stamp: Any
    status: dict
    leader: LeaderSenses
    followers: FollowerSenses | None = None
    expected: np.ndarray | None = None


class SimRollout:
    """What the trainer knows of one sim (one namespace): its scenario and the rollout position."""

    def __init__(self, index: int, ns: str):
        self.index = index
        self.ns = ns
        self.scenario: Scenario | None = None
        self.vessels: list[str] = []
        self.forca: FORCAPolicy | None = None  # F-ORCA for all its followers (tie-break on)
        self.feature_cfg: FollowerFeatureConfig | None = None
        self.rows = 0  # rows in the current rollout
        self.pending: dict | None = None  # the last action, waiting for its reward
        self.held: tuple[Step, dict] | None = None  # an observation held while the buffer is full
        self.episode: int | None = None  # the sim's episode number being learned from
        self.skip_episode: int | None = None  # ended for the learner: ignore until the sim's next episode
        self.drive_out = False  # no reset service: drive the skipped episode to its end without learning
        self.start = 1.0
        self.state = None  # policy memory (torch)
        self.last_key: int | None = None
        self.last_cmds: dict[str, tuple[float, float]] | None = None
        self.ep_return = 0.0
        self.last_rx = time.monotonic()
        self.last_total = 0
        self.transitions = self.observations = self.commands = self.episodes = self.resets = self.dropped = 0

    @property
    def n_followers(self) -> int:
        return len(self.vessels) - 1


class RolloutIO(Protocol):
    """What :class:`TopicRollouts` needs from its node."""

    def publish(self, sim: SimRollout, stamp, cmds: dict) -> None:
        """Send one command ``(rudder rad, speed m/s)`` per vessel, stamped ``stamp``; counts ``sim.commands``."""

    def resend(self, sim: SimRollout, stamp, cmds: dict) -> None:
        """A repeated observation: publish ``cmds`` again if the first answer may not have arrived."""

    def request_reset(self, sim: SimRollout) -> bool:
        """Ask the sim to start its next episode; False: it has no reset service
        (a failure found later calls :meth:`TopicRollouts.reset_failed`)."""

    def checkpoint_saved(self, info: dict) -> None:
        """``info`` = ``{"path", "steps", "algorithm"}`` of the checkpoint just written."""

    def log(self, level: str, text: str, throttle: float = 0.0) -> None:
        """``level``: info, warning or error; ``throttle``: at most once per so many seconds."""


# ---------------------------------------------------------------------------------------------
# learners: the in-process trainers' model, optimiser and update(), with a buffer filled from topics
# ---------------------------------------------------------------------------------------------

class _Learner:
    """Common part: the rollout buffer, GAE, the update, episodes and saving (via the trainer)."""

    algorithm = ""
    state_key = ""

    def __init__(self, ro: "TopicRollouts"):
        self.ro = ro
        self.E = len(ro.sims)
        self.T = ro.cfg["rollout_steps"]
        self.rudder_limit = float(ro.vp.action_rudder_max)
        self.speed_limit = float(ro.vp.action_speed_max)
        self.trainer = None
        self.buf: dict | None = None

    def _split(self) -> tuple[int, int]:
        c = self.ro.cfg
        L = c["seq_len"] or _largest_divisor(self.T, 16)
        return L, c["minibatches"] or _largest_divisor(self.E * self.T // L, 4)

    def begin(self) -> None:
        self.buf = self.new_buffer()

    def write_row(self, sim: SimRollout, pending: dict, reward, done: bool) -> None:
        import torch  # noqa: PLC0415

        t, e, b = sim.rows, sim.index, self.buf
        for k in ("obs", "act", "logp", "val", "start", self.state_key):
            b[k][t, e] = pending[k]
        b["rew"][t, e] = torch.as_tensor(np.asarray(reward) * self.trainer.cfg.reward_scale, dtype=torch.float32)
        b["done"][t, e] = float(done)
        sim.rows += 1
        sim.transitions += 1

    def mark_last_done(self, sim: SimRollout) -> None:
        if sim.rows > 0:
            self.buf["done"][sim.rows - 1, sim.index] = 1.0

    def update(self) -> dict:
        import torch  # noqa: PLC0415

        from .ppo_losses import gae  # noqa: PLC0415

        with torch.no_grad():
            last_val = torch.stack([self.last_value(s) for s in self.ro.sims])
        cfg, buf = self.trainer.cfg, self.buf
        buf["adv"], buf["ret"] = gae(buf["rew"], buf["val"], buf["done"], last_val, cfg.gamma, cfg.gae_lambda)
        stats = self.trainer.update(buf)
        self.trainer.steps += self.T * self.E
        self.buf = self.new_buffer()
        return stats

    def add_episode(self, success: bool, collision: bool, ret: float, t: float) -> None:
        self.trainer.episodes.append({"success": bool(success), "collision": bool(collision), "return": float(ret),
                                      "time": float(t), "steps": self.trainer.steps + sum(s.rows for s in self.ro.sims)})

    def load_init(self, path: str) -> None:
        import torch  # noqa: PLC0415

        self.trainer.model.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))

    def follower_commands(self, sim: SimRollout, step: Step, stop: bool = False) -> dict:
        """The followers driven by F-ORCA (tie-break on), or stopped."""
        if sim.n_followers == 0:
            return {}
        cmd = np.zeros((sim.n_followers, 2)) if stop else sim.forca.act(step.followers)[0]
        return {v: (float(cmd[i, 0]), float(cmd[i, 1])) for i, v in enumerate(sim.vessels[1:])}


class LeaderLearner(_Learner):
    """G-PPO for the leader: :class:`GPPOTrainer`'s model and update; followers by a fixed controller."""

    algorithm = "gppo"
    state_key = "state"

    def __init__(self, ro: "TopicRollouts"):
        super().__init__(ro)
        import torch  # noqa: PLC0415

        from .gppo import GPPOConfig, GPPOTrainer  # noqa: PLC0415

        c = ro.cfg
        L, M = self._split()
        # the in-process trainer's own task (a placeholder here: one small arena per sim) is never stepped
        cfg = GPPOConfig(scenario="random_arena", n_dynamic_obstacles=1, n_envs=self.E, rollout_steps=self.T,
                         seq_len=L, minibatches=M, epochs=c["epochs"], total_steps=c["total_steps"], seed=c["seed"])
        _validate_split(cfg)
        self.trainer = GPPOTrainer(cfg)
        self.trainer.cfg = replace(cfg, scenario=ro.scenario_spec)
        self.rp = self.trainer.task.rp
        self.hidden = cfg.hidden
        self.torch = torch

    def new_buffer(self) -> dict:
        torch, T, E = self.torch, self.T, self.E
        buf = {k: torch.zeros((T, E) + s) for k, s in
               (("obs", (LEADER_OBS,)), ("act", (2,)), ("logp", ()), ("val", ()), ("rew", ()), ("done", ()),
                ("start", ()))}
        buf["state"] = torch.zeros(T, E, 2, self.hidden)
        return buf

    def init_state(self, sim: SimRollout) -> None:
        sim.state = self.trainer.model.initial_state(1)

    def features(self, sim: SimRollout, step: Step) -> dict:
        """Everything this step's senses say that the leader's learning needs."""
        return dict(leader_terms(step.leader), x=leader_features(step.leader, self.ro.cfg["goal_scale"])[0])

    def act(self, sim: SimRollout, step: Step, f: dict) -> tuple[dict, dict]:
        torch = self.torch
        x = torch.as_tensor(f["x"])[None]
        start = torch.tensor([sim.start])
        with torch.no_grad():
            state = sim.state
            dist, val, sim.state = self.trainer.model.step(x, state, start)
            a = dist.sample()
            logp = dist.log_prob(a).sum(-1)
        cmd = unit_to_command(a.clamp(-1.0, 1.0).numpy()[0], self.rudder_limit, self.speed_limit)
        cmds = {"leader": (float(cmd[0]), float(cmd[1]))}
        cmds.update(self.hold_followers(sim, step))
        pending = {"obs": x[0], "act": a[0], "logp": logp[0], "val": val[0], "start": float(sim.start),
                   "state": state[0], "d_goal": f["d_goal"]}
        return cmds, pending

    def hold_followers(self, sim: SimRollout, step: Step) -> dict:
        """The fixed follower controller (``follower_controller``)."""
        return self.follower_commands(sim, step, stop=self.ro.cfg["follower_controller"] == "stop")

    def reward(self, sim: SimRollout, pending: dict, step: Step, f: dict):
        """``(reward, terminal, episode_info, leader_arrived_but_sim_goes_on)``."""
        status = step.status
        collided = bool(collided_vessels(status, sim.vessels, self.ro.min_ranges(step), self.ro.fp.vessel_radius)[0])
        r, success, task_end = leader_transition(pending["d_goal"], f, collided, sim.scenario.goal_radius, self.rp)
        outcome = status.get("outcome", RUNNING)
        terminal = task_end or outcome != RUNNING
        return r, terminal, {"success": success, "collision": collided}, terminal and outcome == RUNNING

    def last_value(self, sim: SimRollout):
        torch = self.torch
        if sim.held is None:
            return torch.zeros(())
        f = sim.held[1]
        _, val, _ = self.trainer.model.step(torch.as_tensor(f["x"])[None], sim.state, torch.tensor([sim.start]))
        return val[0]


class FollowersLearner(_Learner):
    """(MHA-)MAPPO for the followers: :class:`MAPPOTrainer`'s model and update; the leader by G-PPO."""

    state_key = "h"

    def __init__(self, ro: "TopicRollouts"):
        super().__init__(ro)
        import torch  # noqa: PLC0415

        from ..policies.checkpoints import shipped_model  # noqa: PLC0415
        from ..policies.leaders import GPPOPolicy  # noqa: PLC0415
        from .mappo import MAPPOConfig, MAPPOTrainer  # noqa: PLC0415

        c = ro.cfg
        self.algorithm = c["algorithm"]
        sc = ro.sims[0].scenario
        self.N = sc.n_followers
        L, M = self._split()
        leader_model = c["leader_model"] or str(shipped_model("gppo_leader.pt"))
        cfg = MAPPOConfig(n_followers=self.N, layout=sc.layout, spacing=float(sc.spacing),
                          critic="mha" if self.algorithm == "mha_mappo" else "concat", leader="gppo",
                          leader_model=leader_model, scenario="random_arena", n_dynamic_obstacles=1, n_envs=self.E,
                          rollout_steps=self.T, seq_len=L, minibatches=M, epochs=c["epochs"],
                          total_steps=c["total_steps"], seed=c["seed"], pretrain_iterations=0)
        _validate_split(cfg)
        self.trainer = MAPPOTrainer(cfg)
        self.trainer.cfg = replace(cfg, scenario=ro.scenario_spec)
        self.rp = self.trainer.task.rp
        self.hidden = cfg.hidden
        self.torch = torch
        self.leaders = {}
        for s in ro.sims:
            s.feature_cfg = FollowerFeatureConfig(
                np.asarray(s.scenario.offsets_d, dtype=float), np.asarray(s.scenario.offsets_theta, dtype=float),
                float(s.scenario.spacing), float(self.rp.emergency_distance), ro.fp, float(ro.vp.action_speed_max),
                float(s.scenario.control_period), 0.5, float(ro.vp.rudder_max))
            ctx = LeaderContext(ro.fp, ro.vp, float(s.scenario.control_period), s.scenario)
            pol = self.leaders[s.index] = GPPOPolicy(ctx, 1, model=leader_model)
            if "goal_scale" not in pol.meta:
                pol.goal_scale = float(c["goal_scale"])

    def new_buffer(self) -> dict:
        torch, T, E, N, H = self.torch, self.T, self.E, self.N, self.hidden
        return {"obs": torch.zeros(T, E, N, FOLLOWER_OBS), "act": torch.zeros(T, E, N, 2), "logp": torch.zeros(T, E, N),
                "val": torch.zeros(T, E, N), "rew": torch.zeros(T, E, N), "done": torch.zeros(T, E),
                "start": torch.zeros(T, E), "h": torch.zeros(T, E, N, H)}

    def init_state(self, sim: SimRollout) -> None:
        sim.state = self.trainer.model.actor.initial_state(self.N)

    def features(self, sim: SimRollout, step: Step) -> dict:
        fs = step.followers
        x, orca = follower_features(fs, sim.feature_cfg)
        e = step.expected - fs.eta[0, :, :2]
        return {"x": x[0], "e_f": np.hypot(e[:, 0], e[:, 1]), "v_new": np.hypot(orca.v_new[0, :, 0], orca.v_new[0, :, 1]),
                "speed": np.hypot(fs.nu[0, :, 0], fs.nu[0, :, 1]), "d_m": fs.ranges[0].min(axis=-1)}

    def act(self, sim: SimRollout, step: Step, f: dict) -> tuple[dict, dict]:
        torch, N = self.torch, self.N
        x = torch.as_tensor(f["x"])
        start = torch.full((N,), float(sim.start))
        with torch.no_grad():
            h = sim.state
            dist, sim.state = self.trainer.model.actor.step(x, h, start)
            a = dist.sample()
            logp = dist.log_prob(a).sum(-1)
            val = self.trainer.model.critic(x[None])[0]
        cmd = unit_to_command(a.clamp(-1.0, 1.0).numpy(), self.rudder_limit, self.speed_limit)
        leader = self.leaders[sim.index]
        if sim.start > 0:
            leader.reset()
        lc = leader.act(step.leader)[0]
        cmds = {"leader": (float(lc[0]), float(lc[1]))}
        for i in range(N):
            cmds[sim.vessels[i + 1]] = (float(cmd[i, 0]), float(cmd[i, 1]))
        pending = {"obs": x, "act": a, "logp": logp, "val": val, "start": float(sim.start), "h": h}
        return cmds, pending

    def hold_followers(self, sim: SimRollout, step: Step) -> dict:
        return self.follower_commands(sim, step)

    def reward(self, sim: SimRollout, pending: dict, step: Step, f: dict):
        from ..core.rewards import follower_reward  # noqa: PLC0415

        status = step.status
        collided = collided_vessels(status, sim.vessels, self.ro.min_ranges(step), self.ro.fp.vessel_radius)[1:]
        r, _ = follower_reward(f["e_f"], f["v_new"], f["speed"], f["d_m"], collided, self.rp)
        outcome = status.get("outcome", RUNNING)
        return (np.asarray(r, dtype=float), outcome != RUNNING,
                {"success": outcome == "success", "collision": outcome == "collision"}, False)

    def last_value(self, sim: SimRollout):
        torch = self.torch
        if sim.held is None:
            return torch.zeros(self.N)
        return self.trainer.model.critic(torch.as_tensor(sim.held[1]["x"])[None])[0]


# ---------------------------------------------------------------------------------------------
# the rollouts of every sim: transitions, episodes, updates, checkpoints
# ---------------------------------------------------------------------------------------------

class TopicRollouts:
    """The trainer without its node (module docstring): ``cfg`` from :func:`check_config`,
    ``io`` the node (:class:`RolloutIO`), ``vp`` / ``fp`` vessel and formation parameters."""

    def __init__(self, cfg: dict, io: RolloutIO, vp, fp):
        self.cfg, self.io, self.vp, self.fp = cfg, io, vp, fp
        self.sims = [SimRollout(i, ns) for i, ns in enumerate(cfg["namespaces"])]
        self.scenario_spec = cfg["scenario"]
        self.learner: _Learner | None = None
        self.done = False
        self.exit_reason = ""
        self.exit_code = 0
        self.updates = 0
        self.saved_steps = 0  # nothing learned yet: nothing to save
        self.t0 = time.monotonic()
        self.last_wait_warn = time.monotonic()
        self.out: Path = cfg["out"]
        self.summary_path = self.out.with_suffix(".ros_summary.json")
        forca_warm_up(fp, vp)

    def describe(self, sim: SimRollout, sc: Scenario) -> list[str]:
        """Take the sim's scenario; returns the sources an observation of it joins."""
        algo = self.cfg["algorithm"]
        if algo != "gppo" and sc.n_followers < 2:
            raise TrainerConfigError(f"algorithm {algo!r} needs >= 2 followers; scenario {sc.name!r} of "
                                     f"{sim.ns} has {sc.n_followers}")
        sim.scenario = sc
        sim.vessels = ["leader"] + [f"follower_{i}" for i in range(1, sc.n_followers + 1)]
        if sc.n_followers:
            ctx = FollowerContext(np.asarray(sc.offsets_d, dtype=float), np.asarray(sc.offsets_theta, dtype=float),
                                  float(sc.spacing), self.fp, self.vp, float(sc.control_period), 0.5, sc)
            sim.forca = FORCAPolicy(ctx, 1, deadlock_bias_deg=DEADLOCK_BIAS_DEG)
        required = ["status", "goal"] + [f"{k}:{v}" for v in sim.vessels for k in ("odom", "scan")]
        return required + ([] if algo == "gppo" else ["expected"])

    def make_learner(self) -> None:
        import torch  # noqa: PLC0415

        torch.set_num_threads(1)  # batches of one observation; leave the cores to the sims and DDS
        algo = self.cfg["algorithm"]
        if algo != "gppo":
            ns = {s.scenario.n_followers for s in self.sims}
            if len(ns) > 1:
                raise TrainerConfigError(f"the sims have different numbers of followers {sorted(ns)}; {algo} trains "
                                         "one centralised critic over a fixed number")
        if not self.scenario_spec:
            self.scenario_spec = self.sims[0].scenario.name
        self.learner = LeaderLearner(self) if algo == "gppo" else FollowersLearner(self)
        if self.cfg["init"]:
            try:
                self.learner.load_init(self.cfg["init"])
            except Exception as exc:
                raise TrainerConfigError(f"parameter 'init' = {self.cfg['init']!r}: {exc}") from None
        for s in self.sims:
            self.learner.init_state(s)
            s.last_rx = time.monotonic()  # the wait for observations starts now
        self.learner.begin()
        self.last_wait_warn = time.monotonic()
        self.io.log("info", f"learner ready: {type(self.learner.trainer).__name__}, "
                            f"{sum(p.numel() for p in self.learner.trainer.model.parameters())} parameters")

    @staticmethod
    def min_ranges(step: Step) -> np.ndarray:
        """The nearest lidar return of every vessel, leader first."""
        mins = [float(np.min(step.leader.ranges[0]))]
        if step.followers is not None:
            mins += [float(m) for m in step.followers.ranges[0].min(axis=-1)]
        return np.array(mins)

    # ------------------------------------------------------------------ the rollout
    def observe(self, sim: SimRollout, step: Step) -> None:
        """A complete observation of ``sim`` (module docstring, "How a transition flows")."""
        if self.done or self.learner is None:
            return
        sim.last_rx = time.monotonic()
        status, key = step.status, step.key
        total = int(status.get("total_steps", 0))
        if sim.last_key is not None and key <= sim.last_key:
            if total + 1 < sim.last_total:  # the sim was restarted: its clock and step count began again
                self._restarted(sim)
            else:
                # a copy the sim published again while it waited for answers, or one that waited in a queue
                if key == sim.last_key and sim.last_cmds is None and sim.drive_out:
                    self._drive_out(sim, step)  # the reset failed: drive the ended episode out
                elif key == sim.last_key and sim.last_cmds is not None:
                    self.io.resend(sim, step.stamp, sim.last_cmds)
                return
        if sim.held is not None and sim.held[0].key == key:
            return
        sim.last_total = total
        ep = int(status.get("episode", 0))
        if sim.skip_episode is not None:
            if ep <= sim.skip_episode:
                if sim.drive_out:
                    self._drive_out(sim, step)
                return
            sim.skip_episode, sim.drive_out = None, False
        if sim.held is not None:
            return  # cannot happen in lockstep (nobody answered the held one); be safe
        sim.observations += 1
        learner = self.learner
        f = learner.features(sim, step)
        if sim.episode is not None and ep != sim.episode:  # a new episode without its predecessor's end
            if sim.pending is not None:
                sim.dropped += 1
                self.io.log("warning", f"{sim.ns}: episode {sim.episode} ended unseen; its last transition is "
                                       "dropped", 5.0)
            learner.mark_last_done(sim)
            sim.pending = None
            sim.episode = None
        if sim.episode is None:
            sim.episode, sim.start, sim.ep_return = ep, 1.0, 0.0
        pending, sim.pending = sim.pending, None
        if pending is not None:
            r, terminal, info, reset_needed = learner.reward(sim, pending, step, f)
            learner.write_row(sim, pending, r, terminal)
            sim.ep_return += float(np.mean(r))
            if terminal:
                sim.episodes += 1
                t = float(status.get("t", math.nan))
                learner.add_episode(info["success"], info["collision"], sim.ep_return, t)
                outcome = ("success" if info["success"] else "collision" if info["collision"] else
                           "collision of another vessel" if status.get("outcome") == "collision" else
                           status.get("outcome"))
                self.io.log("info", f"{sim.ns}: episode {ep} ended for the learner: {outcome} at t = {t:.1f} s, "
                                    f"return {sim.ep_return:.1f}")
                sim.episode, sim.skip_episode = None, ep
                sim.last_key, sim.last_cmds = key, None
                if reset_needed:
                    self._request_reset(sim, step)
                return
        if status.get("outcome", RUNNING) != RUNNING:  # an episode's last observation, nothing pending on it
            sim.episode, sim.skip_episode = None, ep
            sim.last_key, sim.last_cmds = key, None
            return
        if sim.rows >= learner.T:
            sim.held = (step, f)
            return
        self._act(sim, step, f)

    def _act(self, sim: SimRollout, step: Step, f: dict) -> None:
        cmds, sim.pending = self.learner.act(sim, step, f)
        sim.start = 0.0
        sim.last_key, sim.last_cmds = step.key, cmds
        self.io.publish(sim, step.stamp, cmds)

    def _restarted(self, sim: SimRollout) -> None:
        self.io.log("warning", f"{sim.ns}: the sim started again from the beginning (its stamps went back); "
                               "the transition in flight is dropped")
        if sim.pending is not None:
            sim.dropped += 1
        self.learner.mark_last_done(sim)
        sim.pending = None
        sim.episode = sim.skip_episode = None
        sim.drive_out = False
        sim.last_key = sim.last_cmds = None
        sim.held = None  # the sim no longer waits for it

    def _drive_out(self, sim: SimRollout, step: Step) -> None:
        """Driving out an episode the learner is done with: the leader still, the followers as usual."""
        sim.last_key, sim.last_cmds = step.key, {"leader": (0.0, 0.0), **self.learner.hold_followers(sim, step)}
        self.io.publish(sim, step.stamp, sim.last_cmds)

    def _request_reset(self, sim: SimRollout, step: Step) -> None:
        if self.io.request_reset(sim):
            sim.resets += 1
        else:
            self.io.log("warning", f"{sim.ns}: no reset service: the rest of the episode is driven with the leader "
                                   "held still, without learning", 10.0)
            sim.drive_out = True
            self._drive_out(sim, step)

    def reset_failed(self, sim: SimRollout, why: str) -> None:
        """The sim republishes the observation it waits on; that copy is then answered."""
        self.io.log("warning", f"{sim.ns}: reset failed ({why}); driving the episode out")
        sim.drive_out = True

    # ------------------------------------------------------------------ main-loop work
    def poll(self) -> None:
        """Update when every sim's buffer is full; save, summarise, answer the held observations."""
        if self.done or self.learner is None or not all(s.rows >= self.learner.T for s in self.sims):
            self._warn_waiting()
            return
        t_u = time.monotonic()
        stats = self.learner.update()
        self.updates += 1
        tr = self.learner.trainer
        rec = tr.recent()
        row = {"steps": tr.steps, "wall_s": time.monotonic() - self.t0, **rec, **stats,
               "update_s": time.monotonic() - t_u}
        tr.history.append(row)
        for s in self.sims:
            s.rows = 0
        total = self.cfg["total_steps"]
        self.io.log("info",
                    f"update {self.updates}: steps {tr.steps}" + (f"/{total}" if total else "")
                    + f", episodes {rec['episodes']}, success {rec['success_rate']:.2f}, return {rec['return']:.1f}, "
                    f"transitions {{{', '.join(f'{s.ns}: {s.transitions}' for s in self.sims)}}}, "
                    f"policy loss {stats['policy_loss']:.4f}, value loss {stats['value_loss']:.4f}, "
                    f"update {row['update_s']:.2f} s, wall {row['wall_s']:.1f} s")
        last = bool(total) and tr.steps >= total
        if last or self.updates % self.cfg["checkpoint_every"] == 0:
            self.save()
        self.write_summary()
        if last:
            self.finish("total_steps", 0)
            return
        for sim in self.sims:
            if sim.held is not None:
                (step, f), sim.held = sim.held, None
                self._act(sim, step, f)

    def _warn_waiting(self) -> None:
        now = time.monotonic()
        if now - self.last_wait_warn < WAIT_WARN_S:
            return
        self.last_wait_warn = now
        T = self.learner.T if self.learner is not None else 0
        slow = [f"{s.ns} ({s.rows}/{T} rows, last observation {now - s.last_rx:.0f} s ago)" for s in self.sims
                if s.scenario is None or (s.rows < T and now - s.last_rx > WAIT_WARN_S)]
        if slow:
            self.io.log("warning", f"waiting for {', '.join(slow)}: are the sims running in lockstep, with no "
                                   "other agents on these namespaces?")

    def save(self) -> None:
        if self.learner is None:
            return
        tr = self.learner.trainer
        if tr.steps == self.saved_steps:
            return
        rec = tr.recent()
        extra = {"ros": {"trainer": "trainer_node", "namespaces": self.cfg["namespaces"],
                         "scenario": self.scenario_spec, "algorithm": self.cfg["algorithm"],
                         "transitions": {s.ns: s.transitions for s in self.sims}},
                 "goal_scale": self.cfg["goal_scale"], "training_success_rate_last_200": rec["success_rate"],
                 "train_wall_s": time.monotonic() - self.t0}
        if self.cfg["algorithm"] == "gppo":
            extra["ros"]["follower_controller"] = self.cfg["follower_controller"]
        else:
            extra["ros"]["leader_model"] = tr.cfg.leader_model
        tr.save(self.out, extra)
        self.out.with_suffix(".history.json").write_text(json.dumps(tr.history, default=float))
        self.saved_steps = tr.steps
        self.io.checkpoint_saved({"path": str(self.out), "steps": tr.steps, "algorithm": self.cfg["algorithm"]})

    def summary(self) -> dict:
        tr = self.learner.trainer if self.learner is not None else None
        rec = tr.recent() if tr is not None else {"episodes": 0, "success_rate": math.nan}
        return {"algorithm": self.cfg["algorithm"], "namespaces": self.cfg["namespaces"],
                "scenario": self.scenario_spec, "rollout_steps": self.cfg["rollout_steps"],
                "steps": tr.steps if tr else 0, "updates": self.updates, "episodes": rec["episodes"],
                "success_rate": rec["success_rate"], "checkpoint": str(self.out),
                "saved_steps": self.saved_steps, "exit_reason": self.exit_reason,
                "wall_s": time.monotonic() - self.t0,
                "per_namespace": {s.ns: {"transitions": s.transitions, "observations": s.observations,
                                         "commands_sent": s.commands, "episodes": s.episodes, "resets": s.resets,
                                         "dropped_transitions": s.dropped} for s in self.sims}}

    def write_summary(self) -> None:
        tmp = self.summary_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.summary(), indent=2, default=float))
        os.replace(tmp, self.summary_path)

    def finish(self, reason: str, code: int = 0) -> None:
        self.done = True
        self.exit_reason = reason
        self.exit_code = code

    def close(self) -> None:
        """Save what was learned and write the summary."""
        if not self.exit_reason:
            self.exit_reason = "stopped"
        try:
            self.save()
        finally:
            if self.learner is not None or self.updates:
                self.write_summary()
