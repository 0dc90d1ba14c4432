"""Vessel-level skills a follower needs, in the engine with the real 3-DOF vessel model.

The formation figures need a follower to park beside a stopped leader, keep station behind a
moving one, and evade a moving obstacle and re-form. The first two are skills of the
place-keeping law (:func:`usv_formation.core.guidance.place_command`, the nominal law of the
model-predictive follower ``mpc``); the third is the ``mpc`` policy's, on its senses only (the
obstacle's motion comes from its own scans). The hull turns on a ~20.8 m circle at 20 deg at
any speed and cannot go astern, so a fixed place is turned to only where the circle allows,
and looped to otherwise, not orbited.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from usv_formation.core import formation as fm
from usv_formation.core.guidance import PlaceKeeping, SteeringParams, heading_rudder, place_command
from usv_formation.core.scenario import load_scenario
from usv_formation.core.senses import follower_senses
from usv_formation.core.vessel import VesselBatch, VesselParams
from usv_formation.core.world import FormationParams, World

VP = VesselParams.from_file()
PK = PlaceKeeping()
STEER = replace(SteeringParams.from_params(FormationParams.from_file(), VP), heading_gain=PK.heading_gain,
                yaw_rate_gain=PK.yaw_rate_gain)


def _drive(start_eta, start_nu, place_at, lead_vel, steps, dt=0.5):
    """Run the place-keeping law on a batch of hulls; ``place_at(t)`` (E, 2). Returns the final
    batch and the distance to the place after every step (steps, E)."""
    E = start_eta.shape[0]
    b = VesselBatch(VP, E, 1)
    b.reset(start_eta[:, None], None if start_nu is None else start_nu[:, None])
    errs = []
    for k in range(steps):
        eta, nu = b.eta[:, 0], b.nu[:, 0]
        psi_d, v = place_command(eta, nu, place_at(k * dt), np.zeros(E), lead_vel, STEER, PK)
        rudder, _ = heading_rudder(eta[:, 2], nu[:, 2], psi_d, STEER)
        b.step(rudder[:, None], v[:, None], dt)
        errs.append(np.hypot(*(b.eta[:, 0, :2] - place_at((k + 1) * dt)).T))
    return b, np.array(errs)


def test_turning_circle_is_what_the_law_assumes():
    """The law's turning radius is the hull's: 20 deg of rudder at 2 and 4 m/s."""
    for u in (2.0, 4.0):
        b = VesselBatch(VP, 1, 1)
        b.reset(np.zeros((1, 1, 3)), np.array([[[u, 0.0, 0.0]]]))
        xs = []
        for k in range(400):
            b.step(np.full((1, 1), math.radians(20.0)), np.full((1, 1), u), 0.5)
            if k >= 200:
                xs.append(b.eta[0, 0, :2].copy())
        xs = np.array(xs)
        radius = (xs.max(axis=0) - xs.min(axis=0)).mean() / 2
        assert abs(radius - PK.turn_radius_m) < 1.0, (u, radius)


def test_parks_beside_a_stopped_leader_from_any_start():
    """From 32 starts 10-50 m away on every bearing and heading: within 1 m of the place and
    below 0.2 m/s, and still there at the end (not passing through)."""
    rng = np.random.default_rng(1)
    E = 32
    d0, a0, h0 = rng.uniform(10, 50, E), rng.uniform(-np.pi, np.pi, E), rng.uniform(-np.pi, np.pi, E)
    start = np.stack([d0 * np.cos(a0), d0 * np.sin(a0), h0], axis=-1)
    b, errs = _drive(start, None, lambda t: np.zeros((E, 2)), np.zeros((E, 2)), steps=400)
    speed = np.hypot(b.nu[:, 0, 0], b.nu[:, 0, 1])
    assert (errs[-1] < 1.0).all(), np.round(errs[-1], 2)
    assert (speed < 0.2).all(), np.round(speed, 2)
    assert (errs[-40:] < 1.0).all()  # parked for the last 20 s


def test_keeps_station_behind_a_moving_leader():
    """A place moving east at 4 m/s, the hull starting up to 40 m behind and 15 m aside:
    within 1 m after 60 s, and held there (within 0.5 m over the next minute)."""
    rng = np.random.default_rng(2)
    E = 16
    start = np.stack([rng.uniform(-40, 0, E), rng.uniform(-15, 15, E), rng.uniform(-0.5, 0.5, E)], axis=-1)
    nu0 = np.tile([4.0, 0.0, 0.0], (E, 1))
    lead = np.tile([4.0, 0.0], (E, 1))
    _, errs = _drive(start, nu0, lambda t: np.stack([np.full(E, 4.0 * t), np.zeros(E)], axis=-1), lead, steps=240)
    assert (errs[119] < 1.0).all(), np.round(errs[119], 2)
    assert (errs[120:] < 0.5).all()


def _evade(v_obs, r_obs=5.0, t_cross=20.0, duration=120.0):
    """Follower 1 of a ring keeps its place behind a leader at 4 m/s while one obstacle crosses
    the place's path (at the place at ``t_cross``); the other followers are parked far away.
    Returns the follower's least clearance to the obstacle and its final distance to its place."""
    from usv_formation.policies import FOLLOWER_POLICIES, FollowerContext

    sc = load_scenario("random_arena", {"n_dynamic_obstacles": 1})
    w = World(sc, 1, with_followers=True, seed=0)
    F = w.n_followers
    eta = w.vessels.eta.copy()
    eta[:, 0] = [0.0, 0.0, 0.0]
    exp = fm.expected_positions(np.zeros((1, 2)), np.zeros(1), sc.offsets_d, sc.offsets_theta)
    eta[:, 1:, :2], eta[:, 1:, 2] = exp, 0.0
    eta[:, 2:, :2] = np.array([0.0, 600.0]) + np.arange(F - 1)[:, None] * np.array([60.0, 0.0])
    nu = np.zeros_like(eta)
    nu[:, :2, 0] = 4.0
    place = exp[0, 0] + np.array([4.0 * t_cross, 0.0])
    w.circles[:, 0, :2] = place - np.asarray(v_obs) * t_cross
    w.circles[:, 0, 2] = r_obs
    w.circle_vel[:, 0] = v_obs
    w.vessels.reset(eta, nu)
    w.sense()
    pol = FOLLOWER_POLICIES.get("mpc")(FollowerContext.from_world(w), 1)
    least = np.inf
    for _ in range(int(duration / w.dt)):
        cmd = pol.act(follower_senses(w))
        rudder = np.zeros((1, F + 1))
        speed = np.zeros((1, F + 1))
        speed[:, 0] = 4.0
        rudder[:, 1], speed[:, 1] = cmd[:, 0, 0], cmd[:, 0, 1]
        w.step(rudder, speed)
        least = min(least, float(w.obs["follower_obstacle_clearance"][0, 0]))
    return least, float(w.obs["follower_error"][0, 0])


