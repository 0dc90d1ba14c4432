"""What a per-step message costs to write and read: rclpy's typed path against ``usv_formation.ros.wire``.

    .venv/bin/python bench/wire_messages.py [--repeats 20000] [--json out/wire_messages.json]

In-process, no DDS: per message type (the sim's ``Odometry``, ``LaserScan`` and rudder
``JointState``, an agent's command ``JointState``), microseconds per call of

- *typed write*: ``convert``'s builder filling a reused message, then ``serialize_message``
  (what ``Publisher.publish`` of a message object does before the transport: the conversion
  to C and the serialisation);
- *wire write*: the ``wire`` writer's bytes (``Publisher.publish`` of ``bytes`` sends them as
  they are);
- *typed read*: ``deserialize_message`` and ``convert``'s conversion to numbers (what a typed
  subscription's take plus the node's conversion did);
- *wire read*: the ``wire`` reader on the same bytes (a ``raw=True`` subscription hands over
  the bytes).

Reported with the ratio typed / wire. Medians of 5 rounds of ``--repeats`` calls each.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _json_out import write_json  # noqa: E402

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from nav_msgs.msg import Odometry  # noqa: E402
from sensor_msgs.msg import JointState, LaserScan  # noqa: E402

from usv_formation.ros import convert as cv  # noqa: E402
from usv_formation.ros import wire  # noqa: E402


def per_call_us(fn, repeats: int) -> float:
    rounds = []
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(repeats):
            fn()
        rounds.append((time.perf_counter() - t0) / repeats * 1e6)
    return statistics.median(rounds)


def cases():
    st = cv.stamp_from_ns(12_345_600_000)
    sec, nsec = st.sec, st.nanosec
    eta, nu = np.array([120.0, -35.5, 0.7]), np.array([3.9, 0.05, -0.01])
    ranges = np.r_[17.25, np.full(cv.N_BEAMS - 1, 60.0)]
    m_odom, m_scan, m_joint, m_cmd = Odometry(), LaserScan(), JointState(), JointState()
    w_odom, w_scan, w_joint, w_cmd = (wire.OdomWire("follower_3"), wire.ScanWire("follower_3"),
                                      wire.RudderWire("follower_3"), wire.CmdWire())
    b_odom, b_scan = w_odom.write(sec, nsec, eta, nu), w_scan.write(sec, nsec, ranges)
    b_joint, b_cmd = w_joint.write(sec, nsec, 0.1, 0.0), w_cmd.write(sec, nsec, 0.1, 2.5)
    return {
        "Odometry": (lambda: serialize_message(cv.odom_msg(st, "follower_3", eta, nu, out=m_odom)),
                     lambda: w_odom.write(sec, nsec, eta, nu),
                     lambda: cv.odom_to_state(deserialize_message(b_odom, Odometry)),
                     lambda: w_odom.read(b_odom)),
        "LaserScan": (lambda: serialize_message(cv.scan_msg(st, "follower_3", ranges, out=m_scan)),
                      lambda: w_scan.write(sec, nsec, ranges),
                      lambda: cv.scan_to_ranges(deserialize_message(b_scan, LaserScan)),
                      lambda: w_scan.read(b_scan)),
        "JointState (rudder)": (lambda: serialize_message(cv.joint_state_msg(st, "follower_3", 0.1, out=m_joint)),
                                lambda: w_joint.write(sec, nsec, 0.1, 0.0),
                                lambda: cv.rudder_from_joint_state(deserialize_message(b_joint, JointState)),
                                lambda: w_joint.read(b_joint)),
        "JointState (command)": (lambda: serialize_message(cv.cmd_msg(st, 0.1, 2.5, out=m_cmd)),
                                 lambda: w_cmd.write(sec, nsec, 0.1, 2.5),
                                 lambda: cv.parse_cmd(deserialize_message(b_cmd, JointState)),
                                 lambda: w_cmd.read(b_cmd)),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=20000, help="calls per round (5 rounds; the median counts)")
    ap.add_argument("--json", type=Path, help="write the figures here")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error(f"--repeats must be >= 1, got {args.repeats}")
    out = {}
    print(f"{'message':22s} {'typed write':>12s} {'wire write':>11s} {'ratio':>6s}   {'typed read':>11s} "
          f"{'wire read':>10s} {'ratio':>6s}   (us per call)")
    for name, (tw, ww, tr, wr) in cases().items():
        r = {k: per_call_us(f, args.repeats) for k, f in
             (("typed_write_us", tw), ("wire_write_us", ww), ("typed_read_us", tr), ("wire_read_us", wr))}
        out[name] = r
        print(f"{name:22s} {r['typed_write_us']:12.1f} {r['wire_write_us']:11.1f} "
              f"{r['typed_write_us'] / r['wire_write_us']:6.1f}   {r['typed_read_us']:11.1f} "
              f"{r['wire_read_us']:10.1f} {r['typed_read_us'] / r['wire_read_us']:6.1f}")
    write_json(args.json, out, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
