"""Machinery shared by the policy nodes (and the trainer): QoS, typed parameters, joining one
step's messages by stamp, the sim's status and episode boundaries, and running a node.

Every node runs on ``rclpy.experimental.EventsExecutor`` (:func:`make_executor`, chosen with
the environment variable ``USV_ROS_EXECUTOR``: ``events``, the default, or ``single`` for rclpy's
SingleThreadedExecutor), driven by :func:`spin_until`, a ``spin_once`` loop. Why not
``executor.spin()``: with rclpy 7.1.x from PyPI the EventsExecutor's ``spin()`` delivered no
subscription callbacks and ignored SIGINT/SIGTERM, and it refuses guard conditions; its
``spin_once(timeout)`` works, and a loop of it ends when the context is shut down (rclpy's own
signal handlers do that for SIGINT and SIGTERM) or when the node's own stop flag is set.

Nothing here knows a policy; node modules import this, never each other.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any, Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rcl_interfaces.msg import ParameterDescriptor

from ..core.params import ParameterError
from ..core.scenario import Scenario, load_scenario
from ..core.vessel import VesselParams
from ..core.world import FormationParams

OBS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
CMD_QOS = OBS_QOS
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# trainer/checkpoint: the last checkpoint saved, for a late joiner
CHECKPOINT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)


def declare(node: Node, name: str, default, kind: type, description: str = ""):
    """Declare a parameter that accepts ``kind`` or a compatible literal (``-p x:=20`` for a float,
    ``-p b:=true``), validate the type and return the value; a wrong type raises
    :class:`ParameterError` naming the parameter."""
    desc = ParameterDescriptor(description=description, dynamic_typing=True)
    value = node.declare_parameter(name, default, desc).value
    try:
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise TypeError
            return float(value)
        if kind is int:
            if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
                raise TypeError
            return int(value)
        if kind is bool:
            if isinstance(value, bool):
                return value
            if isinstance(value, str) and value.lower() in ("true", "false"):
                return value.lower() == "true"
            raise TypeError
        if kind is str:
            if not isinstance(value, str):
                raise TypeError
            return value
    except TypeError:
        raise ParameterError(f"parameter {name!r} must be of type {kind.__name__}, got {value!r}") from None
    return value


def stamp_key(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class ObservationMatcher:
    """Joins messages of several sources by stamp (integer nanoseconds).

    :meth:`add` stores a message under its source and stamp and returns ``(stamp, {source: msg})``
    once every *required* source has one for that stamp (the set is then removed; messages of
    other sources that came for the same stamp are in it too). Sets older than the newest
    complete one are dropped, and at most ``keep`` stamps are held. A stamp older than the last
    complete one means the stream was rewound (a new run): what is pending is dropped.
    :meth:`require` adds a required source (e.g. once a sim shows that it publishes one).
    """

    def __init__(self, required: list[str], keep: int = 64):
        self.required = set(required)
        self.keep = keep
        self.pending: dict[int, dict[str, Any]] = {}
        self.last_complete: int | None = None

    def require(self, source: str) -> None:
        self.required.add(source)

    def clear(self) -> None:
        self.pending.clear()
        self.last_complete = None

    def add(self, source: str, key: int, msg) -> tuple[int, dict[str, Any]] | None:
        if self.last_complete is not None and key < self.last_complete:
            self.pending = {k: v for k, v in self.pending.items() if k <= key}
            self.last_complete = None
        slot = self.pending.setdefault(key, {})
        slot[source] = msg
        if self.required <= slot.keys():
            # complete; incomplete sets of earlier stamps will not be answered any more
            self.pending = {k: v for k, v in self.pending.items() if k > key}
            self.last_complete = key
            return key, slot
        if len(self.pending) > self.keep:
            for k in sorted(self.pending)[: len(self.pending) - self.keep]:
                del self.pending[k]
        return None


def parse_status(msg) -> tuple[int, dict] | None:
    """``(stamp_ns, info)`` of a ``sim/status`` message (JSON with ``stamp_ns`` and ``episode``), or None."""
    try:
        info = json.loads(msg.data)
        return int(info["stamp_ns"]), info
    except (ValueError, TypeError, KeyError):
        return None


def join_sensed(node, source: str, reading, vessel: str):
    """Add a sensor reading (:mod:`usv_formation.ros.wire`) of ``vessel`` to ``node.matcher`` (joined
    by stamp); returns the completed observation ``(key, readings)`` or None. Counts messages per source in
    ``node._received`` to warn, rate-limited, when odometry keeps coming but the
    ``joint_states`` that the node's policy needs never does."""
    n = node._received[source] = node._received.get(source, 0) + 1
    if source == "odom" and n % 20 == 0 and "joint_states" in node.matcher.required \
            and not node._received.get("joint_states"):
        node.get_logger().warning(f"{n} odometry messages but no {vessel}/joint_states yet: policy "
                                  f"{node.policy_name!r} needs the actual rudder angle (sim_node publishes it) "
                                  "and waits for it",
                                  throttle_duration_sec=10.0)
    return node.matcher.add(source, reading.key, reading)


