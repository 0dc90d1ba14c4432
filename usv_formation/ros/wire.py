"""The per-step messages as their CDR bytes: write and read ``Odometry``, ``LaserScan``, the
two ``JointState`` kinds (commands, rudder states) and the goal's ``PoseStamped`` without
rclpy's Python message objects.

Why: in lockstep every step sends 7 odometries and 7 scans and takes 7 commands, and every
agent takes 2-7 odometries, a scan and maybe its rudder state. rclpy converts each message
between its Python object and C on every publish and take: in-process an ``Odometry`` costs
30 us to build and serialise and 94 us to deserialise and convert, against 2 and 5 us here
(``bench/wire_messages.py``), and one F-ORCA ``follower_node`` in lockstep went from 1.95 to
1.34 CPU ms per step (``bench/follower_node_cpu.py``; docs/benchmarks.md).

How: a :class:`Layout` is the message's CDR bytes as :mod:`usv_formation.ros.convert` builds
it, serialised by rclpy itself, with sentinel values in the fields that change per step (the
stamp, the pose, the twist, the ranges, the joint values); their offsets are found in those
bytes by their sentinels, so the offsets are rclpy's serialiser's, not written out here.
Writing packs the fields at their offsets (``struct``) and copies the bytes. Reading takes
the fast path only for bytes equal to the layout's outside those fields and outside the CDR
alignment padding (same length, same frame ids and joint names, the contract's scan geometry,
zero covariances). The padding is the one thing computed here, from the message's type
(:func:`cdr_padding`; a layout whose computed size differs from rclpy's bytes is refused, and
``test_wire.py`` checks that the padding is exactly what rclpy's deserialiser ignores), and it
is zeroed in the template: Fast CDR
leaves it as it finds its buffer, so two processes' serialisations of one message differ
there. Anything else (another publisher's frame ids, a scan of another layout, joints in
another order) is deserialised by rclpy and converted by
:mod:`usv_formation.ros.convert` as before, with the same checks and errors, so a reader
accepts exactly what the typed path accepted and reads the same values (``test_wire.py``
checks both, bit for bit).

A reading that the typed path would refuse (a scan of another geometry, a non-finite rudder,
a malformed command) is still a reading, of its stamp, carrying the error: the node refuses
it where it refused the message before (answering the observation, applying the command).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message
from rosidl_parser.definition import AbstractSequence, AbstractString, Array, BasicType, NamespacedType

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState, LaserScan

from ..core.lidar import N_BEAMS
from . import convert

__all__ = ["scan_ranges", "Layout", "OdomReading", "ScanReading", "RudderReading", "CmdReading", "OdomWire", "ScanWire",
           "RudderWire", "CmdWire", "GoalReading", "GoalWire", "odom_reading", "scan_reading", "rudder_reading",
           "cmd_reading", "goal_reading"]

# a stamp no sim writes (nanosec < 1e9, as builtin_interfaces/Time asks), found by its 8 bytes
_SENTINEL_SEC, _SENTINEL_NSEC = 0x2A5B7C1D, 0x2E3D4C5B
#: CDR little-endian encapsulation (the payload's first two bytes); the offsets assume it
_CDR_LE = b"\x00\x01"


_BASIC_SIZES = {"boolean": 1, "octet": 1, "char": 1, "uint8": 1, "int8": 1, "int16": 2, "uint16": 2, "int32": 4,
                "uint32": 4, "float": 4, "int64": 8, "uint64": 8, "double": 8}
_HEADER = 4  # the CDR encapsulation header before the payload


def cdr_padding(msg: Any) -> tuple[list[int], int]:
    """The positions of ``msg``'s CDR alignment padding in its serialised bytes (header included), and
    the bytes' length, from its type: classic CDR, as Fast CDR writes it for ROS 2 (each primitive
    aligned to its size from the payload's start; strings and sequences a uint32 length first;
    a sequence's elements aligned even when it is empty). ``ValueError`` for a type it does not know."""
    pad: list[int] = []
    pos = 0

    def align(n: int) -> None:
        nonlocal pos
        r = -pos % n
        pad.extend(range(_HEADER + pos, _HEADER + pos + r))
        pos += r

    def basic(typename: str, count: int = 1) -> None:
        nonlocal pos
        if typename not in _BASIC_SIZES:
            raise ValueError(f"CDR layout of a {typename!r} field is not known here")
        size = _BASIC_SIZES[typename]
        align(size)
        pos += size * count

    def walk(value: Any, t: Any) -> None:
        nonlocal pos
        if isinstance(t, BasicType):
            basic(t.typename)
        elif isinstance(t, AbstractString):  # not wstrings (AbstractWString): UTF-16, not here
            align(4)
            pos += 4 + len(value.encode()) + 1
        elif isinstance(t, NamespacedType):
            for name, slot_type in zip(value.get_fields_and_field_types(), value.SLOT_TYPES):
                walk(getattr(value, name), slot_type)
        elif isinstance(t, (Array, AbstractSequence)):
            if isinstance(t, AbstractSequence):
                align(4)
                pos += 4
            if isinstance(t.value_type, BasicType):
                basic(t.value_type.typename, len(value))
            else:
                for item in value:
                    walk(item, t.value_type)
        else:
            raise ValueError(f"CDR layout of a {type(t).__name__} field is not known here")

    for name, slot_type in zip(msg.get_fields_and_field_types(), msg.SLOT_TYPES):
        walk(getattr(msg, name), slot_type)
    return pad, _HEADER + pos


