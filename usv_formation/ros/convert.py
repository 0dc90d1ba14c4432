"""Message <-> numpy conversion for the ROS 2 layer (no node logic, no publishers).

Conventions (``msg_docs/topics.md``): world frame ``map`` is ENU; ``<vessel>/base_link`` is x
forward, y left; SI units; yaw counter-clockwise from east.

- Odometry: ``header.frame_id = 'map'``, ``child_frame_id = '<vessel>/base_link'``; the pose
  (x, y, yaw as a quaternion about z) is in ``map``; the twist is in the child frame:
  ``linear.x = u`` (surge), ``linear.y = v`` (sway), ``angular.z = r`` (yaw rate). Covariances
  are left at zero (the simulation is exact).
- LaserScan: 24 beams, beam ``k`` at ``2*pi*k/24`` counter-clockwise from the bow
  (``angle_min = 0``, ``angle_increment = 2*pi/24``, ``angle_max = 2*pi*23/24``),
  ``range_min = 0``, ``range_max = 60``. A beam with no return reads exactly ``60.0``, as the
  engine returns it (REP-117 would use +inf; the engine's value is kept so that a scan
  round-trips exactly and a policy sees on ROS what it saw in training). Ranges travel as
  float32 (about 4 micrometres of rounding at 60 m; 60.0 itself is exact).
- Command (JointState): ``name = ['rudder', 'surge']``, rudder angle (rad) in ``position``,
  commanded speed (m/s) in ``velocity``; ``header.stamp`` = stamp of the observation answered.
  :func:`parse_cmd` finds the joints by name (any order) and raises :class:`CommandError`
  for anything it cannot read as one finite command. It does not clamp: the action space
  (+-20 deg, [0, 5] m/s) is enforced by the simulator, which clamps with a warning.
  :func:`cmd_msg` fills ``effort`` with zeros (one entry per name, as JointState asks; the
  value is unused): Fast CDR pads an *empty* trailing float64[] with 4 bytes, which
  ``rosbags`` (0.11) then refuses to read from a recording ("CDR message size mismatch").
- Rudder state (JointState, ``<vessel>/joint_states``): ``name = ['rudder']``, the *actual*
  rudder angle (rad, after the servo's lag and rate limit) in ``position``, its mean rate over
  the last control period (rad/s; 0 at an episode's start) in ``velocity``, ``effort`` zero
  (unused). No array is left empty, for the same rosbags reason.

Builders accept an optional ``out=`` message that is filled in place instead of allocating a
new one (the simulator reuses its messages; publishing and serialising copy them).
"""

from __future__ import annotations

import array
import math
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, PoseArray, PoseStamped
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, LaserScan
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

MAP_FRAME = "map"
N_BEAMS = 24
MAX_RANGE = 60.0
ANGLE_INCREMENT = 2.0 * math.pi / N_BEAMS
RUDDER_JOINT = "rudder"
SURGE_JOINT = "surge"
CMD_JOINTS = (RUDDER_JOINT, SURGE_JOINT)
_NS = 1_000_000_000

# marker namespaces, one per kind; ids are the index within the kind (stable over a run)
NS_CIRCLES = "circles"
NS_POLYGONS = "polygons"
NS_COASTLINES = "coastlines"
NS_TARGET_SHIPS = "target_ships"
MARKER_HEIGHT = 1.0  # m, drawn height of obstacles
SHIP_HEIGHT = 3.0  # m, drawn height of target-ship hulls
LINE_WIDTH = 0.6  # m, polygon / coastline outline width


class CommandError(ValueError):
    """A command message that cannot be read as one finite [rudder, speed] command."""


# ---------------------------------------------------------------------------- time
def stamp_from_ns(ns: int) -> Time:
    """``builtin_interfaces/Time`` from integer nanoseconds (>= 0)."""
    ns = int(ns)
    if ns < 0:
        raise ValueError(f"a stamp cannot be negative, got {ns} ns")
    sec, nsec = divmod(ns, _NS)
    if sec > 2**31 - 1:
        raise ValueError(f"stamp {ns} ns overflows builtin_interfaces/Time.sec (int32)")
    return Time(sec=sec, nanosec=nsec)