class EpisodeAnnouncements:
    """The sim's ``sim/episode`` announcements (JSON with ``episode`` and ``stamp_ns``, the stamp of
    the episode's first observation), kept by stamp: :meth:`at` gives the episode that an
    observation of a given stamp belongs to. ``sim_node`` announces an episode, and waits until
    every subscriber has it, before that episode's first observation, so a node that looks the
    episode up when it answers never needs a per-step status. A stamp older than the newest
    announcement drops those after it (a rewound stream: a replayed bag, a restarted sim)."""

    def __init__(self, keep: int = 8):
        self.keep = keep
        self.starts: list[tuple[int, dict]] = []  # (stamp_ns, info), ascending

    def __bool__(self) -> bool:
        return bool(self.starts)

    def add(self, msg) -> dict | None:
        parsed = parse_status(msg)
        if parsed is None:
            return None
        key, info = parsed
        self.starts = [(k, i) for k, i in self.starts if k < key][-(self.keep - 1):] + [(key, info)]
        return info

    def at(self, key: int) -> dict | None:
        """The announcement in force at stamp ``key`` (the newest at or before it), or None."""
        for k, info in reversed(self.starts):
            if k <= key:
                return info
        return None


class EpisodeTracker:
    """Tells when a new episode starts: the sim's episode number changes (``sim/status``), or the
    observation time goes backwards (a rewound stream: a replayed bag, a restarted trainer)."""

    def __init__(self):
        self.episode = None
        self.last_t: float | None = None

    def update(self, t: float, status: dict | None) -> str | None:
        why = None
        ep = status.get("episode") if status else None
        if ep is not None:
            if self.episode is not None and ep != self.episode:
                why = f"episode {ep}"
            self.episode = ep
        if why is None and self.last_t is not None and t < self.last_t:
            why = f"time went back from {self.last_t:.3f} s to {t:.3f} s"
        self.last_t = t
        return why


def load_common_params(node: Node):
    """``vessel_params`` / ``formation_params`` files -> (VesselParams, FormationParams)."""
    vpath = declare(node, "vessel_params", "", str, "vessel parameter file (default: shipped params/vessel.yaml)")
    fpath = declare(node, "formation_params", "", str, "formation parameter file (default: params/formation.yaml)")
    vp = VesselParams.from_file(vpath) if vpath else VesselParams.from_file()
    fp = FormationParams.from_file(fpath) if fpath else FormationParams.from_file()
    return vp, fp


def load_scenario_param(node: Node) -> Scenario | None:
    name = declare(node, "scenario", "", str, "scenario name or file (optional)")
    if not name:
        return None
    try:
        return load_scenario(name)
    except ParameterError as e:
        raise ParameterError(f"parameter 'scenario': {e}") from None


def baseline_params(node: Node | None, params_file: str | None, cls):
    """The classical baseline's parameters from the node parameter ``baseline_params`` (a file;
    default the shipped ``params/baselines.yaml``), or from ``params_file`` without a node."""
    if node is not None:
        params_file = declare(node, "baseline_params", "", str,
                              "classical baselines' parameter file (default: shipped params/baselines.yaml)")
    try:
        return cls.from_file(params_file or None)
    except ParameterError as e:
        raise ParameterError(f"parameter 'baseline_params': {e}") from None


def check_model_file(path: str, what: str, hint: str = "") -> Path:
    """The ``model`` parameter's file and its JSON sidecar must exist: else a ParameterError naming both."""
    p = Path(path).expanduser()
    if not p.is_file():
        raise ParameterError(f"parameter 'model': {what} model file {str(p)!r} does not exist{hint}")
    if not p.with_suffix(".json").is_file():
        raise ParameterError(f"parameter 'model': {what} model {str(p)!r} has no JSON sidecar "
                             f"{str(p.with_suffix('.json'))!r} (written next to it by training)")
    return p


