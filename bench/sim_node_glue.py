"""``sim_node``'s own CPU per lockstep step, in-process and with no reader: the engine step and
our glue around it, without DDS delivery.

    .venv/bin/python bench/sim_node_glue.py [--scenario six_dynamic] [--steps 3000] [--repeats 3]

A ``SimNode`` (``mode:=lockstep``) is built in this process; every step, each vessel's command
is handed to its session directly (as ``_on_cmd`` does after reading the bytes), which steps
the world and publishes the observation to topics nobody reads (a publish without a matched
reader costs about a microsecond, so what is timed is ours: the world step, building the
messages' bytes, the status, the outcome checks, new worlds when episodes end). Constant
commands (rudder 0, 2 m/s): episodes end by collision or the scenario's time limit and restart
inside the sim, as in a long run. Reported: ms per step (process CPU time), median over
``--repeats``. The transport's share of a real step is ``bench/ros_lockstep.py``'s sim CPU
minus this.

``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and ``ROS_DOMAIN_ID`` ``--domain`` (default 66).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="six_dynamic")
    ap.add_argument("--steps", type=int, default=3000, help="timed steps per repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--domain", type=int, default=66)
    args = ap.parse_args()
    if args.steps < 1 or args.repeats < 1:
        ap.error(f"--steps and --repeats must be >= 1, got {args.steps} and {args.repeats}")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = str(args.domain)

    import rclpy  # noqa: PLC0415
    from rclpy.parameter import Parameter  # noqa: PLC0415

    from usv_formation.ros.sim_node import SimNode  # noqa: PLC0415

    rclpy.init()
    node = SimNode(parameter_overrides=[Parameter("mode", value="lockstep"),
                                        Parameter("scenario", value=args.scenario),
                                        Parameter("timeout_s", value=1e6)])
    try:
        sim = node.sim
        sim.start()
        command = lambda: (0.0, 2.0)  # noqa: E731

        def run(n: int) -> None:
            for _ in range(n):
                key = sim.now_ns
                for i in range(sim.n_vessels):
                    sim.command(i, key, command)

        run(200)  # JIT and first episode
        per_step = []
        for r in range(args.repeats):
            ep0, c0 = sim.episode, time.process_time()
            run(args.steps)
            per_step.append((time.process_time() - c0) / args.steps * 1e3)
            print(f"[repeat {r + 1}] {per_step[-1]:.3f} CPU ms/step ({sim.episode - ep0} new episodes)", flush=True)
        print(f"median over {args.repeats} repeats: {statistics.median(per_step):.3f} CPU ms/step "
              f"({min(per_step):.3f}..{max(per_step):.3f}), scenario {args.scenario!r}")
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