def stamp_from_seconds(t: float) -> Time:
    """``builtin_interfaces/Time`` from seconds, rounded to the nearest nanosecond."""
    t = float(t)
    if not math.isfinite(t):
        raise ValueError(f"a stamp must be finite, got {t!r} s")
    return stamp_from_ns(round(t * _NS))


def ns_from_stamp(stamp: Time) -> int:
    """Integer nanoseconds of a stamp (exact; use it to compare stamps)."""
    return ns_from_sec_nanosec(stamp.sec, stamp.nanosec)


def ns_from_sec_nanosec(sec: int, nanosec: int) -> int:
    return sec * _NS + nanosec


def seconds_from_sec_nanosec(sec: int, nanosec: int) -> float:
    return sec + nanosec * 1e-9


def seconds_from_stamp(stamp: Time) -> float:
    return seconds_from_sec_nanosec(stamp.sec, stamp.nanosec)


# ---------------------------------------------------------------------------- names
def vessel_names(n_followers: int) -> list[str]:
    """``['leader', 'follower_1', ..., 'follower_F']`` (vessel index order of the engine)."""
    n = int(n_followers)
    if n < 0:
        raise ValueError(f"n_followers must be >= 0, got {n_followers!r}")
    return ["leader"] + [f"follower_{i}" for i in range(1, n + 1)]


def base_link(vessel: str) -> str:
    return f"{vessel}/base_link"


# ---------------------------------------------------------------------------- geometry helpers
def _yaw_quaternion(q, yaw: float) -> None:
    h = 0.5 * float(yaw)
    q.x = 0.0
    q.y = 0.0
    q.z = math.sin(h)
    q.w = math.cos(h)


def yaw_from_xyzw(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rad, about z) of the quaternion ``(x, y, z, w)``; exact for the pure-yaw quaternions published here."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_from_quaternion(q) -> float:
    """Yaw (rad, about z) of a ``geometry_msgs/Quaternion`` (:func:`yaw_from_xyzw`)."""
    return yaw_from_xyzw(q.x, q.y, q.z, q.w)


def _pose(pose: Pose, x: float, y: float, yaw: float) -> Pose:
    pose.position.x = float(x)
    pose.position.y = float(y)
    pose.position.z = 0.0
    _yaw_quaternion(pose.orientation, yaw)
    return pose


# ---------------------------------------------------------------------------- odometry
def odom_msg(stamp: Time, vessel: str, eta, nu, out: Odometry | None = None) -> Odometry:
    """``nav_msgs/Odometry`` of one vessel: pose ``eta = [x, y, psi]`` in ``map``, twist
    ``nu = [u, v, r]`` in ``<vessel>/base_link``."""
    m = out if out is not None else Odometry()
    m.header.stamp = stamp
    m.header.frame_id = MAP_FRAME
    m.child_frame_id = base_link(vessel)
    _pose(m.pose.pose, eta[0], eta[1], eta[2])
    tw = m.twist.twist
    tw.linear.x = float(nu[0])
    tw.linear.y = float(nu[1])
    tw.linear.z = 0.0
    tw.angular.x = 0.0
    tw.angular.y = 0.0
    tw.angular.z = float(nu[2])
    return m


def odom_to_state(msg: Odometry) -> tuple[np.ndarray, np.ndarray]:
    """``(eta, nu)`` as float64 arrays (3,) from an Odometry published by :func:`odom_msg`."""
    p = msg.pose.pose
    tw = msg.twist.twist
    eta = np.array([p.position.x, p.position.y, yaw_from_quaternion(p.orientation)])
    nu = np.array([tw.linear.x, tw.linear.y, tw.angular.z])
    return eta, nu


