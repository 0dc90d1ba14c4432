"""Behaviour of the 3-DOF vessel model, its actuators and the integrator (usv_formation.core.vessel)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from usv_formation.core.params import ParameterError, load_ros_params, params_dir
from usv_formation.core.vessel import (
    VesselBatch,
    _advance,
    VesselParams,
    body_to_world,
    course_over_ground,
    speed_over_ground,
)

DEG = math.pi / 180.0


@pytest.fixture(scope="module")
def p() -> VesselParams:
    return VesselParams.from_file()


def make(p, E=1, V=1, eta=None, nu=None):
    b = VesselBatch(p, E, V)
    b.reset(np.zeros((E, V, 3)) if eta is None else eta, nu)
    return b


def at_speed(p, u, E=1, V=1, psi=0.0):
    eta = np.zeros((E, V, 3))
    eta[..., 2] = psi
    nu = np.zeros((E, V, 3))
    nu[..., 0] = u
    return make(p, E, V, eta, nu)


def steady_turn(p, rudder_deg, speed=5.0, t=60.0):
    """Steady state after ``t`` s of constant rudder; returns (batch, radius from the track)."""
    b = at_speed(p, speed)
    cmd = np.full((1, 1), rudder_deg * DEG)
    for _ in range(int(t / 0.5)):
        b.step(cmd, np.full((1, 1), speed), 0.5)
    # one full circle of positions, radius from the centre of the track
    period = 2 * math.pi / abs(b.nu[0, 0, 2])
    pts = []
    n = 72
    for _ in range(n):
        b.step(cmd, np.full((1, 1), speed), period / n)
        pts.append(b.eta[0, 0, :2].copy())
    pts = np.array(pts)
    centre = pts.mean(axis=0)
    radius = np.linalg.norm(pts - centre, axis=1)
    assert radius.std() < 1e-3 * radius.mean(), "the steady turn is not a circle"
    return b, radius.mean()


# ---------------------------------------------------------------------------------------------
# Coefficients: the yaml values are the published formulas evaluated for Table 2's vessel
# ---------------------------------------------------------------------------------------------


def test_yaml_coefficients_follow_the_published_formulas(p):
    rho, L, B, T, m = p.rho_water, p.length, p.beam, p.draft, p.mass
    assert (L, B, m, p.rudder_area, p.rudder_aspect_ratio, p.rudder_max_deg, p.power) == (
        4.85, 2.44, 374.0, 0.83, 1.8452, 25.0, 4300.0)
    assert p.max_speed == pytest.approx(9.72 * 1852 / 3600, abs=1e-3)
    cb = m / (rho * L * B * T)
    assert 0.45 < cb < 0.5  # the draft correction (0.065 m, not 6.5 m) gives a plausible C_B
    S = math.pi * (T / L) ** 2
    q = 0.5 * rho
    clarke = {
        "added_mass_sway": S * (1 + 0.16 * cb * B / T - 5.1 * (B / L) ** 2) * q * L**3,
        "added_mass_sway_yaw": S * (0.67 * B / L - 0.0033 * (B / T) ** 2) * q * L**4,
        "added_mass_yaw_sway": S * (1.1 * B / L - 0.041 * B / T) * q * L**4,
        "added_mass_yaw": S * (1 / 12 + 0.017 * cb * B / T - 0.33 * B / L) * q * L**5,
        "damp_sway_v": S * (1 + 0.40 * cb * B / T) * q * L**2,
        "damp_sway_r": S * (-0.5 + 2.2 * B / L - 0.080 * B / T) * q * L**3,
        "damp_yaw_v": S * (0.5 + 2.4 * T / L) * q * L**3,
        "damp_yaw_r": S * (0.25 + 0.039 * B / T - 0.56 * B / L) * q * L**4,
    }
    for name, value in clarke.items():
        assert getattr(p, name) == pytest.approx(value, rel=2e-4), name
    vol = m / rho
    assert p.added_mass_surge == pytest.approx(2.7 * rho * vol ** (5 / 3) / L**2, rel=1e-3)  # Soding
    assert p.inertia_z == pytest.approx(m * (0.25 * L) ** 2, rel=1e-9)
    A = p.rudder_aspect_ratio
    assert p.rudder_lift_slope == pytest.approx(6.13 * A / (A + 2.25), rel=1e-5)  # Fujii
    assert p.rudder_x == pytest.approx(-L / 2)
    # surge resistance calibrated: available thrust eta_P P / u_max balances it at u_max
    assert float(p.resistance(p.max_speed)) == pytest.approx(p.propulsive_efficiency * p.power / p.max_speed,
                                                             rel=1e-6)
    assert p.action_rudder_max_deg == 20.0 and (p.action_speed_min, p.action_speed_max) == (0.0, 5.0)


# ---------------------------------------------------------------------------------------------
# Manoeuvring behaviour
# ---------------------------------------------------------------------------------------------


def test_straight_course_settles_at_the_commanded_speed(p):
    psi0 = 0.7
    b = make(p, 1, 1, eta=np.array([[[10.0, -5.0, psi0]]]))
    for _ in range(120):  # 60 s
        b.step(np.zeros((1, 1)), np.full((1, 1), 3.0), 0.5)
    u, v, r = b.nu[0, 0]
    assert abs(u - 3.0) < 0.01 * 3.0
    assert b.eta[0, 0, 2] == pytest.approx(psi0, abs=1e-12)
    assert abs(v) < 1e-12 and abs(r) < 1e-12
    d = b.eta[0, 0, :2] - [10.0, -5.0]
    assert math.cos(psi0) * d[1] - math.sin(psi0) * d[0] == pytest.approx(0.0, abs=1e-9)  # on the line
    assert np.linalg.norm(d) > 150.0


def test_positive_rudder_turns_to_port_and_the_response_is_symmetric(p):
    b = at_speed(p, 5.0, 1, 2)
    cmd = np.array([[10.0, -10.0]]) * DEG
    for _ in range(60):
        b.step(cmd, np.full((1, 2), 5.0), 0.5)
    (u1, v1, r1), (u2, v2, r2) = b.nu[0]
    assert r1 > 0.05 and r2 < -0.05  # port (CCW) for positive rudder, starboard for negative
    assert r1 == pytest.approx(-r2, rel=1e-9) and v1 == pytest.approx(-v2, rel=1e-9) and u1 == pytest.approx(u2)
    assert v1 < 0.0  # in a turn to port the boat slides outward, to starboard
    # the rudder's steady-state yaw rate does not depend on how the step was stepped
    b2 = at_speed(p, 5.0)
    for _ in range(600):
        b2.step(np.full((1, 1), 10 * DEG), np.full((1, 1), 5.0), 0.05)
    assert b2.nu[0, 0, 2] == pytest.approx(r1, rel=1e-6)


def test_more_rudder_gives_a_tighter_turn(p):
    b10, r10 = steady_turn(p, 10.0)
    b20, r20 = steady_turn(p, 20.0)
    assert r10 > 1.5 * r20
    assert 2 * p.length < r20 < r10 < 40 * p.length  # plausible: several boat lengths
    # radius from the track agrees with U / r
    U = speed_over_ground(b20.nu)[0, 0]
    assert r20 == pytest.approx(U / b20.nu[0, 0, 2], rel=2e-3)


def test_turning_circle_converges_with_the_physics_step(p):
    coarse = steady_turn(p, 20.0)[1]
    fine = steady_turn(dataclasses.replace(p, physics_dt=0.005), 20.0)[1]
    assert coarse == pytest.approx(fine, rel=0.02)


def test_speed_limit_power_limit_and_rudder_limits(p):
    b = make(p)
    h = p.physics_dt
    rng = np.random.default_rng(4)
    u_max = 0.0
    rudder = [0.0]
    for k in range(int(90 / h)):
        u_before = b.nu[0, 0, 0]
        # full-swing rudder reversals every 2 s, random commands in between
        if k % 40 == 0:
            cmd = (20.0 if (k // 40) % 2 else -20.0) * DEG
        elif k % 40 == 20:
            cmd = rng.uniform(-20, 20) * DEG
        b.step(np.full((1, 1), cmd), np.full((1, 1), 5.0), h)
        thrust = b.thrust[0, 0]
        assert thrust * max(u_before, p.thrust_speed_floor) <= p.propulsive_efficiency * p.power * (1 + 1e-12)
        assert thrust >= -p.reverse_thrust - 1e-12
        u_max = max(u_max, b.nu[0, 0, 0])
        rudder.append(b.rudder[0, 0])
    rudder = np.array(rudder)
    assert np.abs(rudder).max() <= 25 * DEG
    rate = np.abs(np.diff(rudder)) / h
    assert rate.max() <= p.rudder_rate * (1 + 1e-9)
    assert rate.max() == pytest.approx(p.rudder_rate, rel=1e-6)  # the limit is reached, not vacuous
    assert u_max <= 5.0
    # straight at full command: settles at <= 5.0 and reaches at least 4.9
    b = make(p)
    for _ in range(int(60 / 0.5)):
        b.step(np.zeros((1, 1)), np.full((1, 1), 5.0), 0.5)
        assert b.nu[0, 0, 0] <= 5.0
    assert b.nu[0, 0, 0] >= 4.9


def test_mechanical_rudder_limit_holds_when_the_action_space_allows_it(p):
    q = dataclasses.replace(p, action_rudder_max_deg=25.0)
    b = at_speed(q, 5.0)
    for _ in range(40):
        b.step(np.full((1, 1), 25 * DEG), np.full((1, 1), 5.0), 0.5)
        assert abs(b.rudder[0, 0]) <= 25 * DEG
    assert b.rudder[0, 0] == pytest.approx(25 * DEG, rel=1e-9)


def test_the_servo_saturates_at_the_mechanical_limit_whatever_it_is_sent(p):
    """The kernel's own guard (the action-space check keeps commands inside it anyway)."""
    b = at_speed(p, 5.0)
    cmd = np.array([40 * DEG])
    for _ in range(100):
        _advance(b.eta.reshape(-1, 3), b.nu.reshape(-1, 3), b.rudder.reshape(-1), b.surge_integral.reshape(-1),
                 b.thrust.reshape(-1), cmd, np.array([5.0]), np.zeros((1, 3)), False, np.ones(1, np.bool_),
                 p.as_array(), 1, 0.05)
        assert b.rudder[0, 0] <= 25 * DEG
    assert b.rudder[0, 0] == pytest.approx(25 * DEG)


