"""Scenarios: what a world holds at the start of an episode, read from ``params/scenarios/*.yaml``.

A scenario file is a ROS 2 parameter file (``/**: ros__parameters: scenario: {...}``). So that
``--params-file`` accepts it, every value is a scalar or a flat list of numbers; poses are
flat triples ``[x, y, yaw_deg]`` (metres, ENU; yaw in degrees counter-clockwise from east,
converted to radians here, once) and polygons are flat ``[x1, y1, x2, y2, ...]``.

Two kinds:

- ``scripted``: everything is given (the paper's Figs. 10-12, Panama).
- ``random``: the Fig. 9 family. Each episode draws, from the episode's seed, a start, a goal
  ``start_goal_distance`` away in a random direction, and ``n_dynamic_obstacles`` (1..10)
  circles moving at constant velocity, timed so that each crosses the start-goal line
  near when a vessel cruising at ``nominal_speed`` gets there (an encounter, not a
  bystander).

Target ships follow piecewise-linear tracks: ``waypoints`` at a constant ``speed`` from
``start_time``, or timed samples (``times`` with ``waypoints``). Before the first sample
a ship waits at the first point, after the last it stays at the last one.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .formation import LAYOUTS, formation_offsets
from .params import (
    ParameterError,
    get_array,
    get_float,
    get_int,
    get_section,
    get_str,
    load_ros_params,
    params_dir,
)

MAX_DYNAMIC_OBSTACLES = 10


@dataclass(frozen=True)
class TargetShip:
    """A non-reactive ship: hull length x beam (m), track samples ``times`` (s) and ``xy`` (m)."""

    name: str
    length: float
    beam: float
    times: np.ndarray
    xy: np.ndarray
    # per track segment, computed once: the heading and velocity that state() looks up (every
    # world step asks every ship, and recomputing them was a seventh of a ROS sim step's CPU)
    _seg_heading: np.ndarray = field(init=False, repr=False, compare=False)
    _seg_velocity: np.ndarray = field(init=False, repr=False, compare=False)
    _times_list: list = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        d = self.xy[1:] - self.xy[:-1]
        object.__setattr__(self, "_seg_heading", np.arctan2(d[:, 1], d[:, 0]))
        object.__setattr__(self, "_seg_velocity", d / (self.times[1:] - self.times[:-1])[:, None])
        object.__setattr__(self, "_times_list", [float(x) for x in self.times])

    def state(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (..., 2), heading (...) and velocity (..., 2) at times ``t`` (...)."""
        t = np.asarray(t, dtype=float)
        if t.shape == (1,):
            return self._state_one(float(t[0]))
        times = self.times
        x = np.interp(t, times, self.xy[:, 0])
        y = np.interp(t, times, self.xy[:, 1])
        seg = np.minimum(np.maximum(np.searchsorted(times, t, side="right") - 1, 0), len(times) - 2)
        moving = (t >= times[0]) & (t < times[-1])
        vel = np.where(moving[..., None], self._seg_velocity[seg], 0.0)
        return np.stack([x, y], axis=-1), self._seg_heading[seg], vel

    def _state_one(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`state` at one time (a ROS sim's world: one environment), in Python floats: the
        numpy calls' overhead was most of a sim step's ship cost. The same arithmetic as
        ``np.interp`` (the leg's slope, ``slope * (t - t_j) + xy_j``), so the result is equal to
        the bit (``test_scenarios.py``)."""
        times, xy = self.times, self.xy
        n = len(times)
        if t < times[0]:
            j, pos, vel = 0, xy[0].copy(), np.zeros(2)
        elif t >= times[-1]:
            j, pos, vel = n - 2, xy[-1].copy(), np.zeros(2)
        else:
            j = bisect.bisect_right(self._times_list, t) - 1
            vel = self._seg_velocity[j].copy()
            dt = t - times[j]  # 0 at a waypoint, which then gives xy_j exactly, as np.interp does
            pos = np.array([vel[0] * dt + xy[j, 0], vel[1] * dt + xy[j, 1]])
        return pos[None], self._seg_heading[j:j + 1].copy(), vel[None]


@dataclass(frozen=True)
class RandomArena:
    n_dynamic_obstacles: int = 10
    start_goal_distance: float = 250.0
    obstacle_radius: tuple[float, float] = (3.0, 8.0)
    obstacle_speed: tuple[float, float] = (0.5, 2.0)
    lateral_spread: float = 40.0
    nominal_speed: float = 4.0
    spawn_clear_radius: float = 30.0
    # when each obstacle crosses the start-goal line, as a factor (drawn uniformly from this range)
    # of the time a vessel at nominal_speed takes to get there: (0.8, 1.2), as shipped, makes every
    # obstacle an encounter; a wider range spreads the crossings over the episode (a diagnostic of
    # how much the timing makes the arena, docs/followers.md)
    crossing_time_factor: tuple[float, float] = (0.8, 1.2)
    # share of episodes that are a gathering (Fig. 10's task in the arena): the leader starts at
    # its goal and holds, the followers start 40-90 m out at random headings and must come in
    # and park; 0 in the shipped scenario, a training option (docs/followers.md)
    gather_fraction: float = 0.0
    # share of the obstacles that lie still where the moving ones would cross the start-goal line
    # (a training option, 0 in the shipped scenario): every shipped obstacle moves, so a hull that
    # stops beside one is soon clear of it, and a policy can learn to wait by anything; a bank or
    # a moored hull never moves away (the 3-follower Panama stop, docs/learning.md)
    static_fraction: float = 0.0


@dataclass(frozen=True)
class Scenario:
    name: str
    kind: str
    description: str
    duration: float
    control_period: float
    disturbance: str
    leader_start: np.ndarray  # (3,) x, y, psi (rad)
    leader_goal: np.ndarray  # (2,)
    goal_radius: float
    cruise_speed: float
    leader_waypoints: np.ndarray  # (n, 2), ends at the goal
    layout: str
    n_followers: int
    spacing: float
    offsets_d: np.ndarray
    offsets_theta: np.ndarray
    followers_start: np.ndarray | None  # (F, 3) or None: start at the expected positions
    circles: np.ndarray  # (C, 3) static circles x, y, r
    moving_circles: np.ndarray  # (M, 5) x, y, r, vx, vy
    polygons: tuple[np.ndarray, ...]  # closed, counter-clockwise
    coastlines: tuple[np.ndarray, ...]  # open polylines
    target_ships: tuple[TargetShip, ...]
    random: RandomArena | None = None
    source: str = ""
    extra: Mapping[str, Any] = field(default_factory=dict)
    geo_origin: tuple[float, float] | None = None  # (lat, lon) in degrees (WGS-84) of x = y = 0
    start_clock: str = ""  # the local clock time at t = 0 (ISO 8601), for reports of real-traffic runs
    # ours (0: the paper's end, every follower within d_e^2): where the leader holds station
    # (cruise_speed 0), the formation counts as formed only once every follower is parked, within
    # park_error m of its place and below park_speed m/s (Fig. 10: the followers slow to 0 m/s,
    # the error goes to 0; formation.park_error / park_speed in the scenario file)
    park_error: float = 0.0
    park_speed: float = 0.2

    @property
    def max_circles(self) -> int:
        """Circle slots an episode of this scenario may need."""
        n_dyn = self.random.n_dynamic_obstacles if self.random else 0
        return len(self.circles) + len(self.moving_circles) + n_dyn


def available_scenarios() -> list[str]:
    return sorted(p.stem for p in (params_dir() / "scenarios").glob("*.yaml"))


def scenario_path(name_or_path: str | Path) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.is_file():
            raise ParameterError(f"scenario file {str(p)!r} does not exist")
        return p
    cand = params_dir() / "scenarios" / f"{name_or_path}.yaml"
    if not cand.is_file():
        raise ParameterError(f"unknown scenario {str(name_or_path)!r}; available: {available_scenarios()}")
    return cand


def _pose(arr: np.ndarray) -> np.ndarray:
    return np.array([arr[0], arr[1], math.radians(arr[2])])


def _flat_points(sec: Mapping[str, Any], name: str, where: str, width: int, min_rows: int = 0) -> np.ndarray:
    if name not in sec:
        return np.zeros((0, width))
    arr = get_array(sec, name, where=where)
    if arr.ndim != 1 or arr.size % width:
        raise ParameterError(
            f"parameter {where + name!r} must be a flat list whose length is a multiple of {width}, got {arr.size} values")
    out = arr.reshape(-1, width)
    if len(out) < min_rows:
        raise ParameterError(f"parameter {where + name!r} needs at least {min_rows} points, got {len(out)}")
    return out


def _signed_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _range_pair(sec, name, where, default, low=0.0):
    if name not in sec:
        return default
    arr = get_array(sec, name, where=where, shape=(2,))
    if not (low <= arr[0] <= arr[1]):
        raise ParameterError(f"parameter {where + name!r} must be [min, max] with {low} <= min <= max, got {arr.tolist()}")
    return (float(arr[0]), float(arr[1]))


def _parse_ships(sec: Mapping[str, Any], where: str) -> tuple[TargetShip, ...]:
    ships = []
    for name, spec in sec.items():
        w = f"{where}{name}."
        if not isinstance(spec, Mapping):
            raise ParameterError(f"parameter {w[:-1]!r} must be a mapping with length, beam, waypoints")
        length = get_float(spec, "length", where=w, low=0.0, low_inclusive=False)
        beam = get_float(spec, "beam", where=w, low=0.0, low_inclusive=False)
        xy = _flat_points(spec, "waypoints", w, 2, min_rows=2)
        if "times" in spec:
            times = get_array(spec, "times", where=w)
            if times.shape != (len(xy),):
                raise ParameterError(f"parameter {w + 'times'!r} must have one time per waypoint ({len(xy)}), got {times.size}")
            if np.any(np.diff(times) <= 0):
                raise ParameterError(f"parameter {w + 'times'!r} must be strictly increasing, got {times.tolist()}")
        else:
            speed = get_float(spec, "speed", where=w, low=0.0, low_inclusive=False)
            start = get_float(spec, "start_time", where=w, default=0.0)
            seg = np.hypot(*np.diff(xy, axis=0).T)
            if np.any(seg <= 0):
                raise ParameterError(f"parameter {w + 'waypoints'!r} has repeated consecutive points")
            times = start + np.concatenate([[0.0], np.cumsum(seg) / speed])
        ships.append(TargetShip(str(name), length, beam, times, xy))
    return tuple(ships)


def load_scenario(name_or_path: str | Path, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Load a scenario by name (``params/scenarios/<name>.yaml``) or path.

    ``overrides`` replaces top-level keys of the ``scenario`` section or of its
    ``random_arena`` sub-section (e.g. ``{"n_dynamic_obstacles": 3}``), after validation.
    """
    path = scenario_path(name_or_path)
    raw = load_ros_params(path)
    sc = dict(get_section(raw, "scenario", f"{path.name}: "))
    overrides = dict(overrides or {})
    if "random_arena" in sc and isinstance(sc["random_arena"], Mapping):
        ra = dict(sc["random_arena"])
        for k in list(overrides):
            if k in RandomArena.__dataclass_fields__:
                ra[k] = overrides.pop(k)
        sc["random_arena"] = ra
    sc.update(overrides)
    return parse_scenario(sc, source=str(path))


def parse_scenario(sc: Mapping[str, Any], source: str = "") -> Scenario:
    w = "scenario."
    name = get_str(sc, "name", where=w)
    kind = get_str(sc, "kind", where=w, choices=("scripted", "random"))
    duration = get_float(sc, "duration", where=w, low=0.0, low_inclusive=False)
    control_period = get_float(sc, "control_period", where=w, low=0.01, high=5.0, default=0.5)
    disturbance = get_str(sc, "disturbance", where=w, default="calm")

    lead = get_section(sc, "leader", w)
    lw = w + "leader."
    start = _pose(get_array(lead, "start", where=lw, shape=(3,)))
    goal = get_array(lead, "goal", where=lw, shape=(2,))
    goal_radius = get_float(lead, "goal_radius", where=lw, low=0.0, low_inclusive=False, default=10.0)
    cruise = get_float(lead, "cruise_speed", where=lw, low=0.0, high=5.0, default=4.0)
    wps = _flat_points(lead, "waypoints", lw, 2)
    waypoints = np.vstack([wps, goal[None]]) if len(wps) else goal[None].copy()

    form = get_section(sc, "formation", w)
    fw = w + "formation."
    layout = get_str(form, "layout", where=fw, choices=LAYOUTS)
    n_f = get_int(form, "n_followers", where=fw, low=1, high=12)
    spacing = get_float(form, "spacing", where=fw, low=0.0, low_inclusive=False)
    d, theta = formation_offsets(layout, n_f, spacing)
    fs = _flat_points(form, "followers_start", fw, 3)
    if len(fs) not in (0, n_f):
        raise ParameterError(f"parameter {fw + 'followers_start'!r} must give {n_f} poses (x, y, yaw_deg), got {len(fs)}")
    followers_start = np.array([_pose(p) for p in fs]) if len(fs) else None
    park_error = get_float(form, "park_error", where=fw, low=0.0, default=0.0)
    park_speed = get_float(form, "park_speed", where=fw, low=0.0, low_inclusive=False, default=0.2)
    if park_error and cruise:
        raise ParameterError(f"parameter {fw + 'park_error'!r} ({park_error}) is for a leader that holds station; "
                             f"{lw + 'cruise_speed'!r} is {cruise} (allowed with park_error: 0)")

    obs = sc.get("obstacles", {}) or {}
    if not isinstance(obs, Mapping):
        raise ParameterError(f"parameter {w + 'obstacles'!r} must be a mapping")
    ow = w + "obstacles."
    circles = _flat_points(obs, "circles", ow, 3)
    moving = _flat_points(obs, "moving_circles", ow, 5)
    for arr, nm in ((circles, "circles"), (moving, "moving_circles")):
        if len(arr) and np.any(arr[:, 2] <= 0):
            raise ParameterError(f"parameter {ow + nm!r}: every radius must be > 0, got {arr[:, 2].tolist()}")
    polygons = []
    for pname, _ in (obs.get("polygons") or {}).items():
        poly = _flat_points(obs["polygons"], pname, ow + "polygons.", 2, min_rows=3)
        if _signed_area(poly) <= 0:
            raise ParameterError(f"polygon {ow + 'polygons.' + pname!r} must be listed counter-clockwise (positive area)")
        polygons.append(poly)
    coastlines = [
        _flat_points(obs["coastlines"], cname, ow + "coastlines.", 2, min_rows=2)
        for cname in (obs.get("coastlines") or {})
    ]
    ships = _parse_ships(sc.get("target_ships") or {}, w + "target_ships.")

    geo_origin = None
    if "geo_origin" in sc:
        lat, lon = (float(x) for x in get_array(sc, "geo_origin", where=w, shape=(2,)))
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise ParameterError(f"parameter {w + 'geo_origin'!r} must be [lat, lon] with lat in [-90, 90] and "
                                 f"lon in [-180, 180] degrees, got {[lat, lon]}")
        geo_origin = (lat, lon)
    start_clock = get_str(sc, "start_clock", where=w, default="")

    random = None
    if kind == "random":
        ra = get_section(sc, "random_arena", w)
        rw = w + "random_arena."
        random = RandomArena(
            n_dynamic_obstacles=get_int(ra, "n_dynamic_obstacles", where=rw, low=1, high=MAX_DYNAMIC_OBSTACLES),
            start_goal_distance=get_float(ra, "start_goal_distance", where=rw, low=20.0, default=250.0),
            obstacle_radius=_range_pair(ra, "obstacle_radius", rw, (3.0, 8.0), low=0.1),
            obstacle_speed=_range_pair(ra, "obstacle_speed", rw, (0.5, 2.0)),
            lateral_spread=get_float(ra, "lateral_spread", where=rw, low=0.0, default=40.0),
            nominal_speed=get_float(ra, "nominal_speed", where=rw, low=0.1, high=5.0, default=4.0),
            spawn_clear_radius=get_float(ra, "spawn_clear_radius", where=rw, low=0.0, default=30.0),
            crossing_time_factor=_range_pair(ra, "crossing_time_factor", rw, (0.8, 1.2)),
            gather_fraction=get_float(ra, "gather_fraction", where=rw, low=0.0, high=1.0, default=0.0),
            static_fraction=get_float(ra, "static_fraction", where=rw, low=0.0, high=1.0, default=0.0),
        )
    return Scenario(
        name=name, kind=kind, description=str(sc.get("description", "")), duration=duration,
        control_period=control_period, disturbance=disturbance, leader_start=start, leader_goal=goal,
        goal_radius=goal_radius, cruise_speed=cruise, leader_waypoints=waypoints, layout=layout,
        n_followers=n_f, spacing=spacing, offsets_d=d, offsets_theta=theta, followers_start=followers_start,
        circles=circles, moving_circles=moving, polygons=tuple(polygons), coastlines=tuple(coastlines),
        target_ships=ships, random=random, source=source, geo_origin=geo_origin, start_clock=start_clock,
        park_error=park_error, park_speed=park_speed,
    )


def sample_random_episodes(arena: RandomArena, rng: np.random.Generator, n_episodes: int) -> dict[str, np.ndarray]:
    """Draw ``n_episodes`` random-arena episodes at once.

    Returns ``start`` (n, 3) poses, ``goal`` (n, 2), ``moving_circles`` (n, N, 5) rows
    [x, y, r, vx, vy] and ``gather`` (n,), true for a gathering episode (``gather_fraction``):
    its goal is its start, the obstacles are drawn as for the others. The start sits at the
    origin heading toward the goal (within +-30 deg), so that episodes differ in geometry, not
    in an arbitrary world offset. Obstacles that would start within ``spawn_clear_radius``
    (plus their radius) of the start or the goal are redrawn. With ``gather_fraction`` 0 the
    draws are those of a scenario without it. With ``static_fraction`` a share of the obstacles
    lies still where it would have crossed the line (kept moving where that point is within the
    spawn clearance); their radii and every other obstacle are the draws without it.
    """
    n_ep, N, D = int(n_episodes), arena.n_dynamic_obstacles, arena.start_goal_distance
    direction = rng.uniform(-math.pi, math.pi, n_ep)
    start = np.zeros((n_ep, 3))
    start[:, 2] = direction + rng.uniform(-math.pi / 6, math.pi / 6, n_ep)
    u = np.stack([np.cos(direction), np.sin(direction)], axis=-1)  # along the start-goal line
    n_vec = np.stack([-u[:, 1], u[:, 0]], axis=-1)
    goal = D * u
    obstacles = np.zeros((n_ep, N, 5))
    todo = np.ones((n_ep, N), dtype=bool)
    t_cross_all = np.zeros((n_ep, N))
    for _attempt in range(50):
        e, k = np.nonzero(todo)
        m = len(e)
        s = rng.uniform(0.2, 0.85, m) * D
        cross = s[:, None] * u[e] + rng.uniform(-arena.lateral_spread, arena.lateral_spread, m)[:, None] * n_vec[e]
        heading = rng.uniform(-math.pi, math.pi, m)
        speed = rng.uniform(*arena.obstacle_speed, m)
        radius = rng.uniform(*arena.obstacle_radius, m)
        t_cross = s / arena.nominal_speed * rng.uniform(*arena.crossing_time_factor, m)
        vel = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)
        p0 = cross - vel * t_cross[:, None]
        obstacles[e, k] = np.column_stack([p0, radius, vel])
        t_cross_all[e, k] = t_cross
        clear = arena.spawn_clear_radius + radius
        bad = (np.hypot(*p0.T) <= clear) | (np.hypot(*(p0 - goal[e]).T) <= clear)
        todo[:] = False
        todo[e[bad], k[bad]] = True
        if not bad.any():
            break
    if arena.static_fraction > 0:  # drawn after the rest: the other draws stay those of a scenario without it
        still = rng.random((n_ep, N)) < arena.static_fraction
        # a still obstacle lies where its moving twin would cross the line (p0 + v t_cross), unless
        # that is within the spawn clearance of the start or the goal: then it keeps moving
        cross = obstacles[..., :2] + obstacles[..., 3:5] * t_cross_all[..., None]
        clear = arena.spawn_clear_radius + obstacles[..., 2]
        ok = (np.hypot(cross[..., 0], cross[..., 1]) > clear) & (np.hypot(*(cross - goal[:, None]).transpose(2, 0, 1)) > clear)
        still &= ok
        obstacles[still, 0:2] = cross[still]
        obstacles[still, 3:5] = 0.0
    gather = np.zeros(n_ep, dtype=bool)
    if arena.gather_fraction > 0:  # drawn last: the other draws stay those of a scenario without it
        gather = rng.random(n_ep) < arena.gather_fraction
        goal = np.where(gather[:, None], start[:, :2], goal)
    return {"start": start, "goal": goal, "moving_circles": obstacles, "gather": gather}


def sample_random_episode(arena: RandomArena, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """One random-arena episode (see :func:`sample_random_episodes`)."""
    return {k: v[0] for k, v in sample_random_episodes(arena, rng, 1).items()}