# ---------------------------------------------------------------------------- lidar
def scan_msg(stamp: Time, vessel: str, ranges, max_range: float = MAX_RANGE,
             out: LaserScan | None = None) -> LaserScan:
    """``sensor_msgs/LaserScan`` of a 24-beam lidar; no-return beams read ``max_range``."""
    r = np.asarray(ranges, dtype=np.float32)
    if r.shape != (N_BEAMS,):
        raise ValueError(f"ranges must have shape ({N_BEAMS},), got {r.shape}")
    m = out if out is not None else LaserScan()
    m.header.stamp = stamp
    m.header.frame_id = base_link(vessel)
    m.angle_min = 0.0
    m.angle_max = ANGLE_INCREMENT * (N_BEAMS - 1)
    m.angle_increment = ANGLE_INCREMENT
    m.time_increment = 0.0
    m.scan_time = 0.0
    m.range_min = 0.0
    m.range_max = float(max_range)
    m.ranges = array.array("f", r.tobytes())
    return m


def scan_to_ranges(msg: LaserScan) -> np.ndarray:
    """The ranges as a float64 array (24,)."""
    return np.frombuffer(array.array("f", msg.ranges).tobytes(), dtype=np.float32).astype(np.float64)


# ---------------------------------------------------------------------------- commands
def cmd_msg(stamp: Time, rudder_rad: float, speed_mps: float, out: JointState | None = None) -> JointState:
    """``sensor_msgs/JointState`` command: rudder angle in ``position``, speed in ``velocity``."""
    m = out if out is not None else JointState()
    m.header.stamp = stamp
    m.name = list(CMD_JOINTS)
    m.position = [float(rudder_rad), 0.0]
    m.velocity = [0.0, float(speed_mps)]
    m.effort = [0.0, 0.0]  # unused; see the module docstring
    return m


def parse_cmd(msg: JointState) -> tuple[float, float]:
    """``(rudder rad, speed m/s)`` from a command; :class:`CommandError` if it is malformed.

    Joints are found by name in any order; both ``rudder`` and ``surge`` must be there, and
    nothing else. ``position[rudder]`` and ``velocity[surge]`` must exist and be finite.
    """
    names = list(msg.name)
    unknown = [n for n in names if n not in CMD_JOINTS]
    if unknown:
        raise CommandError(f"unknown joint name(s) {unknown}; a command has joints {list(CMD_JOINTS)}")
    if len(set(names)) != len(names):
        raise CommandError(f"repeated joint names {names}; a command has joints {list(CMD_JOINTS)} once each")
    missing = [n for n in CMD_JOINTS if n not in names]
    if missing:
        raise CommandError(f"missing joint name(s) {missing}; got {names}, need {list(CMD_JOINTS)}")
    ir, isu = names.index(RUDDER_JOINT), names.index(SURGE_JOINT)
    pos, vel = msg.position, msg.velocity
    if len(pos) <= ir:
        raise CommandError(f"position has {len(pos)} entries, the rudder angle is joint {ir} "
                           f"(name {names}); position must have one entry per name")
    if len(vel) <= isu:
        raise CommandError(f"velocity has {len(vel)} entries, the surge speed is joint {isu} "
                           f"(name {names}); velocity must have one entry per name")
    rudder, speed = float(pos[ir]), float(vel[isu])
    if not math.isfinite(rudder):
        raise CommandError(f"rudder angle (position[{ir}]) is not finite: {rudder!r}")
    if not math.isfinite(speed):
        raise CommandError(f"surge speed (velocity[{isu}]) is not finite: {speed!r}")
    return rudder, speed


def joint_state_msg(stamp: Time, vessel: str, rudder_rad: float, rudder_rate: float = 0.0,
                    out: JointState | None = None) -> JointState:
    """``sensor_msgs/JointState`` of a vessel's rudder: actual angle (rad) in ``position``, rate
    (rad/s) in ``velocity``; ``header.frame_id = '<vessel>/base_link'``."""
    m = out if out is not None else JointState()
    m.header.stamp = stamp
    m.header.frame_id = base_link(vessel)
    m.name = [RUDDER_JOINT]
    m.position = [float(rudder_rad)]
    m.velocity = [float(rudder_rate)]
    m.effort = [0.0]  # unused; an empty float64[] would make the recording unreadable by rosbags
    return m