def make_policy(registry, name: str, ctx, node: Node | None = None, **options):
    """The policy ``name`` of ``registry`` (leader or follower) for one vessel (``ctx`` that vessel's
    context); with a ``node``, its class's ``options`` are declared as node parameters and passed on.
    An unknown name or a bad option is a :class:`ParameterError` naming the parameter."""
    if name not in registry:
        raise ParameterError(f"parameter 'policy': unknown {registry.role} policy {name!r}; allowed: {registry.names()}")
    cls = registry.get(name)
    if node is not None:
        for opt, (default, kind, text) in cls.options.items():
            options[opt] = declare(node, opt, default, kind, text)
    try:
        return cls(ctx, 1, **options)
    except ParameterError:
        raise
    except ValueError as e:
        raise ParameterError(str(e)) from None


EXECUTOR_ENV = "USV_ROS_EXECUTOR"
EXECUTORS = ("events", "single")
#: longest a spin_once waits: bounds how late a stop flag set by a Python signal handler is seen
#: while no event comes (a Python handler runs only between spin_once calls)
SPIN_TIMEOUT_S = 0.1


def executor_name() -> str:
    """The executor ``USV_ROS_EXECUTOR`` asks for (default ``events``); anything else is an error
    naming the variable, its value and the allowed ones."""
    name = os.environ.get(EXECUTOR_ENV, "").strip().lower() or "events"
    if name not in EXECUTORS:
        raise ParameterError(f"environment variable {EXECUTOR_ENV} = {os.environ[EXECUTOR_ENV]!r}: "
                             f"allowed are {list(EXECUTORS)}")
    return name


def make_executor(context=None):
    """The node's executor: ``rclpy.experimental.EventsExecutor`` (fewer wake-ups and no wait-set
    rebuild per callback: the SingleThreadedExecutor walks every publisher's QoS event handlers on
    each spin) or, with ``USV_ROS_EXECUTOR=single`` or an rclpy without it, the SingleThreadedExecutor."""
    if executor_name() == "events":
        try:
            from rclpy.experimental import EventsExecutor  # noqa: PLC0415
        except ImportError:  # an rclpy before the experimental executor: the classic one still works
            pass
        else:
            return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415

    return SingleThreadedExecutor(context=context)


def spin_until(executor, done: Callable[[], bool], after_each: Callable[[], None] | None = None,
               timeout_s: float = SPIN_TIMEOUT_S) -> None:
    """``spin_once`` until ``done()`` or the context is shut down; ``after_each`` runs after every
    ``spin_once``. Raises what ``spin_once`` raises (ExternalShutdownException when the context
    goes down during a wait or just before it, KeyboardInterrupt from rclpy's default SIGINT
    handling)."""
    ctx = executor.context
    while not done() and ctx.ok():
        try:
            executor.spin_once(timeout_sec=timeout_s)
        except Exception:
            # a signal can shut the context down between the ok() above and the wait set that
            # spin_once builds, which then fails with RCLError ("the given context is not valid"):
            # that is the same shutdown, not an error of the node (seen once in CI, SIGINT)
            if not ctx.ok():
                raise ExternalShutdownException() from None
            raise
        if after_each is not None:
            after_each()


def spin(node: Node) -> None:
    """``rclpy.spin`` for one node, on :func:`make_executor`'s executor."""
    executor = make_executor(node.context)
    executor.add_node(node)
    try:
        spin_until(executor, lambda: False)
    finally:
        executor.shutdown()


def run_node(node_factory: Callable[[], Node], name: str, args=None, run: Callable[[Node], None] = spin) -> int:
    """Init rclpy, build the node, ``run`` it (:func:`spin`, by default) until it returns or Ctrl-C /
    SIGTERM / shutdown (rclpy's own signal handlers: SIGTERM shuts the context down, SIGINT too and
    raises KeyboardInterrupt; both end the node with exit status 0); a :class:`ParameterError`
    while building it is reported on stderr, naming the parameter, and gives exit status 2."""
    rclpy.init(args=args)
    node = None
    try:
        try:
            executor_name()  # a bad USV_ROS_EXECUTOR is refused before anything is built
            node = node_factory()
        except ParameterError as e:
            print(f"{name}: {e}", file=sys.stderr, flush=True)
            return 2
        run(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


