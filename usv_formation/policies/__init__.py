"""ROS-free decision makers: every leader and follower policy maps senses to ``[rudder, speed]``.

See :mod:`usv_formation.core.senses` for what a policy receives and :mod:`.base` for the
interface. Importing this package registers every policy in :mod:`.registry`.
"""

from . import fapf, followers, forca, mpc  # noqa: F401  (registers)
from . import leaders  # noqa: F401  (registers los, apf, dwa, gppo, sac, ddpg)
from .base import FollowerContext, FollowerPolicy, LeaderContext, LeaderPolicy  # noqa: F401
from .registry import FOLLOWER_POLICIES, LEADER_POLICIES  # noqa: F401
