"""ORCA (usv_formation.core.orca) against RVO2's own results, hand-worked cases and guarantees.

Reference data: ``orca_rvo2_cases.json`` (100 one-step cases produced by RVO2 2.0.3 in
float32, with RVO2's ORCA lines, neighbour order and a float64 build's results), shipped in
``test/data/``; a missing file fails the module instead of skipping it.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from usv_formation.core import orca
from usv_formation.core.orca import (
    build_obstacles,
    orca_lines,
    orca_velocities,
    orca_velocity,
    rvo2_step,
)

# ----------------------------------------------------------------------------------------------
# reference data
# ----------------------------------------------------------------------------------------------

_REPO = Path(__file__).resolve().parents[1]
# The 100 RVO2 cases ship with the tests (test/data/, a copy of the shared reference file);
# USV_ORCA_RVO2_CASES points at another copy if wanted.
_CANDIDATES = [
    os.environ.get("USV_ORCA_RVO2_CASES", ""),
    str(_REPO / "test" / "data" / "orca_rvo2_cases.json"),
]


def _load_cases():
    for cand in _CANDIDATES:
        if cand and Path(cand).is_file():
            with open(cand, "r", encoding="utf-8") as fh:
                return json.load(fh)["cases"]
    return None


CASES = _load_cases()
_NO_DATA = "orca_rvo2_cases.json not found (set USV_ORCA_RVO2_CASES); looked in: " + ", ".join(c for c in _CANDIDATES if c)
if CASES is None:  # shipped with the tests: missing data is a broken checkout, not a skip
    raise FileNotFoundError(_NO_DATA)
def needs_data(fn):  # kept as a marker so the reference tests stay grouped
    return fn
_CASES = CASES or []
_IDS = [f"case{c['id']}" for c in _CASES]
_BY_ID = {c["id"]: c for c in _CASES}

VEL_TOL = 1e-3  # m/s per component (README)
VEL_TOL_FLOAT_SENSITIVE = 5e-3


def _case_arrays(case):
    a = case["agents"]
    pos = np.array([x["position"] for x in a], dtype=float)
    vel = np.array([x["velocity"] for x in a], dtype=float)
    pref = np.array([x["pref_velocity"] for x in a], dtype=float)
    rad = np.array([x["radius"] for x in a], dtype=float)
    vmax = np.array([x["max_speed"] for x in a], dtype=float)
    return pos, vel, pref, rad, vmax


def _case_kwargs(case):
    return dict(time_horizon=case["time_horizon"], time_horizon_obst=case["time_horizon_obst"],
                time_step=case["time_step"], neighbor_dist=case["neighbor_dist"],
                max_neighbors=case["max_neighbors"])


def _others(n, i):
    return [j for j in range(n) if j != i]


# ----------------------------------------------------------------------------------------------
# RVO2 reference cases
# ----------------------------------------------------------------------------------------------


@needs_data
def test_reference_file_is_complete():
    assert len(CASES) == 100
    assert sum(1 for c in CASES if c["obstacles"]) == 20


@needs_data
@pytest.mark.parametrize("case", _CASES, ids=_IDS)
def test_rvo2_reference_case(case):
    # Obstacle-edge ties (agent nearest to a shared vertex) are ordered exactly as RVO2's
    # obstacle k-d tree visits them, so `neighbor_tie_order_sensitive` cases are compared too.
    new_vel, new_pos = rvo2_step(case)
    flags = case["flags"]
    exp_vel = np.array(case["expected_new_velocity"])
    exp_pos = np.array(case["expected_new_position"])
    dt = case["time_step"]
    if "float_precision_sensitive" in flags:
        # RVO2 in float32 differs from itself in float64 by more than 1e-3 here: compare with
        # the float64 build at the normal tolerance and with the float32 one at 5e-3.
        dbl = np.array(case["diagnostics"]["double_precision_new_velocity"])
        np.testing.assert_allclose(new_vel, dbl, rtol=0, atol=VEL_TOL)
        np.testing.assert_allclose(new_vel, exp_vel, rtol=0, atol=VEL_TOL_FLOAT_SENSITIVE)
        np.testing.assert_allclose(new_pos, exp_pos, rtol=0, atol=VEL_TOL_FLOAT_SENSITIVE * dt + 1e-5)
    else:
        np.testing.assert_allclose(new_vel, exp_vel, rtol=0, atol=VEL_TOL)
        np.testing.assert_allclose(new_pos, exp_pos, rtol=0, atol=1e-3 * dt + 1e-5)
    # Being float64 as well, the result also equals RVO2's float64 build (printed to 9 digits).
    dbl = np.array(case["diagnostics"]["double_precision_new_velocity"])
    np.testing.assert_allclose(new_vel, dbl, rtol=0, atol=1e-6)


@needs_data
@pytest.mark.parametrize("case", _CASES, ids=_IDS)
def test_orca_lines_match_rvo2_diagnostics(case):
    pos, vel, pref, rad, vmax = _case_arrays(case)
    obs = build_obstacles(case["obstacles"])
    n = len(pos)
    for i in range(n):
        o = _others(n, i)
        lines = orca_lines(pos[i], vel[i], rad[i], vmax[i], pos[o].reshape(-1, 2), vel[o].reshape(-1, 2), rad[o],
                           0.5, None, obs, **_case_kwargs(case))
        ref = np.array(case["diagnostics"]["orca_lines"][i], dtype=float).reshape(-1, 4)
        assert lines.shape == ref.shape, f"agent {i}: {len(lines)} lines, RVO2 has {len(ref)}"
        np.testing.assert_allclose(lines, ref, rtol=0, atol=1e-4, err_msg=f"agent {i}")


@needs_data
@pytest.mark.parametrize("case", [c for c in _CASES if c["obstacles"]],
                         ids=[f"case{c['id']}" for c in _CASES if c["obstacles"]])
def test_obstacle_neighbour_order_matches_rvo2(case):
    obs = build_obstacles(case["obstacles"])
    v = obs.n_vertices
    for i, a in enumerate(case["agents"]):
        iscr = np.empty((3, v + 1), np.int64)
        dist = np.empty(v + 1)
        rng = case["time_horizon_obst"] * a["max_speed"] + a["radius"]
        cnt = orca._obstacle_neighbors(a["position"][0], a["position"][1], rng * rng, obs.packed_float,
                                       obs.packed_int, obs.tree_root, iscr, dist)
        edge = iscr[0]
        got = [[int(obs.polygon[e]), int(obs.vertex[e])] for e in edge[:cnt]]
        assert got == case["diagnostics"]["obstacle_neighbors"][i], f"agent {i}"


@needs_data
def test_feasible_flag_matches_reference_lp3_flag():
    for case in CASES:
        pos, vel, pref, rad, vmax = _case_arrays(case)
        n = len(pos)
        obs = build_obstacles(case["obstacles"])
        any_infeasible = False
        for i in range(n):
            o = _others(n, i)
            _, feas = orca_velocity(pos[i], vel[i], pref[i], rad[i], vmax[i], pos[o], vel[o], rad[o], 0.5, None, obs,
                                    **_case_kwargs(case))
            any_infeasible |= not feas
        assert any_infeasible == ("infeasible_lp3" in case["flags"]), f"case {case['id']}"


@needs_data
@pytest.mark.parametrize("case", _CASES, ids=_IDS)
def test_batched_equals_single_agent(case):
    pos, vel, pref, rad, vmax = _case_arrays(case)
    n = len(pos)
    obs = build_obstacles(case["obstacles"])
    batched = rvo2_step(case)[0]
    for i in range(n):
        o = _others(n, i)
        v, _ = orca_velocity(pos[i], vel[i], pref[i], rad[i], vmax[i], pos[o], vel[o], rad[o], 0.5, None, obs,
                             **_case_kwargs(case))
        np.testing.assert_allclose(batched[i], v, rtol=0, atol=1e-12, err_msg=f"agent {i}")


@needs_data
def test_parallel_batch_of_all_obstacle_free_cases():
    """All obstacle-free cases stacked into one batch (> the parallel threshold), padded with
    masked-out neighbours holding NaN, per-agent horizons and time steps."""
    cases = [c for c in CASES if not c["obstacles"]]
    k = max(len(c["agents"]) for c in cases) - 1
    rows = []
    for c in cases:
        pos, vel, pref, rad, vmax = _case_arrays(c)
        n = len(pos)
        for i in range(n):
            o = _others(n, i)
            nbp = np.full((k, 2), np.nan)
            nbv = np.full((k, 2), np.nan)
            nbr = np.full(k, np.nan)
            m = np.zeros(k, bool)
            nbp[:n - 1], nbv[:n - 1], nbr[:n - 1], m[:n - 1] = pos[o], vel[o], rad[o], True
            rows.append((pos[i], vel[i], pref[i], rad[i], vmax[i], nbp, nbv, nbr, m, c["time_horizon"],
                         c["time_horizon_obst"], c["time_step"], c["neighbor_dist"],
                         np.array(c["expected_new_velocity"][i]), "float_precision_sensitive" in c["flags"]))
    b = len(rows)
    assert b > orca._PARALLEL_MIN_BATCH
    col = [np.array([r[j] for r in rows]) for j in range(15)]
    new_vel, feas = orca_velocities(col[0], col[1], col[2], col[3], col[4], col[5], col[6], col[7], 0.5, col[8],
                                    None, col[9], col[10], col[11], neighbor_dist=col[12], max_neighbors=10)
    assert new_vel.shape == (b, 2) and feas.shape == (b,) and feas.dtype == np.bool_
    tol = np.where(col[14], VEL_TOL_FLOAT_SENSITIVE, VEL_TOL)[:, None]
    assert np.all(np.abs(new_vel - col[13]) <= tol)
    # and bit-for-bit the same as the serial path
    serial = np.empty_like(new_vel)
    for j in range(0, b, 7):
        sl = slice(j, j + 7)
        serial[sl], _ = orca_velocities(col[0][sl], col[1][sl], col[2][sl], col[3][sl], col[4][sl], col[5][sl],
                                        col[6][sl], col[7][sl], 0.5, col[8][sl], None, col[9][sl], col[10][sl],
                                        col[11][sl], neighbor_dist=col[12][sl], max_neighbors=10)
    np.testing.assert_array_equal(new_vel, serial)


# ----------------------------------------------------------------------------------------------
# hand-worked cases
# ----------------------------------------------------------------------------------------------

KW = dict(time_horizon=10.0, time_horizon_obst=2.0, time_step=0.1)


def _empty_nb():
    return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)


def test_lone_agent_returns_preferred_velocity_exactly():
    pref = np.array([1.2345, -0.678])
    v, feas = orca_velocity([3.0, 4.0], [0.5, 0.5], pref, 1.0, 2.0, *_empty_nb(), **KW)
    assert feas and np.array_equal(v, pref)
    # a neighbour that is masked out, or not strictly within neighbor_dist, changes nothing
    v, feas = orca_velocity([0.0, 0.0], [1.0, 0.0], [1.0, 0.0], 1.0, 2.0, [[3.0, 0.0]], [[-1.0, 0.0]], [1.0],
                            0.5, [False], **KW)
    assert feas and np.array_equal(v, [1.0, 0.0])
    v, feas = orca_velocity([0.0, 0.0], [1.0, 0.0], [1.0, 0.0], 1.0, 2.0, [[3.0, 0.0]], [[-1.0, 0.0]], [1.0],
                            0.5, None, neighbor_dist=3.0, **KW)
    assert feas and np.array_equal(v, [1.0, 0.0])
    # ... but just inside neighbor_dist it does
    v, _ = orca_velocity([0.0, 0.0], [1.0, 0.0], [1.0, 0.0], 1.0, 2.0, [[3.0, 0.0]], [[-1.0, 0.0]], [1.0],
                         0.5, None, neighbor_dist=3.0 + 1e-9, **KW)
    assert not np.array_equal(v, [1.0, 0.0])


def test_preferred_velocity_beyond_max_speed_is_clamped_onto_disc():
    v, feas = orca_velocity([0.0, 0.0], [0.0, 0.0], [3.0, 4.0], 1.0, 2.5, *_empty_nb(), **KW)
    assert feas
    np.testing.assert_allclose(v, [1.5, 2.0], rtol=0, atol=1e-15)
    # with max_speed = 0 the only admissible velocity is zero
    v, _ = orca_velocity([0.0, 0.0], [0.0, 0.0], [3.0, 4.0], 1.0, 0.0, *_empty_nb(), **KW)
    np.testing.assert_allclose(v, [0.0, 0.0], atol=1e-15)


# Head-on: A at (-5, 0) moving (1, 0), B at (5, 0) moving (-1, 0), radii 1, tau = 10 s.
# For A: x = pB - pA = (10, 0), v_rel = vA - vB = (2, 0), R = 2,
#   w = v_rel - x/tau = (1, 0); w.x = 10 > 0, so the closest VO boundary is a leg, not the cut-off.
#   det(x, w) = 0 (not > 0) -> right leg. leg = sqrt(|x|^2 - R^2) = sqrt(96), s := sqrt(96)/10.
#   dir = -(x_x*leg + x_y*R, -x_x*R + x_y*leg)/|x|^2 = (-s, 0.2).
#   u = (v_rel.dir) dir - v_rel = (-2s)(-s, 0.2) - (2, 0) = (2*0.96 - 2, -0.4 s) = (-0.08, -0.4 s).
#   point = vA + u/2 = (0.96, -0.2 s).   Allowed side: left of dir, i.e. slower and to starboard (-y).
# pref = current velocity (1, 0) violates it; its projection onto the line is
#   t = dir.((1,0) - point) = -0.04 s + 0.04 s = 0, so vA_new = point = (0.96, -0.2 s).
# For B everything is the point reflection through the origin: point_B = -point_A, dir_B = -dir_A,
# vB_new = -vA_new (both turn to their own starboard side).
_S = math.sqrt(96.0) / 10.0
_HEADON = dict(pA=[-5.0, 0.0], vA=[1.0, 0.0], pB=[5.0, 0.0], vB=[-1.0, 0.0], r=1.0, vmax=2.0)


def _headon(agent, resp=0.5):
    h = _HEADON
    own, other = (("pA", "vA"), ("pB", "vB")) if agent == "A" else (("pB", "vB"), ("pA", "vA"))
    args = (h[own[0]], h[own[1]], h["r"], h["vmax"], [h[other[0]]], [h[other[1]]], [h["r"]], resp)
    lines = orca_lines(*args, **KW)
    v, feas = orca_velocity(h[own[0]], h[own[1]], h[own[1]], h["r"], h["vmax"], [h[other[0]]], [h[other[1]]],
                            [h["r"]], resp, **KW)
    return lines, v, feas


def test_head_on_half_plane_matches_hand_computation():
    lines_a, v_a, feas_a = _headon("A")
    assert lines_a.shape == (1, 4) and feas_a
    np.testing.assert_allclose(lines_a[0], [0.96, -0.2 * _S, -_S, 0.2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(v_a, [0.96, -0.2 * _S], rtol=0, atol=1e-12)


def test_head_on_is_symmetric():
    lines_a, v_a, _ = _headon("A")
    lines_b, v_b, feas_b = _headon("B")
    assert feas_b
    np.testing.assert_allclose(lines_b, -lines_a, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v_b, -v_a, rtol=0, atol=1e-12)
    # batched call over both agents gives the same pair
    h = _HEADON
    new_vel, feas = orca_velocities([h["pA"], h["pB"]], [h["vA"], h["vB"]], [h["vA"], h["vB"]], [1.0, 1.0],
                                    [2.0, 2.0], [[h["pB"]], [h["pA"]]], [[h["vB"]], [h["vA"]]], [[1.0], [1.0]],
                                    [[0.5], [0.5]], [[True], [True]], None, 10.0, 2.0, 0.1)
    assert feas.all()
    np.testing.assert_allclose(new_vel, [v_a, v_b], rtol=0, atol=1e-15)


def test_responsibility_one_corrects_twice_as_far():
    # Same head-on pair; with responsibility 1 the line point is vA + u = (0.92, -0.4 s) and the
    # projection parameter is again 0, so the correction (-0.08, -0.4 s) is twice (-0.04, -0.2 s).
    _, v_half, _ = _headon("A", 0.5)
    _, v_full, _ = _headon("A", 1.0)
    pref = np.array(_HEADON["vA"])
    np.testing.assert_allclose(v_full - pref, 2.0 * (v_half - pref), rtol=0, atol=1e-12)
    np.testing.assert_allclose(v_full, [0.92, -0.4 * _S], rtol=0, atol=1e-12)
    # responsibility 0: the line passes through the current velocity, which is then kept
    _, v_zero, _ = _headon("A", 0.0)
    np.testing.assert_allclose(v_zero, pref, rtol=0, atol=1e-12)


def test_wall_ahead_limits_speed_towards_it():
    # Segment obstacle x = 0, y in [-10, 10]; agent at (-5, 0), radius 1, at rest, tau_obst = 2 s.
    # The edge (0,10)->(0,-10) has the agent on its right side; the closest point of its VO to the
    # current velocity (0, 0) is on the cut-off segment, whose line is x = (5 - 1)/2 = 2 m/s with
    # direction (0, 1) (allowed side: x <= 2).  pref (3, 0) -> (2, 0).
    wall = build_obstacles([np.array([[0.0, -10.0], [0.0, 10.0]])])
    lines, n_obst = orca_lines([-5.0, 0.0], [0.0, 0.0], 1.0, 3.0, *_empty_nb(), obstacles=wall,
                               return_n_obstacle=True, **KW)
    assert n_obst == 1 and lines.shape == (1, 4)
    np.testing.assert_allclose(lines[0], [2.0, 5.0, 0.0, 1.0], rtol=0, atol=1e-12)
    v, feas = orca_velocity([-5.0, 0.0], [0.0, 0.0], [3.0, 0.0], 1.0, 3.0, *_empty_nb(), obstacles=wall, **KW)
    assert feas
    np.testing.assert_allclose(v, [2.0, 0.0], rtol=0, atol=1e-12)
    # beyond the search range (tau_obst*max_speed + radius = 7 m, strict) the wall is ignored
    v, _ = orca_velocity([-7.0, 0.0], [0.0, 0.0], [3.0, 0.0], 1.0, 3.0, *_empty_nb(), obstacles=wall, **KW)
    np.testing.assert_array_equal(v, [3.0, 0.0])


def test_clockwise_polygon_is_a_boundary():
    # A clockwise square is blocked from inside (RVO2 semantics): an agent at (7, 7), radius 1,
    # heading for the corner (10, 10) with tau_obst = 2 s may approach each wall at no more than
    # (10 - 7 - 1)/2 = 1 m/s; an agent in the middle is unaffected.
    box = build_obstacles([[[-10, -10], [-10, 10], [10, 10], [10, -10]]])
    assert not box.convex.any()  # seen from inside, every corner is reflex
    v, feas = orca_velocity([7.0, 7.0], [0.0, 0.0], [3.0, 3.0], 1.0, 3.0, *_empty_nb(), obstacles=box, **KW)
    assert feas
    np.testing.assert_allclose(v, [1.0, 1.0], rtol=0, atol=1e-12)
    v, _ = orca_velocity([0.0, 0.0], [0.0, 0.0], [3.0, 0.0], 1.0, 3.0, *_empty_nb(), obstacles=box, **KW)
    np.testing.assert_array_equal(v, [3.0, 0.0])


def test_build_obstacles_vertices_and_convexity():
    square = [[0, 0], [2, 0], [2, 2], [0, 2]]
    ell = [[0, 0], [4, 0], [4, 1], [1, 1], [1, 4], [0, 4]]  # reflex vertex at (1, 1)
    obs = build_obstacles([square, ell, [[10, 0], [12, 0]]])
    assert obs.n_vertices == 12 and obs.n_polygons == 3
    assert obs.convex[:4].all()
    np.testing.assert_array_equal(obs.convex[4:10], [True, True, True, False, True, True])
    assert obs.convex[10:].all()  # a segment's vertices are convex
    np.testing.assert_array_equal(obs.next[:4], [1, 2, 3, 0])
    np.testing.assert_array_equal(obs.prev[:4], [3, 0, 1, 2])
    np.testing.assert_array_equal(obs.next[10:], [11, 10])
    np.testing.assert_allclose(obs.unit_dir[:4], [[1, 0], [0, 1], [-1, 0], [0, -1]])
    np.testing.assert_allclose(obs.unit_dir[10:], [[1, 0], [-1, 0]])
    assert sorted(obs.tree_edge.tolist()) == list(range(12))
    empty = build_obstacles([])
    assert empty.n_vertices == 0 and empty.tree_root == -1


@pytest.mark.parametrize("poly, word", [
    ([[0, 0]], "polygons\\[0\\]"),
    ([[0, 0], [1, 0], [1, 0]], "zero-length"),
    ([[0, 0], [np.nan, 1], [1, 1]], "finite"),
    ([[0, 0, 0], [1, 0, 0]], "shape"),
])
def test_build_obstacles_rejects_bad_polygons(poly, word):
    with pytest.raises(ValueError, match=word):
        build_obstacles([poly])


def test_coincident_agents_give_finite_velocities():
    # RVO2 divides by zero here; the fallback moves each along its own preference.
    v, feas = orca_velocity([0.0, 0.0], [0.0, 0.0], [1.0, 0.0], 1.0, 2.0, [[0.0, 0.0]], [[0.0, 0.0]], [1.0],
                            **KW)
    assert np.all(np.isfinite(v)) and np.linalg.norm(v) <= 2.0 + 1e-12
    # an agent centred exactly on an obstacle vertex
    sq = build_obstacles([[[0, 0], [2, 0], [2, 2], [0, 2]]])
    v, _ = orca_velocity([0.0, 0.0], [0.0, 0.0], [1.0, 1.0], 0.5, 2.0, *_empty_nb(), obstacles=sq, **KW)
    assert np.all(np.isfinite(v))


# ----------------------------------------------------------------------------------------------
# guarantees on random cases
# ----------------------------------------------------------------------------------------------


def _random_case(rng, with_obstacles):
    n_nb = int(rng.integers(0, 9))
    p = rng.uniform(-2.0, 2.0, 2)
    v = rng.normal(0.0, 1.5, 2)
    pref = rng.normal(0.0, 2.0, 2)
    r = rng.uniform(0.3, 1.5)
    vmax = rng.uniform(0.5, 4.0)
    ang = rng.uniform(0, 2 * np.pi, n_nb)
    dist = rng.uniform(0.5, 15.0, n_nb)
    nb_p = p + np.stack([np.cos(ang), np.sin(ang)], 1) * dist[:, None]
    nb_v = rng.normal(0.0, 1.5, (n_nb, 2))
    nb_r = rng.uniform(0.3, 1.5, n_nb)
    nb_s = rng.choice([0.5, 1.0, 0.0, 0.25], n_nb)
    obs = None
    if with_obstacles:
        polys = []
        for _ in range(int(rng.integers(1, 3))):
            c = p + rng.uniform(-12.0, 12.0, 2)
            m = int(rng.integers(3, 7))
            a = np.sort(rng.uniform(0, 2 * np.pi, m))
            rad = rng.uniform(1.0, 4.0)
            polys.append(c + rad * np.stack([np.cos(a), np.sin(a)], 1))  # convex, CCW
        if rng.random() < 0.3:
            polys.append(p + rng.uniform(-8, 8, (2, 2)))  # a segment
        obs = build_obstacles(polys)
    kw = dict(time_horizon=rng.uniform(1.0, 10.0), time_horizon_obst=rng.uniform(1.0, 6.0),
              time_step=rng.uniform(0.05, 0.5))
    return (p, v, pref, r, vmax, nb_p, nb_v, nb_r, nb_s, None, obs), kw


def _violation(lines, v):
    """det(dir, point - v) per line: > 0 means v is on the forbidden (right) side."""
    return lines[:, 2] * (lines[:, 1] - v[1]) - lines[:, 3] * (lines[:, 0] - v[0])


def _disc_samples(rng, vmax, m=4000):
    a = rng.uniform(0, 2 * np.pi, m)
    rr = vmax * np.sqrt(rng.uniform(0, 1, m))
    return np.stack([rr * np.cos(a), rr * np.sin(a)], 1)


@pytest.mark.parametrize("with_obstacles", [False, True], ids=["agents", "agents+obstacles"])
def test_feasible_result_satisfies_every_half_plane_and_is_optimal(with_obstacles):
    rng = np.random.default_rng(20240613 + with_obstacles)
    n_feasible = 0
    n_constrained = 0
    for _ in range(400):
        args, kw = _random_case(rng, with_obstacles)
        p, v0, pref, r, vmax, nb_p, nb_v, nb_r, nb_s, _, obs = args
        v, feas = orca_velocity(*args, **kw)
        lines = orca_lines(p, v0, r, vmax, nb_p, nb_v, nb_r, nb_s, None, obs, **kw)
        assert np.linalg.norm(v) <= vmax + 1e-9
        if not feas:
            continue
        n_feasible += 1
        assert np.all(_violation(lines, v) <= 1e-9)
        pref_c = pref if np.linalg.norm(pref) <= vmax else pref / np.linalg.norm(pref) * vmax
        if np.linalg.norm(v - pref_c) > 1e-9:
            n_constrained += 1
        # optimality: no sampled admissible velocity is closer to pref
        s = _disc_samples(rng, vmax)
        ok = np.all(lines[:, 2][None] * (lines[:, 1][None] - s[:, 1:2]) -
                    lines[:, 3][None] * (lines[:, 0][None] - s[:, 0:1]) <= 0.0, axis=1) if len(lines) else \
            np.ones(len(s), bool)
        if ok.any():
            assert np.linalg.norm(v - pref) <= np.linalg.norm(s[ok] - pref, axis=1).min() + 1e-9
    # the generator must exercise constrained, feasible cases (or the test proves nothing)
    assert n_feasible >= 150 and n_constrained >= 50, (n_feasible, n_constrained)


def test_infeasible_result_minimises_largest_penetration():
    """linearProgram3: within the disc (and obstacle lines, none here) the largest violation of
    the agent lines is minimal, compared with a dense sample of the disc."""
    rng = np.random.default_rng(7)
    n_inf = 0
    for _ in range(300):
        n_nb = int(rng.integers(3, 9))
        ang = rng.uniform(0, 2 * np.pi, n_nb)
        dist = rng.uniform(1.0, 3.0, n_nb)
        nb_p = np.stack([np.cos(ang), np.sin(ang)], 1) * dist[:, None]
        # everyone converging on the agent; with one common factor the ORCA lines' bisectors
        # tend to be concurrent, which is where RVO2's LP3 hits its "numerical failure" branch
        # and keeps a poor result (this seed has such a case), so both variants are generated.
        fac = rng.uniform(0.2, 1.0) if rng.random() < 0.5 else rng.uniform(0.2, 1.0, (n_nb, 1))
        nb_v = -nb_p * fac
        vmax = rng.uniform(0.5, 2.0)
        args = ([0.0, 0.0], rng.normal(0, 0.5, 2), rng.normal(0, 1.0, 2), 0.6, vmax, nb_p, nb_v,
                np.full(n_nb, 0.6), 0.5)
        kw = dict(time_horizon=5.0, time_horizon_obst=2.0, time_step=0.25)
        v, feas = orca_velocity(*args, **kw)
        if feas:
            continue
        n_inf += 1
        lines = orca_lines(args[0], args[1], 0.6, vmax, nb_p, nb_v, args[7], 0.5, **kw)
        assert np.linalg.norm(v) <= vmax + 1e-9
        pen = _violation(lines, v).max()
        assert pen > 0.0  # really infeasible
        s = _disc_samples(rng, vmax, 20000)
        pen_s = (lines[:, 2][None] * (lines[:, 1][None] - s[:, 1:2]) -
                 lines[:, 3][None] * (lines[:, 0][None] - s[:, 0:1])).max(axis=1)
        assert pen <= pen_s.min() + 1e-9
    assert n_inf >= 30, n_inf


def test_lp3_concurrent_lines_regression():
    """Eight agents converging radially at one common rate (nb_vel = -0.593 * nb_pos) give ORCA
    lines whose LP3 bisectors pass through (almost) one point.  With these exact inputs RVO2's
    LP3 takes its 'numerical failure' branch for the last line and keeps a result with largest
    penetration 0.827 m/s; the optimum (confirmed by sampling) is 0.356 m/s.  The inputs are
    literal floats so that the same rounding happens everywhere."""
    nb_p = np.array([
        [-1.0269763107882137, -1.055546655292912], [-2.352829147970742, 0.04412736798971637],
        [1.2264851633201683, 0.8617562057730696], [-2.3162105124142105, 0.5783909477111973],
        [-1.653082124850983, 0.5130142599508236], [-0.5022257453496329, 2.69338402942886],
        [2.1115812688009488, -1.458049386356728], [-0.8619478048260186, -1.9718810393174289]])
    nb_v = np.array([
        [0.6090755642514395, 0.6260199655168409], [1.3954077867556982, -0.02617090703546914],
        [-0.727399585606706, -0.5110873948743431], [1.3736901328240372, -0.3430301060836946],
        [0.9804042385114151, -0.304256725852579], [0.29785831086566295, -1.5973828999143314],
        [-1.2523293276069876, 0.8647348954135985], [0.5112010277790743, 1.169476397890016]])
    vmax = 1.4494340338237433
    v0, pref = [-0.2617186177049308, 0.43057994175303593], [0.20583357635971966, -0.25210523339772245]
    kw = dict(time_horizon=5.0, time_horizon_obst=2.0, time_step=0.25)
    v, feas = orca_velocity([0.0, 0.0], v0, pref, 0.6, vmax, nb_p, nb_v, np.full(8, 0.6), 0.5, **kw)
    lines = orca_lines([0.0, 0.0], v0, 0.6, vmax, nb_p, nb_v, np.full(8, 0.6), 0.5, **kw)
    assert not feas and np.linalg.norm(v) <= vmax + 1e-9
    s = _disc_samples(np.random.default_rng(3), vmax, 200000)
    pen_s = (lines[:, 2][None] * (lines[:, 1][None] - s[:, 1:2]) -
             lines[:, 3][None] * (lines[:, 0][None] - s[:, 0:1])).max(axis=1)
    pen = _violation(lines, v).max()
    assert pen <= pen_s.min() + 1e-9
    assert pen == pytest.approx(0.35585, abs=1e-4)


def test_infeasible_keeps_obstacle_lines_hard():
    # Agent next to a wall with agents closing in from all sides: the agent lines are infeasible,
    # the obstacle line must still hold.
    wall = build_obstacles([[[1.5, -20.0], [1.5, 20.0]]])
    ang = np.linspace(0, 2 * np.pi, 7)[:-1] + 0.3
    nb_p = np.stack([np.cos(ang), np.sin(ang)], 1) * 1.6
    nb_v = -nb_p
    kw = dict(time_horizon=5.0, time_horizon_obst=3.0, time_step=0.25)
    v, feas = orca_velocity([0.0, 0.0], [0.5, 0.0], [1.0, 0.0], 0.5, 1.5, nb_p, nb_v, np.full(6, 0.5), 0.5,
                            obstacles=wall, **kw)
    lines, n_obst = orca_lines([0.0, 0.0], [0.5, 0.0], 0.5, 1.5, nb_p, nb_v, np.full(6, 0.5), 0.5, obstacles=wall,
                               return_n_obstacle=True, **kw)
    assert not feas and n_obst >= 1
    assert np.all(_violation(lines[:n_obst], v) <= 1e-9)
    assert _violation(lines[n_obst:], v).max() > 0.0


def test_max_neighbors_keeps_the_nearest():
    p = [0.0, 0.0]
    nb_p = np.array([[8.0, 0.0], [3.0, 0.0], [0.0, 5.0], [-4.0, 0.0]])
    nb_v = np.zeros((4, 2))
    lines = orca_lines(p, [1.0, 0.0], 0.5, 2.0, nb_p, nb_v, np.full(4, 0.5), max_neighbors=2, **KW)
    ref = orca_lines(p, [1.0, 0.0], 0.5, 2.0, nb_p[[1, 3]], nb_v[:2], np.full(2, 0.5), **KW)
    np.testing.assert_array_equal(lines, ref)  # nearest first: (3, 0) then (-4, 0)
    assert orca_lines(p, [1.0, 0.0], 0.5, 2.0, nb_p, nb_v, np.full(4, 0.5), max_neighbors=0, **KW).shape == (0, 4)


# ----------------------------------------------------------------------------------------------
# input checks
# ----------------------------------------------------------------------------------------------


def _good_batch(b=3, k=2):
    rng = np.random.default_rng(1)
    return dict(pos=rng.normal(size=(b, 2)) * 10, vel=rng.normal(size=(b, 2)), pref=rng.normal(size=(b, 2)),
                radius=np.ones(b), max_speed=np.full(b, 2.0), nb_pos=rng.normal(size=(b, k, 2)) * 10 + 30,
                nb_vel=rng.normal(size=(b, k, 2)), nb_radius=np.ones((b, k)), nb_resp=np.full((b, k), 0.5),
                nb_mask=np.ones((b, k), bool), obstacles=None, time_horizon=5.0, time_horizon_obst=3.0,
                time_step=0.1)


def _with(key, value, idx=None):
    kw = _good_batch()
    if idx is None:
        kw[key] = value
    else:
        arr = np.array(kw[key], dtype=float if key != "nb_mask" else bool)
        arr[idx] = value
        kw[key] = arr
    return kw


@pytest.mark.parametrize("kw, name", [
    (_with("pos", np.nan, (1, 0)), "pos"),
    (_with("vel", np.inf, (0, 1)), "vel"),
    (_with("pref", np.nan, (2, 1)), "pref"),
    (_with("radius", -1.0, 0), "radius"),
    (_with("radius", np.nan, 0), "radius"),
    (_with("max_speed", -0.1, 2), "max_speed"),
    (_with("nb_pos", np.nan, (0, 1, 0)), "nb_pos"),
    (_with("nb_vel", np.inf, (1, 0, 1)), "nb_vel"),
    (_with("nb_radius", -2.0, (2, 1)), "nb_radius"),
    (_with("nb_resp", 1.5, (0, 0)), "nb_resp"),
    (_with("nb_resp", -0.5, (0, 0)), "nb_resp"),
    (_with("time_horizon", 0.0), "time_horizon"),
    (_with("time_horizon", np.nan), "time_horizon"),
    (_with("time_horizon_obst", -1.0), "time_horizon_obst"),
    (_with("time_step", 0.0), "time_step"),
    (_with("time_step", np.inf), "time_step"),
    (_with("vel", np.zeros((3, 3))), "vel"),
    (_with("pos", np.zeros((3,))), "pos"),
    (_with("pref", np.zeros((4, 2))), "pref"),
    (_with("radius", np.ones(2)), "radius"),
    (_with("nb_vel", np.zeros((3, 3, 2))), "nb_vel"),
    (_with("nb_radius", np.ones((3, 1))), "nb_radius"),
    (_with("nb_mask", np.ones((3, 3), bool)), "nb_mask"),
    (_with("nb_mask", np.full((3, 2), 0.5)), "nb_mask"),
    (_with("obstacles", [[0, 0], [1, 0]]), "obstacles"),
])
def test_bad_input_raises_value_error_naming_argument(kw, name):
    with pytest.raises(ValueError, match=f"'{name}'"):
        orca_velocities(**kw)


def test_bad_scalar_options_raise():
    with pytest.raises(ValueError, match="'neighbor_dist'"):
        orca_velocities(**_good_batch(), neighbor_dist=0.0)
    with pytest.raises(ValueError, match="'max_neighbors'"):
        orca_velocities(**_good_batch(), max_neighbors=-1)
    with pytest.raises(ValueError, match="'max_neighbors'"):
        orca_velocities(**_good_batch(), max_neighbors=2.5)
    with pytest.raises(ValueError, match="'radius'"):
        orca_velocity([0, 0], [0, 0], [0, 0], -1.0, 1.0, *_empty_nb(), **KW)
    with pytest.raises(ValueError, match="'time_step'"):
        orca_lines([0, 0], [0, 0], 1.0, 1.0, *_empty_nb(), time_horizon=1.0, time_horizon_obst=1.0, time_step=-1.0)


def test_masked_out_padding_may_hold_anything():
    kw2 = _good_batch()
    kw2["nb_mask"][:, 1] = False
    kw2["nb_pos"][:, 1] = np.nan
    kw2["nb_vel"][:, 1] = np.inf
    kw2["nb_radius"][:, 1] = -1.0
    kw2["nb_resp"][:, 1] = 7.0
    out, feas = orca_velocities(**kw2)
    assert np.all(np.isfinite(out)) and feas.all()
    kw3 = _good_batch()
    kw3["nb_mask"][:, 1] = False
    np.testing.assert_array_equal(out, orca_velocities(**kw3)[0])


def test_empty_batch_and_no_neighbours():
    out, feas = orca_velocities(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0),
                                np.zeros((0, 4, 2)), np.zeros((0, 4, 2)), np.zeros((0, 4)), 0.5,
                                np.zeros((0, 4), bool), None, 1.0, 1.0, 0.1)
    assert out.shape == (0, 2) and feas.shape == (0,)
    pref = np.array([[1.0, 0.0], [0.0, 3.0]])
    out, feas = orca_velocities(np.zeros((2, 2)), np.zeros((2, 2)), pref, np.ones(2), np.full(2, 2.0),
                                np.zeros((2, 0, 2)), np.zeros((2, 0, 2)), np.zeros((2, 0)), 0.5,
                                np.zeros((2, 0), bool), None, 1.0, 1.0, 0.1)
    np.testing.assert_array_equal(out, [[1.0, 0.0], [0.0, 2.0]])
    assert feas.all()


@pytest.mark.parametrize("n_b", [1, 5, 100])  # 100: the parallel kernel
def test_preshaped_entry_gives_orca_velocities_to_the_bit(n_b):
    """scan_orca calls the kernel through orca_velocities_preshaped (no shape checks); it must give
    exactly orca_velocities' velocities and feasibility, and raise its named error for a bad value."""
    from usv_formation.core.orca import orca_velocities_preshaped

    rng = np.random.default_rng(n_b)
    k = 24
    for _ in range(20):
        args = (rng.normal(0, 10, (n_b, 2)), rng.normal(0, 2, (n_b, 2)), rng.normal(0, 3, (n_b, 2)),
                np.full(n_b, 2.9), np.full(n_b, 5.0), rng.normal(0, 15, (n_b, k, 2)), rng.normal(0, 1, (n_b, k, 2)),
                rng.uniform(0.2, 3.0, (n_b, k)), rng.uniform(0.0, 1.0, (n_b, k)), rng.random((n_b, k)) < 0.4)
        ref = orca_velocities(*args, None, 10.0, 5.0, 0.5, neighbor_dist=30.0, max_neighbors=k)
        got = orca_velocities_preshaped(*args, 10.0, 5.0, 0.5, 30.0, k)
        assert np.array_equal(ref[0], got[0]) and np.array_equal(ref[1], got[1])
    bad = list(args)
    bad[2] = bad[2].copy()
    bad[2][-1, 0] = np.nan
    with pytest.raises(ValueError, match="argument 'pref' must be finite"):
        orca_velocities(*bad, None, 10.0, 5.0, 0.5, neighbor_dist=30.0, max_neighbors=k)
    with pytest.raises(ValueError, match="argument 'pref' must be finite"):
        orca_velocities_preshaped(*bad, 10.0, 5.0, 0.5, 30.0, k)
