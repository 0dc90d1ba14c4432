"""Clean stops for nodes that must finish their work (close a bag, save a checkpoint).

Their SIGINT/SIGTERM handlers only set a flag and wake the executor through a guard
condition; the node's own loop then ends and the node closes what it holds, so no
KeyboardInterrupt can land in the middle of a bag write or a checkpoint save.
"""

from __future__ import annotations

import os
import signal


class StopRequest:
    """A stop flag that SIGINT and SIGTERM set (``install``/``restore`` the handlers)."""

    def __init__(self):
        self.requested = False
        self.guard = None  # a guard condition of the node, triggered to wake its executor

    def __call__(self, signum, frame):  # runs in the main thread between bytecodes: only set flags
        self.requested = True
        if self.guard is not None:
            try:
                self.guard.trigger()
            except Exception:  # pragma: no cover - the node may be going away already
                pass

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
