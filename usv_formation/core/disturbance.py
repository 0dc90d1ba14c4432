"""Wind and wave disturbance ``tau_w`` (paper eq. 1) for batched vessels, in the body frame.

Parameter sets live in ``params/disturbance.yaml``: ``calm`` (all zero, used for training, as in the
paper) and ``verification`` (paper sec. 4.1: wind and waves from 35 deg, significant wave height
0.18 m, wave period 8 s, mean wind speed 0.33 m/s).

Direction convention
--------------------
The paper's "35 deg for wave and wind direction" is taken as the nautical direction the wind and
the waves come FROM, clockwise from north (the meteorological/oceanographic convention for wind
and for "wave direction" in sea-state reports). It is converted once, here, to the ENU direction
the wind blows and the waves travel TOWARD, counter-clockwise from east:
``beta_to = pi/2 - (from_deg + 180 deg)`` (rad). For 35 deg, the wind and waves go toward
235 deg ENU, i.e. toward the south-west, and a drifting boat moves south-west.

Wind (Fossen 2011, sec. 8.1; Isherwood 1972 simplified to the usual harmonic fit)
----------------------------------------------------------------------------------
Relative wind ``V_rw`` (air velocity relative to the boat) coming from ``gamma`` (relative to
the bow, positive to port); ``q = rho_air/2 V_rw^2``::

    X = -q c_x A_F cos(gamma),   Y = -q c_y A_L sin(gamma),   N = -q c_n A_L L sin(2 gamma)

with the frontal and lateral windage areas ``A_F = B (H - T)``, ``A_L = L (H - T)`` of the box
above the waterline (``H`` the height of Table 2). Only the WIND's part is applied:
``tau_wind = F(nu_air - nu) - F(-nu)``, since the boat's drag in still air is already part of
the calibrated surge resistance of the vessel model; so the calm set gives exactly zero.

Waves (long-crested, first order, long-wave Froude-Krylov)
----------------------------------------------------------
The sea surface is a sum of ``n`` sinusoids ``zeta = sum a_i cos(omega_i t - k_i d.p + phi_i)``
from a Pierson-Moskowitz (or JONSWAP) spectrum with ``Hs`` and peak period ``Tp``; frequencies are
drawn once (one in each of ``n`` equal bins between ``omega_min_ratio`` and ``omega_max_ratio``
times ``omega_p``), amplitudes ``a_i = sqrt(2 S(omega_i) d_omega)`` rescaled so that
``4 sqrt(sum a_i^2 / 2) = Hs`` exactly, phases drawn per environment; deep water,
``k_i = omega_i^2 / g``. With one component it is the single sinusoid at ``omega_p``,
``a = Hs / (2 sqrt 2)``.

The boat (draft 0.065 m, beam 2.4 m) is small against the wavelength (100 m at 8 s), so the
pressure gradient of the undisturbed wave is taken as uniform over its depth and beam
(Froude-Krylov, no diffraction/radiation; ``inertia_coefficient`` C_M = 1; 1 + C_a would add the
diffraction part of a Morison-type inertia force). The horizontal particle acceleration at the
surface, ``-a_i omega_i^2 sin(theta_i) d``, is integrated along the length of a box hull of
uniform section ``Vol / L``, which gives the force and the yaw moment from the pressure gradient
along the hull::

    F_i = C_M rho Vol a_i omega_i^2 (-sin theta_i) sinc(kappa_i L/2)      along d
    N_i = C_M rho (Vol/L) a_i omega_i^2 (d . e_y) cos(theta_i) J(kappa_i)  J = 2 (sin(kh)/k^2 - h cos(kh)/k)

with ``kappa_i = k_i (d . e_x)`` the wave number along the hull and ``h = L/2``. The phase is
evaluated at the vessel's current position, so the force varies at the encounter frequency
``omega_i - k_i d.V``. The mean (second-order) wave drift force is neglected: for a body this
small against the wavelength almost nothing is reflected. A boat left alone therefore drifts with
the wind (slowly: 0.33 m/s of wind gives about 0.3 N) and oscillates with the waves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from numba import njit

from .params import (
    ParameterError,
    get_float,
    get_int,
    get_section,
    get_str,
    load_ros_params,
    params_dir,
)
from .vessel import VesselParams

__all__ = ["DisturbanceParams", "WindWaveDisturbance", "nautical_from_to_enu"]

GRAVITY = 9.81


def nautical_from_to_enu(from_deg: float) -> float:
    """Nautical 'coming from' direction (deg, clockwise from north) -> ENU 'going toward' (rad)."""
    to_nautical = math.radians(from_deg + 180.0)
    a = math.pi / 2.0 - to_nautical
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True)
class DisturbanceParams:
    """One named disturbance set (see ``params/disturbance.yaml``)."""

    name: str
    wind_speed: float  # m/s, mean
    wind_from_deg: float  # deg, nautical, coming from
    wind_cx: float
    wind_cy: float
    wind_cn: float
    rho_air: float
    wave_hs: float  # m
    wave_tp: float  # s, peak period
    wave_from_deg: float  # deg, nautical, coming from
    spectrum: str  # "pierson_moskowitz" | "jonswap"
    jonswap_gamma: float
    n_components: int
    omega_min_ratio: float
    omega_max_ratio: float
    inertia_coefficient: float

    @property
    def wind_to_enu(self) -> float:
        """ENU direction (rad, CCW from east) the wind blows toward."""
        return nautical_from_to_enu(self.wind_from_deg)

    @property
    def wave_to_enu(self) -> float:
        """ENU direction (rad, CCW from east) the waves travel toward."""
        return nautical_from_to_enu(self.wave_from_deg)

    @property
    def is_calm(self) -> bool:
        return self.wind_speed == 0.0 and self.wave_hs == 0.0

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: Mapping[str, Any], name: str = "", where: str = "") -> "DisturbanceParams":
        """Build from one set's mapping (``{wind: {...}, waves: {...}}``)."""
        if not isinstance(d, Mapping):
            raise ParameterError(f"disturbance set {where or name!r} must be a mapping")
        w = get_section(d, "wind", where)
        ww = f"{where}wind."
        wv = get_section(d, "waves", where)
        wvw = f"{where}waves."
        hs = get_float(wv, "significant_height", where=wvw, low=0.0)
        tp = get_float(wv, "peak_period", where=wvw, low=0.0)
        if hs > 0.0 and tp <= 0.0:
            raise ParameterError(f"parameter {wvw}peak_period = {tp!r} must be > 0 when waves are on")
        lo = get_float(wv, "omega_min_ratio", where=wvw, low=0.0, low_inclusive=False)
        hi = get_float(wv, "omega_max_ratio", where=wvw, low=0.0, low_inclusive=False)
        if hi <= lo:
            raise ParameterError(f"parameter {wvw}omega_max_ratio = {hi!r} must exceed omega_min_ratio = {lo!r}")
        return cls(
            name=name,
            wind_speed=get_float(w, "mean_speed", where=ww, low=0.0),
            wind_from_deg=get_float(w, "from_deg", where=ww, low=-360.0, high=360.0),
            wind_cx=get_float(w, "cx", where=ww, low=0.0),
            wind_cy=get_float(w, "cy", where=ww, low=0.0),
            wind_cn=get_float(w, "cn", where=ww, low=0.0),
            rho_air=get_float(w, "rho_air", where=ww, low=0.0, low_inclusive=False),
            wave_hs=hs,
            wave_tp=tp,
            wave_from_deg=get_float(wv, "from_deg", where=wvw, low=-360.0, high=360.0),
            spectrum=get_str(wv, "spectrum", where=wvw, choices=("pierson_moskowitz", "jonswap")),
            jonswap_gamma=get_float(wv, "jonswap_gamma", where=wvw, low=1.0, high=10.0),
            n_components=get_int(wv, "n_components", where=wvw, low=1, high=1000),
            omega_min_ratio=lo,
            omega_max_ratio=hi,
            inertia_coefficient=get_float(wv, "inertia_coefficient", where=wvw, low=0.0),
        )

    @classmethod
    def from_file(cls, path: str | Path | None = None, set_name: str | None = None) -> "DisturbanceParams":
        """Read set ``set_name`` (default: the file's ``default_set``) of a disturbance file."""
        path = Path(path) if path is not None else params_dir() / "disturbance.yaml"
        raw = load_ros_params(path)
        try:
            root = get_section(raw, "disturbance")
            if set_name is None:
                set_name = get_str(root, "default_set", where="disturbance.")
            if set_name == "default_set" or set_name not in root:
                names = sorted(k for k, v in root.items() if isinstance(v, Mapping))
                raise ParameterError(f"no disturbance set {set_name!r}; the file has {names}")
            return cls.from_dict(get_section(root, set_name, "disturbance."), name=set_name,
                                 where=f"disturbance.{set_name}.")
        except ParameterError as exc:
            raise ParameterError(f"{path}: {exc}") from exc

    # ---- spectrum -----------------------------------------------------------------------
    def spectrum_density(self, omega) -> np.ndarray:
        """One-sided wave spectrum S(omega) (m^2 s), modified Pierson-Moskowitz / JONSWAP."""
        omega = np.asarray(omega, dtype=float)
        if self.wave_hs == 0.0:
            return np.zeros_like(omega)
        wp = 2.0 * math.pi / self.wave_tp
        with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
            s = (5.0 / 16.0) * self.wave_hs**2 * wp**4 / omega**5 * np.exp(-1.25 * (wp / omega) ** 4)
            if self.spectrum == "jonswap":
                g = self.jonswap_gamma
                sig = np.where(omega <= wp, 0.07, 0.09)
                s = s * (1.0 - 0.287 * math.log(g)) * g ** np.exp(-((omega - wp) ** 2) / (2 * sig**2 * wp**2))
        return np.where(omega > 0.0, s, 0.0)


