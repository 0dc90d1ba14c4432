"""Encounters between the followers and the target ships of a run: the paper's Table 4.

For each follower and each target ship: the minimum distance over the run (nautical miles
in the table, metres beside it) and the encounter angle at that moment; for each follower,
its maximum and minimum speed over ground (knots).

Definitions (the paper does not state them; ours, chosen to be what an AIS-based analysis
would compute):

- *distance* is between the follower's position and the ship's reference point (its hull
  centre here; an AIS position is the antenna's), as an AIS-to-AIS comparison would measure
  it. The closest hull-to-hull clearance (ship hull as its length x beam box, the USV as a
  point) is given beside it, in metres.
- *encounter angle* is the relative bearing of the ship seen from the follower at the time
  of the minimum distance: degrees clockwise from the follower's bow, in [0, 360), as on a
  radar display (0: dead ahead, 90: abeam to starboard, 270: abeam to port). This fits the
  paper's values (ships on the same heading ahead near 0 / 360 deg, a ship on the starboard
  quarter near 110 deg).
- *speeds* are the speed over ground while under way: from the first time the follower
  reaches 90 % of the leader's cruise speed until the leader comes within its goal radius
  (the start from rest and the final stop at the destination would otherwise set the
  minimum to 0 for every run).
"""

from __future__ import annotations

import math

import numpy as np

METRES_PER_NAUTICAL_MILE = 1852.0
KNOTS_PER_MPS = 3600.0 / 1852.0


def ship_label(name: str) -> str:
    """``ts_01`` -> ``TS-01`` (the paper's names); other names unchanged."""
    return name.upper().replace("_", "-") if name.lower().startswith("ts_") else name


def relative_bearing_deg(own_xy, own_yaw, other_xy) -> np.ndarray:
    """Bearing of ``other_xy`` from ``own_xy``, clockwise from the own bow (ENU yaw), in [0, 360)."""
    d = np.asarray(other_xy, dtype=float) - np.asarray(own_xy, dtype=float)
    bearing_enu = np.arctan2(d[..., 1], d[..., 0])  # counter-clockwise from east
    return np.degrees(np.asarray(own_yaw) - bearing_enu) % 360.0


def _point_box_distance(p: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Distance (T,) from points p (T, 2) to boxes (T, 5: x, y, yaw, half length, half beam); 0 inside."""
    rel = p - box[:, :2]
    c, s = np.cos(box[:, 2]), np.sin(box[:, 2])
    along = np.abs(c * rel[:, 0] + s * rel[:, 1]) - box[:, 3]
    across = np.abs(-s * rel[:, 0] + c * rel[:, 1]) - box[:, 4]
    return np.hypot(np.maximum(along, 0.0), np.maximum(across, 0.0))


def underway_mask(t: np.ndarray, speed: np.ndarray, leader_goal_distance: np.ndarray, cruise_speed: float,
                  goal_radius: float) -> np.ndarray:
    """Steps (T,) at which a follower with speeds ``speed`` (T,) counts as under way (module docstring)."""
    started = np.cumsum(speed >= 0.9 * cruise_speed) > 0
    arrived = np.cumsum(leader_goal_distance < goal_radius) > 0
    return started & ~arrived


def encounter_table(t, eta, nu, ships, ship_names, leader_goal, cruise_speed: float, goal_radius: float) -> dict:
    """Table 4 of a run from its arrays: ``t`` (T,), ``eta``/``nu`` (T, V, 3) with the leader at
    index 0, ``ships`` (T, S, 5) boxes (x, y, yaw, half length, half beam) named ``ship_names``.

    Returns ``{"followers": [{"follower": i, "max_speed_kn", "min_speed_kn", "encounters": [...]}]}``
    where each encounter has the ship, ``min_distance_m``, ``min_distance_nmi``, ``time_s``,
    ``encounter_angle_deg`` and ``min_hull_clearance_m``."""
    t = np.asarray(t, dtype=float)
    eta = np.asarray(eta, dtype=float)
    nu = np.asarray(nu, dtype=float)
    ships = np.asarray(ships, dtype=float)
    if ships.ndim != 3 or ships.shape[1] != len(ship_names):
        raise ValueError(f"encounter_table: ships has shape {ships.shape}, names {list(ship_names)}")
    goal_dist = np.hypot(*(np.asarray(leader_goal, dtype=float) - eta[:, 0, :2]).T)
    rows = []
    for i in range(1, eta.shape[1]):
        xy, yaw = eta[:, i, :2], eta[:, i, 2]
        speed = np.hypot(nu[:, i, 0], nu[:, i, 1])
        way = underway_mask(t, speed, goal_dist, cruise_speed, goal_radius)
        sp = speed[way] if way.any() else speed
        encounters = []
        for k, name in enumerate(ship_names):
            d = np.hypot(*(ships[:, k, :2] - xy).T)
            j = int(np.argmin(d))
            encounters.append({
                "ship": ship_label(name), "min_distance_m": float(d[j]),
                "min_distance_nmi": float(d[j] / METRES_PER_NAUTICAL_MILE), "time_s": float(t[j]),
                "encounter_angle_deg": float(relative_bearing_deg(xy[j], yaw[j], ships[j, k, :2])),
                "min_hull_clearance_m": float(_point_box_distance(xy, ships[:, k]).min()),
            })
        rows.append({"follower": i, "max_speed_kn": float(sp.max() * KNOTS_PER_MPS),
                     "min_speed_kn": float(sp.min() * KNOTS_PER_MPS),
                     "underway_s": float(np.sum(way) * (t[1] - t[0])) if len(t) > 1 else 0.0,
                     "encounters": encounters})
    return {"followers": rows}


def formation_excursions(t, follower_error, tolerance: float) -> dict:
    """The spells during which some follower was farther than ``tolerance`` (d_e^2) from its place.

    Returns ``{"tolerance_m", "excursions": [{"start_s", "end_s", "max_error_m", "followers"}],
    "within_tolerance_at_end", "final_error_m"}``; an excursion still open at the end of the run
    has ``end_s`` None. The start from scattered positions counts as an excursion too."""
    t = np.asarray(t, dtype=float)
    err = np.asarray(follower_error, dtype=float)
    outside = err > tolerance  # (T, F)
    any_out = outside.any(axis=1)
    spells = []
    k, n = 0, len(t)
    while k < n:
        if not any_out[k]:
            k += 1
            continue
        j = k
        while j < n and any_out[j]:
            j += 1
        spells.append({"start_s": float(t[k]), "end_s": float(t[j]) if j < n else None,
                       "max_error_m": float(err[k:j].max()),
                       "followers": [int(f) + 1 for f in np.nonzero(outside[k:j].any(axis=0))[0]]})
        k = j
    return {"tolerance_m": float(tolerance), "excursions": spells,
            "within_tolerance_at_end": bool(n and not any_out[-1]),
            "final_error_m": [float(x) for x in err[-1]] if n else []}


__all__ = ["encounter_table", "formation_excursions", "relative_bearing_deg", "ship_label", "underway_mask",
           "METRES_PER_NAUTICAL_MILE", "KNOTS_PER_MPS"]
