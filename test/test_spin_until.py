"""usv_formation.ros.node_common.spin_until: a shutdown that lands between its check of the context
and the wait set of ``spin_once`` ends the spin as a shutdown, not as an error of the node."""

import pytest
from rclpy.executors import ExternalShutdownException

from usv_formation.ros.node_common import spin_until


class _Context:
    def __init__(self):
        self.up = True

    def ok(self):
        return self.up


class _Executor:
    """spin_once shuts the context down (as rclpy's SIGINT handler does) and then fails as rcl
    does on a wait set for a context that is gone; or fails with the context still up."""

    def __init__(self, shut_down_first: bool):
        self.context = _Context()
        self.shut_down_first = shut_down_first
        self.calls = 0

    def spin_once(self, timeout_sec=None):
        self.calls += 1
        if self.shut_down_first:
            self.context.up = False
        raise RuntimeError("failed to initialize wait set: the given context is not valid")


def test_a_failed_wait_after_a_shutdown_is_the_shutdown():
    ex = _Executor(shut_down_first=True)
    with pytest.raises(ExternalShutdownException):
        spin_until(ex, lambda: False)
    assert ex.calls == 1


def test_a_failure_with_the_context_up_is_raised_as_it_is():
    ex = _Executor(shut_down_first=False)
    with pytest.raises(RuntimeError, match="wait set"):
        spin_until(ex, lambda: False)
