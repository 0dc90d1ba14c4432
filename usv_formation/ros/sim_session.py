"""One simulated world served over topics: the ROS-free half of ``sim_node``.

:class:`SimSession` holds the :class:`usv_formation.core.world.World` (``n_envs = 1``), the
parameter table and its checks, the lockstep / realtime bookkeeping of answers, misses, dead
agents and fallback commands, the outcome check, the sequence of episodes and the
``sim/status`` dict and the ``sim/episode`` announcement. :mod:`usv_formation.ros.sim_node`
declares the parameters, owns the
publishers, subscriptions, timers and the ``reset`` service, builds the messages
(:mod:`usv_formation.ros.convert`) and records; it hands each command to :meth:`SimSession.command`
and each timer event to :meth:`~SimSession.timeout`, :meth:`~SimSession.poll` or
:meth:`~SimSession.tick`, and the session calls back through its ``io`` (:class:`SimIO`) to
publish, re-arm or stop the timers and log. Nothing here imports rclpy or a message package.

Modes
-----
``lockstep`` (default): the node publishes the observation of step k stamped with the sim
time t_k and advances when every *active* agent has answered with ``header.stamp == t_k``,
or when ``lockstep_timeout_s`` has passed since the observation went out. At the timeout each
agent that did not answer gets a miss and ``dead_agent_policy`` supplies its command
(``hold``: its last valid command, zero before the first one; ``stop``: rudder 0, speed 0).
An agent that missed ``dead_after_misses`` steps in a row is *dead*: it is no longer waited
for (a killed follower does not stall the run), its command comes from the policy, and its
misses keep counting; its first answer to a current observation makes it active again. If at
the timeout no agent at all has answered, the world does not advance (nobody is driving);
the current observation is published again, so an agent that started late gets it (and every
:data:`REPUBLISH_S` while nobody has answered). At the run's very first observation the node
also waits (republishing, counting no misses) for up to ``dead_after_misses`` timeouts while
only some agents have answered, so that agents started together with the node, whose
discovery takes a moment, all drive from step 0. A command stamped other than t_k is stale:
ignored and counted (answers to the last observation of an episode that has ended are dropped
silently). A malformed command with the right stamp counts as an answer whose command comes
from the policy.

Paced lockstep (``max_rate_hz`` > 0): the same, except that a step whose answers are all in waits
for the node's pace timer (:meth:`SimSession.pace`, every ``1 / max_rate_hz`` s), so the run goes
no faster than ``max_rate_hz`` steps a second. Unlike ``realtime`` nobody misses a step for being
a little late (only after ``lockstep_timeout_s``), so a paced run ends as the in-process run does.

``realtime``: a timer at ``rate_hz`` advances one control period per tick with each vessel's
latest valid command, so the sim runs ``rate_hz * control_period`` times faster than real
time (10 Hz x 0.5 s = 5x). A command older than the vessel's previous one is stale. A vessel
that sent nothing for ``dead_after_misses`` ticks gets its command from ``dead_agent_policy``.
The clock starts when every vessel has sent its first command, or ``start_wait_s`` of wall
time after the session started, whichever comes first: until then the ticks republish the
first observation (not recorded again) and count no misses, so that agents started together
with the node drive from step 0 even when their start-up (imports, discovery) takes longer
than the sim's. With nobody answering the world moves on after ``start_wait_s``.

Commands: rudder (rad) and speed (m/s) are clamped to the action space (+-20 deg,
[0, 5] m/s) with a warning naming the vessel and the value; NaN/inf, wrong, missing or
repeated joint names and short arrays are rejected (the parser raises ``ValueError``) with a
warning. Warnings are rate limited per vessel and kind. The engine never sees a non-finite
command.

Time and episodes
-----------------
Each episode is announced once, before its first observation goes out:
:meth:`SimSession.episode_info` (episode number, seed, scenario, the stamp of its first
observation) is handed to ``io.announce_episode``, which ``sim_node`` publishes latched on
``sim/episode`` and lets every subscriber acknowledge before the observation follows; the
policy nodes learn episode boundaries from it instead of reading the per-step status.

Sim time is continuous over episodes: ``/clock`` and the stamps keep increasing after a
reset (the new episode starts one control period after the last observation), while the
status also reports the episode time ``t``. Episodes end like those of
:class:`usv_formation.core.tasks.FormationTask`: ``collision`` (any vessel), ``success`` (the
leader has reached its goal and every follower is within ``max_error`` of its expected
position; in a scenario whose leader holds station and that sets ``formation.park_error``, every
follower within that of its place and below ``park_speed``: parked) or ``timeout`` (the scenario's duration). Then the session finishes if
``stop_at_episode_end`` is set, else starts the next episode with the next seed, as the
``reset`` service does; ``max_steps`` > 0 finishes it after that many steps in all. Episode
``n`` (counting from 1) uses seed ``seed + n - 1`` and is exactly
``World(scenario, seed=seed + n - 1)`` reset with ``seeds=[seed + n - 1]`` (the episode's own
generator, as ``usv-formation evaluate --seed S`` draws its episode S).
"""