def rudder_from_joint_state(msg: JointState) -> float:
    """The rudder angle (rad) of a ``<vessel>/joint_states`` message; :class:`ValueError` if
    there is no joint ``rudder`` with a finite position."""
    names = list(msg.name)
    if RUDDER_JOINT not in names:
        raise ValueError(f"joint state has no joint {RUDDER_JOINT!r} (names {names})")
    i = names.index(RUDDER_JOINT)
    if len(msg.position) <= i:
        raise ValueError(f"joint state has {len(msg.position)} positions, the rudder is joint {i}")
    r = float(msg.position[i])
    if not math.isfinite(r):
        raise ValueError(f"rudder angle is not finite: {r!r}")
    return r


# ---------------------------------------------------------------------------- goal, formation
def goal_msg(stamp: Time, xy, out: PoseStamped | None = None) -> PoseStamped:
    """The leader's goal as ``geometry_msgs/PoseStamped`` in ``map`` (orientation: identity)."""
    m = out if out is not None else PoseStamped()
    m.header.stamp = stamp
    m.header.frame_id = MAP_FRAME
    _pose(m.pose, xy[0], xy[1], 0.0)
    return m


def expected_msg(stamp: Time, expected, chi: float, out: PoseArray | None = None) -> PoseArray:
    """Expected follower positions (F, 2) (eqs. 2-3) as ``geometry_msgs/PoseArray`` in ``map``,
    each oriented along the formation's path direction ``chi`` (rad)."""
    e = np.asarray(expected, dtype=float).reshape(-1, 2)
    m = out if out is not None else PoseArray()
    m.header.stamp = stamp
    m.header.frame_id = MAP_FRAME
    poses = m.poses
    if len(poses) != len(e):
        poses = [Pose() for _ in range(len(e))]
    for p, (x, y) in zip(poses, e):
        _pose(p, x, y, chi)
    m.poses = poses
    return m


def expected_to_array(msg: PoseArray) -> np.ndarray:
    return np.array([[p.position.x, p.position.y] for p in msg.poses]).reshape(-1, 2)


# ---------------------------------------------------------------------------- markers
_COLORS = {
    NS_CIRCLES: (0.85, 0.25, 0.2, 0.9),
    NS_POLYGONS: (0.55, 0.4, 0.25, 1.0),
    NS_COASTLINES: (0.1, 0.6, 0.2, 1.0),
    NS_TARGET_SHIPS: (1.0, 0.6, 0.0, 0.9),
}


def _marker(stamp: Time, ns: str, mid: int, mtype: int) -> Marker:
    mk = Marker()
    mk.header.stamp = stamp
    mk.header.frame_id = MAP_FRAME
    mk.ns = ns
    mk.id = int(mid)
    mk.type = mtype
    mk.action = Marker.ADD
    mk.pose.orientation.w = 1.0
    mk.color = ColorRGBA(r=_COLORS[ns][0], g=_COLORS[ns][1], b=_COLORS[ns][2], a=_COLORS[ns][3])
    mk.frame_locked = False
    return mk


def _circle_marker(mk: Marker, x: float, y: float, r: float) -> None:
    if r > 0.0:
        mk.action = Marker.ADD
        mk.pose.position.x = float(x)
        mk.pose.position.y = float(y)
        mk.pose.position.z = 0.5 * MARKER_HEIGHT
        mk.scale.x = mk.scale.y = 2.0 * float(r)
        mk.scale.z = MARKER_HEIGHT
    else:  # an unused circle slot (e.g. fewer obstacles this episode): remove its marker
        mk.action = Marker.DELETE


def _ship_marker(mk: Marker, box) -> None:
    x, y, heading, half_len, half_beam = (float(v) for v in box)
    _pose(mk.pose, x, y, heading)
    mk.pose.position.z = 0.5 * SHIP_HEIGHT
    mk.scale.x = 2.0 * half_len
    mk.scale.y = 2.0 * half_beam
    mk.scale.z = SHIP_HEIGHT