# --------------------------------------------------------------------------------------------
# Kernel
# --------------------------------------------------------------------------------------------


@njit(cache=True)
def _wave_forces(out, t, eta, env_of, omega, k, amp, phase, dx, dy, cm_rho_vol, half_l):
    """Add the Froude-Krylov wave force and moment (body frame) to ``out`` (N, 3)."""
    n = eta.shape[0]
    nc = omega.shape[0]
    length = 2.0 * half_l
    h = half_l
    for i in range(n):
        x = eta[i, 0]
        y = eta[i, 1]
        c = math.cos(eta[i, 2])
        s = math.sin(eta[i, 2])
        dex = dx * c + dy * s  # d . e_x
        dey = -dx * s + dy * c  # d . e_y
        e = env_of[i]
        proj = dx * x + dy * y
        fx = 0.0
        fy = 0.0
        mz = 0.0
        for j in range(nc):
            th = omega[j] * t - k[j] * proj + phase[e, j]
            acc = amp[j] * omega[j] * omega[j]
            kap = k[j] * dex
            kh = kap * h
            if abs(kh) < 0.05:
                kh2 = kh * kh
                sinc = 1.0 - kh2 / 6.0 + kh2 * kh2 / 120.0
                jj = kap * h * h * h * (2.0 / 3.0 - kh2 / 15.0)
            else:
                sinc = math.sin(kh) / kh
                jj = 2.0 * (math.sin(kh) / (kap * kap) - h * math.cos(kh) / kap)
            f = -acc * math.sin(th) * sinc
            fx += f * dex
            fy += f * dey
            mz += acc * dey * math.cos(th) * jj / length
        out[i, 0] += cm_rho_vol * fx
        out[i, 1] += cm_rho_vol * fy
        out[i, 2] += cm_rho_vol * mz


