"""F-ORCA, the paper's follower baseline, from a follower's own senses.

ORCA's v_new (eqs. 19-20) from the own lidar returns with the deadlock tie-break
(:func:`usv_formation.core.scan_orca.scan_orca`), then the velocity-tracking law
:func:`usv_formation.core.guidance.forca_command` (heading of v_new, speed |v_new| cos e with
a turn-speed floor; the formation's direction chi when v_new is nearly zero). Memoryless.

This is the one F-ORCA: ``usv-formation evaluate --policy forca``, the imitation teacher of
the learned followers' warm start, the benchmark and ``follower_node policy:=forca`` run this
class. Unlike an F-ORCA that knew the true discs and velocities of every obstacle, ship and
fellow follower, it sees a lidar return as a static disc where a beam hits.
"""

from __future__ import annotations

import numpy as np

from ..core.guidance import forca_command
from ..core.params import ParameterError
from ..core.scan_orca import ScanORCAResult, scan_orca
from ..core.senses import FollowerSenses
from .base import FollowerContext, FollowerPolicy
from .registry import register_follower_policy

__all__ = ["FORCAPolicy", "DEADLOCK_BIAS_DEG"]

DEADLOCK_BIAS_DEG = 20.0


@register_follower_policy("forca")
class FORCAPolicy(FollowerPolicy):
    """F-ORCA (module docstring); ``deadlock_bias_deg = 0`` is ORCA without the tie-break."""

    options = {"deadlock_bias_deg": (DEADLOCK_BIAS_DEG, float, "deg; ORCA deadlock tie-break, 0: off")}

    def __init__(self, ctx: FollowerContext, n_envs: int = 1, *, stop_speed: float = 0.15, deadlock_bias_deg: float = DEADLOCK_BIAS_DEG,
                 **_ignored):
        if not (np.isfinite(deadlock_bias_deg) and 0.0 <= deadlock_bias_deg <= 90.0):
            raise ParameterError(f"parameter 'deadlock_bias_deg' must be in [0, 90] deg, got {deadlock_bias_deg}")
        self.ctx = ctx
        self.steering = ctx.steering
        self.stop_speed = float(stop_speed)
        self.deadlock_bias_deg = float(deadlock_bias_deg)
        self.last: ScanORCAResult | None = None

    def act(self, senses: FollowerSenses) -> np.ndarray:
        c = self.ctx
        self.last = r = scan_orca(senses, c.offsets_d, c.offsets_theta, c.fp, self.steering.max_speed, c.time_step,
                                  c.point_radius, self.deadlock_bias_deg, self.stop_speed)
        rudder, speed = forca_command(senses.eta, senses.nu, r.v_new, r.chi[:, None], self.steering, self.stop_speed)
        return np.stack([rudder, speed], axis=-1)