def _sentinels(n: int, group: int) -> list[float]:
    """``n`` floats whose bytes (as float64 or float32) occur nowhere else in a template."""
    return [-(1.0 + group / 64.0 + k / 4096.0) * 2.0 ** -77 for k in range(n)]


class Layout:
    """One message's CDR bytes with per-step fields at fixed offsets.

    ``msg`` is the message as it will be sent, except that each group of fields named in
    ``groups`` (name -> (struct format without byte order, the sentinel values set in it))
    holds those sentinels. Every group must appear exactly once and contiguously in the
    serialised bytes; the rest is the constant part a fast read compares.
    """

    def __init__(self, msg: Any, groups: dict[str, tuple[str, list]]):
        self.msg_type = type(msg)
        tname = self.msg_type.__name__
        template = bytearray(serialize_message(msg))
        if template[:2] != _CDR_LE:
            raise ValueError(f"{tname}: not little-endian CDR ({bytes(template[:4])!r})")
        padding, size = cdr_padding(msg)
        if size != len(template):
            raise ValueError(f"{tname}: its CDR layout here has {size} bytes, rclpy serialised {len(template)}")
        # the encapsulation options (bytes 2-3) and the padding: no reader looks at them
        ignored = {2, 3, *padding}
        for i in ignored:
            template[i] = 0
        template = bytes(template)
        self.template = template
        self.fields: dict[str, tuple[struct.Struct, int]] = {}
        spans = []
        for name, (fmt, values) in groups.items():
            st = struct.Struct("<" + fmt)
            pattern = st.pack(*values)
            off = template.find(pattern)
            if off < 0 or template.find(pattern, off + 1) >= 0:
                raise ValueError(f"{tname}: field group {name!r} not found once in its CDR bytes")
            self.fields[name] = (st, off)
            spans.append((off, off + st.size))
        in_group = set()
        for a, b in spans:
            in_group.update(range(a, b))
        if in_group & ignored:
            raise ValueError(f"{tname}: a field group overlaps the CDR padding")
        compared = [i for i in range(len(template)) if i not in in_group and i not in ignored]
        # runs of compared bytes -> (start, end, bytes)
        self.constant = []
        for i in compared:
            if self.constant and self.constant[-1][1] == i:
                self.constant[-1][1] = i + 1
            else:
                self.constant.append([i, i + 1])
        self.constant = [(a, b, template[a:b]) for a, b in self.constant]
        self.buffer = bytearray(template)

    def matches(self, data: bytes) -> bool:
        """Whether ``data`` equals the template outside the per-step fields and the padding."""
        if len(data) != len(self.template):
            return False
        for a, b, part in self.constant:
            if data[a:b] != part:
                return False
        return True

    def offset(self, name: str) -> int:
        return self.fields[name][1]


def _stamp_group() -> tuple[str, list]:
    return "iI", [_SENTINEL_SEC, _SENTINEL_NSEC]


def _sentinel_stamp() -> Time:
    return Time(sec=_SENTINEL_SEC, nanosec=_SENTINEL_NSEC)