from __future__ import annotations

import math
import time
from typing import Callable, Protocol

import numpy as np

from ..core import formation as fm
from ..core.disturbance import DisturbanceParams
from ..core.rewards import load_reward_params
from ..core.params import check_new_directory
from ..core.scenario import Scenario, load_scenario
from ..core.world import World

__all__ = ["MODES", "POLICIES", "DISTURBANCES", "OUTCOME_RUNNING", "REPUBLISH_S", "PARAMETERS", "SimConfigError",
           "check_value", "check_config", "make_world", "SimIO", "SimSession"]

MODES = ("lockstep", "realtime")
POLICIES = ("hold", "stop")
DISTURBANCES = ("", "calm", "verification")
OUTCOME_RUNNING = "running"
NS = 1_000_000_000
WARN_INTERVAL_S = 2.0
REPUBLISH_S = 0.25  # lockstep: while no agent answers, the observation goes out again this often

# name: (default, description, (low, high) for numbers, allowed values); all read-only, the type
# is the default's (a double parameter also accepts an integer: rate_hz:=20)
PARAMETERS = {
    "scenario": ("triangle_static", "scenario name (params/scenarios/<name>.yaml) or path to a scenario yaml file",
                 None, None),
    "seed": (0, "seed of the first episode; each new episode uses the next seed", (0, 2**31 - 1), None),
    "mode": ("lockstep", "'lockstep': advance when every active agent has answered the observation; "
                         "'realtime': advance at rate_hz with the latest commands", None, MODES),
    "rate_hz": (10.0, "realtime mode: control steps per second of wall time", (0.01, 1000.0), None),
    "start_wait_s": (5.0, "realtime mode: longest wait (wall time) for every vessel's first command before the "
                          "clock starts; 0 = start at once", (0.0, 3600.0), None),
    "lockstep_timeout_s": (1.0, "lockstep mode: seconds to wait for answers before counting misses",
                           (0.001, 3600.0), None),
    "max_rate_hz": (0.0, "lockstep mode: at most this many steps per second of wall time, to watch a run that "
                         "is still the in-process run (misses only after lockstep_timeout_s); 0 = as fast as "
                         "the answers come", (0.0, 1000.0), None),
    "dead_agent_policy": ("hold", "command of an agent that missed a step or is dead: 'hold' = its last valid "
                                  "command (zero before the first), 'stop' = rudder 0, speed 0", None, POLICIES),
    "dead_after_misses": (3, "consecutive misses after which an agent is no longer waited for (until it "
                             "answers again)", (1, 1_000_000), None),
    "record": ("", "directory of a new rosbag2 MCAP bag recording every topic; '' = no recording", None, None),
    "disturbance": ("", "wind and waves: '' = the scenario's setting, 'calm' or 'verification' (paper sec. 4.1)",
                    None, DISTURBANCES),
    "stop_at_episode_end": (False, "shut down cleanly when the episode ends (else the next episode starts)",
                            None, None),
    "max_steps": (0, "shut down cleanly after this many control steps in all; 0 = no limit", (0, 2**31 - 1), None),
}


class SimConfigError(ValueError):
    """A start-up parameter is missing, of the wrong type, out of range or unusable."""


def check_value(name: str, value):
    """One parameter's value as declared: doubles as float (integers accepted), bounds checked."""
    default, _, bounds, _ = PARAMETERS[name]
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SimConfigError(f"parameter '{name}' must be a number, got {value!r} ({type(value).__name__})")
        value = float(value)
    if bounds is not None and not (math.isfinite(value) and bounds[0] <= value <= bounds[1]):
        raise SimConfigError(f"parameter '{name}' = {value!r} is out of range [{bounds[0]}, {bounds[1]}]")
    return value


