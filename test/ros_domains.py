"""DDS domain ids for the ROS test modules.

Each module keeps a domain (or a small range) of its own so that modules running at the same
time never hear each other. ``USV_TEST_DOMAIN`` in the environment moves a whole pytest run onto
one domain instead: two checkouts testing side by side on one host (two developers, two CI jobs)
give each run its own value and stay apart, whatever modules they run.
"""

from __future__ import annotations

import os

# valid ROS 2 domain ids on Linux (the port arithmetic of the DDS spec)
VALID = set(range(0, 102)) | set(range(215, 233))


def module_domain(default: int) -> int:
    """``USV_TEST_DOMAIN`` if set (checked to be a valid domain id), else ``default``."""
    raw = os.environ.get("USV_TEST_DOMAIN")
    if raw is None or raw == "":
        return default
    try:
        value = int(raw)
    except ValueError:
        raise ValueError(f"USV_TEST_DOMAIN={raw!r}: expected an integer domain id in 0..101 or 215..232") from None
    if value not in VALID:
        raise ValueError(f"USV_TEST_DOMAIN={value}: expected a domain id in 0..101 or 215..232")
    return value