class WindWaveDisturbance:
    """Body-frame disturbance ``tau_w = forces(t, eta, nu)`` for (E, V) vessels.

    All vessels of one environment share one sea (same phases); environments differ. The random
    draws (frequencies, phases) depend only on ``seed``. Can be passed as ``tau_w`` to
    :meth:`VesselBatch.step` (it is callable with the same signature).
    """

    def __init__(self, params: DisturbanceParams, n_envs: int, n_vessels: int, seed: int = 0,
                 vessel: VesselParams | None = None):
        if not isinstance(params, DisturbanceParams):
            raise TypeError(f"params must be a DisturbanceParams, got {type(params).__name__}")
        self.params = params
        self.vessel = vessel if vessel is not None else VesselParams.from_file()
        self.n_envs = int(n_envs)
        self.n_vessels = int(n_vessels)
        self.seed = int(seed)
        vp = self.vessel
        free = max(vp.height - vp.draft, 0.0)
        self.frontal_area = vp.beam * free
        self.lateral_area = vp.length * free
        b = params.wind_to_enu
        self.wind_velocity = params.wind_speed * np.array([math.cos(b), math.sin(b)])
        bw = params.wave_to_enu
        self.wave_direction = np.array([math.cos(bw), math.sin(bw)])
        rng = np.random.default_rng(self.seed)
        n = params.n_components
        if params.wave_hs > 0.0:
            wp = 2.0 * math.pi / params.wave_tp
            if n == 1:
                omega = np.array([wp])
                dw = np.array([1.0])
            else:
                edges = np.linspace(params.omega_min_ratio * wp, params.omega_max_ratio * wp, n + 1)
                dw = np.diff(edges)
                omega = edges[:-1] + dw * rng.uniform(0.0, 1.0, n)
            amp = np.sqrt(2.0 * params.spectrum_density(omega) * dw)
            if not np.any(amp > 0.0):
                amp = np.ones(n)
            amp *= (params.wave_hs / 4.0) / math.sqrt(0.5 * float(np.sum(amp**2)))
            self.omega = omega
            self.amplitude = amp
            self.wavenumber = omega**2 / GRAVITY
            self.phase = rng.uniform(0.0, 2.0 * math.pi, (self.n_envs, n))
        else:
            self.omega = np.zeros(0)
            self.amplitude = np.zeros(0)
            self.wavenumber = np.zeros(0)
            self.phase = np.zeros((self.n_envs, 0))
        self._env_of = np.repeat(np.arange(self.n_envs), self.n_vessels)
        self._cm_rho_vol = params.inertia_coefficient * vp.rho_water * vp.displacement

    def __call__(self, t, eta, nu) -> np.ndarray:
        return self.forces(t, eta, nu)

    def forces(self, t: float, eta, nu) -> np.ndarray:
        """(E, V, 3) body-frame [X, Y, N] of wind and waves at time ``t`` (s)."""
        E, V = self.n_envs, self.n_vessels
        eta = np.asarray(eta, dtype=float)
        nu = np.asarray(nu, dtype=float)
        if eta.shape != (E, V, 3) or nu.shape != (E, V, 3):
            raise ValueError(f"eta and nu must have shape ({E}, {V}, 3), got {eta.shape} and {nu.shape}")
        out = np.zeros((E, V, 3))
        if self.params.is_calm:
            return out
        if self.params.wind_speed > 0.0:
            out += self.wind_forces(eta, nu)
        if self.omega.size:
            flat = out.reshape(-1, 3)
            _wave_forces(flat, float(t), np.ascontiguousarray(eta).reshape(-1, 3), self._env_of,
                         self.omega, self.wavenumber, self.amplitude, self.phase,
                         float(self.wave_direction[0]), float(self.wave_direction[1]),
                         self._cm_rho_vol, 0.5 * self.vessel.length)
        return out

    # ---- parts --------------------------------------------------------------------------
    def _air_force(self, ax, ay) -> np.ndarray:
        """Aerodynamic force for air moving at (ax, ay) (body frame) relative to the boat."""
        p = self.params
        q = 0.5 * p.rho_air * (ax * ax + ay * ay)
        gamma = np.arctan2(-ay, -ax)  # direction the relative wind comes from, CCW from the bow
        out = np.empty(ax.shape + (3,))
        out[..., 0] = -q * p.wind_cx * self.frontal_area * np.cos(gamma)
        out[..., 1] = -q * p.wind_cy * self.lateral_area * np.sin(gamma)
        out[..., 2] = -q * p.wind_cn * self.lateral_area * self.vessel.length * np.sin(2.0 * gamma)
        return out

    def wind_forces(self, eta, nu) -> np.ndarray:
        """(E, V, 3) wind part: F(air relative to the boat) - F(still air, the boat's own motion)."""
        psi = eta[..., 2]
        c = np.cos(psi)
        s = np.sin(psi)
        wx, wy = self.wind_velocity
        wbx = wx * c + wy * s
        wby = -wx * s + wy * c
        u = nu[..., 0]
        v = nu[..., 1]
        return self._air_force(wbx - u, wby - v) - self._air_force(-u, -v)

    def wave_elevation(self, t: float, xy) -> np.ndarray:
        """Surface elevation (m) at world points ``xy`` (E, ..., 2)."""
        xy = np.asarray(xy, dtype=float)
        if not self.omega.size:
            return np.zeros(xy.shape[:-1])
        proj = xy[..., 0] * self.wave_direction[0] + xy[..., 1] * self.wave_direction[1]
        ph = self.phase.reshape((self.n_envs,) + (1,) * (proj.ndim - 1) + (-1,))
        th = self.omega * t - self.wavenumber * proj[..., None] + ph
        return np.sum(self.amplitude * np.cos(th), axis=-1)