def test_the_speed_loop_integral_removes_the_error_under_a_steady_load(p):
    b = make(p)
    tau = np.zeros((1, 1, 3))
    tau[..., 0] = -100.0  # e.g. a steady head wind; the feed-forward alone would leave 0.125 m/s
    for _ in range(120):
        b.step(np.zeros((1, 1)), np.full((1, 1), 3.0), 0.5, tau_w=tau)
    assert b.nu[0, 0, 0] == pytest.approx(3.0, rel=0.01)


def test_rudder_servo_lag(p):
    """Small step (not rate limited): first-order lag with the stated time constant."""
    b = at_speed(p, 3.0)
    step = 1.0 * DEG  # 1 deg in 0.1 s needs 10 deg/s < 30 deg/s
    b.step(np.full((1, 1), step), np.full((1, 1), 3.0), p.rudder_time_constant)
    assert b.rudder[0, 0] == pytest.approx(step * (1 - math.exp(-1.0)), rel=1e-9)


def test_zero_speed_command_stops_the_boat_from_full_speed(p):
    b = at_speed(p, 5.0)
    t, stop_time = 0.0, None
    while t < 30.0:
        b.step(np.zeros((1, 1)), np.zeros((1, 1)), 0.1)
        t += 0.1
        assert b.nu[0, 0, 0] > -0.01  # braking never drives it astern
        if stop_time is None and b.nu[0, 0, 0] < 0.1:
            stop_time = t
    assert stop_time is not None and stop_time <= 6.0  # measured 3.7 s
    assert abs(b.nu[0, 0, 0]) < 1e-3


