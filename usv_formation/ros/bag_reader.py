"""Reading recorded runs: rosbag2 bags with MCAP storage (what ``BagRecorder`` / ``ros2 bag record`` write).

Two independent readers return the same thing, ``{topic: [(t_ns, message), ...]}`` with the
messages of each topic in recording order and ``t_ns`` the receive (log) time in nanoseconds:

- :func:`read_bag`: the ``rosbags`` library (``AnyReader``) with the ROS 2 Jazzy type store;
  messages are ``rosbags`` dataclasses (primitive arrays as numpy arrays).
- :func:`read_bag_mcap`: the ``mcap`` reader with ``mcap_ros2``'s CDR decoder, which decodes
  with the message definitions stored in the file itself; messages are ``SimpleNamespace``-like
  objects.

:func:`message_to_dict` turns a message of either reader (or an rclpy message) into plain
nested dicts and lists, so the two can be compared. :func:`read_bag_raw` gives the serialized
(CDR) bytes with each topic's type, as :mod:`usv_formation.ros.replay_node` publishes them.

:func:`trajectory_from_bag` rebuilds a :class:`usv_formation.core.trajectory.Trajectory` from a
recorded sim run so that ``usv_formation.analysis.plots.plot_run`` and ``rollout.summarize`` work on
bags. What a bag does not hold is approximated, see its docstring.

Nothing here needs rclpy; a bag path is a bag directory (with ``metadata.yaml``) or a single
``.mcap`` file.
"""

from __future__ import annotations

import array
import dataclasses
import json
import math
import re
from pathlib import Path
from typing import Any, Iterator

import numpy as np

__all__ = [
    "BagError",
    "bag_files",
    "open_bag",
    "read_bag",
    "deserialize_cdr",
    "read_bag_mcap",
    "read_bag_raw",
    "bag_topics",
    "message_to_dict",
    "stamp_ns",
    "trajectory_from_bag",
]


