"""``replay_node``: play a recorded bag back onto its topics (for machines without rosbag2).

Publishes every recorded message, serialized as it was recorded (the CDR bytes go to the
publisher unchanged), on its recorded topic with its recorded type, at the recorded timing
(receive/log times) scaled by ``rate``. ``/clock`` is played like any other topic when the
bag has it, so nodes with ``use_sim_time`` follow the recorded simulation time. Exits when
the bag is done, unless ``loop``.

Parameters:

- ``bag`` (string, required): rosbag2 bag directory (with ``metadata.yaml``) or ``.mcap`` file.
- ``rate`` (float > 0, 1.0): playback speed factor (2.0 plays twice as fast).
- ``loop`` (bool, false): start over at the end, until stopped.
- ``start_offset_s`` (float >= 0, 0.0): skip this much of the bag's beginning.
- ``topics`` (string list, empty = all): play only these topics (absolute names as recorded).
- ``wait_for_subscribers_s`` (float >= 0, 0.0): before playing, wait up to this long until
  every topic has a subscriber (DDS discovery takes a moment, and a message published before
  a subscriber is matched is not delivered to it).
- ``remap_namespace`` (string, empty): put the topics under this namespace instead of their
  recorded one (``/world1`` + ``/leader/odom`` -> ``/world1/leader/odom``).

QoS: reliable, keep-last 100; topics that were recorded from a transient-local
(latched) publisher are published transient-local, so late subscribers get the last one.
Before exiting, waits (up to 2 s) until the reliable subscribers have acknowledged everything.

A bad parameter ends the node at once with exit status 2 and a message naming the parameter.
"""

from __future__ import annotations

import importlib
import math
import sys
import time
from pathlib import Path

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from rcl_interfaces.msg import ParameterDescriptor

from ..core.params import ParameterError
from .bag_reader import BagError, open_bag
from .node_common import run_node

__all__ = ["ReplayNode", "message_class", "main"]


def message_class(msgtype: str):
    """The generated Python class of ``pkg/msg/Name``."""
    parts = msgtype.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3:
        raise ValueError(f"message type {msgtype!r} is not of the form 'pkg/msg/Name'")
    pkg, sub, name = parts
    return getattr(importlib.import_module(f"{pkg}.{sub}"), name)


def _latched(conn) -> bool:
    ext = getattr(conn, "ext", None)
    profiles = getattr(ext, "offered_qos_profiles", None) or []
    for q in profiles:
        dur = getattr(q, "durability", None)
        if dur is not None and getattr(dur, "name", str(dur)).upper().endswith("TRANSIENT_LOCAL"):
            return True
    return False


def _declare(node: Node, name: str, default, kind: type, description: str = ""):
    """Declare a parameter (any literal type accepted), return it as ``kind`` or raise naming it.

    (The same as ``leader_node.declare``, kept here so that the replay node does not load the engine.)
    """
    value = node.declare_parameter(name, default, ParameterDescriptor(description=description,
                                                                      dynamic_typing=True)).value
    if kind is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if kind is bool and isinstance(value, str) and value.lower() in ("true", "false"):
        return value.lower() == "true"
    if isinstance(value, kind) and (kind is bool or not isinstance(value, bool)):
        return value
    raise ParameterError(f"parameter {name!r} must be of type {kind.__name__}, got {value!r}")