def check_config(cfg: dict) -> dict:
    """The values read (each through :func:`check_value`) checked together: choices, the
    disturbance set, the scenario (loaded into ``_scenario``), a new ``record`` directory."""
    cfg = dict(cfg)
    for name, (_, _, _, choices) in PARAMETERS.items():
        if choices is not None and cfg[name] not in choices:
            raise SimConfigError(f"parameter '{name}' = {cfg[name]!r} is not one of {list(choices)}")
    if cfg["disturbance"]:
        try:
            DisturbanceParams.from_file(set_name=cfg["disturbance"])
        except Exception as exc:
            raise SimConfigError(f"parameter 'disturbance' = {cfg['disturbance']!r}: {exc}") from None
    try:
        cfg["_scenario"] = load_scenario(cfg["scenario"])
    except Exception as exc:
        raise SimConfigError(f"parameter 'scenario' = {cfg['scenario']!r}: {exc}") from None
    if cfg["record"]:
        check_new_directory("record", cfg["record"], SimConfigError)
    return cfg


def make_world(scenario: Scenario, disturbance: str | None, seed: int) -> World:
    """Episode ``seed``'s world, drawn from the episode's own generator, as ``usv-formation
    evaluate --seed S`` draws its episode S: seed S over DDS is the same arena as in-process."""
    try:
        # no rewards here (a trainer computes its own from the topics): no ORCA reference either
        w = World(scenario, 1, with_followers=True, disturbance=disturbance, seed=int(seed), with_orca=False)
        w.reset(seeds=np.array([int(seed)]))
        return w
    except Exception as exc:
        raise SimConfigError(f"cannot build the world of scenario '{scenario.name}' (parameters 'scenario', "
                             f"'disturbance', 'seed'): {exc}") from None


class SimIO(Protocol):
    """What the session needs from its node."""

    def publish_observation(self, record: bool) -> None: ...  # every topic of the current step, status included
    def publish_markers(self) -> None: ...  # a new episode's world/markers (a new world)
    def announce_episode(self, info: dict) -> None: ...  # sim/episode, before the episode's first observation
    def rearm_timer(self) -> None: ...  # lockstep: restart the timeout timer
    def stop_timers(self) -> None: ...
    def log(self, level: str, text: str) -> None: ...  # "info" or "warning"