@dataclass(frozen=True, slots=True)
class _Stamped:
    sec: int
    nanosec: int

    @property
    def key(self) -> int:
        """Integer nanoseconds (:func:`usv_formation.ros.convert.ns_from_stamp`)."""
        return convert.ns_from_sec_nanosec(self.sec, self.nanosec)

    @property
    def t(self) -> float:
        """Seconds (:func:`usv_formation.ros.convert.seconds_from_stamp`)."""
        return convert.seconds_from_sec_nanosec(self.sec, self.nanosec)


@dataclass(frozen=True, slots=True)
class OdomReading(_Stamped):
    """An ``Odometry``: ``eta = [x, y, psi]`` and ``nu = [u, v, r]`` as :func:`convert.odom_to_state` gives them."""
    eta: np.ndarray
    nu: np.ndarray


@dataclass(frozen=True, slots=True)
class ScanReading(_Stamped):
    """A ``LaserScan``: the 24 ranges (float64) and ``range_max``; ``error`` where the scan's geometry is
    not the contract's (:func:`usv_formation.ros.senses.scan_ranges` refused it)."""
    ranges: np.ndarray | None
    range_max: float
    error: str | None = None


@dataclass(frozen=True, slots=True)
class RudderReading(_Stamped):
    """A ``<vessel>/joint_states``: the actual rudder angle (rad); ``error`` where it has none that is finite."""
    rudder: float
    error: str | None = None


@dataclass(frozen=True, slots=True)
class CmdReading(_Stamped):
    """A command: ``(rudder rad, speed m/s)``; ``error`` where :func:`convert.parse_cmd` refused it."""
    rudder: float
    speed: float
    error: str | None = None

    def command(self) -> tuple[float, float]:
        """``(rudder, speed)``, or :class:`convert.CommandError` with the refusal."""
        if self.error is not None:
            raise convert.CommandError(self.error)
        return self.rudder, self.speed


@dataclass(frozen=True, slots=True)
class GoalReading(_Stamped):
    """``leader/goal``: the goal's ``(x, y)`` (m, ``map``)."""
    xy: np.ndarray


def goal_reading(msg: PoseStamped) -> GoalReading:
    """The reading of a typed ``leader/goal``."""
    p = msg.pose.position
    return GoalReading(msg.header.stamp.sec, msg.header.stamp.nanosec, np.array([p.x, p.y], dtype=float))


def odom_reading(msg: Odometry) -> OdomReading:
    """The reading of a typed ``Odometry`` (:func:`convert.odom_to_state`)."""
    eta, nu = convert.odom_to_state(msg)
    return OdomReading(msg.header.stamp.sec, msg.header.stamp.nanosec, eta, nu)


def scan_ranges(scan) -> np.ndarray:
    """The ranges of a ``LaserScan`` (24,) after checking its beam layout against the contract."""
    r = convert.scan_to_ranges(scan)
    if r.shape != (N_BEAMS,):
        raise ValueError(f"scan has {r.shape[0]} ranges, the senses contract has {N_BEAMS} beams")
    inc = 2.0 * math.pi / N_BEAMS
    if abs(float(scan.angle_min)) > 1e-6 or abs(float(scan.angle_increment) - inc) > 1e-6:
        raise ValueError(f"scan layout angle_min = {scan.angle_min}, angle_increment = {scan.angle_increment} rad; "
                         f"the senses contract has 0 and {inc:.6f} rad (24 beams from the bow, counter-clockwise)")
    return r



def scan_reading(msg: LaserScan) -> ScanReading:
    """The reading of a typed ``LaserScan``, with the refusal of a geometry other than the contract's."""
    st = msg.header.stamp
    try:
        return ScanReading(st.sec, st.nanosec, scan_ranges(msg), float(msg.range_max))
    except ValueError as exc:
        return ScanReading(st.sec, st.nanosec, None, float(msg.range_max), str(exc))


def rudder_reading(msg: JointState) -> RudderReading:
    """The reading of a typed ``<vessel>/joint_states`` (:func:`convert.rudder_from_joint_state`)."""
    st = msg.header.stamp
    try:
        return RudderReading(st.sec, st.nanosec, convert.rudder_from_joint_state(msg))
    except ValueError as exc:
        return RudderReading(st.sec, st.nanosec, math.nan, str(exc))