class BagError(ValueError):
    """The bag is missing, empty or not what the reader expected."""


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def bag_files(path: str | Path) -> list[Path]:
    """The ``.mcap`` files of a bag (a bag directory or one ``.mcap`` file), in order."""
    p = Path(path)
    if p.is_file():
        if p.suffix != ".mcap":
            raise BagError(f"bag file {str(p)!r} is not an .mcap file")
        return [p]
    if not p.is_dir():
        raise BagError(f"bag {str(p)!r} does not exist")
    files = sorted(p.glob("*.mcap"), key=lambda f: [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", f.name)])
    if not files:
        raise BagError(f"bag {str(p)!r} holds no .mcap file")
    return files


def open_bag(path: str | Path):
    """A ``rosbags`` ``AnyReader`` for a bag (Jazzy type store), to use as a context manager."""
    return _any_reader(path)


def _any_reader(path: str | Path):
    from rosbags.highlevel import AnyReader

    p = Path(path)
    if not p.exists():
        raise BagError(f"bag {str(p)!r} does not exist")
    return AnyReader([p], default_typestore=_typestore())


def read_bag(path: str | Path, topics: list[str] | None = None) -> dict[str, list[tuple[int, Any]]]:
    """All messages of a bag with ``rosbags`` (``AnyReader``, Jazzy type store).

    Returns ``{topic: [(t_ns, msg), ...]}`` (only ``topics`` if given); every recorded topic
    is a key, also one without messages.
    """
    out: dict[str, list[tuple[int, Any]]] = {}
    with _any_reader(path) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for c in conns:
            out.setdefault(c.topic, [])
        for conn, t_ns, raw in reader.messages(connections=conns):
            out[conn.topic].append((int(t_ns), deserialize_cdr(reader.typestore, raw, conn.msgtype)))
    return out


def deserialize_cdr(typestore, raw: bytes | memoryview, msgtype: str):
    """``typestore.deserialize_cdr`` that also accepts up to 7 bytes of padding after the message.

    rclpy on Jazzy (Fast CDR 2) pads some messages (e.g. a ``JointState`` with an empty ``effort``)
    to a multiple of 8 bytes; rosbags 0.11 accepts only up to 3 padding bytes and refuses those
    with "CDR message size mismatch". The decoding itself is rosbags'; only the length check
    is relaxed to the 8-byte alignment.
    """
    from rosbags.serde import SerdeError

    try:
        return typestore.deserialize_cdr(raw, msgtype)
    except SerdeError as err:
        if "size mismatch" not in str(err):
            raise
    msgdef = typestore.get_msgdef(msgtype)
    func = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
    msg, pos = func(memoryview(raw)[4:], 0, msgdef.cls, typestore)
    if pos + 4 + 7 < len(raw):
        raise SerdeError(f"CDR message size mismatch for {msgtype!r}: {len(raw) - 4 - pos} bytes left over")
    return msg


def bag_topics(path: str | Path) -> dict[str, str]:
    """``{topic: type}`` of a bag, types as ``pkg/msg/Name``."""
    with _any_reader(path) as reader:
        return {c.topic: c.msgtype for c in reader.connections}


def read_bag_raw(path: str | Path, topics: list[str] | None = None, start_ns: int | None = None
                 ) -> Iterator[tuple[str, str, int, bytes, Any]]:
    """Serialized messages in time order: ``(topic, type, t_ns, cdr_bytes, connection)``.

    ``start_ns`` skips messages logged before it (absolute bag time). A generator: the bag stays
    open until it is exhausted or closed.
    """
    with _any_reader(path) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn, t_ns, raw in reader.messages(connections=conns, start=start_ns):
            yield conn.topic, conn.msgtype, int(t_ns), bytes(raw), conn


def read_bag_mcap(path: str | Path, topics: list[str] | None = None) -> dict[str, list[tuple[int, Any]]]:
    """All messages of a bag with the ``mcap`` reader and ``mcap_ros2``'s decoder.

    Same layout as :func:`read_bag`; ``t_ns`` is each record's ``log_time``.
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list[tuple[int, Any]]] = {}
    for f in bag_files(path):
        with open(f, "rb") as fh:
            reader = make_reader(fh, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            if summary is not None:
                for ch in summary.channels.values():
                    if topics is None or ch.topic in topics:
                        out.setdefault(ch.topic, [])
            for _schema, channel, message, decoded in reader.iter_decoded_messages(
                    topics=topics, log_time_order=True):
                out.setdefault(channel.topic, []).append((int(message.log_time), decoded))
    return out


def message_to_dict(msg: Any) -> Any:
    """Plain nested ``dict``/``list``/scalars of a message from either reader or from rclpy.

    Byte and numeric arrays become lists of Python numbers, so that a message read by
    :func:`read_bag` compares equal to the same message read by :func:`read_bag_mcap`.
    """
    if isinstance(msg, (bool, int, str)) or msg is None:
        return msg
    if isinstance(msg, float):
        return msg
    if isinstance(msg, np.generic):
        return msg.item()
    if isinstance(msg, (bytes, bytearray, memoryview)):
        return list(bytes(msg))
    if isinstance(msg, np.ndarray):
        return msg.tolist()
    if isinstance(msg, (list, tuple)):
        return [message_to_dict(x) for x in msg]
    if isinstance(msg, array.array):  # rclpy's primitive arrays
        return msg.tolist()
    if hasattr(type(msg), "get_fields_and_field_types"):  # rclpy message
        names = list(type(msg).get_fields_and_field_types())
    elif dataclasses.is_dataclass(msg):  # rosbags
        # constants and __msgtype__ are annotated ClassVar (as strings, so dataclasses keeps them as fields)
        names = [f.name for f in dataclasses.fields(msg) if "ClassVar" not in str(f.type)]
    elif hasattr(type(msg), "__slots__"):  # mcap_ros2
        names = list(type(msg).__slots__)
    else:
        raise TypeError(f"message_to_dict: cannot convert {type(msg).__name__}")
    return {n: message_to_dict(getattr(msg, n)) for n in names}


def stamp_ns(msg: Any) -> int:
    """``header.stamp`` of a message (any reader) in nanoseconds."""
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


# ---------------------------------------------------------------------------------------------
# Trajectories
# ---------------------------------------------------------------------------------------------

def _quat_yaw(q) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def _odom_state(msg) -> tuple[np.ndarray, np.ndarray]:
    p, tw = msg.pose.pose, msg.twist.twist
    return (np.array([p.position.x, p.position.y, _quat_yaw(p.orientation)]),
            np.array([tw.linear.x, tw.linear.y, tw.angular.z]))


def _cmd_values(msg) -> tuple[float, float]:
    """(rudder, speed) of a ``JointState`` command, by joint name (``rudder`` position, ``surge`` velocity)."""
    names = list(msg.name)
    pos, vel = list(msg.position), list(msg.velocity)
    ir = names.index("rudder") if "rudder" in names else 0
    isu = names.index("surge") if "surge" in names else 1
    rudder = float(pos[ir]) if ir < len(pos) else 0.0
    speed = float(vel[isu]) if isu < len(vel) else 0.0
    return rudder, speed


def _scenario_name_from_status(msgs) -> tuple[str | None, str | None]:
    """Scenario name and outcome from ``sim/status`` messages, where they carry them (JSON or ``key=value`` text)."""
    name = outcome = None
    for _, m in msgs:
        data = getattr(m, "data", None)
        if not isinstance(data, str):
            continue
        info: dict[str, Any] = {}
        try:
            parsed = json.loads(data)
            if isinstance(parsed, dict):
                info = parsed
        except (ValueError, TypeError):
            for part in re.split(r"[\s,;]+", data):
                if "=" in part:
                    k, v = part.split("=", 1)
                    info[k.strip()] = v.strip()
        name = info.get("scenario", name)
        for key in ("outcome", "result", "state"):
            v = info.get(key)
            if isinstance(v, str) and v in ("success", "collision", "timeout"):
                outcome = v
    return name, outcome


def _markers_to_obstacles(marker_arrays, stamps_ns: np.ndarray):
    """Circles (C, 3) and ship boxes (T, 5) per step from ``world/markers`` (best effort).

    Cylinders are circles (x, y, radius = scale.x / 2) and cubes are ship hulls (x, y, yaw,
    half length, half beam); markers are keyed by (namespace, id) and the latest array at or
    before each step counts.
    """
    n = len(stamps_ns)
    if not marker_arrays:
        return np.zeros((n, 0, 3)), np.zeros((n, 0, 5))
    frames = []  # (t_ns, circles dict, ships dict)
    circles: dict = {}
    ships: dict = {}
    for t_ns, arr in marker_arrays:
        for mk in arr.markers:
            key = (mk.ns, mk.id)
            action = int(mk.action)
            if action == 3:  # DELETEALL
                circles.clear()
                ships.clear()
                continue
            if action == 2:  # DELETE
                circles.pop(key, None)
                ships.pop(key, None)
                continue
            p = mk.pose.position
            if int(mk.type) == 3:  # CYLINDER
                circles[key] = (p.x, p.y, 0.5 * float(mk.scale.x))
            elif int(mk.type) == 1 and "ship" in str(mk.ns).lower():  # CUBE
                ships[key] = (p.x, p.y, _quat_yaw(mk.pose.orientation), 0.5 * float(mk.scale.x), 0.5 * float(mk.scale.y))
        try:
            t_ref = stamp_ns(arr.markers[0]) if arr.markers else t_ns
        except AttributeError:
            t_ref = t_ns
        frames.append((t_ref, dict(circles), dict(ships)))
    # (namespace, id) in numeric id order: the sim numbers ships in the scenario's order
    c_keys = sorted({k for _, c, _ in frames for k in c}, key=lambda k: (str(k[0]), int(k[1])))
    s_keys = sorted({k for _, _, s in frames for k in s}, key=lambda k: (str(k[0]), int(k[1])))
    out_c = np.zeros((n, len(c_keys), 3))
    out_s = np.zeros((n, len(s_keys), 5))
    times = np.array([f[0] for f in frames])
    for k, t in enumerate(stamps_ns):
        j = int(np.searchsorted(times, t, side="right")) - 1
        j = max(j, 0)
        _, c, s = frames[j]
        for a, key in enumerate(c_keys):
            if key in c:
                out_c[k, a] = c[key]
        for a, key in enumerate(s_keys):
            if key in s:
                out_s[k, a] = s[key]
    return out_c, out_s


def trajectory_from_bag(path: str | Path, scenario=None, *, namespace: str = "", reader: str = "rosbags"):
    """A :class:`~usv_formation.core.trajectory.Trajectory` of a recorded sim run.

    Steps are the stamps at which every vessel's ``odom`` was recorded (the sim stamps all
    observations of one step alike); ``namespace`` selects a namespaced world (found by itself
    when the bag holds just one). ``scenario`` (a :class:`Scenario` or a name/path) gives
    the static geometry and goal for the plot and the summary; by default it is the one named
    in ``sim/status`` (if the sim reports it there), else the number of followers found in the
    bag must do and a bare placeholder scenario is used.

    Taken from the bag: ``t``, ``eta``, ``nu`` (``<vessel>/odom``), ``expected``
    (``formation/expected``), ``follower_error`` (from ``expected`` and the positions),
    circles and ship boxes (``world/markers`` cylinders and ``ship`` cubes), the outcome
    (``sim/status``, else ``"unknown"``). Approximated, since no topic carries them:
    ``rudder`` is the *commanded* rudder angle (the actuator's lag and rate limit are not
    in the bag) and ``clearance`` is the shortest lidar range (an upper bound of the true
    distance to the nearest surface; beams are 15 deg apart). As in :func:`run_episode`,
    the command recorded at step k is the one that answered step k-1 (0 at the start).
    """
    from ..core.trajectory import Trajectory

    ns = namespace.strip("/")
    pre = f"/{ns}/" if ns else "/"
    data = (read_bag if reader == "rosbags" else read_bag_mcap)(path)
    if not ns and "/leader/odom" not in data:  # one namespaced world in the bag: take it
        cands = sorted(t[: -len("leader/odom")] for t in data if t.endswith("/leader/odom"))
        if len(cands) == 1:
            pre = cands[0]
        elif len(cands) > 1:
            raise BagError(f"bag {str(path)!r} holds several worlds {cands}; pass namespace=")

    def topic(name):
        for cand in (pre + name,) if pre != "/" else (pre + name, name):
            if cand in data:
                return data[cand]
        return []

    leader_odom = topic("leader/odom")
    if not leader_odom:
        raise BagError(f"bag {str(path)!r} has no {pre}leader/odom messages; topics: {sorted(data)}")
    n_f = 0
    while topic(f"follower_{n_f + 1}/odom"):
        n_f += 1
    vessels = ["leader"] + [f"follower_{i}" for i in range(1, n_f + 1)]
    by_stamp = []
    for v in vessels:
        d = {}
        for _, m in topic(f"{v}/odom"):
            d[stamp_ns(m)] = m
        by_stamp.append(d)
    stamps = sorted(set.intersection(*(set(d) for d in by_stamp)))
    if not stamps:
        raise BagError(f"bag {str(path)!r}: no step has the odometry of all of {vessels}")
    stamps_arr = np.array(stamps, dtype=np.int64)
    T, V = len(stamps), len(vessels)
    eta = np.zeros((T, V, 3))
    nu = np.zeros((T, V, 3))
    for j, d in enumerate(by_stamp):
        for k, s in enumerate(stamps):
            eta[k, j], nu[k, j] = _odom_state(d[s])

    rudder = np.zeros((T, V))
    speed_cmd = np.zeros((T, V))
    index = {s: k for k, s in enumerate(stamps)}
    for j, v in enumerate(vessels):
        for _, m in topic(f"{v}/cmd"):
            k = index.get(stamp_ns(m))
            if k is not None and k + 1 < T:
                rudder[k + 1, j], speed_cmd[k + 1, j] = _cmd_values(m)

    clearance = np.full((T, V), np.inf)
    for j, v in enumerate(vessels):
        for _, m in topic(f"{v}/scan"):
            k = index.get(stamp_ns(m))
            if k is not None:
                r = np.asarray(m.ranges, dtype=float)
                r = r[np.isfinite(r)]
                clearance[k, j] = float(r.min()) if r.size else float(m.range_max)
    for j in range(V):  # steps without a scan take the previous one
        col = clearance[:, j]
        last = np.nan
        for k in range(T):
            if np.isfinite(col[k]):
                last = col[k]
            else:
                col[k] = last
        col[~np.isfinite(col)] = 60.0

    expected = np.full((T, n_f, 2), np.nan)
    exp_msgs = {stamp_ns(m): m for _, m in topic("formation/expected")}
    last = None
    for k, s in enumerate(stamps):
        m = exp_msgs.get(s, last)
        if m is not None and len(m.poses) >= n_f:
            expected[k] = [[p.position.x, p.position.y] for p in m.poses[:n_f]]
            last = m
    if n_f and np.isnan(expected).all():
        expected = eta[:, 1:, :2].copy()  # no expected positions recorded: zero error
    follower_error = np.hypot(*(expected - eta[:, 1:, :2]).transpose(2, 0, 1)) if n_f else np.zeros((T, 0))
    follower_error = np.nan_to_num(follower_error, nan=0.0)

    circles, ships = _markers_to_obstacles(topic("world/markers"), stamps_arr)
    name, outcome = _scenario_name_from_status(topic("sim/status"))
    goals = topic("leader/goal")
    goal_xy = [goals[-1][1].pose.position.x, goals[-1][1].pose.position.y] if goals else None
    sc = _resolve_scenario(scenario if scenario is not None else name, n_f, goal_xy)
    if sc.n_followers != n_f and n_f:
        raise BagError(f"scenario {sc.name!r} has {sc.n_followers} followers, the bag {n_f}")
    return Trajectory.from_arrays(
        sc, t=stamps_arr.astype(float) * 1e-9,
        eta=eta, nu=nu, rudder=rudder, speed_cmd=speed_cmd, expected=expected, follower_error=follower_error,
        clearance=clearance, circles=circles, ships=ships, outcome=outcome or "unknown")


def _resolve_scenario(scenario, n_followers: int, goal_xy=None):
    from ..core.params import ParameterError
    from ..core.scenario import Scenario, load_scenario, parse_scenario

    if isinstance(scenario, Scenario):
        return scenario
    if scenario:
        try:
            return load_scenario(scenario)
        except ParameterError:
            pass
    # a bare placeholder: no static geometry, goal at the origin, ring layout
    return parse_scenario({
        "name": str(scenario or "bag"), "kind": "scripted", "duration": 1.0,
        "leader": {"start": [0.0, 0.0, 0.0], "goal": [float(g) for g in (goal_xy or (0.0, 0.0))]},
        "formation": {"layout": "ring", "n_followers": max(1, n_followers), "spacing": 1.0},
    }, source="bag")