class SimSession:
    """The world, its episodes and the answers of its agents (module docstring); ``vessel_names``
    maps the number of followers to the vessels' names (``convert.vessel_names``)."""

    def __init__(self, cfg: dict, io: SimIO, vessel_names: Callable[[int], list[str]]):
        self.cfg, self.io = cfg, io
        self.mode = cfg["mode"]
        self.lockstep = self.mode == "lockstep"
        self.policy_stop = cfg["dead_agent_policy"] == "stop"
        self.dead_after = cfg["dead_after_misses"]
        self.max_steps = cfg["max_steps"]
        self.stop_at_episode_end = cfg["stop_at_episode_end"]
        self.scenario = cfg["_scenario"]
        self.disturbance = cfg["disturbance"] or None
        self.seed = cfg["seed"]
        self.timeout_s = cfg["lockstep_timeout_s"]
        self.start_wait_s = cfg["start_wait_s"]
        self._started = math.inf  # monotonic time of start()
        self._slack = 0.05 * self.timeout_s
        self.paced = self.lockstep and cfg["max_rate_hz"] > 0
        self._ready = False  # paced lockstep: every active agent has answered; the pace timer steps
        self.max_error = load_reward_params()[1].max_error
        self.world = w = make_world(self.scenario, self.disturbance, self.seed)
        self.n_vessels = V = w.n_vessels
        self.vessels = vessel_names(w.n_followers)
        self.rudder_max = float(w.vp.action_rudder_max)
        self.speed_min = float(w.vp.action_speed_min)
        self.speed_max = float(w.vp.action_speed_max)
        self.dt_ns = int(round(w.dt * NS))

        self.done = False
        self.exit_reason = ""
        self.episode = 1
        self.total_steps = 0
        self.k = 0  # steps in this episode
        self.origin_ns = 0  # clock at step 0 of this episode
        self.now_ns = 0
        self.outcome = OUTCOME_RUNNING
        self.leader_reached = False
        self.ignore_ns = -1  # stamp of an ended episode's last observation: late answers dropped silently
        self.answered = [False] * V
        self.cmd = [[0.0, 0.0] for _ in range(V)]  # this step's answers (lockstep) / latest (realtime)
        self.last_valid = [[0.0, 0.0] for _ in range(V)]
        self.valid = [False] * V
        self.fresh = [False] * V  # realtime: a command came since the last tick
        self.last_cmd_ns = [-1] * V
        self.consecutive = [0] * V
        self.misses = [0] * V
        self.n_rejected = 0
        self.n_stale = 0
        self.n_clamped = 0
        # lockstep: nobody answered the last observation before the timeout; realtime: the clock
        # still waits for the vessels' first commands (start_wait_s)
        self.waiting = False
        self.timeout_steps = 0  # lockstep: steps taken by the timer (someone not answering was waited for)
        self.rudder_rate = np.zeros(V)  # mean actual rudder rate over the last control period (rad/s)
        self._rud = np.zeros((1, V))
        self._spd = np.zeros((1, V))
        self._warned: dict[tuple[str, str], list] = {}
        self._deadline = math.inf
        self._start_waits = 0  # timeouts waited at the run's first observation with some agents answered
        self._last_pub = 0.0
        self.step_ms = 0.0  # wall time of the previous step: engine call + publishing (+ recording)

    def start(self) -> None:
        """Publish the first episode's markers and observation and open it for answers."""
        self._started = time.monotonic()
        self._start_episode(first=True)

    def status(self) -> dict:
        return {
            "step": self.k, "total_steps": self.total_steps, "t": float(self.world.t[0]),
            "clock": self.now_ns / NS, "stamp_ns": self.now_ns, "episode": self.episode, "seed": self.seed,
            "scenario": self.scenario.name, "mode": self.mode, "outcome": self.outcome,
            "misses": dict(zip(self.vessels, self.misses)),
            "dead": [v for v, c in zip(self.vessels, self.consecutive) if c >= self.dead_after],
            "rejected": self.n_rejected, "stale": self.n_stale, "clamped": self.n_clamped,
            "waiting_for_agents": self.waiting, "timeout_steps": self.timeout_steps, "step_ms": round(self.step_ms, 3),
            # which vessels are in collision now (a trainer puts eq. 22's penalty on the right one)
            "collided": [v for v, c in zip(self.vessels, self.world.obs["collided"][0]) if c],
        }

    def episode_info(self) -> dict:
        """The announcement of the current episode: its number, seed, scenario and the stamp of
        its first observation (``stamp_ns``), from which on it counts."""
        return {"episode": self.episode, "seed": self.seed, "scenario": self.scenario.name,
                "stamp_ns": self.origin_ns, "mode": self.mode}

    # ------------------------------------------------------------------ episodes
    def _publish(self, record: bool = True) -> None:
        self._last_pub = time.monotonic()
        self.io.publish_observation(record)

    def _start_episode(self, first: bool = False) -> None:
        if not first:
            self.ignore_ns = self.now_ns
            self.origin_ns = self.now_ns + self.dt_ns
            self.world = make_world(self.scenario, self.disturbance, self.seed)
        self.rudder_rate[:] = 0.0
        self.k = 0
        self.outcome = OUTCOME_RUNNING
        self.leader_reached = bool(self.world.obs["leader_goal_distance"][0] < self.scenario.goal_radius)
        self._set_clock()
        self.io.publish_markers()
        self.io.announce_episode(self.episode_info())
        self._publish()
        self._arm()

    def _set_clock(self) -> None:
        self.now_ns = self.origin_ns + self.k * self.dt_ns

    def _arm(self) -> None:
        """Open the current step for answers (lockstep) and restart the timeout."""
        answered = self.answered
        for i in range(self.n_vessels):
            answered[i] = False
        self._ready = False
        if self.lockstep:
            self._deadline = time.monotonic() + self.timeout_s
            self.io.rearm_timer()

    def _next_episode(self) -> None:
        self.seed += 1
        self.episode += 1
        self._start_episode()

    def _finish(self, reason: str) -> None:
        self.done = True
        self.exit_reason = reason
        self.io.stop_timers()

    def reset(self) -> tuple[bool, str]:
        """The ``reset`` service: the next episode with the next seed; ``(success, message)``."""
        if self.done:
            return False, "the simulation is shutting down"
        self.io.log("info", f"reset requested: episode {self.episode + 1} with seed {self.seed + 1}")
        self._next_episode()
        return True, f"episode {self.episode} started with seed {self.seed}"

    # ------------------------------------------------------------------ stepping
    def _fallback(self, i: int):
        return (0.0, 0.0) if self.policy_stop else self.last_valid[i]

    def _advance(self) -> None:
        """Step the engine once with the commands gathered, publish, check the episode."""
        rud, spd = self._rud[0], self._spd[0]
        for i in range(self.n_vessels):
            if self.lockstep:
                use_cmd = self.answered[i] and self.valid[i]
            else:
                use_cmd = self.valid[i] and not (self.policy_stop and self.consecutive[i] >= self.dead_after)
            r, s = self.cmd[i] if use_cmd else self._fallback(i)
            rud[i] = r
            spd[i] = s
        w = self.world
        t0 = time.perf_counter()
        prev = w.vessels.rudder[0].copy()
        w.step(self._rud, self._spd)
        np.subtract(w.vessels.rudder[0], prev, out=self.rudder_rate)
        self.rudder_rate /= w.dt
        self.k += 1
        self.total_steps += 1
        self._set_clock()
        self.outcome = self._check_outcome()
        ended = self.outcome != OUTCOME_RUNNING
        self._publish()
        self.step_ms = (time.perf_counter() - t0) * 1e3  # engine + publishing; the next status reports it
        if ended and self.stop_at_episode_end:
            self.io.log("info", f"episode {self.episode} ended: {self.outcome} at t = {w.t[0]:.1f} s; stopping")
            self._finish(self.outcome)
        elif self.max_steps and self.total_steps >= self.max_steps:
            self.io.log("info", f"max_steps = {self.max_steps} reached; stopping")
            self._finish("max_steps")
        elif ended:
            self.io.log("info", f"episode {self.episode} ended: {self.outcome} at t = {w.t[0]:.1f} s; "
                                f"next episode with seed {self.seed + 1}")
            self._next_episode()
        else:
            self._arm()

    def _check_outcome(self) -> str:
        o, w = self.world.obs, self.world
        if o["leader_goal_distance"][0] < self.scenario.goal_radius:
            self.leader_reached = True
        if o["collided"][0].any():
            return "collision"
        sc = self.scenario
        formed = True if not w.n_followers else bool(fm.formed(o["follower_error"][0], o["speed"][0, 1:], self.max_error,
                                                               sc.park_error, sc.park_speed, sc.cruise_speed == 0))
        if self.leader_reached and formed:
            return "success"
        if w.t[0] >= self.scenario.duration - 1e-9:
            return "timeout"
        return OUTCOME_RUNNING

    # ------------------------------------------------------------------ answers and timer events
    def _warn(self, vessel: str, kind: str, text: str) -> None:
        now = time.monotonic()
        entry = self._warned.get((vessel, kind))
        if entry is None or now - entry[0] >= WARN_INTERVAL_S:
            extra = f" ({entry[1]} more like it since the last warning)" if entry and entry[1] else ""
            self.io.log("warning", f"{vessel}: {text}{extra}")
            self._warned[(vessel, kind)] = [now, 0]
        else:
            entry[1] += 1

    def command(self, i: int, stamp_ns: int, parse: Callable[[], tuple[float, float]]) -> None:
        """A command of vessel ``i`` stamped ``stamp_ns``; ``parse()`` gives ``(rudder, speed)`` or
        raises ``ValueError`` (called only for a command that is not stale)."""
        if self.done:
            return
        v = self.vessels[i]
        if self.lockstep and stamp_ns != self.now_ns:
            if stamp_ns != self.ignore_ns:
                self.n_stale += 1
                self._warn(v, "stale", f"ignored a command stamped {stamp_ns / NS:.3f} s: the current "
                           f"observation is stamped {self.now_ns / NS:.3f} s (stale commands: {self.n_stale})")
            return
        if not self.lockstep:
            if stamp_ns < self.last_cmd_ns[i]:
                self.n_stale += 1
                self._warn(v, "stale", f"ignored a command stamped {stamp_ns / NS:.3f} s, older "
                           f"than its previous one ({self.last_cmd_ns[i] / NS:.3f} s)")
                return
            self.last_cmd_ns[i] = stamp_ns
        try:
            r, s = parse()
            ok = True
        except ValueError as exc:
            ok = False
            self.n_rejected += 1
            self._warn(v, "rejected", f"rejected command: {exc} (rejected commands: {self.n_rejected})")
        if ok:
            rc = min(max(r, -self.rudder_max), self.rudder_max)
            sc = min(max(s, self.speed_min), self.speed_max)
            if rc != r or sc != s:
                self.n_clamped += 1
                self._warn(v, "clamped",
                           f"command out of range clamped: rudder {r!r} rad -> {rc:.6f} "
                           f"(limit +-{self.rudder_max:.6f} rad = +-{math.degrees(self.rudder_max):.0f} deg), "
                           f"speed {s!r} m/s -> {sc:g} (range [{self.speed_min:g}, {self.speed_max:g}] m/s)")
            c = self.cmd[i]
            c[0] = rc
            c[1] = sc
            lv = self.last_valid[i]
            lv[0] = rc
            lv[1] = sc
        if not self.lockstep:
            if ok:
                self.valid[i] = True
            self.fresh[i] = True
            return
        # lockstep: an answer to the current observation (a rejected one counts, with the fallback command)
        self.valid[i] = ok
        self.answered[i] = True
        if self.consecutive[i] >= self.dead_after:
            self.io.log("info", f"{v} answers again after {self.consecutive[i]} missed steps")
        self.consecutive[i] = 0
        answered, consecutive, dead = self.answered, self.consecutive, self.dead_after
        for j in range(self.n_vessels):
            if not answered[j] and consecutive[j] < dead:
                return
        if self.paced:
            self._ready = True  # the pace timer steps (module docstring)
            return
        self._step_lockstep()

    def pace(self) -> None:
        """Paced lockstep timer (every ``1 / max_rate_hz`` s): step if every active agent has answered."""
        if self._ready and not self.done:
            self._ready = False
            self._step_lockstep()

    def _step_lockstep(self) -> None:
        self.waiting = False
        for j in range(self.n_vessels):
            if not self.answered[j]:
                self.misses[j] += 1
                self.consecutive[j] += 1
        self._advance()

    def timeout(self) -> None:
        """Lockstep timer: count misses and step, or (nobody driving, or the run's first step
        still lacking agents) publish the observation again."""
        if self.done or self._ready or time.monotonic() < self._deadline - self._slack:
            return  # reset after it became ready: not due (or, paced, all answered: the pace timer steps)
        anyone = any(self.answered)
        start_gate = self.total_steps == 0 and self._start_waits < self.dead_after
        if not anyone or start_gate:
            if anyone:
                self._start_waits += 1
            self.waiting = True
            self._publish(record=False)
            self._deadline = time.monotonic() + self.timeout_s
            return
        newly = [v for j, v in enumerate(self.vessels)
                 if not self.answered[j] and self.consecutive[j] + 1 == self.dead_after]
        if newly:
            self.io.log("warning", f"{newly} missed {self.dead_after} steps in a row: no longer waited for "
                                   f"until they answer again (dead_agent_policy '{self.cfg['dead_agent_policy']}')")
        self.timeout_steps += 1
        self._step_lockstep()

    def poll(self) -> None:
        """Lockstep, every :data:`REPUBLISH_S`: republish the observation while no agent has answered
        it (or, at the run's first observation, while some have not), so that late agents get it soon."""
        if self.done:
            return
        answered = self.answered
        if all(answered) or (any(answered) and self.total_steps > 0):
            return
        if time.monotonic() - self._last_pub < REPUBLISH_S * 0.9:
            return
        self.waiting = not any(answered)
        self._publish(record=False)

    def tick(self) -> None:
        """Realtime timer: count who sent nothing since the last tick, then step; before the
        run's first step, wait (republishing) for every vessel's first command, at most
        ``start_wait_s`` from the start (module docstring)."""
        if self.done:
            return
        if (self.total_steps == 0 and min(self.last_cmd_ns) < 0
                and time.monotonic() - self._started < self.start_wait_s):
            self.waiting = True
            self._publish(record=False)
            return
        self.waiting = False
        for j in range(self.n_vessels):
            if self.fresh[j]:
                self.consecutive[j] = 0
                self.fresh[j] = False
            else:
                self.misses[j] += 1
                self.consecutive[j] += 1
        self._advance()