def cmd_reading(msg: JointState) -> CmdReading:
    """The reading of a typed command (:func:`convert.parse_cmd`)."""
    st = msg.header.stamp
    try:
        return CmdReading(st.sec, st.nanosec, *convert.parse_cmd(msg))
    except convert.CommandError as exc:
        return CmdReading(st.sec, st.nanosec, math.nan, math.nan, str(exc))


class OdomWire:
    """``<vessel>/odom`` as :func:`convert.odom_msg` writes it (frame ``map``, child ``<vessel>/base_link``)."""

    def __init__(self, vessel: str):
        m = Odometry()
        m.header.stamp = _sentinel_stamp()
        m.header.frame_id = convert.MAP_FRAME
        m.child_frame_id = convert.base_link(vessel)
        p, q = m.pose.pose.position, m.pose.pose.orientation
        pose = _sentinels(7, 1)
        p.x, p.y, p.z, q.x, q.y, q.z, q.w = pose
        tw = m.twist.twist
        twist = _sentinels(6, 2)
        tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.x, tw.angular.y, tw.angular.z = twist
        self.layout = lay = Layout(m, {"stamp": _stamp_group(), "pose": ("7d", pose), "twist": ("6d", twist)})
        self._stamp, self._o_stamp = lay.fields["stamp"]
        self._pose, self._o_pose = lay.fields["pose"]
        self._twist, self._o_twist = lay.fields["twist"]

    def write(self, sec: int, nanosec: int, eta, nu) -> bytes:
        buf = self.layout.buffer
        self._stamp.pack_into(buf, self._o_stamp, sec, nanosec)
        h = 0.5 * float(eta[2])  # convert._yaw_quaternion
        self._pose.pack_into(buf, self._o_pose, float(eta[0]), float(eta[1]), 0.0, 0.0, 0.0, math.sin(h), math.cos(h))
        self._twist.pack_into(buf, self._o_twist, float(nu[0]), float(nu[1]), 0.0, 0.0, 0.0, float(nu[2]))
        return bytes(buf)

    def read(self, data: bytes) -> OdomReading:
        if self.layout.matches(data):
            sec, nsec = self._stamp.unpack_from(data, self._o_stamp)
            x, y, _, qx, qy, qz, qw = self._pose.unpack_from(data, self._o_pose)
            u, v, _, _, _, r = self._twist.unpack_from(data, self._o_twist)
            return OdomReading(sec, nsec, np.array([x, y, convert.yaw_from_xyzw(qx, qy, qz, qw)]), np.array([u, v, r]))
        return odom_reading(deserialize_message(data, Odometry))


class ScanWire:
    """``<vessel>/scan`` as :func:`convert.scan_msg` writes it (24 beams, the contract's geometry, 60 m)."""

    def __init__(self, vessel: str, max_range: float = convert.MAX_RANGE):
        ranges = [float(np.float32(x)) for x in _sentinels(convert.N_BEAMS, 3)]
        m = convert.scan_msg(_sentinel_stamp(), vessel, ranges, max_range)
        self.max_range = float(max_range)
        self.layout = lay = Layout(m, {"stamp": _stamp_group(), "ranges": (f"{convert.N_BEAMS}f", ranges)})
        self._stamp, self._o_stamp = lay.fields["stamp"]
        self._o_ranges = lay.offset("ranges")

    def write(self, sec: int, nanosec: int, ranges) -> bytes:
        r = np.asarray(ranges, dtype="<f4")  # convert.scan_msg's float32
        if r.shape != (convert.N_BEAMS,):
            raise ValueError(f"ranges must have shape ({convert.N_BEAMS},), got {r.shape}")
        buf = self.layout.buffer
        self._stamp.pack_into(buf, self._o_stamp, sec, nanosec)
        o = self._o_ranges
        buf[o:o + 4 * convert.N_BEAMS] = r.tobytes()
        return bytes(buf)

    def read(self, data: bytes) -> ScanReading:
        if self.layout.matches(data):
            sec, nsec = self._stamp.unpack_from(data, self._o_stamp)
            ranges = np.frombuffer(data, dtype="<f4", count=convert.N_BEAMS, offset=self._o_ranges).astype(np.float64)
            return ScanReading(sec, nsec, ranges, self.max_range)
        return scan_reading(deserialize_message(data, LaserScan))


