"""Run one of the project's nodes with ``rclpy.experimental.EventsExecutor`` instead of the
SingleThreadedExecutor, without touching the node's code (a what-if for the benchmarks):

    python bench/events_shim.py usv_formation.ros.sim_node --ros-args -p mode:=lockstep ...

``sim_node.main`` builds a ``SingleThreadedExecutor`` looked up in its module and spins it
with ``spin_once``; ``leader_node``/``follower_node`` call ``rclpy.spin(node)``. Both are
replaced here: the executor class by the EventsExecutor, ``rclpy.spin`` by a ``spin_once``
loop on an EventsExecutor (its ``spin()`` delivered no subscription callbacks in our tests with
rclpy 7.1.5 from PyPI and ignored SIGINT/SIGTERM; ``spin_once`` works). It does not support
guard conditions either, so ``Node.create_guard_condition`` returns a no-op here.
"""

from __future__ import annotations

import importlib
import sys


def main() -> int:
    module = sys.argv[1]
    sys.argv = [module] + sys.argv[2:]
    import rclpy
    from rclpy.experimental import EventsExecutor

    def spin(node, executor=None):
        ex = EventsExecutor(context=node.context)
        ex.add_node(node)
        try:
            while node.context.ok():
                ex.spin_once(timeout_sec=0.25)
        finally:
            ex.shutdown()

    rclpy.spin = spin

    # the EventsExecutor refuses guard conditions ("Guard conditions not supported"); sim_node
    # uses one only to wake its spin_once loop on SIGINT/SIGTERM, which the 0.25 s timeout does too
    class _NoGuard:
        def trigger(self):
            pass

    from rclpy.node import Node

    Node.create_guard_condition = lambda self, callback, callback_group=None: _NoGuard()
    mod = importlib.import_module(module)
    if hasattr(mod, "SingleThreadedExecutor"):
        mod.SingleThreadedExecutor = lambda *a, **k: EventsExecutor()
    rc = mod.main()
    return int(rc or 0)


if __name__ == "__main__":
    sys.exit(main())
