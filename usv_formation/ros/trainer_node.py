"""``trainer_node``: G-PPO / (MHA-)MAPPO training on rollouts collected over ROS 2 topics.

The same learners as the in-process trainers (:class:`usv_formation.learn.gppo.GPPOTrainer`,
:class:`usv_formation.learn.mappo.MAPPOTrainer`: their model, optimiser, ``update(buf)`` and
``save()``), fed by one or more ``sim_node`` worlds that run in lockstep, each in its own
namespace, on this machine or on others of the same DDS domain::

    sim_node --ros-args -r __ns:=/w1 -p scenario:=random_arena -p seed:=0
    sim_node --ros-args -r __ns:=/w2 -p scenario:=random_arena -p seed:=1000
    trainer_node --ros-args -p algorithm:=gppo -p "namespaces:=[/w1,/w2]" -p out:=runs/ros_gppo.pt

Centralised training: the trainer acts for *every* vessel of every sim. It answers each
observation of each world with one ``cmd`` per vessel (``header.stamp`` = the observation's
stamp), so each sim steps as soon as the trainer has answered (lockstep protocol,
``msg_docs/topics.md``). Run no ``leader_node``/``follower_node`` on those namespaces.

How a transition flows
----------------------
Per namespace the trainer subscribes ``sim/status``, ``leader/goal``, every vessel's ``odom``,
``scan`` and ``joint_states`` (and ``formation/expected`` for the followers' algorithms) and
joins them by stamp (:class:`usv_formation.ros.leader_node.ObservationMatcher`). A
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

``total_steps`` counts transitions summed over the sims, as the in-process ``steps`` does.

Who drives what
---------------
- ``algorithm:=gppo`` trains the leader on its 31 features
  (:func:`usv_formation.ros.observations.leader_observation_from_msgs`). The followers of each
  sim, not learned here, are driven by a fixed controller inside the trainer
  (``follower_controller``): ``forca`` (default), F-ORCA from each follower's own odometry,
  lidar and the leader's odometry (:func:`usv_formation.ros.follower_node.forca_from_senses`,
  with its 20 deg deadlock tie-break), or ``stop`` (rudder 0, speed 0). The leader task of the
  in-process trainer has no followers; in a sim they are no obstacle to the leader (the virtual
  leader is not a hull, and its lidar does not see them), so they do not change its task.
- ``algorithm:=mha_mappo`` / ``mappo`` train the followers' shared actor and centralised
  critic (attention or concatenation) on their 36 features
  (:func:`usv_formation.ros.observations.follower_observation_from_msgs`); the leader is driven
  by a trained G-PPO leader (``leader_model``, default the shipped ``gppo_leader.pt``),
  deterministic, its speed range scaled to [0, the scenario's ``cruise_speed``] and holding
  still (rudder 0, speed 0) once it has come within ``goal_radius`` of the goal, as
  :class:`usv_formation.policies.checkpoints.GPPOLeaderController` does in-process. No F-ORCA
  imitation pre-training is done here (``init`` can start from the weights of an in-process run).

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
episode starts at once; if the service is not there, it drives the rest of that episode with
the leader held still, recording nothing. Differences: (a) the lidar ranges travel as float32,
so ``d_m`` can differ from the engine's float64 by one float32 ulp (micrometres); (b) the sim
reports a collision of *any* vessel, not which one: a ``collided`` list in ``sim/status`` is
used if the sim gives one, otherwise the collision counts as the leader's when its own nearest
lidar return is within two vessel radii (the collision test is clearance < one radius, and a
24-beam scan sees the hit from within about one more), else as a follower's, which ends the
leader's episode like a time-out (done, no collision penalty), since the sim starts a new world.
Otherwise it is the same task: a sim's episode with seed s has the arena, goal and leader
dynamics of the in-process leader task's world with seed s (the followers are drawn after the
arena and do not touch the leader).

Followers (eqs. 18-23, :func:`usv_formation.core.rewards.follower_reward`, ``rewards.follower``):
the own formation error from ``formation/expected`` and the odometry (as the engine's), the
actual speed from the odometry's twist, ``d_m`` from the follower's scan (which includes the
other USVs; the engine's task measures d_m to obstacles only, a second difference), collision as above
(per follower: the ``collided`` list, else nearest return within two vessel radii), and an
episode ends when the sim's does (success = leader arrived and formation within ``max_error``,
collision of any vessel, time-out: the same rule as
:class:`usv_formation.core.tasks.FormationTask`). The difference: ORCA's v_new (the speed
reward's reference and two observation features) is computed from each follower's own lidar
returns, as :func:`forca_from_senses` does (plain ORCA, without its tie-break), treating returns
as static discs; in-process it comes from the engine's ORCA with the true neighbours, velocities
and polygons. With nothing in lidar range the two agree.

Checkpoints and outputs
-----------------------
``out`` (default ``ros_<algorithm>.pt``): the trainer's ``save()``: state_dict, JSON sidecar
(with a ``ros`` entry: namespaces, scenario, follower controller or leader model) and the
optimiser state, every ``checkpoint_every`` updates, at the end and on SIGINT/SIGTERM (if
anything was learned since the last save). After each save the trainer publishes
``trainer/checkpoint`` (std_msgs/String, transient local, JSON ``{"path", "steps",
"algorithm"}``), so that policy nodes can load it. ``<out>`` with suffix ``.ros_summary.json``
holds the progress: steps, updates, episodes and success rate, and per namespace the
transitions learned from, observations, commands sent, episodes, resets and dropped
transitions. ``record`` (a new directory): a rosbag2 MCAP bag of every message the trainer
received and sent (``trainer/checkpoint`` included), stamped with the wall-clock time of
receiving or sending (the sims' clocks are separate), closed on exit, SIGINT and SIGTERM.

Parameters (read once; a bad value exits with status 2 and a message naming the parameter
and the allowed values): ``algorithm`` (``gppo`` | ``mha_mappo`` | ``mappo``), ``namespaces``
(string array of the sims' namespaces, default ``['/']``), ``rollout_steps`` (64, rows per sim
per update), ``total_steps`` (0 = until stopped), ``seed`` (0: network init and sampling),
``out``, ``record``, ``checkpoint_every`` (10 updates), ``scenario`` (``''``: the one each sim
names in ``sim/status``; give it when the sims run a scenario file that is not here),
``seq_len`` and ``minibatches`` (0: automatic, the largest of at most 16 resp. 4 that divides
the rollout), ``epochs`` (4), ``follower_controller`` (``forca`` | ``stop``; gppo),
``leader_model`` (mappo; ``''``: shipped), ``init`` (initial weights, a state_dict of the same
algorithm), ``goal_scale`` (250 m, the leader features' distance scale).
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PoseArray, PoseStamped
from nav_msgs.msg import Odometry
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState, LaserScan
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ..core.guidance import SteeringParams, wrap_angle
from ..core.gym_env import unit_to_command
from ..core.params import ParameterError
from ..core.scenario import Scenario, load_scenario
from ..core.tasks import FOLLOWER_OBS, LEADER_OBS
from ..core.vessel import VesselParams
from ..core.world import FormationParams
from . import convert
from .leader_node import CMD_QOS, LATCHED_QOS, OBS_QOS, ObservationMatcher, declare, parse_status, stamp_key
from .shutdown import StopRequest, single_numba_thread

ALGORITHMS = ("gppo", "mha_mappo", "mappo")
FOLLOWER_CONTROLLERS = ("forca", "stop")
CHECKPOINT_TOPIC = "trainer/checkpoint"
CHECKPOINT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)
RUNNING = "running"
_NS_RE = re.compile(r"^/([A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*)?$")
_WAIT_WARN_S = 10.0
DEADLOCK_BIAS_DEG = 20.0  # F-ORCA's tie-break when the trainer drives followers (follower_node's default)
RESEND_AFTER_S = 3.0  # a repeated observation is answered again this long after the answer went out


class TrainerConfigError(ParameterError):
    """A start-up parameter is missing, of the wrong type, out of range or unusable."""


# ---------------------------------------------------------------------------------------------
# helpers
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


def _topic(prefix: str, name: str) -> str:
    return f"{prefix}/{name}"


def _collided_vessels(status: dict, vessels: list[str], min_ranges: np.ndarray, vessel_radius: float) -> np.ndarray:
    """Which vessels collided at this step (see the module docstring, difference (b))."""
    if status.get("outcome") != "collision":
        return np.zeros(len(vessels), dtype=bool)
    listed = status.get("collided")
    if isinstance(listed, (list, tuple)):
        return np.array([v in listed for v in vessels], dtype=bool)
    return np.asarray(min_ranges, dtype=float) < 2.0 * vessel_radius


def goal_xy(msg: PoseStamped) -> np.ndarray:
    return np.array([msg.pose.position.x, msg.pose.position.y], dtype=float)


def leader_terms(odom: Odometry, scan: LaserScan, goal) -> dict:
    """What the leader reward needs from one observation: goal distance ``d_goal`` (m), the
    heading error ``heading_error`` (bearing to the goal minus yaw, rad) and the nearest lidar
    return ``d_m`` (m), as :meth:`usv_formation.core.tasks.LeaderTask.step` takes them from the world."""
    eta, _ = convert.odom_to_state(odom)
    d = np.asarray(goal, dtype=float) - np.asarray(eta[:2], dtype=float)
    return {"d_goal": float(np.hypot(d[0], d[1])),
            "heading_error": float(wrap_angle(math.atan2(d[1], d[0]) - float(eta[2]))),
            "d_m": float(convert.scan_to_ranges(scan).min())}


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


class _Sim:
    """What the trainer knows of one sim (one namespace): topics, matching, the rollout position."""

    def __init__(self, index: int, ns: str):
        self.index = index
        self.ns = ns
        self.prefix = "" if ns == "/" else ns
        self.scenario: Scenario | None = None
        self.vessels: list[str] = []
        self.matcher: ObservationMatcher | None = None
        self.cmd_pubs: dict[str, Any] = {}
        self.cmd_topics: dict[str, str] = {}
        self.topics: dict[str, str] = {}  # matcher source -> topic
        self.reset_client = None
        self.reset_future = None
        self.joint_seen: set[str] = set()
        self.warned_no_joint = False
        # learning state
        self.rows = 0  # rows in the current rollout
        self.pending: dict | None = None  # the last action, waiting for its reward
        self.held: tuple[int, dict] | None = None  # an observation held while the buffer is full
        self.episode: int | None = None  # the sim's episode number being learned from
        self.skip_episode: int | None = None  # ended for the learner: ignore until the sim's next episode
        self.drive_out = False  # no reset service: drive the skipped episode to its end without learning
        self.start = 1.0
        self.state = None  # policy memory (torch)
        self.last_key: int | None = None
        self.last_cmds: dict[str, tuple[float, float]] | None = None
        self.ep_return = 0.0
        self.last_rx = time.monotonic()
        self.last_sent = 0.0
        self.sent_unmatched = True  # an answer may have gone out before the sim's subscription was matched
        self.last_total = 0
        self.last_status: dict = {}
        # counters
        self.transitions = 0
        self.observations = 0
        self.commands = 0
        self.episodes = 0
        self.resets = 0
        self.dropped = 0

    @property
    def n_followers(self) -> int:
        return len(self.vessels) - 1


# ---------------------------------------------------------------------------------------------
# learners: the in-process trainers' model, optimiser and update(), with a buffer filled from ROS
# ---------------------------------------------------------------------------------------------

class _Learner:
    """Common part: the rollout buffer, GAE, the update, episodes and saving (via the trainer)."""

    algorithm = ""

    def __init__(self, node: "TrainerNode"):
        self.node = node
        self.E = len(node.sims)
        self.T = node.cfg["rollout_steps"]
        self.vp, self.fp = node.vp, node.fp
        self.rudder_limit = float(self.vp.action_rudder_max)
        self.speed_limit = float(self.vp.action_speed_max)
        self.trainer = None
        self.buf: dict | None = None

    # subclasses: new_buffer(), act(sim, obs) -> (cmds, pending), reward(sim, pending, obs) -> (r, terminal, info),
    #             last_value(sim) -> tensor, init_state()
    def begin(self) -> None:
        self.buf = self.new_buffer()

    def write_row(self, sim: _Sim, pending: dict, reward, done: bool) -> None:
        import torch  # noqa: PLC0415

        t, e, b = sim.rows, sim.index, self.buf
        for k in ("obs", "act", "logp", "val", "start", self.state_key):
            b[k][t, e] = pending[k]
        b["rew"][t, e] = torch.as_tensor(np.asarray(reward) * self.trainer.cfg.reward_scale, dtype=torch.float32)
        b["done"][t, e] = float(done)
        sim.rows += 1
        sim.transitions += 1

    def mark_last_done(self, sim: _Sim) -> None:
        if sim.rows > 0:
            self.buf["done"][sim.rows - 1, sim.index] = 1.0

    def update(self) -> dict:
        import torch  # noqa: PLC0415

        from ..learn.ppo_losses import gae  # noqa: PLC0415

        with torch.no_grad():
            last_val = torch.stack([self.last_value(s) for s in self.node.sims])
        cfg = self.trainer.cfg
        buf = self.buf
        buf["adv"], buf["ret"] = gae(buf["rew"], buf["val"], buf["done"], last_val, cfg.gamma, cfg.gae_lambda)
        stats = self.trainer.update(buf)
        self.trainer.steps += self.T * self.E
        self.buf = self.new_buffer()
        return stats

    def add_episode(self, success: bool, collision: bool, ret: float, t: float) -> None:
        self.trainer.episodes.append({"success": bool(success), "collision": bool(collision), "return": float(ret),
                                      "time": float(t), "steps": self.trainer.steps + sum(s.rows for s in self.node.sims)})

    def save(self, path: Path, extra: dict) -> None:
        self.trainer.save(path, extra)

    def load_init(self, path: str) -> None:
        import torch  # noqa: PLC0415

        self.trainer.model.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))


class LeaderLearner(_Learner):
    """G-PPO for the leader: :class:`GPPOTrainer`'s model and update; followers by a fixed controller."""

    algorithm = "gppo"
    state_key = "state"

    def __init__(self, node: "TrainerNode"):
        super().__init__(node)
        import torch  # noqa: PLC0415

        from ..learn.gppo import GPPOConfig, GPPOTrainer  # noqa: PLC0415

        c = node.cfg
        L = c["seq_len"] or _largest_divisor(self.T, 16)
        M = c["minibatches"] or _largest_divisor(self.E * self.T // L, 4)
        # the in-process trainer's own task (a placeholder here: one small arena per sim) is never stepped
        cfg = GPPOConfig(scenario="random_arena", n_dynamic_obstacles=1, n_envs=self.E, rollout_steps=self.T,
                         seq_len=L, minibatches=M, epochs=c["epochs"], total_steps=c["total_steps"], seed=c["seed"])
        _validate_split(cfg)
        self.trainer = GPPOTrainer(cfg)
        self.trainer.cfg = replace(cfg, scenario=node.scenario_spec)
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

    def init_state(self, sim: _Sim) -> None:
        sim.state = self.trainer.model.initial_state(1)

    def features(self, sim: _Sim, obs: dict) -> dict:
        """Everything this step's messages say that the leader's learning needs."""
        goal = goal_xy(obs["goal"])
        return dict(leader_terms(obs["odom:leader"], obs["scan:leader"], goal), x=self.node.leader_features(obs, goal))

    def act(self, sim: _Sim, obs: dict, f: dict) -> tuple[dict, dict]:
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
        cmds.update(self.node.follower_commands(sim, obs))
        pending = {"obs": x[0], "act": a[0], "logp": logp[0], "val": val[0], "start": float(sim.start),
                   "state": state[0], "d_goal": f["d_goal"]}
        return cmds, pending

    def reward(self, sim: _Sim, pending: dict, obs: dict, f: dict, status: dict):
        """``(reward, terminal, episode_info or None, leader_arrived_but_sim_goes_on)``."""
        mins = self.node.min_ranges(sim, obs)
        collided = bool(_collided_vessels(status, sim.vessels, mins, self.fp.vessel_radius)[0])
        r, success, task_end = leader_transition(pending["d_goal"], f, collided, sim.scenario.goal_radius, self.rp)
        outcome = status.get("outcome", RUNNING)
        terminal = task_end or outcome != RUNNING
        return r, terminal, {"success": success, "collision": collided}, terminal and outcome == RUNNING

    def last_value(self, sim: _Sim):
        torch = self.torch
        if sim.held is None:
            return torch.zeros(())
        f = sim.held[2]
        _, val, _ = self.trainer.model.step(torch.as_tensor(f["x"])[None], sim.state, torch.tensor([sim.start]))
        return val[0]


class FollowersLearner(_Learner):
    """(MHA-)MAPPO for the followers: :class:`MAPPOTrainer`'s model and update; the leader by G-PPO."""

    state_key = "h"

    def __init__(self, node: "TrainerNode"):
        super().__init__(node)
        import torch  # noqa: PLC0415

        from ..learn.mappo import MAPPOConfig, MAPPOTrainer  # noqa: PLC0415
        from ..policies.checkpoints import GPPOLeaderNet, shipped_model  # noqa: PLC0415

        c = node.cfg
        self.algorithm = c["algorithm"]
        sc = node.sims[0].scenario
        self.N = sc.n_followers
        L = c["seq_len"] or _largest_divisor(self.T, 16)
        M = c["minibatches"] or _largest_divisor(self.E * self.T // L, 4)
        leader_model = c["leader_model"] or str(shipped_model("gppo_leader.pt"))
        cfg = MAPPOConfig(n_followers=self.N, layout=sc.layout, spacing=float(sc.spacing),
                          critic="mha" if self.algorithm == "mha_mappo" else "concat", leader="gppo",
                          leader_model=leader_model, scenario="random_arena", n_dynamic_obstacles=1, n_envs=self.E,
                          rollout_steps=self.T, seq_len=L, minibatches=M, epochs=c["epochs"],
                          total_steps=c["total_steps"], seed=c["seed"], pretrain_iterations=0)
        _validate_split(cfg)
        self.trainer = MAPPOTrainer(cfg)
        self.trainer.cfg = replace(cfg, scenario=node.scenario_spec)
        self.rp = self.trainer.task.rp
        self.hidden = cfg.hidden
        self.torch = torch
        self.leaders = {s.index: GPPOLeaderNet(leader_model, 1) for s in node.sims}
        self.goal_scale = float(self.leaders[0].meta.get("goal_scale", c["goal_scale"]))
        self.arrived = {s.index: False for s in node.sims}

    def new_buffer(self) -> dict:
        torch, T, E, N, H = self.torch, self.T, self.E, self.N, self.hidden
        return {"obs": torch.zeros(T, E, N, FOLLOWER_OBS), "act": torch.zeros(T, E, N, 2), "logp": torch.zeros(T, E, N),
                "val": torch.zeros(T, E, N), "rew": torch.zeros(T, E, N), "done": torch.zeros(T, E),
                "start": torch.zeros(T, E), "h": torch.zeros(T, E, N, H)}

    def init_state(self, sim: _Sim) -> None:
        sim.state = self.trainer.model.actor.initial_state(self.N)

    def features(self, sim: _Sim, obs: dict) -> dict:
        from .observations import follower_observation_from_msgs  # noqa: PLC0415

        sc = sim.scenario
        lead = obs["odom:leader"]
        expected = convert.expected_to_array(obs["expected"])
        xs, e_f, v_new, speed, d_m = [], [], [], [], []
        for i in range(1, len(sim.vessels)):
            v = sim.vessels[i]
            r = self.node.forca(sim, obs, i, bias_deg=0.0)
            vn = np.asarray(r["v_new"], dtype=float)
            odom, scan = obs[f"odom:{v}"], obs[f"scan:{v}"]
            xs.append(follower_observation_from_msgs(odom, scan, lead, expected[i - 1], float(sc.spacing),
                                                     self.node.rudder(sim, obs, v), vn, self.rp.emergency_distance))
            eta, nu = convert.odom_to_state(odom)
            e_f.append(math.hypot(expected[i - 1][0] - eta[0], expected[i - 1][1] - eta[1]))
            v_new.append(math.hypot(vn[0], vn[1]))
            speed.append(math.hypot(nu[0], nu[1]))
            d_m.append(float(convert.scan_to_ranges(scan).min()))
        goal = goal_xy(obs["goal"])
        le, _ = convert.odom_to_state(lead)
        return {"x": np.stack(xs), "e_f": np.array(e_f), "v_new": np.array(v_new), "speed": np.array(speed),
                "d_m": np.array(d_m), "goal": goal, "d_goal": float(np.hypot(*(goal - np.asarray(le[:2]))))}

    def leader_command(self, sim: _Sim, obs: dict, f: dict, new_episode: bool) -> tuple[float, float]:
        pol = self.leaders[sim.index]
        if new_episode:
            pol.reset()
            self.arrived[sim.index] = False
        self.arrived[sim.index] |= f["d_goal"] < sim.scenario.goal_radius
        x = self.node.leader_features(obs, f["goal"], self.goal_scale)
        a = pol.act_unit(x[None])[0]
        cmd = unit_to_command(a, self.rudder_limit, float(sim.scenario.cruise_speed))
        if self.arrived[sim.index]:
            return 0.0, 0.0
        return float(cmd[0]), float(cmd[1])

    def act(self, sim: _Sim, obs: dict, f: dict) -> tuple[dict, dict]:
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
        cmds = {"leader": self.leader_command(sim, obs, f, sim.start > 0)}
        for i in range(N):
            cmds[sim.vessels[i + 1]] = (float(cmd[i, 0]), float(cmd[i, 1]))
        pending = {"obs": x, "act": a, "logp": logp, "val": val, "start": float(sim.start), "h": h}
        return cmds, pending

    def reward(self, sim: _Sim, pending: dict, obs: dict, f: dict, status: dict):
        from ..core.rewards import follower_reward  # noqa: PLC0415

        mins = self.node.min_ranges(sim, obs)
        collided = _collided_vessels(status, sim.vessels, mins, self.fp.vessel_radius)[1:]
        r, _ = follower_reward(f["e_f"], f["v_new"], f["speed"], f["d_m"], collided, self.rp)
        outcome = status.get("outcome", RUNNING)
        return (np.asarray(r, dtype=float), outcome != RUNNING,
                {"success": outcome == "success", "collision": outcome == "collision"}, False)

    def last_value(self, sim: _Sim):
        torch = self.torch
        if sim.held is None:
            return torch.zeros(self.N)
        return self.trainer.model.critic(torch.as_tensor(sim.held[2]["x"])[None])[0]


def _validate_split(cfg) -> None:
    try:
        cfg.validate()
    except ValueError as exc:
        name = "seq_len" if "seq_len" in str(exc) else "minibatches"
        raise TrainerConfigError(f"parameter {name!r}: {exc}") from None


# ---------------------------------------------------------------------------------------------
# the node
# ---------------------------------------------------------------------------------------------

class TrainerNode(Node):
    def __init__(self, **kwargs):
        super().__init__("trainer_node", **kwargs)
        self.cfg = cfg = self._read_parameters()
        self.vp = VesselParams.from_file()
        self.fp = FormationParams.from_file()
        self.steering = SteeringParams.from_params(self.fp, self.vp)
        self.sims = [_Sim(i, ns) for i, ns in enumerate(cfg["namespaces"])]
        self.scenario_spec = cfg["scenario"]
        self.learner: _Learner | None = None
        self.done = False
        self.exit_reason = ""
        self.exit_code = 0
        self.updates = 0
        self.saved_steps = 0  # nothing learned yet: nothing to save
        self.t0 = time.monotonic()
        self.last_wait_warn = time.monotonic()
        self.out = cfg["out"]
        self.summary_path = self.out.with_suffix(".ros_summary.json")

        self.pub_ckpt = self.create_publisher(String, CHECKPOINT_TOPIC, CHECKPOINT_QOS)
        self.t_ckpt = self.pub_ckpt.topic_name
        self.recorder = None
        self._record_topics: dict[str, Any] = {}
        if cfg["_scenario"] is not None:
            for sim in self.sims:
                self._describe_sim(sim, cfg["_scenario"])
        self._forca_warm_up()
        if cfg["_scenario"] is not None:
            # the learner first (seconds of loading), then the topics: no backlog of observations at the start
            self._make_learner()
            for sim in self.sims:
                self._connect_sim(sim)
            self._open_recorder()
        for sim in self.sims:
            self.create_subscription(String, _topic(sim.prefix, "sim/status"),
                                     lambda m, s=sim: self._on_status(s, m), LATCHED_QOS)
        self.get_logger().info(
            f"trainer_node: {cfg['algorithm']} over {len(self.sims)} sim(s) {cfg['namespaces']}, rollout "
            f"{cfg['rollout_steps']} steps per sim, total_steps {cfg['total_steps'] or 'unlimited'}, seed {cfg['seed']}, "
            f"checkpoint {self.out}" + (f", recording to {cfg['record']}" if cfg["record"] else "")
            + ("" if cfg["_scenario"] is not None else "; waiting for each sim's sim/status to learn its scenario"))

    # ------------------------------------------------------------------ parameters
    def _read_parameters(self) -> dict:
        c: dict[str, Any] = {}
        try:
            c["algorithm"] = declare(self, "algorithm", "gppo", str, f"one of {list(ALGORITHMS)}")
            ns_value = self.declare_parameter(
                "namespaces", ["/"], _dyn("the sims' namespaces, a string array such as ['/w1', '/w2']")).value
            c["rollout_steps"] = declare(self, "rollout_steps", 64, int, "rows per sim per update")
            c["total_steps"] = declare(self, "total_steps", 0, int, "transitions summed over sims; 0 = until stopped")
            c["seed"] = declare(self, "seed", 0, int, "network initialisation and action sampling")
            c["out"] = declare(self, "out", "", str, "checkpoint path ('': ros_<algorithm>.pt)")
            c["record"] = declare(self, "record", "", str, "new directory for a rosbag2 MCAP bag; '' = off")
            c["checkpoint_every"] = declare(self, "checkpoint_every", 10, int, "updates between checkpoints")
            c["scenario"] = declare(self, "scenario", "", str, "scenario name or file; '' = the one sim/status names")
            c["seq_len"] = declare(self, "seq_len", 0, int, "GRU training chunk; 0 = automatic")
            c["minibatches"] = declare(self, "minibatches", 0, int, "minibatches per epoch; 0 = automatic")
            c["epochs"] = declare(self, "epochs", 4, int, "PPO epochs per update")
            c["follower_controller"] = declare(self, "follower_controller", "forca", str,
                                               f"gppo: followers driven by one of {list(FOLLOWER_CONTROLLERS)}")
            c["leader_model"] = declare(self, "leader_model", "", str, "mappo: G-PPO leader checkpoint ('': shipped)")
            c["init"] = declare(self, "init", "", str, "initial weights (state_dict of the same algorithm)")
            c["goal_scale"] = declare(self, "goal_scale", 250.0, float, "m; the leader features' goal distance scale")
        except ParameterException as exc:
            raise TrainerConfigError(f"{exc}") from None
        if c["algorithm"] not in ALGORITHMS:
            raise TrainerConfigError(f"parameter 'algorithm' = {c['algorithm']!r} is not one of {list(ALGORITHMS)}")
        c["namespaces"] = normalise_namespaces(ns_value)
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
            p = Path(c["record"]).expanduser()
            if p.exists():
                raise TrainerConfigError(f"parameter 'record' = {c['record']!r}: the directory exists already; a "
                                         "recording never overwrites, give a new directory")
            if not p.parent.is_dir():
                raise TrainerConfigError(f"parameter 'record' = {c['record']!r}: parent directory {str(p.parent)!r} "
                                         "does not exist")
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

    # ------------------------------------------------------------------ set-up per sim
    def _describe_sim(self, sim: _Sim, sc: Scenario) -> None:
        algo = self.cfg["algorithm"]
        if algo != "gppo" and sc.n_followers < 2:
            raise TrainerConfigError(f"algorithm {algo!r} needs >= 2 followers; scenario {sc.name!r} of "
                                     f"{sim.ns} has {sc.n_followers}")
        sim.scenario = sc
        sim.vessels = convert.vessel_names(sc.n_followers)
        required = ["status", "goal"] + [f"{k}:{v}" for v in sim.vessels for k in ("odom", "scan")]
        if algo != "gppo":
            required.append("expected")
        sim.matcher = ObservationMatcher(required)

    def _connect_sim(self, sim: _Sim) -> None:
        """Subscriptions, command publishers and the reset client of one sim."""
        p, sc = sim.prefix, sim.scenario
        self._record_topics[_topic(p, "sim/status")] = String
        self._record_topics[_topic(p, "leader/goal")] = PoseStamped
        sim.topics.update({"goal": _topic(p, "leader/goal"), "expected": _topic(p, "formation/expected")})
        self.create_subscription(PoseStamped, _topic(p, "leader/goal"),
                                 lambda m, s=sim: self._on_msg(s, "goal", m, stamp_key(m.header.stamp)), LATCHED_QOS)
        if sc.n_followers:
            self._record_topics[_topic(p, "formation/expected")] = PoseArray
            self.create_subscription(PoseArray, _topic(p, "formation/expected"),
                                     lambda m, s=sim: self._on_msg(s, "expected", m, stamp_key(m.header.stamp)),
                                     OBS_QOS)
        for v in sim.vessels:
            for kind, mtype in (("odom", Odometry), ("scan", LaserScan), ("joint_states", JointState)):
                topic = _topic(p, f"{v}/{kind}")
                src = f"{'joint' if kind == 'joint_states' else kind}:{v}"
                self._record_topics[topic] = mtype
                sim.topics[src] = topic
                self.create_subscription(mtype, topic, lambda m, s=sim, src=src: self._on_msg(
                    s, src, m, stamp_key(m.header.stamp)), OBS_QOS)
            topic = _topic(p, f"{v}/cmd")
            sim.cmd_pubs[v] = self.create_publisher(JointState, topic, CMD_QOS)
            sim.cmd_topics[v] = sim.cmd_pubs[v].topic_name
            self._record_topics[sim.cmd_topics[v]] = JointState
        sim.reset_client = self.create_client(Trigger, _topic(p, "reset"))
        self.get_logger().info(f"{sim.ns}: scenario {sc.name!r}, vessels {sim.vessels}")

    def _open_recorder(self) -> None:
        if not self.cfg["record"]:
            return
        from .bag_writer import BagRecorder  # noqa: PLC0415 - rosbags only when recording

        topics = dict(self._record_topics)
        topics[self.t_ckpt] = String
        latched = [t for t in topics if t.endswith("/sim/status") or t.endswith("/leader/goal") or t == self.t_ckpt]
        try:
            self.recorder = BagRecorder(Path(self.cfg["record"]).expanduser(), topics, latched=latched)
        except Exception as exc:
            raise TrainerConfigError(f"parameter 'record' = {self.cfg['record']!r}: {exc}") from None

    def _make_learner(self) -> None:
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
        self.get_logger().info(f"learner ready: {type(self.learner.trainer).__name__}, "
                               f"{sum(p.numel() for p in self.learner.trainer.model.parameters())} parameters")

    def _forca_warm_up(self) -> None:
        """One F-ORCA call on made-up senses: the first real observation is not slowed by loading JIT code."""
        from .follower_node import forca_from_senses  # noqa: PLC0415

        z = np.zeros(3)
        n = convert.N_BEAMS
        forca_from_senses(np.array([-10.0, 0.0, 0.0]), z, np.r_[20.0, np.full(n - 1, 60.0)],
                          np.arange(n) * convert.ANGLE_INCREMENT, 60.0, z, z, 10.0, 0.0, self.fp, self.steering, 0.5,
                          deadlock_bias_deg=20.0)

    # ------------------------------------------------------------------ message helpers (used by learners)
    def rudder(self, sim: _Sim, obs: dict, vessel: str) -> float:
        m = obs.get(f"joint:{vessel}")
        if m is None:
            if not sim.warned_no_joint:
                sim.warned_no_joint = True
                self.get_logger().warning(f"{sim.ns}: no {vessel}/joint_states for this observation: the rudder "
                                          "feature reads 0 until the sim publishes it")
            return 0.0
        try:
            return float(convert.rudder_from_joint_state(m))
        except ValueError as exc:
            self.get_logger().warning(f"{sim.ns}: {vessel}/joint_states: {exc}; rudder read as 0",
                                      throttle_duration_sec=5.0)
            return 0.0

    def leader_features(self, obs: dict, goal_xy, goal_scale: float | None = None) -> np.ndarray:
        from .observations import leader_observation_from_msgs  # noqa: PLC0415

        sim = obs["_sim"]
        return leader_observation_from_msgs(obs["odom:leader"], obs["scan:leader"], goal_xy,
                                            self.rudder(sim, obs, "leader"),
                                            self.cfg["goal_scale"] if goal_scale is None else goal_scale)

    def min_ranges(self, sim: _Sim, obs: dict) -> np.ndarray:
        return np.array([float(convert.scan_to_ranges(obs[f"scan:{v}"]).min()) for v in sim.vessels])

    def forca(self, sim: _Sim, obs: dict, i: int, bias_deg: float = DEADLOCK_BIAS_DEG) -> dict:
        """F-ORCA of follower ``i`` from its senses (cached per observation): ``bias_deg`` 20 as
        ``follower_node`` drives; 0 (plain ORCA, nearer the engine's v_new) for features and rewards."""
        from .follower_node import forca_from_senses  # noqa: PLC0415

        cache = obs.setdefault("_forca", {})
        if (i, bias_deg) not in cache:
            v = sim.vessels[i]
            eta, nu = convert.odom_to_state(obs[f"odom:{v}"])
            l_eta, l_nu = convert.odom_to_state(obs["odom:leader"])
            scan = obs[f"scan:{v}"]
            ranges = convert.scan_to_ranges(scan)
            angles = float(scan.angle_min) + float(scan.angle_increment) * np.arange(len(ranges))
            sc = sim.scenario
            cache[(i, bias_deg)] = forca_from_senses(
                eta, nu, ranges, angles, float(scan.range_max), l_eta, l_nu, float(sc.offsets_d[i - 1]),
                float(sc.offsets_theta[i - 1]), self.fp, self.steering, float(sc.control_period),
                deadlock_bias_deg=bias_deg)
        return cache[(i, bias_deg)]

    def follower_commands(self, sim: _Sim, obs: dict) -> dict:
        """The fixed follower controller of algorithm gppo."""
        out = {}
        for i in range(1, len(sim.vessels)):
            if self.cfg["follower_controller"] == "stop":
                out[sim.vessels[i]] = (0.0, 0.0)
            else:
                r = self.forca(sim, obs, i)
                out[sim.vessels[i]] = (r["rudder"], r["speed"])
        return out

    def _hold_commands(self, sim: _Sim, obs: dict) -> dict:
        """Driving out an episode the learner is done with: the leader still, the followers as usual."""
        cmds = {"leader": (0.0, 0.0)}
        if isinstance(self.learner, LeaderLearner):
            cmds.update(self.follower_commands(sim, obs))
        else:
            for i in range(1, len(sim.vessels)):
                r = self.forca(sim, obs, i)
                cmds[sim.vessels[i]] = (r["rudder"], r["speed"])
        return cmds

    # ------------------------------------------------------------------ callbacks
    def _record(self, topic: str, msg) -> None:
        rec = self.recorder
        if rec is not None and topic in rec.topics:
            rec.write(topic, serialize_message(msg), time.time_ns())

    def _on_status(self, sim: _Sim, msg: String) -> None:
        if self.done:
            return
        self._record(_topic(sim.prefix, "sim/status"), msg)
        parsed = parse_status(msg)
        if parsed is None:
            return
        key, info = parsed
        sim.last_status = info
        if sim.scenario is None:
            name = info.get("scenario")
            try:
                sc = load_scenario(name)
            except Exception as exc:
                self.get_logger().error(f"{sim.ns}: cannot load the scenario {name!r} that sim/status names ({exc}); "
                                        "give parameter 'scenario'")
                self._finish("bad scenario", 1)
                return
            try:
                self._describe_sim(sim, sc)
                self._connect_sim(sim)
                if all(s.scenario is not None for s in self.sims):
                    self._make_learner()
                    self._open_recorder()
            except Exception as exc:
                self.get_logger().error(f"cannot train on the sims' scenario: {exc}")
                self._finish("bad scenario", 1)
                return
        self._add(sim, "status", key, info)

    def _on_msg(self, sim: _Sim, source: str, msg, key: int) -> None:
        if self.done:
            return
        if self.recorder is not None:
            self._record(sim.topics[source], msg)
        if source.startswith("joint:") and source not in sim.joint_seen:
            sim.joint_seen.add(source)
            sim.matcher.require(source)
        self._add(sim, source, key, msg)

    def _add(self, sim: _Sim, source: str, key: int, msg) -> None:
        if sim.matcher is None:
            return
        done = sim.matcher.add(source, key, msg)
        if done is not None and self.learner is not None:
            sim.last_rx = time.monotonic()
            self._on_observation(sim, *done)

    def _publish(self, sim: _Sim, stamp, cmds: dict) -> None:
        if sim.sent_unmatched:  # until every command publisher has met the sim's subscriber
            sim.sent_unmatched = any(sim.cmd_pubs[v].get_subscription_count() == 0 for v in cmds)
        for v, (rudder, speed) in cmds.items():
            m = convert.cmd_msg(stamp, rudder, speed)
            sim.cmd_pubs[v].publish(m)
            self._record(sim.cmd_topics[v], m)
            sim.commands += 1
        sim.last_sent = time.monotonic()

    # ------------------------------------------------------------------ the rollout
    def _on_observation(self, sim: _Sim, key: int, msgs: dict) -> None:
        status = msgs["status"]
        stamp = msgs["odom:leader"].header.stamp
        total = int(status.get("total_steps", 0))
        if sim.last_key is not None and key <= sim.last_key:
            if total + 1 < sim.last_total:  # the sim was restarted: its clock and step count began again
                self._restarted(sim)
            else:
                # a copy the sim published again while it waited for answers, or one that waited in a
                # queue: answered again only if the answer may not have reached the sim (a command
                # publisher had no subscriber yet, or long ago), else the sim would count it stale
                if key == sim.last_key and sim.last_cmds is None and sim.drive_out:
                    self._drive_out(sim, key, msgs)  # the reset failed: drive the ended episode out
                elif key == sim.last_key and sim.last_cmds is not None and (
                        sim.sent_unmatched or time.monotonic() - sim.last_sent >= RESEND_AFTER_S):
                    self._publish(sim, stamp, sim.last_cmds)
                return
        if sim.held is not None and sim.held[0] == key:
            return
        sim.last_total = total
        ep = int(status.get("episode", 0))
        if sim.skip_episode is not None:
            if ep <= sim.skip_episode:
                if sim.drive_out:
                    self._drive_out(sim, key, msgs)
                return
            sim.skip_episode, sim.drive_out = None, False
        if sim.held is not None:
            return  # cannot happen in lockstep (nobody answered the held one); be safe
        sim.observations += 1
        obs = dict(msgs, _sim=sim)
        learner = self.learner
        f = learner.features(sim, obs)
        if sim.episode is not None and ep != sim.episode:  # a new episode without its predecessor's end
            if sim.pending is not None:
                sim.dropped += 1
                self.get_logger().warning(f"{sim.ns}: episode {sim.episode} ended unseen; its last transition is "
                                          "dropped", throttle_duration_sec=5.0)
            learner.mark_last_done(sim)
            sim.pending = None
            sim.episode = None
        if sim.episode is None:
            sim.episode = ep
            sim.start = 1.0
            sim.ep_return = 0.0
        pending = sim.pending
        sim.pending = None
        if pending is not None:
            r, terminal, info, reset_needed = learner.reward(sim, pending, obs, f, status)
            learner.write_row(sim, pending, r, terminal)
            sim.ep_return += float(np.mean(r))
            if terminal:
                sim.episodes += 1
                learner.add_episode(info["success"], info["collision"], sim.ep_return, float(status.get("t", math.nan)))
                outcome = ("success" if info["success"] else "collision" if info["collision"] else
                           "collision of another vessel" if status.get("outcome") == "collision" else
                           status.get("outcome"))
                self.get_logger().info(f"{sim.ns}: episode {ep} ended for the learner: {outcome} at t = "
                                       f"{status.get('t', math.nan):.1f} s, return {sim.ep_return:.1f}")
                sim.episode = None
                sim.skip_episode = ep
                sim.last_key, sim.last_cmds = key, None
                if reset_needed:
                    self._request_reset(sim, key, msgs)
                return
        if status.get("outcome", RUNNING) != RUNNING:  # an episode's last observation, nothing pending on it
            sim.episode, sim.skip_episode = None, ep
            sim.last_key, sim.last_cmds = key, None
            return
        if sim.rows >= learner.T:
            sim.held = (key, msgs, f)
            return
        cmds, sim.pending = learner.act(sim, obs, f)
        sim.start = 0.0
        sim.last_key, sim.last_cmds = key, cmds
        self._publish(sim, stamp, cmds)

    def _restarted(self, sim: _Sim) -> None:
        self.get_logger().warning(f"{sim.ns}: the sim started again from the beginning (its stamps went back); "
                                  "the transition in flight is dropped")
        if sim.pending is not None:
            sim.dropped += 1
        self.learner.mark_last_done(sim)
        sim.pending = None
        sim.episode = sim.skip_episode = None
        sim.drive_out = False
        sim.last_key = sim.last_cmds = None
        sim.held = None  # the sim no longer waits for it

    def _drive_out(self, sim: _Sim, key: int, msgs: dict) -> None:
        sim.last_key, sim.last_cmds = key, self._hold_commands(sim, dict(msgs, _sim=sim))
        self._publish(sim, msgs["odom:leader"].header.stamp, sim.last_cmds)

    def _request_reset(self, sim: _Sim, key: int, msgs: dict) -> None:
        if sim.reset_client.service_is_ready():
            sim.resets += 1
            sim.reset_future = sim.reset_client.call_async(Trigger.Request())
            sim.reset_future.add_done_callback(lambda fut, s=sim: self._on_reset_done(s, fut))
        else:
            self.get_logger().warning(f"{sim.ns}: no reset service: the rest of the episode is driven with the leader "
                                      "held still, without learning", throttle_duration_sec=10.0)
            sim.drive_out = True
            self._drive_out(sim, key, msgs)

    def _on_reset_done(self, sim: _Sim, fut) -> None:
        ok = False
        try:
            res = fut.result()
            ok = bool(res.success)
            why = res.message
        except Exception as exc:  # pragma: no cover - service gone
            why = str(exc)
        if not ok:  # the sim republishes the observation it waits on; that copy is then answered
            self.get_logger().warning(f"{sim.ns}: reset failed ({why}); driving the episode out")
            sim.drive_out = True

    def _held_act(self) -> None:
        for sim in self.sims:
            if sim.held is None:
                continue
            key, msgs, f = sim.held
            sim.held = None
            obs = dict(msgs, _sim=sim)
            cmds, sim.pending = self.learner.act(sim, obs, f)
            sim.start = 0.0
            sim.last_key, sim.last_cmds = key, cmds
            self._publish(sim, msgs["odom:leader"].header.stamp, cmds)

    # ------------------------------------------------------------------ main-loop work
    def poll(self) -> None:
        if self.done or self.learner is None:
            self._warn_waiting()
            return
        T = self.learner.T
        if not all(s.rows >= T for s in self.sims):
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
        self.get_logger().info(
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
            self._finish("total_steps", 0)
            return
        self._held_act()

    def _warn_waiting(self) -> None:
        now = time.monotonic()
        if now - self.last_wait_warn < _WAIT_WARN_S:
            return
        self.last_wait_warn = now
        T = self.learner.T if self.learner is not None else 0
        slow = [f"{s.ns} ({s.rows}/{T} rows, last observation {now - s.last_rx:.0f} s ago)" for s in self.sims
                if s.scenario is None or (s.rows < T and now - s.last_rx > _WAIT_WARN_S)]
        if slow:
            self.get_logger().warning(f"waiting for {', '.join(slow)}: are the sims running in lockstep, with no "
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
            extra["ros"]["leader_model"] = self.learner.trainer.cfg.leader_model
        self.learner.save(self.out, extra)
        self.out.with_suffix(".history.json").write_text(json.dumps(tr.history, default=float))
        self.saved_steps = tr.steps
        m = String(data=json.dumps({"path": str(self.out), "steps": tr.steps, "algorithm": self.cfg["algorithm"]}))
        self.pub_ckpt.publish(m)
        self._record(self.t_ckpt, m)
        self.get_logger().info(f"checkpoint saved: {self.out} ({tr.steps} steps); published on {self.t_ckpt}")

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

    def _finish(self, reason: str, code: int = 0) -> None:
        self.done = True
        self.exit_reason = reason
        self.exit_code = code

    def close(self) -> None:
        """Save what was learned, write the summary, close the recording (idempotent)."""
        if not self.exit_reason:
            self.exit_reason = "stopped"
        try:
            self.save()
        finally:
            if self.learner is not None or self.updates:
                self.write_summary()
            try:
                self.pub_ckpt.wait_for_all_acked(Duration(seconds=1.0))
            except Exception:  # pragma: no cover - best effort
                pass
            if self.recorder is not None:
                self.recorder.close()
                self.get_logger().info(f"recording closed: {self.recorder.path} "
                                       f"({sum(self.recorder.counts.values())} messages)")
                self.recorder = None


def _dyn(text: str):
    from rcl_interfaces.msg import ParameterDescriptor  # noqa: PLC0415

    return ParameterDescriptor(description=text, dynamic_typing=True, read_only=True)


_stop = StopRequest()


def main(args=None) -> int:
    """Console script ``trainer_node``; returns the exit status (0 clean, 2 bad parameters)."""
    single_numba_thread()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    old = _stop.install()
    node = None
    code = 0
    try:
        node = TrainerNode()
        _stop.guard = node.create_guard_condition(lambda: None)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not node.done and not _stop.requested and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
            node.poll()
        if _stop.requested and not node.exit_reason:
            node.exit_reason = "signal"
        code = node.exit_code
    except ParameterError as exc:
        print(f"trainer_node: error: {exc}", file=sys.stderr, flush=True)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        _stop.guard = None
        if node is not None:
            try:
                node.close()
            finally:
                node.destroy_node()
        rclpy.try_shutdown()
        _stop.restore(old)
    return code


if __name__ == "__main__":
    sys.exit(main())