class RudderWire:
    """``<vessel>/joint_states`` as :func:`convert.joint_state_msg` writes it (joint ``rudder``)."""

    def __init__(self, vessel: str):
        pos, vel = _sentinels(1, 4), _sentinels(1, 5)
        m = convert.joint_state_msg(_sentinel_stamp(), vessel, pos[0], vel[0])
        self.layout = lay = Layout(m, {"stamp": _stamp_group(), "position": ("d", pos), "velocity": ("d", vel)})
        self._stamp, self._o_stamp = lay.fields["stamp"]
        self._d, self._o_pos = lay.fields["position"]
        self._o_vel = lay.offset("velocity")

    def write(self, sec: int, nanosec: int, rudder: float, rate: float) -> bytes:
        buf = self.layout.buffer
        self._stamp.pack_into(buf, self._o_stamp, sec, nanosec)
        self._d.pack_into(buf, self._o_pos, float(rudder))
        self._d.pack_into(buf, self._o_vel, float(rate))
        return bytes(buf)

    def read(self, data: bytes) -> RudderReading:
        if self.layout.matches(data):
            sec, nsec = self._stamp.unpack_from(data, self._o_stamp)
            (r,) = self._d.unpack_from(data, self._o_pos)
            if math.isfinite(r):
                return RudderReading(sec, nsec, r)
        return rudder_reading(deserialize_message(data, JointState))


class CmdWire:
    """``<vessel>/cmd`` as :func:`convert.cmd_msg` writes it (joints ``rudder``, ``surge``)."""

    def __init__(self):
        pos, vel = _sentinels(2, 6), _sentinels(2, 7)
        m = convert.cmd_msg(_sentinel_stamp(), 0.0, 0.0)
        m.position, m.velocity = pos, vel
        self.layout = lay = Layout(m, {"stamp": _stamp_group(), "position": ("2d", pos), "velocity": ("2d", vel)})
        self._stamp, self._o_stamp = lay.fields["stamp"]
        self._dd, self._o_pos = lay.fields["position"]
        self._o_vel = lay.offset("velocity")

    def write(self, sec: int, nanosec: int, rudder: float, speed: float) -> bytes:
        buf = self.layout.buffer
        self._stamp.pack_into(buf, self._o_stamp, sec, nanosec)
        self._dd.pack_into(buf, self._o_pos, float(rudder), 0.0)
        self._dd.pack_into(buf, self._o_vel, 0.0, float(speed))
        return bytes(buf)

    def read(self, data: bytes) -> CmdReading:
        if self.layout.matches(data):
            sec, nsec = self._stamp.unpack_from(data, self._o_stamp)
            rudder = self._dd.unpack_from(data, self._o_pos)[0]
            speed = self._dd.unpack_from(data, self._o_vel)[1]
            if math.isfinite(rudder) and math.isfinite(speed):
                return CmdReading(sec, nsec, rudder, speed)
        return cmd_reading(deserialize_message(data, JointState))


class GoalWire:
    """``leader/goal`` as :func:`convert.goal_msg` writes it (frame ``map``, identity orientation)."""

    def __init__(self):
        m = PoseStamped()
        m.header.stamp = _sentinel_stamp()
        m.header.frame_id = convert.MAP_FRAME
        p, q = m.pose.position, m.pose.orientation
        pose = _sentinels(7, 8)
        p.x, p.y, p.z, q.x, q.y, q.z, q.w = pose
        self.layout = lay = Layout(m, {"stamp": _stamp_group(), "pose": ("7d", pose)})
        self._stamp, self._o_stamp = lay.fields["stamp"]
        self._pose, self._o_pose = lay.fields["pose"]

    def write(self, sec: int, nanosec: int, xy) -> bytes:
        buf = self.layout.buffer
        self._stamp.pack_into(buf, self._o_stamp, sec, nanosec)
        # convert._pose with yaw 0: the quaternion (0, 0, sin 0, cos 0)
        self._pose.pack_into(buf, self._o_pose, float(xy[0]), float(xy[1]), 0.0, 0.0, 0.0, math.sin(0.0), math.cos(0.0))
        return bytes(buf)

    def read(self, data: bytes) -> GoalReading:
        if self.layout.matches(data):
            sec, nsec = self._stamp.unpack_from(data, self._o_stamp)
            x, y = self._pose.unpack_from(data, self._o_pose)[:2]
            return GoalReading(sec, nsec, np.array([x, y]))
        return goal_reading(deserialize_message(data, PoseStamped))