CROSSINGS = [(0.0, 1.5), (0.0, -1.5), (1.0, 1.0), (-1.5, 0.5), (1.5, -0.5), (0.0, 0.7)]


def test_mpc_evades_a_crossing_obstacle_from_its_scans_and_reforms():
    """Every crossing: never within the hull radius plus 1 m of the obstacle, and back within
    2 m of the place by 120 s. (With the scan tracker's earlier alpha-beta velocities,
    (-1.5, 0.5) was hit and (1, 1) had not re-formed by 120 s; with the constant-velocity
    circle fit all six clear it by 9.4-10.3 m and re-form within 0.03 m.)"""
    results = {v: _evade(v) for v in CROSSINGS}
    radius = FormationParams.from_file().vessel_radius
    bad = {v: r for v, r in results.items() if not (r[0] > radius + 1.0 and r[1] < 2.0)}
    assert not bad, bad


def _mpc_on_one_follower():
    from usv_formation.policies import FOLLOWER_POLICIES, FollowerContext

    w = World(load_scenario("random_arena", {"n_dynamic_obstacles": 1}), 1, with_followers=True, seed=3)
    return FOLLOWER_POLICIES.get("mpc")(FollowerContext.from_world(w), 1)


def test_mpc_modifications_move_a_hull_the_law_holds_still():
    """A parked hull (the law: speed 0) has no rudder authority; every modification but
    'stop' moves it at evade_speed times its speed factor, the nominal law keeps it still."""
    pol = _mpc_on_one_follower()
    eta = np.zeros((pol.mods.shape[0], 3))
    nu = np.zeros_like(eta)
    place = np.zeros((len(eta), 2))  # on its place: the law stops it
    rudder, speed = pol._command(eta, nu, place, np.zeros(len(eta)), np.zeros((len(eta), 2)), pol.mods)
    expect = np.where(np.arange(len(eta)) == pol.nominal, 0.0, pol.evade_speed * pol.mods[:, 1])
    np.testing.assert_allclose(speed, expect, atol=1e-12)


