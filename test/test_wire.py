"""The per-step messages as bytes (usv_formation.ros.wire) against rclpy's typed path.

A writer's bytes must deserialise (by rclpy) to the message that ``convert`` builds, and a
reader must give, bit for bit, what the typed conversion gives: on the fast path (bytes from a
writer) and on the fallback (bytes from rclpy's typed serialiser, other frame ids, another scan
geometry, a malformed command), with the same refusals.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from sensor_msgs.msg import JointState, LaserScan  # noqa: E402

from usv_formation.ros import convert as cv  # noqa: E402
from usv_formation.ros import wire  # noqa: E402
from usv_formation.ros.senses import (follower_senses_from_msgs, follower_senses_from_readings,  # noqa: E402
                                      leader_senses_from_msgs, leader_senses_from_readings)


def _round_trip(msg):
    """The message as a reader receives it (float32 fields rounded)."""
    return deserialize_message(serialize_message(msg), type(msg))


def _states(seed: int, n: int = 50):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        ns = int(rng.integers(0, 2**31 - 1)) * 1_000_000_000 + int(rng.integers(0, 10**9))
        yield (cv.stamp_from_ns(ns), ns, rng.normal(size=3) * [300.0, 300.0, 4.0], rng.normal(size=3),
               rng.uniform(0.0, 60.0, cv.N_BEAMS), float(rng.uniform(-0.35, 0.35)), float(rng.uniform(0.0, 5.0)))


@pytest.mark.parametrize("vessel", ["leader", "follower_1", "follower_12"])
def test_odometry_written_and_read_as_the_typed_path_does(vessel):
    w = wire.OdomWire(vessel)
    for st, ns, eta, nu, *_ in _states(1):
        msg = cv.odom_msg(st, vessel, eta, nu)
        data = w.write(st.sec, st.nanosec, eta, nu)
        assert deserialize_message(data, Odometry) == _round_trip(msg)
        want_eta, want_nu = cv.odom_to_state(msg)
        assert w.layout.matches(data)
        for reading in (w.read(data), w.read(serialize_message(msg))):  # fast path, then rclpy's bytes
            assert (reading.key, reading.t) == (ns, cv.seconds_from_stamp(st))
            assert reading.eta.tobytes() == want_eta.tobytes() and reading.nu.tobytes() == want_nu.tobytes()


def test_odometry_of_another_publisher_is_read_by_the_typed_path():
    w = wire.OdomWire("follower_1")
    st = cv.stamp_from_ns(7_250_000_000)
    other = cv.odom_msg(st, "follower_1", [10.0, -4.0, 0.3], [2.0, 0.1, 0.01])
    other.child_frame_id = "boat/base_link"  # another length: every later offset moves
    other.pose.pose.orientation.x = 0.1  # a quaternion not about z alone
    other.pose.covariance[0] = 0.5
    data = serialize_message(other)
    assert not w.layout.matches(data)
    r = w.read(data)
    eta, nu = cv.odom_to_state(other)
    assert r.key == 7_250_000_000 and np.array_equal(r.eta, eta) and np.array_equal(r.nu, nu)


def test_scan_written_and_read_as_the_typed_path_does():
    w = wire.ScanWire("follower_2")
    for st, ns, _, _, ranges, *_ in _states(2):
        msg = cv.scan_msg(st, "follower_2", ranges)
        data = w.write(st.sec, st.nanosec, ranges)
        assert deserialize_message(data, LaserScan) == _round_trip(msg)
        for r in (w.read(data), w.read(serialize_message(msg))):
            assert r.key == ns and r.error is None and r.range_max == 60.0
            assert r.ranges.dtype == np.float64
            assert r.ranges.tobytes() == cv.scan_to_ranges(_round_trip(msg)).tobytes()
    with pytest.raises(ValueError, match="shape"):
        w.write(0, 0, np.zeros(23))


def test_a_scan_of_another_geometry_carries_the_typed_refusal():
    w = wire.ScanWire("follower_2")
    msg = cv.scan_msg(cv.stamp_from_ns(1_500_000_000), "follower_2", np.full(cv.N_BEAMS, 60.0))
    msg.angle_min = 0.1
    r = w.read(serialize_message(msg))
    assert r.key == 1_500_000_000 and r.ranges is None and "angle_min" in r.error
    msg.angle_min, msg.ranges = 0.0, msg.ranges[:20]
    assert "20 ranges" in w.read(serialize_message(msg)).error


def test_rudder_state_and_command_round_trip_and_refusals():
    rw, cw = wire.RudderWire("follower_3"), wire.CmdWire()
    for st, ns, *_, rudder, speed in _states(3):
        data = rw.write(st.sec, st.nanosec, rudder, -0.02)
        assert deserialize_message(data, JointState) == _round_trip(cv.joint_state_msg(st, "follower_3", rudder, -0.02))
        r = rw.read(data)
        assert (r.key, r.rudder, r.error) == (ns, rudder, None)
        data = cw.write(st.sec, st.nanosec, rudder, speed)
        assert deserialize_message(data, JointState) == _round_trip(cv.cmd_msg(st, rudder, speed))
        assert cw.read(data).key == ns and cw.read(data).command() == (rudder, speed)
        assert cw.read(serialize_message(cv.cmd_msg(st, rudder, speed))).command() == (rudder, speed)
    # a non-finite value on the fast path goes to the typed path and its refusal
    assert "not finite" in rw.read(rw.write(1, 0, math.nan, 0.0)).error
    with pytest.raises(cv.CommandError, match="not finite"):
        cw.read(cw.write(1, 0, 0.0, math.inf)).command()
    # joints in another order: the typed path reads them by name
    m = cv.cmd_msg(cv.stamp_from_ns(2_000_000_000), 0.1, 3.0)
    m.name, m.position, m.velocity = ["surge", "rudder"], [0.0, 0.1], [3.0, 0.0]
    assert cw.read(serialize_message(m)).command() == (0.1, 3.0)
    m.name = ["surge", "flap"]
    with pytest.raises(cv.CommandError, match="unknown joint"):
        cw.read(serialize_message(m)).command()


def test_goal_written_and_read_as_the_typed_path_does():
    w = wire.GoalWire()
    for st, ns, eta, *_ in _states(4):
        data = w.write(st.sec, st.nanosec, eta[:2])
        assert deserialize_message(data, PoseStamped) == _round_trip(cv.goal_msg(st, eta[:2]))
        for r in (w.read(data), w.read(serialize_message(cv.goal_msg(st, eta[:2])))):
            assert r.key == ns and r.xy.tobytes() == np.asarray(eta[:2], dtype=float).tobytes()
    other = cv.goal_msg(cv.stamp_from_ns(5), [3.0, 4.0])
    other.header.frame_id = "world"
    assert not w.layout.matches(serialize_message(other))
    assert w.read(serialize_message(other)).xy.tolist() == [3.0, 4.0]


def test_senses_from_readings_equal_senses_from_messages():
    st = cv.stamp_from_ns(12_300_000_000)
    eta, nu = np.array([5.0, -3.0, 0.4]), np.array([2.0, 0.1, -0.02])
    l_eta, l_nu = np.array([20.0, 1.0, 0.2]), np.array([4.0, 0.0, 0.0])
    ranges = np.r_[12.5, np.full(cv.N_BEAMS - 1, 60.0)]
    f_odom, l_odom = cv.odom_msg(st, "follower_1", eta, nu), cv.odom_msg(st, "leader", l_eta, l_nu)
    scan, js = cv.scan_msg(st, "follower_1", ranges), cv.joint_state_msg(st, "follower_1", 0.05)
    fellow = cv.odom_msg(st, "follower_2", eta + 3.0, nu)
    by_msgs = follower_senses_from_msgs(f_odom, scan, l_odom, js, [fellow])
    by_bytes = follower_senses_from_readings(wire.OdomWire("follower_1").read(serialize_message(f_odom)),
                               wire.ScanWire("follower_1").read(wire.ScanWire("follower_1").write(st.sec, st.nanosec,
                                                                                                   ranges)),
                               wire.OdomWire("leader").read(wire.OdomWire("leader").write(st.sec, st.nanosec, l_eta,
                                                                                          l_nu)),
                               wire.RudderWire("follower_1").read(serialize_message(js)),
                               [wire.OdomWire("follower_2").read(serialize_message(fellow))])
    for field in ("t", "eta", "nu", "rudder", "ranges", "leader_eta", "leader_nu", "fellow_eta", "fellow_nu"):
        np.testing.assert_array_equal(getattr(by_bytes, field), getattr(by_msgs, field), err_msg=field)
    assert by_bytes.range_max == by_msgs.range_max == 60.0
    lw = wire.ScanWire("leader")
    a = leader_senses_from_msgs(l_odom, cv.scan_msg(st, "leader", ranges), [100.0, 0.0], None)
    b = leader_senses_from_readings(wire.odom_reading(l_odom), lw.read(lw.write(st.sec, st.nanosec, ranges)),
                                    [100.0, 0.0], None)
    for field in ("t", "eta", "nu", "ranges", "goal"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    assert math.isnan(b.rudder[0])
    bad = cv.scan_msg(st, "leader", ranges)
    bad.angle_increment = 0.1
    with pytest.raises(ValueError, match="angle_increment"):
        leader_senses_from_readings(wire.odom_reading(l_odom), lw.read(serialize_message(bad)), [100.0, 0.0], None)


def _layouts():
    return [wire.OdomWire("leader").layout, wire.OdomWire("follower_12").layout, wire.ScanWire("follower_1").layout,
            wire.RudderWire("follower_1").layout, wire.CmdWire().layout, wire.GoalWire().layout]


def test_cdr_padding_is_what_rclpys_deserialiser_ignores():
    """Every byte the layout does not compare (padding, encapsulation options) can change without
    changing what rclpy reads; every other byte outside the per-step fields changes it (or makes
    the bytes unreadable)."""
    for lay in _layouts():
        ref = deserialize_message(lay.template, lay.msg_type)
        compared = {i for a, b, _ in lay.constant for i in range(a, b)}
        in_groups = {i for st, off in lay.fields.values() for i in range(off, off + st.size)}
        buf = bytearray(lay.template)
        for i in range(len(buf)):
            if i in in_groups:
                continue
            keep = buf[i]
            buf[i] = keep ^ 0x81
            try:
                same = deserialize_message(bytes(buf), lay.msg_type) == ref
            except Exception:  # noqa: BLE001 - a length made unreadable: the byte matters
                same = False
            buf[i] = keep
            if i in compared:
                # the string terminators are compared although rclpy skips them: stricter is safe
                assert not same or lay.template[i] == 0, f"{lay.msg_type.__name__} byte {i}"
            else:
                assert same, f"{lay.msg_type.__name__} byte {i} is read by rclpy but not compared"


def test_templates_are_the_same_bytes_in_another_process():
    """Fast CDR leaves padding as it finds its buffer: the templates zero it, so a writer in one
    process and a reader in another agree on every byte, and messages of rclpy's typed path (its
    padding whatever it was) take the fast path too."""
    import subprocess
    import sys

    code = ("from usv_formation.ros import wire; "
            "print(';'.join(l.template.hex() for l in [wire.OdomWire('leader').layout, wire.OdomWire('follower_12')"
            ".layout, wire.ScanWire('follower_1').layout, wire.RudderWire('follower_1').layout, wire.CmdWire().layout, "
            "wire.GoalWire().layout]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out.split(";") == [lay.template.hex() for lay in _layouts()]
    st = cv.stamp_from_ns(3_000_000_000)
    for _ in range(3):
        assert wire.OdomWire("follower_12").layout.matches(
            serialize_message(cv.odom_msg(st, "follower_12", [1.0, 2.0, 3.0], [0.1, 0.2, 0.3])))
        assert wire.ScanWire("follower_1").layout.matches(
            serialize_message(cv.scan_msg(st, "follower_1", np.full(cv.N_BEAMS, 60.0))))
        assert wire.CmdWire().layout.matches(serialize_message(cv.cmd_msg(st, 0.1, 2.0)))
