"""Clean stops for nodes that must finish their work (close a bag, save a checkpoint).

Their SIGINT/SIGTERM handlers only set a flag; the node's own ``spin_once`` loop
(:func:`usv_formation.ros.node_common.spin_until`) sees it after the current ``spin_once``
returns (with an event, or at its timeout while idle), ends, and the node closes what it
holds, so no KeyboardInterrupt can land in the middle of a bag write or a checkpoint save.
No guard condition wakes the loop: the EventsExecutor of rclpy 7.1.x refuses them ("Guard
conditions not supported"), and a Python signal handler runs only between ``spin_once`` calls
anyway, so the short timeout is what bounds the delay.
"""

from __future__ import annotations

import os
import signal


class StopRequest:
    """A stop flag that SIGINT and SIGTERM set (``install``/``restore`` the handlers)."""

    def __init__(self):
        self.requested = False

    def __call__(self, signum, frame):  # runs in the main thread between bytecodes: only set flags
        self.requested = True

    def install(self) -> dict:
        self.requested = False
        return {s: signal.signal(s, self) for s in (signal.SIGINT, signal.SIGTERM)}

    @staticmethod
    def restore(previous: dict) -> None:
        for s, h in previous.items():
            signal.signal(s, h)


def single_numba_thread() -> None:
    """One numba thread unless the user chose: a node handles one world or one observation at a
    time, so parallel kernels gain nothing, and on cores busy with other nodes and DDS each
    parallel launch can cost milliseconds."""
    if "NUMBA_NUM_THREADS" not in os.environ:
        import numba  # noqa: PLC0415

        numba.set_num_threads(1)