def test_mpc_going_back_to_the_nominal_law_costs_no_switching():
    """With nothing in sight every modification costs only its size, and a follower that had
    taken one goes back to the nominal law at once (a switching cost at least a modification's
    own would hold it for good)."""
    pol = _mpc_on_one_follower()
    F = pol.ctx.n_followers
    pol.prev[:] = int(np.flatnonzero((pol.mods[:, 0] > 0.5) & (pol.mods[:, 1] == 1.0))[0])  # 40 deg to port
    w = World(load_scenario("random_arena", {"n_dynamic_obstacles": 1}), 1, with_followers=True, seed=3)
    s = follower_senses(w)
    # no return at all and no shared fellow states: nothing in sight
    s = replace(s, ranges=np.full_like(s.ranges, s.range_max), fellow_eta=None, fellow_nu=None)
    plan = pol.plan(s)
    assert np.all(plan["collision"] == 0.0)
    assert np.all(plan["cost"].argmin(axis=-1) == pol.nominal)
    assert np.all(plan["cost"][:, pol.nominal] == 0.0)
    assert F == s.shape[1]


def test_a_stopped_hull_near_its_place_stays_put_instead_of_looping():
    """Stopped 1.2 m beside its fixed place (inside the turning circle): the law keeps it
    stopped (a loop would take it 40-50 m away for half a minute); under way at 2 m/s at the
    same spot, or stopped 3 m off, it goes round (straight on first)."""
    eta = np.array([[0.0, 0.0, 0.0]] * 3)
    place = np.array([[0.0, 1.2], [0.0, 1.2], [0.0, 3.0]])
    nu = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    psi_d, v = place_command(eta, nu, place, np.zeros(3), np.zeros((3, 2)), STEER, PK)
    assert v[0] == 0.0
    # on the braking profile of the distance, sqrt(2 x 0.6 x (d - 0.3)): 1.04 and 1.80 m/s
    np.testing.assert_allclose(v[1:], np.sqrt(2 * PK.brake_decel * (np.array([1.2, 3.0]) - PK.park_m / 2)))
    np.testing.assert_allclose(psi_d, 0.0)  # heading held while it clears the circle


def test_mpc_leaves_a_faster_fellow_to_keep_clear():
    """A parked follower and a fellow 8 m ahead coming straight at it at 3 m/s (shared states): the
    parked one leaves it out of its cost (the faster one gives way); the same fellow drifting
    at 0.5 m/s is heeded, and the parked one moves."""
    from usv_formation.core.senses import FollowerSenses
    from usv_formation.policies import FOLLOWER_POLICIES, FollowerContext

    w = World(load_scenario("random_arena", {"n_dynamic_obstacles": 1}), 1, with_followers=True, seed=3)
    ctx = FollowerContext.from_world(w).only((20.0, math.pi / 2))  # the place 20 m to port of the leader
    costs = {}
    for speed in (3.0, 0.5):
        pol = FOLLOWER_POLICIES.get("mpc")(ctx, 1)
        own = np.array([[[0.0, 20.0, 0.0]]])  # on its place, stopped, heading east like the leader
        fellow = np.array([[[[8.0, 20.0, math.pi]]]])  # 8 m ahead, heading west at it
        s = FollowerSenses(np.zeros(1), own, np.zeros((1, 1, 3)), np.zeros((1, 1)), np.full((1, 1, 24), 60.0),
                           np.zeros((1, 3)), np.zeros((1, 3)), fellow_eta=fellow,
                           fellow_nu=np.array([[[[speed, 0.0, 0.0]]]]))
        plan = pol.plan(s)
        costs[speed] = plan["collision"][0, pol.nominal]
    assert costs[3.0] == 0.0
    assert costs[0.5] > 1e3  # predicted to hit it where it waits
