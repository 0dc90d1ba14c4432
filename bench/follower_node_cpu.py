"""One ``follower_node``'s CPU per lockstep step, alone, for one or more source trees.

    .venv/bin/python bench/follower_node_cpu.py [--trees . /tmp/wt_before] [--steps 1500] [--rounds 3]
        [--policy forca] [--domain 79]

A driver in this process plays the sim for follower 1 of ``six_dynamic``: per step it sends
``follower_1/odom``, ``follower_1/scan`` and ``leader/odom`` of one stamp (the bytes
``sim_node`` sends) and waits for the ``follower_1/cmd`` of that stamp. The node runs as its own
process from each tree in turn (``PYTHONPATH`` = the tree; e.g. ``git worktree add /tmp/wt_before
<commit>`` for the code before a change), ``--rounds`` times, alternating, so that the machine's
drift spreads over all trees. Reported: the node's CPU (user + system, all threads, from
``/proc``) per step over ``--steps`` steps after 200 warm-up steps, and the steps per second of
the exchange. The first figure isolates what a change to the node costs or saves; the lockstep
of the whole system is ``bench/ros_lockstep.py``.

``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and ``ROS_DOMAIN_ID`` ``--domain`` for every process.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_tree(tree: Path, steps: int, policy: str, env: dict) -> tuple[float, float]:
    """(CPU ms per step, steps/s) of one follower_node from ``tree``."""
    import rclpy  # noqa: PLC0415
    from rclpy.experimental import EventsExecutor  # noqa: PLC0415

    from nav_msgs.msg import Odometry  # noqa: PLC0415
    from sensor_msgs.msg import JointState, LaserScan  # noqa: PLC0415

    from usv_formation.ros import wire  # noqa: PLC0415
    from usv_formation.ros.node_common import OBS_QOS  # noqa: PLC0415

    node_env = dict(env, PYTHONPATH=str(tree), USV_ROS_EXECUTOR="events")
    proc = subprocess.Popen([sys.executable, "-m", "usv_formation.ros.follower_node", "--ros-args",
                             "-p", "follower_id:=1", "-p", "scenario:=six_dynamic", "-p", f"policy:={policy}",
                             "-p", "episode_topic:=''"], cwd=str(tree), env=node_env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    rclpy.init()
    node = rclpy.create_node("follower_node_cpu_driver")
    ex = EventsExecutor()
    ex.add_node(node)
    try:
        p_odom = node.create_publisher(Odometry, "follower_1/odom", OBS_QOS)
        p_scan = node.create_publisher(LaserScan, "follower_1/scan", OBS_QOS)
        p_lead = node.create_publisher(Odometry, "leader/odom", OBS_QOS)
        cmd = wire.CmdWire()
        answered: set[int] = set()
        node.create_subscription(JointState, "follower_1/cmd", lambda d: answered.add(cmd.read(d).key), OBS_QOS,
                                 raw=True)
        w_odom, w_scan, w_lead = wire.OdomWire("follower_1"), wire.ScanWire("follower_1"), wire.OdomWire("leader")
        deadline = time.monotonic() + 60.0
        while not (p_odom.get_subscription_count() and p_scan.get_subscription_count()
                   and p_lead.get_subscription_count() and node.count_publishers("follower_1/cmd")):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"follower_node from {tree} did not come up: {proc.stderr.read().decode()[-2000:]}")
            ex.spin_once(timeout_sec=0.05)
        ranges = np.r_[20.0, np.full(23, 60.0)]

        def step(k: int) -> None:
            ns = k * 100_000_000
            sec, nsec = divmod(ns, 1_000_000_000)
            p_odom.publish(w_odom.write(sec, nsec, [1.0 + 0.01 * k, 2.0, 0.3], [1.0, 0.1, 0.01]))
            p_scan.publish(w_scan.write(sec, nsec, ranges))
            p_lead.publish(w_lead.write(sec, nsec, [21.0 + 0.04 * k, 2.0, 0.3], [4.0, 0.0, 0.0]))
            t0 = time.monotonic()
            while ns not in answered:
                if time.monotonic() - t0 > 5.0:
                    raise RuntimeError(f"follower_node from {tree} did not answer step {k} within 5 s")
                ex.spin_once(timeout_sec=0.01)

        for k in range(1, 201):
            step(k)
        c0, w0 = _cpu_s(proc.pid), time.monotonic()
        for k in range(201, 201 + steps):
            step(k)
        c1, w1 = _cpu_s(proc.pid), time.monotonic()
        return (c1 - c0) / steps * 1e3, steps / (w1 - w0)
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trees", nargs="+", type=Path, default=[REPO], help="source trees to run the node from")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--policy", default="forca")
    ap.add_argument("--domain", type=int, default=79)
    args = ap.parse_args(argv)
    for t in args.trees:
        if not (t / "usv_formation" / "ros" / "follower_node.py").is_file():
            ap.error(f"--trees: {t} is not a usv_formation source tree (no usv_formation/ros/follower_node.py)")
    if args.steps < 1 or args.rounds < 1:
        ap.error("--steps and --rounds must be >= 1")
    if not 0 < args.domain <= 101:
        ap.error(f"--domain must be in 1..101, got {args.domain}")
    os.environ["ROS_DOMAIN_ID"] = str(args.domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env = dict(os.environ)
    results: dict[Path, list[tuple[float, float]]] = {t: [] for t in args.trees}
    for r in range(args.rounds):
        for t in args.trees:
            cpu, rate = run_tree(t.resolve(), args.steps, args.policy, env)
            results[t].append((cpu, rate))
            print(f"[round {r + 1}] {t}: {cpu:.3f} CPU ms/step, {rate:.0f} steps/s", flush=True)
    print(f"\nmedians over {args.rounds} rounds, policy {args.policy!r}:")
    for t, rs in results.items():
        print(f"  {str(t):40s} {statistics.median(c for c, _ in rs):.3f} CPU ms/step "
              f"({min(c for c, _ in rs):.3f}..{max(c for c, _ in rs):.3f}), "
              f"{statistics.median(x for _, x in rs):.0f} steps/s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
