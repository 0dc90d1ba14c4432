"""Wind and wave disturbance (usv_formation.core.disturbance)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from usv_formation.core.disturbance import DisturbanceParams, WindWaveDisturbance, nautical_from_to_enu
from usv_formation.core.params import ParameterError, params_dir
from usv_formation.core.vessel import VesselBatch, VesselParams

G = 9.81


@pytest.fixture(scope="module")
def vp() -> VesselParams:
    return VesselParams.from_file()


@pytest.fixture(scope="module")
def ver() -> DisturbanceParams:
    return DisturbanceParams.from_file(set_name="verification")


def states(E, V, seed=0, speed=5.0):
    rng = np.random.default_rng(seed)
    eta = np.concatenate([rng.uniform(-200, 200, (E, V, 2)), rng.uniform(-math.pi, math.pi, (E, V, 1))], -1)
    nu = np.stack([rng.uniform(0, speed, (E, V)), rng.uniform(-1, 1, (E, V)), rng.uniform(-0.5, 0.5, (E, V))], -1)
    return eta, nu


def waves_only(p: DisturbanceParams, **kw) -> DisturbanceParams:
    return dataclasses.replace(p, wind_speed=0.0, **kw)


def test_calm_set_is_exactly_zero_and_is_the_default(vp):
    calm = DisturbanceParams.from_file()
    assert calm.name == "calm" and calm.is_calm
    assert calm == DisturbanceParams.from_file(set_name="calm")
    d = WindWaveDisturbance(calm, 3, 4, seed=1, vessel=vp)
    eta, nu = states(3, 4)
    for t in (0.0, 12.3, 1e4):
        f = d.forces(t, eta, nu)
        assert f.shape == (3, 4, 3) and np.all(f == 0.0)


def test_verification_set_holds_the_paper_values(ver):
    assert (ver.wave_hs, ver.wave_tp, ver.wind_speed) == (0.18, 8.0, 0.33)
    assert ver.wind_from_deg == 35.0 and ver.wave_from_deg == 35.0
    # coming from 35 deg (NNE-NE) means going toward 215 deg nautical = 235 deg ENU: south-west
    to = np.array([math.cos(ver.wave_to_enu), math.sin(ver.wave_to_enu)])
    np.testing.assert_allclose(to, [math.cos(math.radians(235)), math.sin(math.radians(235))], atol=1e-12)
    assert to[0] < 0 and to[1] < 0
    assert nautical_from_to_enu(0.0) == pytest.approx(-math.pi / 2)  # from north -> toward south
    assert nautical_from_to_enu(270.0) == pytest.approx(0.0)  # from west -> toward east


def test_discrete_spectrum_has_the_significant_height(ver, vp):
    d = WindWaveDisturbance(ver, 2, 1, seed=5, vessel=vp)
    assert d.omega.size == ver.n_components == 20
    assert 4.0 * math.sqrt(0.5 * np.sum(d.amplitude**2)) == pytest.approx(0.18, rel=1e-12)
    wp = 2 * math.pi / 8.0
    assert d.omega.min() >= 0.7 * wp and d.omega.max() <= 3.0 * wp
    np.testing.assert_allclose(d.wavenumber, d.omega**2 / G)
    # the spectrum itself integrates to Hs (modified Pierson-Moskowitz)
    w = np.linspace(0.05, 15.0, 200001)
    assert 4.0 * math.sqrt(np.trapezoid(ver.spectrum_density(w), w)) == pytest.approx(0.18, rel=1e-3)
    # the surface elevation has that variance over time
    t = np.arange(0.0, 4000.0, 0.25)
    zeta = np.array([d.wave_elevation(tt, np.zeros((2, 1, 2)))[0, 0] for tt in t])
    assert 4.0 * zeta.std() == pytest.approx(0.18, rel=0.1)


def test_single_wave_froude_krylov_amplitude_by_hand(ver, vp):
    p = waves_only(ver, n_components=1)
    d = WindWaveDisturbance(p, 1, 3, seed=0, vessel=vp)
    omega = 2 * math.pi / 8.0
    a = 0.18 / (2 * math.sqrt(2))  # one sinusoid holding Hs = 4 sigma
    k = omega**2 / G
    h = vp.length / 2
    rho_vol = vp.rho_water * (vp.mass / vp.rho_water)  # = 374 kg of displaced water
    head = p.wave_to_enu + math.pi  # bow into the waves
    eta = np.zeros((1, 3, 3))
    eta[0, :, 2] = [head, p.wave_to_enu + math.pi / 2, p.wave_to_enu + math.pi / 4]
    nu = np.zeros((1, 3, 3))
    f = np.array([d.forces(t, eta, nu)[0] for t in np.linspace(0, 8.0, 801)])
    kh = k * h
    # head seas: all surge, reduced by the along-hull integration sinc(k L/2)
    assert np.abs(f[:, 0, 0]).max() == pytest.approx(rho_vol * omega**2 * a * math.sin(kh) / kh, rel=1e-3)
    assert np.abs(f[:, 0, 1:]).max() < 1e-9
    # beam seas: all sway, no reduction, no moment
    assert np.abs(f[:, 1, 1]).max() == pytest.approx(rho_vol * omega**2 * a, rel=1e-3)
    assert np.abs(f[:, 1, 0]).max() < 1e-9 and np.abs(f[:, 1, 2]).max() < 1e-9
    # quartering seas: moment from the pressure gradient along the hull, small-body estimate
    # N = rho Vol / L * a omega^2 sin(45) * (2/3) kappa h^3, kappa = k cos(45)
    kap = k * math.cos(math.pi / 4)
    n_hand = rho_vol / vp.length * a * omega**2 * math.sin(math.pi / 4) * (2 / 3) * kap * h**3
    assert np.abs(f[:, 2, 2]).max() == pytest.approx(n_hand, rel=0.01)
    assert 10.0 < rho_vol * omega**2 * a < 20.0  # about 15 N in the paper's sea state


def test_verification_forces_are_of_the_expected_order(ver, vp):
    E, V = 4, 3
    d = WindWaveDisturbance(ver, E, V, seed=2, vessel=vp)
    eta, nu = states(E, V, seed=3)
    nu[:] = 0.0
    f = np.array([d.forces(t, eta, nu) for t in np.arange(0.0, 600.0, 0.2)])
    horiz = np.hypot(f[..., 0], f[..., 1])
    rms = np.sqrt(np.mean(horiz**2))
    # hand estimate: rho Vol omega_p^2 sigma_zeta, sigma_zeta = Hs / 4
    omega_p = 2 * math.pi / 8.0
    est = vp.mass * omega_p**2 * 0.18 / 4
    assert 0.5 * est < rms < 4.0 * est
    assert np.all(np.isfinite(f))
    assert np.abs(f[..., 2]).max() < 0.5 * vp.length * horiz.max()  # yaw moment well below F L / 2


def test_encounter_frequency_follows_the_vessel_velocity(ver, vp):
    p = waves_only(ver, n_components=1)
    d = WindWaveDisturbance(p, 1, 2, seed=0, vessel=vp)
    omega = 2 * math.pi / 8.0
    k = omega**2 / G
    U = 5.0
    eta = np.zeros((1, 2, 3))
    eta[0, :, 2] = p.wave_to_enu + math.pi  # head seas
    nu = np.zeros((1, 2, 3))
    nu[0, 1, 0] = U  # second vessel moves at U into the waves
    dirn = np.array([math.cos(p.wave_to_enu), math.sin(p.wave_to_enu)])
    t = np.arange(0.0, 200.0, 0.01)
    x = []
    for tt in t:
        e = eta.copy()
        e[0, 1, :2] = -dirn * U * tt  # kinematics by hand: against the wave direction
        x.append(d.forces(tt, e, nu)[0, :, 0])
    x = np.array(x)
    crossings = np.count_nonzero(np.diff(np.sign(x), axis=0) != 0, axis=0)
    freq = crossings / 2 / t[-1] * 2 * math.pi
    assert freq[0] == pytest.approx(omega, rel=0.02)
    assert freq[1] == pytest.approx(omega + k * U, rel=0.02)


def test_wind_force_directions(ver, vp):
    p = dataclasses.replace(ver, wave_hs=0.0, wind_speed=10.0)
    d = WindWaveDisturbance(p, 1, 3, seed=0, vessel=vp)
    eta = np.zeros((1, 3, 3))
    eta[0, :, 2] = [p.wind_to_enu, p.wind_to_enu + math.pi, p.wind_to_enu - math.pi / 2]
    nu = np.zeros((1, 3, 3))
    f = d.forces(0.0, eta, nu)[0]
    q = 0.5 * p.rho_air * 100.0
    free = vp.height - vp.draft
    assert f[0, 0] == pytest.approx(q * p.wind_cx * vp.beam * free)  # wind from astern pushes ahead
    assert f[1, 0] == pytest.approx(-q * p.wind_cx * vp.beam * free)  # head wind pushes astern
    assert f[2, 1] == pytest.approx(q * p.wind_cy * vp.length * free)  # wind from starboard -> port
    assert np.abs(f[:, 2]).max() < 1e-9  # no moment with the wind dead ahead, astern or abeam
    # only the wind's part acts: the boat's own drag in still air is in the hull resistance,
    # so at 5 m/s into a 10 m/s head wind X = -rho_a/2 c_x A_F (15^2 - 5^2)
    nu[0, 1, 0] = 5.0
    f = d.forces(0.0, eta, nu)[0]
    assert f[1, 0] == pytest.approx(-0.5 * p.rho_air * (15.0**2 - 5.0**2) * p.wind_cx * vp.beam * free)


def test_a_boat_at_zero_command_drifts_downwind_and_down_wave(ver, vp):
    E, V = 2, 3
    d = WindWaveDisturbance(ver, E, V, seed=9, vessel=vp)
    b = VesselBatch(vp, E, V)
    eta0 = np.zeros((E, V, 3))
    eta0[..., 0] = np.arange(V) * 30.0
    eta0[..., 2] = ver.wind_to_enu + np.array([math.pi / 2, math.pi / 4, -math.pi / 2])
    b.reset(eta0)
    for _ in range(600):  # 300 s
        b.step(np.zeros((E, V)), np.zeros((E, V)), 0.5, tau_w=d)
    assert np.all(np.isfinite(b.eta))
    disp = b.eta[..., :2] - eta0[..., :2]
    down = np.array([math.cos(ver.wind_to_enu), math.sin(ver.wind_to_enu)])
    along = disp @ down
    assert np.all(along > 1.0)  # metres downwind (toward the south-west)
    # within 60 deg of the wind: a boat lying at 45 deg to it also makes leeway along its beam
    assert np.all(along > 0.5 * np.linalg.norm(disp, axis=-1))
    # calm water: nothing moves
    c = VesselBatch(vp, E, V)
    c.reset(eta0)
    start = c.eta.copy()
    calm = WindWaveDisturbance(DisturbanceParams.from_file(set_name="calm"), E, V, vessel=vp)
    for _ in range(20):
        c.step(np.zeros((E, V)), np.zeros((E, V)), 0.5, tau_w=calm)
    assert np.array_equal(c.eta, start) and np.all(c.nu == 0.0)


def test_deterministic_for_the_same_seed(ver, vp):
    eta, nu = states(3, 2, seed=4)
    a = WindWaveDisturbance(ver, 3, 2, seed=42, vessel=vp)
    b = WindWaveDisturbance(ver, 3, 2, seed=42, vessel=vp)
    c = WindWaveDisturbance(ver, 3, 2, seed=43, vessel=vp)
    for t in (0.0, 3.7, 100.0):
        assert np.array_equal(a.forces(t, eta, nu), b.forces(t, eta, nu))
        assert not np.allclose(a.forces(t, eta, nu), c.forces(t, eta, nu))
    # environments see different seas, vessels in one environment the same sea
    same = np.zeros((3, 2, 3))
    f = a.forces(1.0, same, np.zeros((3, 2, 3)))
    assert np.array_equal(f[:, 0], f[:, 1]) and not np.allclose(f[0], f[1])


def test_forces_reject_bad_shapes(ver, vp):
    d = WindWaveDisturbance(ver, 2, 2, vessel=vp)
    with pytest.raises(ValueError, match="shape"):
        d.forces(0.0, np.zeros((2, 3, 3)), np.zeros((2, 3, 3)))


def _write(tmp_path: Path, mutate) -> Path:
    raw = yaml.safe_load((params_dir() / "disturbance.yaml").read_text())
    mutate(raw["/**"]["ros__parameters"]["disturbance"])
    path = tmp_path / "disturbance.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_bad_disturbance_files_raise_naming_the_parameter(tmp_path):
    with pytest.raises(ParameterError, match="no disturbance set 'storm'"):
        DisturbanceParams.from_file(set_name="storm")
    path = _write(tmp_path, lambda d: d["verification"]["waves"].__setitem__("significant_height", -0.2))
    with pytest.raises(ParameterError, match=r"verification\.waves\.significant_height"):
        DisturbanceParams.from_file(path, "verification")
    path = _write(tmp_path, lambda d: d["verification"]["wind"].pop("mean_speed"))
    with pytest.raises(ParameterError, match=r"wind\.mean_speed"):
        DisturbanceParams.from_file(path, "verification")
    path = _write(tmp_path, lambda d: d["verification"]["waves"].__setitem__("spectrum", "bretschneider"))
    with pytest.raises(ParameterError, match="spectrum"):
        DisturbanceParams.from_file(path, "verification")
    path = _write(tmp_path, lambda d: d["verification"]["waves"].__setitem__("peak_period", 0.0))
    with pytest.raises(ParameterError, match="peak_period"):
        DisturbanceParams.from_file(path, "verification")
    with pytest.raises(ParameterError, match="does not exist"):
        DisturbanceParams.from_file(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**: {ros__parameters: {disturbance: [1, 2}}\n")
    with pytest.raises(ParameterError, match="not valid YAML"):
        DisturbanceParams.from_file(bad)


def test_jonswap_spectrum_also_gives_the_significant_height(ver, vp):
    p = dataclasses.replace(ver, spectrum="jonswap")
    w = np.linspace(0.05, 15.0, 200001)
    assert 4.0 * math.sqrt(np.trapezoid(p.spectrum_density(w), w)) == pytest.approx(0.18, rel=0.03)
    d = WindWaveDisturbance(p, 1, 1, seed=0, vessel=vp)
    assert 4.0 * math.sqrt(0.5 * np.sum(d.amplitude**2)) == pytest.approx(0.18, rel=1e-12)