def test_without_thrust_and_rudder_the_boat_decelerates_and_loses_energy(p):
    q = dataclasses.replace(p, speed_kp=0.0, speed_ki=0.0, reverse_thrust=0.0)
    nu0 = np.array([[[5.0, 0.0, 0.0], [4.5, -1.0, 0.2], [2.0, 1.0, -0.5]]])
    b = make(q, 1, 3, nu=nu0)
    M = q.mass_matrix()
    Ms = 0.5 * (M + M.T)
    energy = [np.einsum("...i,ij,...j->...", b.nu, Ms, b.nu)[0]]
    u_straight = [5.0]
    for _ in range(1200):  # 60 s
        b.step(np.zeros((1, 3)), np.zeros((1, 3)), 0.05)
        assert np.all(b.thrust == 0.0)
        energy.append(np.einsum("...i,ij,...j->...", b.nu, Ms, b.nu)[0])
        u_straight.append(b.nu[0, 0, 0])
    assert np.all(np.diff(np.array(energy), axis=0) < 0.0)
    u_straight = np.array(u_straight)
    assert np.all(np.diff(u_straight) < 0.0) and u_straight[-1] > 0.0
    assert u_straight[-1] < 1.0
    assert b.nu[0, 0, 1] == 0.0 and b.nu[0, 0, 2] == 0.0