class ReplayNode(Node):
    def __init__(self, **kwargs):
        super().__init__("replay_node", **kwargs)
        bag = _declare(self, "bag", "", str, "rosbag2 bag directory or .mcap file")
        self.rate = _declare(self, "rate", 1.0, float, "playback speed factor, > 0")
        self.loop = _declare(self, "loop", False, bool, "start over at the end")
        self.start_offset_s = _declare(self, "start_offset_s", 0.0, float, "skip this much of the beginning, s")
        self.wait_s = _declare(self, "wait_for_subscribers_s", 0.0, float, "wait for subscribers before playing, s")
        ns = _declare(self, "remap_namespace", "", str, "play the topics under this namespace")
        topics = self.declare_parameter("topics", [""]).value
        if not bag:
            raise ParameterError("parameter 'bag' is required: the path of a rosbag2 bag directory or .mcap file")
        if not Path(bag).exists():
            raise ParameterError(f"parameter 'bag': {bag!r} does not exist")
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ParameterError(f"parameter 'rate' must be a number > 0, got {self.rate}")
        if not (math.isfinite(self.start_offset_s) and self.start_offset_s >= 0):
            raise ParameterError(f"parameter 'start_offset_s' must be a number >= 0 s, got {self.start_offset_s}")
        if not (math.isfinite(self.wait_s) and self.wait_s >= 0):
            raise ParameterError(f"parameter 'wait_for_subscribers_s' must be a number >= 0 s, got {self.wait_s}")
        if isinstance(topics, str):
            topics = [topics]
        self.only = {t for t in (topics or []) if t}
        self.bag = Path(bag)
        self.namespace = "/" + ns.strip("/") if ns.strip("/") else ""
        try:
            with open_bag(self.bag) as reader:
                self.start_ns = int(reader.start_time)
                self.end_ns = int(reader.end_time)
                conns = [c for c in reader.connections if not self.only or c.topic in self.only]
                if self.only - {c.topic for c in reader.connections}:
                    raise ParameterError(
                        f"parameter 'topics': {sorted(self.only - {c.topic for c in reader.connections})} "
                        f"not in the bag; it has {sorted({c.topic for c in reader.connections})}")
                kinds = {(c.topic, c.msgtype, _latched(c)) for c in conns}
        except BagError as e:
            raise ParameterError(f"parameter 'bag': {e}") from None
        except ParameterError:
            raise
        except Exception as e:  # rosbags' own errors: not a readable bag
            raise ParameterError(f"parameter 'bag': cannot read {bag!r} as a rosbag2 bag: {e}") from None
        self.pubs = {}
        for topic, msgtype, latched in sorted(kinds):
            if topic in self.pubs:
                continue
            try:
                cls = message_class(msgtype)
            except (ImportError, AttributeError, ValueError) as e:
                self.get_logger().warning(f"skipping {topic}: type {msgtype} is not available here ({e})")
                continue
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1 if latched else 100,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
            name = self.namespace + topic if self.namespace else topic
            self.pubs[topic] = self.create_publisher(cls, name, qos)
        if not self.pubs:
            raise ParameterError(f"parameter 'bag': {bag!r} has no topic that can be played here")
        self.n_published = 0
        self.get_logger().info(
            f"replaying {self.bag} ({len(self.pubs)} topics, {(self.end_ns - self.start_ns) * 1e-9:.2f} s) at rate "
            f"{self.rate}{', looping' if self.loop else ''}, from {self.start_offset_s} s")

    def _sleep_until(self, t_wall: float) -> bool:
        while True:
            if not self.context.ok():
                return False
            dt = t_wall - time.monotonic()
            if dt <= 0:
                return True
            time.sleep(min(dt, 0.05))

    def _wait_for_subscribers(self) -> None:
        if self.wait_s <= 0:
            return
        deadline = time.monotonic() + self.wait_s
        while time.monotonic() < deadline and self.context.ok():
            if all(p.get_subscription_count() > 0 for p in self.pubs.values()):
                return
            time.sleep(0.02)
        missing = [t for t, p in self.pubs.items() if p.get_subscription_count() == 0]
        if missing:
            self.get_logger().warning(f"no subscriber after {self.wait_s} s on {missing}; playing anyway")

    def play(self) -> int:
        """Play the bag (once, or until stopped with ``loop``); returns the number of messages published."""
        t_w = time.monotonic()
        self._wait_for_subscribers()
        self.get_logger().debug(f"waited {time.monotonic() - t_w:.3f} s for subscribers")
        first = self.start_ns + int(round(self.start_offset_s * 1e9))
        passes = 0
        while self.context.ok():
            t0 = time.monotonic()
            with open_bag(self.bag) as reader:
                conns = [c for c in reader.connections if c.topic in self.pubs]
                for conn, t_ns, raw in reader.messages(connections=conns, start=first):
                    if not self._sleep_until(t0 + (t_ns - first) * 1e-9 / self.rate):
                        return self.n_published
                    self.pubs[conn.topic].publish(bytes(raw))
                    self.n_published += 1
            passes += 1
            if not self.loop:
                break
        t_f = time.monotonic()
        self._flush()
        self.get_logger().debug(f"flushed in {time.monotonic() - t_f:.3f} s")
        self.get_logger().info(f"done: {self.n_published} messages in {passes} pass(es)")
        return self.n_published

    def _flush(self, timeout_s: float = 2.0) -> None:
        deadline = time.monotonic() + timeout_s
        for p in self.pubs.values():
            left = deadline - time.monotonic()
            if left <= 0 or not self.context.ok():
                break
            try:
                p.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
            except Exception:  # pragma: no cover - best effort
                pass


def main(args=None) -> None:
    sys.exit(run_node(ReplayNode, "replay_node", args, run=lambda node: node.play()))


if __name__ == "__main__":
    main()