def _line(points, closed: bool) -> list[Point]:
    pts = [Point(x=float(x), y=float(y), z=0.0) for x, y in np.asarray(points, dtype=float)]
    if closed and pts:
        pts.append(Point(x=pts[0].x, y=pts[0].y, z=0.0))
    return pts


def markers_msg(stamp: Time, world: Any, env: int = 0) -> MarkerArray:
    """Obstacles, coastlines and target ships of one environment of a ``World``.

    The array starts with a ``DELETEALL`` (clears markers of an earlier run), then:
    ``circles`` (CYLINDER, id = circle slot, diameter 2r, ``DELETE`` for an unused slot),
    ``polygons`` (closed LINE_STRIP), ``coastlines`` (open LINE_STRIP), ``target_ships``
    (CUBE with the ship's length x beam, oriented along its heading). All in ``map``.
    """
    out = MarkerArray()
    clear = Marker()
    clear.header.stamp = stamp
    clear.header.frame_id = MAP_FRAME
    clear.action = Marker.DELETEALL
    markers = [clear]
    for k, (x, y, r) in enumerate(world.circles[env]):
        mk = _marker(stamp, NS_CIRCLES, k, Marker.CYLINDER)
        _circle_marker(mk, x, y, r)
        markers.append(mk)
    for k, poly in enumerate(world.scenario.polygons):
        mk = _marker(stamp, NS_POLYGONS, k, Marker.LINE_STRIP)
        mk.scale.x = LINE_WIDTH
        mk.points = _line(poly, closed=True)
        markers.append(mk)
    for k, line in enumerate(world.scenario.coastlines):
        mk = _marker(stamp, NS_COASTLINES, k, Marker.LINE_STRIP)
        mk.scale.x = LINE_WIDTH
        mk.points = _line(line, closed=False)
        markers.append(mk)
    for k in range(world.n_ships):
        mk = _marker(stamp, NS_TARGET_SHIPS, k, Marker.CUBE)
        _ship_marker(mk, world.boxes[env, k])
        markers.append(mk)
    out.markers = markers
    return out


def markers_have_motion(world: Any) -> bool:
    """True if the world's markers move (moving circles, random obstacles or target ships)."""
    sc = world.scenario
    return bool(len(sc.moving_circles) or sc.random is not None or world.n_ships)


def update_markers(msg: MarkerArray, stamp: Time, world: Any, env: int = 0) -> MarkerArray:
    """Refresh, in place, the moving markers (circles, target ships) of an array made by
    :func:`markers_msg` for the same world; the structure (and every id) stays the same."""
    markers = msg.markers
    markers[0].header.stamp = stamp
    i = 1
    for x, y, r in world.circles[env]:
        mk = markers[i]
        mk.header.stamp = stamp
        _circle_marker(mk, x, y, r)
        i += 1
    for _ in range(len(world.scenario.polygons) + len(world.scenario.coastlines)):
        markers[i].header.stamp = stamp
        i += 1
    for k in range(world.n_ships):
        mk = markers[i]
        mk.header.stamp = stamp
        _ship_marker(mk, world.boxes[env, k])
        i += 1
    return msg


# ---------------------------------------------------------------------------- clock
def clock_msg(t, out: Clock | None = None) -> Clock:
    """``rosgraph_msgs/Clock`` at ``t``: seconds (float) or a ``builtin_interfaces/Time``."""
    m = out if out is not None else Clock()
    m.clock = t if isinstance(t, Time) else stamp_from_seconds(t)
    return m


__all__ = [
    "CommandError", "MAP_FRAME", "N_BEAMS", "MAX_RANGE", "CMD_JOINTS",
    "stamp_from_seconds", "stamp_from_ns", "seconds_from_stamp", "ns_from_stamp",
    "vessel_names", "base_link", "yaw_from_quaternion",
    "odom_msg", "odom_to_state", "scan_msg", "scan_to_ranges", "cmd_msg", "parse_cmd",
    "joint_state_msg", "rudder_from_joint_state",
    "goal_msg", "expected_msg", "expected_to_array", "markers_msg", "update_markers",
    "markers_have_motion", "clock_msg",
]