def test_ten_minutes_of_hard_rudder_alternation_at_full_speed_stays_finite(p):
    E, V = 2, 3
    b = at_speed(p, 5.0, E, V)
    rng = np.random.default_rng(7)
    for k in range(int(600 / 0.5)):
        sign = 1.0 if (k // 5) % 2 == 0 else -1.0  # +-20 deg every 2.5 s
        cmd = np.full((E, V), 20 * DEG * sign)
        cmd[1] = rng.choice([-20, 20], size=V) * DEG  # random bang-bang
        b.step(cmd, np.full((E, V), 5.0), 0.5)
        assert np.all(np.isfinite(b.eta)) and np.all(np.isfinite(b.nu))
        assert np.all(speed_over_ground(b.nu) <= 5.5)
        assert np.all(np.abs(b.nu[..., 2]) < 1.5)
    assert np.all(np.abs(b.eta[..., 2]) <= math.pi)


@pytest.mark.parametrize("physics_dt", [0.05, 0.5])
def test_the_integrator_is_stable_at_the_worst_case(p, physics_dt):
    """Full speed, full rudder reversal (the stiffest state: yaw time constant about 0.03 s).

    At the default step and at 0.5 s (one control step, 18x the fastest time constant) the
    transient must not oscillate from substep to substep and must end in the same steady turn.
    """
    q = dataclasses.replace(p, physics_dt=physics_dt)
    b = at_speed(q, 5.0)
    h = physics_dt
    for _ in range(int(30 / h)):
        b.step(np.full((1, 1), 20 * DEG), np.full((1, 1), 5.0), h)
    r = []
    for _ in range(int(30 / h)):
        b.step(np.full((1, 1), -20 * DEG), np.full((1, 1), 5.0), h)
        assert np.all(np.isfinite(b.nu)) and abs(b.nu[0, 0, 2]) < 1.0 and abs(b.nu[0, 0, 1]) < 3.0
        r.append(b.nu[0, 0, 2])
    dr = np.diff(r)
    dr = dr[np.abs(dr) > 1e-9]
    assert np.count_nonzero(np.sign(dr[1:]) != np.sign(dr[:-1])) <= 4
    _, radius = steady_turn(p, 20.0)
    U = speed_over_ground(b.nu)[0, 0]
    assert U / abs(b.nu[0, 0, 2]) == pytest.approx(radius, rel=1e-3)
    assert b.nu[0, 0, 2] < 0.0


def test_one_step_equals_its_substeps(p):
    a = at_speed(p, 3.0, 1, 2)
    b = at_speed(p, 3.0, 1, 2)
    cmd = np.array([[12.0, -7.0]]) * DEG
    sc = np.array([[4.0, 1.0]])
    a.step(cmd, sc, 0.5)
    for _ in range(10):
        b.step(cmd, sc, 0.05)
    np.testing.assert_allclose(a.eta, b.eta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.nu, b.nu, rtol=0, atol=1e-12)
    assert a.time == pytest.approx(0.5)


def test_batched_result_equals_vessels_run_one_at_a_time(p):
    E, V = 3, 4
    rng = np.random.default_rng(11)
    eta0 = np.concatenate([rng.uniform(-50, 50, (E, V, 2)), rng.uniform(-3, 3, (E, V, 1))], axis=-1)
    nu0 = np.stack([rng.uniform(0, 5, (E, V)), rng.uniform(-0.5, 0.5, (E, V)), rng.uniform(-0.3, 0.3, (E, V))], -1)
    cmds = [(rng.uniform(-20, 20, (E, V)) * DEG, rng.uniform(0, 5, (E, V))) for _ in range(40)]
    tau = rng.normal(0, 20, (E, V, 3))
    batch = make(p, E, V, eta0, nu0)
    for rc, sc in cmds:
        batch.step(rc, sc, 0.5, tau_w=tau)
    for e in range(E):
        for v in range(V):
            one = make(p, 1, 1, eta0[e:e + 1, v:v + 1], nu0[e:e + 1, v:v + 1])
            for rc, sc in cmds:
                one.step(rc[e:e + 1, v:v + 1], sc[e:e + 1, v:v + 1], 0.5, tau_w=tau[e:e + 1, v:v + 1])
            np.testing.assert_allclose(one.eta[0, 0], batch.eta[e, v], rtol=0, atol=1e-12)
            np.testing.assert_allclose(one.nu[0, 0], batch.nu[e, v], rtol=0, atol=1e-12)
            assert one.rudder[0, 0] == pytest.approx(batch.rudder[e, v], abs=1e-15)


def test_parallel_kernel_gives_the_same_result(p):
    E, V = 16, 7
    rng = np.random.default_rng(5)
    nu0 = np.stack([rng.uniform(0, 5, (E, V)), rng.uniform(-1, 1, (E, V)), rng.uniform(-0.3, 0.3, (E, V))], -1)
    a = make(p, E, V, nu=nu0)
    b = VesselBatch(p, E, V, parallel=True)
    b.reset(np.zeros((E, V, 3)), nu0)
    active = rng.uniform(size=(E, V)) > 0.2
    for _ in range(10):
        rc, sc = rng.uniform(-20, 20, (E, V)) * DEG, rng.uniform(0, 5, (E, V))
        a.step(rc, sc, 0.5, active=active)
        b.step(rc, sc, 0.5, active=active)
    assert np.array_equal(a.eta, b.eta) and np.array_equal(a.nu, b.nu) and np.array_equal(a.rudder, b.rudder)


def test_inactive_vessels_are_frozen_and_env_mask_resets_only_those_envs(p):
    b = at_speed(p, 4.0, 2, 2)
    active = np.array([[True, False], [True, True]])
    before = b.eta.copy(), b.nu.copy()
    b.step(np.full((2, 2), 10 * DEG), np.full((2, 2), 4.0), 1.0, active=active)
    assert np.array_equal(b.eta[0, 1], before[0][0, 1]) and np.array_equal(b.nu[0, 1], before[1][0, 1])
    assert b.rudder[0, 1] == 0.0
    assert not np.array_equal(b.eta[0, 0], before[0][0, 0])
    moved = b.eta.copy()
    b.reset(np.full((2, 2, 3), 7.0), env_mask=np.array([False, True]))
    assert np.array_equal(b.eta[0], moved[0])
    assert np.allclose(b.eta[1, :, :2], 7.0) and np.all(b.nu[1] == 0.0) and np.all(b.rudder[1] == 0.0)
    assert b.eta[1, 0, 2] == pytest.approx(7.0 - 2 * math.pi)  # heading wrapped
    b.reset(np.zeros((1, 2, 3)), env_mask=np.array([True, False]))  # masked rows only
    assert np.all(b.eta[0] == 0.0)


def test_disturbance_callable_is_evaluated_every_substep(p):
    calls = []

    def tau_w(t, eta, nu):
        calls.append(t)
        out = np.zeros(eta.shape)
        out[..., 1] = 50.0  # push to port
        return out

    b = make(p)
    b.step(np.zeros((1, 1)), np.zeros((1, 1)), 0.5, tau_w=tau_w)
    assert calls == pytest.approx([0.05 * k for k in range(10)])
    assert b.nu[0, 0, 1] > 0.0 and b.eta[0, 0, 1] > 0.0


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_commands_raise_naming_the_command(p, bad):
    b = make(p, 1, 3)
    rc = np.zeros((1, 3))
    rc[0, 2] = bad
    with pytest.raises(ValueError, match=r"rudder_cmd.*\(0, 2\)"):
        b.step(rc, np.zeros((1, 3)), 0.5)
    sc = np.ones((1, 3))
    sc[0, 1] = bad
    with pytest.raises(ValueError, match=r"speed_cmd.*\(0, 1\)"):
        b.step(np.zeros((1, 3)), sc, 0.5)
    assert np.all(np.isfinite(b.eta)) and np.all(b.nu == 0.0)


@pytest.mark.parametrize(
    "rc, sc, name",
    [(20.01 * DEG, 1.0, "rudder_cmd"), (-21 * DEG, 1.0, "rudder_cmd"), (0.0, 5.01, "speed_cmd"),
     (0.0, -0.1, "speed_cmd")],
)
def test_out_of_range_commands_raise_naming_the_allowed_range(p, rc, sc, name):
    b = make(p)
    with pytest.raises(ValueError, match=rf"{name}.*allowed range"):
        b.step(np.full((1, 1), rc), np.full((1, 1), sc), 0.5)


def test_commands_within_the_tolerance_are_accepted(p):
    b = make(p)
    b.step(np.full((1, 1), 20 * DEG + 5e-10), np.full((1, 1), 5.0 + 5e-10), 0.5)
    b.step(np.full((1, 1), -20 * DEG - 5e-10), np.full((1, 1), -5e-10), 0.5)
    assert np.all(np.isfinite(b.nu))


def test_bad_shapes_dt_and_tau_raise(p):
    b = make(p, 2, 2)
    with pytest.raises(ValueError, match="rudder_cmd"):
        b.step(np.zeros((3, 2)), np.zeros((2, 2)), 0.5)
    with pytest.raises(ValueError, match="dt"):
        b.step(np.zeros((2, 2)), np.zeros((2, 2)), 0.0)
    with pytest.raises(ValueError, match="tau_w"):
        b.step(np.zeros((2, 2)), np.zeros((2, 2)), 0.5, tau_w=np.full((2, 2, 3), np.nan))
    with pytest.raises(ValueError, match="tau_w"):
        b.step(np.zeros((2, 2)), np.zeros((2, 2)), 0.5, tau_w=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="eta"):
        b.reset(np.full((2, 2, 3), np.nan))


def _write_params(tmp_path: Path, mutate) -> Path:
    raw = yaml.safe_load((params_dir() / "vessel.yaml").read_text())
    mutate(raw["/**"]["ros__parameters"]["vessel"])
    path = tmp_path / "vessel.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_shipped_file_loads_and_round_trips_through_from_dict():
    raw = load_ros_params(params_dir() / "vessel.yaml")
    assert VesselParams.from_dict(raw) == VesselParams.from_file()
    assert VesselParams.from_dict(raw["vessel"]) == VesselParams.from_file()


def test_missing_coefficient_raises_naming_it(tmp_path):
    path = _write_params(tmp_path, lambda v: v["hull_damping"].pop("sway_v"))
    with pytest.raises(ParameterError, match=r"hull_damping\.sway_v"):
        VesselParams.from_file(path)
    path = _write_params(tmp_path, lambda v: v.pop("rudder"))
    with pytest.raises(ParameterError, match="rudder"):
        VesselParams.from_file(path)


@pytest.mark.parametrize("section, key", [("added_mass", "sway"), ("hull_damping", "yaw_r"),
                                          ("rudder", "area"), ("surge", "quadratic_resistance"),
                                          ("hull", "mass")])
def test_negative_coefficient_raises_naming_it(tmp_path, section, key):
    path = _write_params(tmp_path, lambda v: v[section].__setitem__(key, -1.0))
    with pytest.raises(ParameterError, match=rf"{section}\.{key}.*-1\.0"):
        VesselParams.from_file(path)


def test_non_numeric_and_inconsistent_values_raise(tmp_path):
    path = _write_params(tmp_path, lambda v: v["rudder"].__setitem__("lift_slope", "steep"))
    with pytest.raises(ParameterError, match="lift_slope"):
        VesselParams.from_file(path)
    path = _write_params(tmp_path, lambda v: v["action"].__setitem__("rudder_max_deg", 30.0))
    with pytest.raises(ParameterError, match="rudder_max_deg"):
        VesselParams.from_file(path)


def test_malformed_and_missing_files_raise(tmp_path):
    bad = tmp_path / "broken.yaml"
    bad.write_text("/**:\n  ros__parameters:\n    vessel: {hull: [1, 2\n")
    with pytest.raises(ParameterError, match="not valid YAML"):
        VesselParams.from_file(bad)
    with pytest.raises(ParameterError, match="does not exist"):
        VesselParams.from_file(tmp_path / "nope.yaml")
    plain = tmp_path / "plain.yaml"
    plain.write_text("vessel: {}\n")
    with pytest.raises(ParameterError, match="ros__parameters"):
        VesselParams.from_file(plain)


# ---------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------


def test_frame_helpers():
    psi = np.array([0.0, math.pi / 2, math.pi])
    nu = np.array([[1.0, 0.5, 0.1]] * 3)
    w = body_to_world(psi, nu)
    np.testing.assert_allclose(w, [[1.0, 0.5, 0.1], [-0.5, 1.0, 0.1], [-1.0, -0.5, 0.1]], atol=1e-12)
    assert speed_over_ground(np.array([3.0, 4.0, 9.0])) == pytest.approx(5.0)
    eta = np.array([0.0, 0.0, math.pi / 2])
    assert course_over_ground(eta, np.array([1.0, 1.0, 0.0])) == pytest.approx(3 * math.pi / 4)
    assert course_over_ground(np.array([0, 0, 3.0]), np.array([1.0, 1.0, 0.0])) == pytest.approx(
        3.0 + math.pi / 4 - 2 * math.pi)


def test_parameter_files_are_parsed_once_per_version_and_callers_get_their_own_copy(tmp_path):
    # load_ros_params keeps parsed files (a sim builds a World per episode); an edited file must
    # be read again, and a caller that changes what it got must not change the next caller's
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    a: 1\n    nested: {b: [1, 2]}\n")
    first = load_ros_params(f)
    assert first == {"a": 1, "nested": {"b": [1, 2]}}
    first["a"] = 99
    first["nested"]["b"].append(3)
    assert load_ros_params(f) == {"a": 1, "nested": {"b": [1, 2]}}
    f.write_text("/**:\n  ros__parameters:\n    a: 2\n    nested: {b: []}\n    extra: x\n")
    assert load_ros_params(f) == {"a": 2, "nested": {"b": []}, "extra": "x"}
    f.write_text("/**:\n  ros__parameters: [not, a, mapping]\n")
    with pytest.raises(ParameterError, match="must be a mapping"):
        load_ros_params(f)
