"""3-DOF USV model (paper eq. 1), its actuators and a batched, stable integrator.

Model
-----
The vessel of the paper's Table 2 (L 4.85 m, B 2.44 m, 374 kg, 4.3 kW, rudder 0.83 m^2 of aspect
ratio 1.8452, max rudder 25 deg, max speed 9.72 kn = 5.0 m/s) in the horizontal plane::

    eta_dot = R(psi) nu                                   eta = [x, y, psi]   (world, ENU)
    M nu_dot = tau - C(nu) nu - D(nu) nu + tau_w          nu  = [u, v, r]     (body: x fwd, y left)

Every coefficient lives in ``params/vessel.yaml`` with the formula it comes from. In short:

* ``M = M_RB + M_A``: mass from Table 2, ``I_z = m (0.25 L)^2``; added mass ``X_udot`` from
  Soding (1982), sway/yaw added mass from the Clarke, Gedling & Hine (1983) regression (as given in
  Fossen 2011, sec. 6.4 / ``clarke83``), dimensionalised with the prime system.
* Sway/yaw linear damping: Clarke's ``Y_v, Y_r, N_v, N_r``, which scale with the speed U (prime
  system: ``Y_v = Y'_v rho/2 L^2 U`` ...). They are measured at forward speed and so already hold
  the hydrodynamic Coriolis (Munk) contributions; of ``C(nu)`` the model therefore adds the
  rigid-body terms in sway and yaw and the full ``C_RB + C_A`` row in surge (speed loss in turns).
  ``U`` is floored (``hull_damping.speed_floor``) so a drifting boat keeps some linear damping.
* Cross-flow drag (Fossen 2011, sec. 6.4.3, strip theory): ``Y = -rho/2 T C_d int |v+x r|(v+x r) dx``
  and the matching yaw moment, integrated exactly along the length (the integrand is
  piecewise polynomial).
* Surge resistance ``X = -(X_u u + X_uu |u| u)``, calibrated so that the available thrust
  ``eta_P P / u`` balances it at the maximum speed.
* Rudder (MMG-style, Fujii's lift slope ``6.13 A/(A+2.25)``, at ``x_R = -L/2``): normal force
  ``F_N = rho/2 A_R f_a U_R^2 sin(alpha_R) = rho/2 A_R f_a U_R (u sin(delta) + v_R cos(delta))``
  with the rudder's lateral inflow ``v_R = v + x_R r`` and ``U_R = sqrt(u^2 + v_R^2)``;
  ``X = -F_N sin(delta)``, ``Y = -F_N cos(delta)``, ``N = x_R Y``. This is the paper's
  ``tau = [X_delta delta, Y_delta delta, N_delta delta]`` linearised; the ``v_R`` part is the
  rudder's own sway/yaw damping. Sign: positive ``delta`` (trailing edge to port) pushes the stern
  to starboard, so the boat turns to port (r > 0), as the project convention requires. The brief's
  effective angle of attack ``delta - (v + x_R r)/U`` is the same expression for the opposite sign
  of ``delta``. The force is written without a division by U, so it is smooth at U = 0 and needs no
  speed floor (a rudder without inflow gives no force; no propeller slipstream is modelled).

Actuators
---------
* Rudder servo: first-order lag (``rudder.time_constant``) integrated exactly per physics substep,
  then a rate limit (``rudder.rate_limit_deg_s``, an assumption: typical small electric servo)
  and the mechanical limit of 25 deg.
* Speed loop: ``T = R(u_cmd) + K_p (u_cmd - u) + K_i int(u_cmd - u)``, feed-forward of the calm-water
  resistance plus PI, saturated by ``T_max(u) = eta_P P / max(u, u_min)`` (``u_min`` caps the static
  thrust) and a braking (reverse) thrust limit that fades to zero as u -> 0, so the loop stops the
  boat but never backs it. The integrator stops while the output is saturated (anti-windup).

Integration
-----------
The rudder makes the sway/yaw dynamics stiff (fastest time constant 0.028 s at 5 m/s), so the
model is advanced with a fixed physics substep (``integration.physics_dt``) of a linearly implicit
(semi-implicit) Euler scheme: every term linear in the new velocity at frozen coefficients (hull
and rudder damping, cross-flow drag in Picard form ``|s_n| s_{n+1}``, the rigid-body Coriolis term
``m u r``, surge resistance ``(X_u + X_uu|u_n|) u_{n+1}``) is taken implicitly, with a 2x2 solve for
sway-yaw and a scalar one for surge; thrust, rudder lift and ``tau_w`` are explicit. The scheme is
L-stable for the stiff mode, exact at steady state, and first-order accurate for transients.
Positions use the midpoint heading. The substep loop is compiled with numba.

Commands are validated, not clamped: NaN/inf and values outside the action space
(rudder [-20, 20] deg, speed [0, 5] m/s, tolerance 1e-9) raise ``ValueError``; the RL layer and the
ROS nodes clamp with a warning before calling :meth:`VesselBatch.step`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
from numba import njit, prange

from .params import (
    ParameterError,
    check_finite_array,
    get_float,
    get_section,
    load_ros_params,
    params_dir,
)

__all__ = [
    "VesselParams",
    "VesselBatch",
    "body_to_world",
    "speed_over_ground",
    "course_over_ground",
    "wrap_angle",
]

_CMD_TOL = 1e-9


def wrap_angle(a):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------

# (section, key, attribute, low, low_inclusive); low None = any sign.
_SPEC: tuple[tuple[str, str, str, float | None, bool], ...] = (
    ("hull", "length", "length", 0.0, False),
    ("hull", "beam", "beam", 0.0, False),
    ("hull", "draft", "draft", 0.0, False),
    ("hull", "height", "height", 0.0, False),
    ("hull", "mass", "mass", 0.0, False),
    ("hull", "rho_water", "rho_water", 0.0, False),
    ("hull", "yaw_gyration_radius", "yaw_gyration_radius", 0.0, False),
    ("hull", "max_speed", "max_speed", 0.0, False),
    ("added_mass", "surge", "added_mass_surge", 0.0, True),
    ("added_mass", "sway", "added_mass_sway", 0.0, True),
    ("added_mass", "yaw", "added_mass_yaw", 0.0, True),
    ("added_mass", "sway_yaw", "added_mass_sway_yaw", None, True),
    ("added_mass", "yaw_sway", "added_mass_yaw_sway", None, True),
    ("hull_damping", "sway_v", "damp_sway_v", 0.0, True),
    ("hull_damping", "sway_r", "damp_sway_r", None, True),
    ("hull_damping", "yaw_v", "damp_yaw_v", None, True),
    ("hull_damping", "yaw_r", "damp_yaw_r", 0.0, True),
    ("hull_damping", "speed_floor", "damp_speed_floor", 0.0, True),
    ("cross_flow", "drag_coefficient", "cross_flow_cd", 0.0, True),
    ("surge", "linear_resistance", "surge_linear", 0.0, True),
    ("surge", "quadratic_resistance", "surge_quadratic", 0.0, True),
    ("propulsion", "power", "power", 0.0, False),
    ("propulsion", "efficiency", "propulsive_efficiency", 0.0, False),
    ("propulsion", "thrust_speed_floor", "thrust_speed_floor", 0.0, False),
    ("propulsion", "reverse_thrust", "reverse_thrust", 0.0, True),
    ("propulsion", "braking_fade_speed", "braking_fade_speed", 0.0, False),
    ("rudder", "area", "rudder_area", 0.0, False),
    ("rudder", "aspect_ratio", "rudder_aspect_ratio", 0.0, False),
    ("rudder", "lift_slope", "rudder_lift_slope", 0.0, True),
    ("rudder", "x_position", "rudder_x", None, True),
    ("rudder", "max_angle_deg", "rudder_max_deg", 0.0, False),
    ("rudder", "rate_limit_deg_s", "rudder_rate_deg_s", 0.0, False),
    ("rudder", "time_constant", "rudder_time_constant", 0.0, True),
    ("speed_loop", "kp", "speed_kp", 0.0, True),
    ("speed_loop", "ki", "speed_ki", 0.0, True),
    ("speed_loop", "integral_force_limit", "speed_integral_limit", 0.0, True),
    ("action", "rudder_max_deg", "action_rudder_max_deg", 0.0, False),
    ("action", "speed_min", "action_speed_min", 0.0, True),
    ("action", "speed_max", "action_speed_max", 0.0, False),
    ("integration", "physics_dt", "physics_dt", 0.0, False),
)


@dataclass(frozen=True)
class VesselParams:
    """All coefficients of the vessel model, SI units (see ``params/vessel.yaml``)."""

    length: float
    beam: float
    draft: float
    height: float
    mass: float
    rho_water: float
    yaw_gyration_radius: float
    max_speed: float
    added_mass_surge: float  # -X_udot
    added_mass_sway: float  # -Y_vdot
    added_mass_yaw: float  # -N_rdot
    added_mass_sway_yaw: float  # -Y_rdot (M_A[1, 2])
    added_mass_yaw_sway: float  # -N_vdot (M_A[2, 1])
    damp_sway_v: float  # -Y_v / U
    damp_sway_r: float  # -Y_r / U
    damp_yaw_v: float  # -N_v / U
    damp_yaw_r: float  # -N_r / U
    damp_speed_floor: float
    cross_flow_cd: float
    surge_linear: float  # -X_u
    surge_quadratic: float  # -X_|u|u
    power: float
    propulsive_efficiency: float
    thrust_speed_floor: float
    reverse_thrust: float
    braking_fade_speed: float
    rudder_area: float
    rudder_aspect_ratio: float
    rudder_lift_slope: float
    rudder_x: float
    rudder_max_deg: float
    rudder_rate_deg_s: float
    rudder_time_constant: float
    speed_kp: float
    speed_ki: float
    speed_integral_limit: float
    action_rudder_max_deg: float
    action_speed_min: float
    action_speed_max: float
    physics_dt: float

    # ---- derived quantities -------------------------------------------------------------
    @property
    def inertia_z(self) -> float:
        return self.mass * self.yaw_gyration_radius**2

    @property
    def displacement(self) -> float:
        """Displaced volume (m^3)."""
        return self.mass / self.rho_water

    @property
    def block_coefficient(self) -> float:
        return self.displacement / (self.length * self.beam * self.draft)

    @property
    def rudder_max(self) -> float:
        return math.radians(self.rudder_max_deg)

    @property
    def action_rudder_max(self) -> float:
        return math.radians(self.action_rudder_max_deg)

    @property
    def rudder_rate(self) -> float:
        return math.radians(self.rudder_rate_deg_s)

    @property
    def rudder_gain(self) -> float:
        """rho/2 A_R f_alpha: rudder normal force per (m/s)^2 of U_R * normal inflow."""
        return 0.5 * self.rho_water * self.rudder_area * self.rudder_lift_slope

    @property
    def static_thrust(self) -> float:
        return self.propulsive_efficiency * self.power / self.thrust_speed_floor

    def max_thrust(self, u):
        """Propulsion limit T_max(u) = eta_P P / max(u, u_min) (N)."""
        return self.propulsive_efficiency * self.power / np.maximum(u, self.thrust_speed_floor)

    def resistance(self, u):
        """Calm-water straight-line surge resistance (N), positive against the motion."""
        u = np.asarray(u, dtype=float)
        return self.surge_linear * u + self.surge_quadratic * np.abs(u) * u

    def mass_matrix(self) -> np.ndarray:
        m = self.mass
        return np.array(
            [
                [m + self.added_mass_surge, 0.0, 0.0],
                [0.0, m + self.added_mass_sway, self.added_mass_sway_yaw],
                [0.0, self.added_mass_yaw_sway, self.inertia_z + self.added_mass_yaw],
            ]
        )

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "") -> "VesselParams":
        """Build from the ``vessel`` mapping (nested sections as in ``params/vessel.yaml``).

        ``d`` may be the ``ros__parameters`` mapping (holding ``vessel``) or ``vessel`` itself.
        """
        if not isinstance(d, Mapping):
            raise ParameterError(f"vessel parameters must be a mapping, got {type(d).__name__}")
        if "vessel" in d and isinstance(d["vessel"], Mapping):
            d = d["vessel"]
            where = where + "vessel."
        values: dict[str, float] = {}
        for sec, key, attr, low, low_incl in _SPEC:
            s = get_section(d, sec, where)
            values[attr] = get_float(s, key, where=f"{where}{sec}.", low=low, low_inclusive=low_incl)
        p = cls(**values)
        p._validate(where)
        return p

    @classmethod
    def from_file(cls, path: str | Path | None = None) -> "VesselParams":
        path = Path(path) if path is not None else params_dir() / "vessel.yaml"
        raw = load_ros_params(path)
        try:
            return cls.from_dict(raw)
        except ParameterError as exc:
            raise ParameterError(f"{path}: {exc}") from exc

    def _validate(self, where: str) -> None:
        def bad(name: str, msg: str) -> None:
            raise ParameterError(f"parameter {where}{name!r} {msg}")

        if self.rudder_max_deg >= 90.0:
            bad("rudder.max_angle_deg", f"= {self.rudder_max_deg} must be below 90 deg")
        if self.action_rudder_max_deg > self.rudder_max_deg:
            bad("action.rudder_max_deg",
                f"= {self.action_rudder_max_deg} exceeds rudder.max_angle_deg = {self.rudder_max_deg}")
        if self.action_speed_max <= self.action_speed_min:
            bad("action.speed_max", f"= {self.action_speed_max} must exceed action.speed_min")
        if self.physics_dt > 1.0:
            bad("integration.physics_dt", f"= {self.physics_dt} s is too large (at most 1 s)")
        if not self.propulsive_efficiency <= 1.0:
            bad("propulsion.efficiency", f"= {self.propulsive_efficiency} must be in (0, 1]")
        if abs(self.rudder_x) > self.length:
            bad("rudder.x_position", f"= {self.rudder_x} lies outside the hull length {self.length}")
        M = self.mass_matrix()
        if np.min(np.linalg.eigvalsh(0.5 * (M + M.T))) <= 0.0:
            bad("added_mass", "gives a mass matrix M whose symmetric part is not positive definite")

    def as_array(self) -> np.ndarray:
        """Packed coefficients for the compiled kernel (see ``_P_*`` indices)."""
        M = self.mass_matrix()
        a = np.zeros(_P_SIZE)
        a[_P_M] = self.mass
        a[_P_M11] = M[0, 0]
        a[_P_M22] = M[1, 1]
        a[_P_M23] = M[1, 2]
        a[_P_M32] = M[2, 1]
        a[_P_M33] = M[2, 2]
        a[_P_DV] = self.damp_sway_v
        a[_P_DVR] = self.damp_sway_r
        a[_P_DRV] = self.damp_yaw_v
        a[_P_DR] = self.damp_yaw_r
        a[_P_UFLOOR] = self.damp_speed_floor
        a[_P_CF] = 0.5 * self.rho_water * self.draft * self.cross_flow_cd
        a[_P_HALFL] = 0.5 * self.length
        a[_P_XU] = self.surge_linear
        a[_P_XUU] = self.surge_quadratic
        a[_P_PEFF] = self.propulsive_efficiency * self.power
        a[_P_UMIN] = self.thrust_speed_floor
        a[_P_TREV] = self.reverse_thrust
        a[_P_UFADE] = self.braking_fade_speed
        a[_P_KR] = self.rudder_gain
        a[_P_XR] = self.rudder_x
        a[_P_DMAX] = self.rudder_max
        a[_P_DRATE] = self.rudder_rate
        a[_P_DTAU] = self.rudder_time_constant
        a[_P_KP] = self.speed_kp
        a[_P_KI] = self.speed_ki
        a[_P_ILIM] = self.speed_integral_limit
        return a


(_P_M, _P_M11, _P_M22, _P_M23, _P_M32, _P_M33, _P_DV, _P_DVR, _P_DRV, _P_DR, _P_UFLOOR, _P_CF,
 _P_HALFL, _P_XU, _P_XUU, _P_PEFF, _P_UMIN, _P_TREV, _P_UFADE, _P_KR, _P_XR, _P_DMAX, _P_DRATE,
 _P_DTAU, _P_KP, _P_KI, _P_ILIM, _P_SIZE) = range(28)


# --------------------------------------------------------------------------------------------
# Compiled kernel
# --------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _abs_moments(v, r, h):
    """Exact int_{-h}^{h} |v + r x| x^k dx for k = 0, 1, 2 (cross-flow drag strip integrals).

    Without a sign change of s = v + r x on [-h, h] the odd parts cancel:
    sign(v) * (2 v h, 2/3 r h^3, 2/3 v h^3). Otherwise, with x0 = -v/r inside and
    F_k(a, b) = int_a^b s x^k dx: sign(r) * (F_k(-h, h) - 2 F_k(-h, x0)).
    """
    h3 = h * h * h
    if abs(v) >= abs(r) * h:
        if v >= 0.0:
            return 2.0 * v * h, (2.0 / 3.0) * r * h3, (2.0 / 3.0) * v * h3
        return -2.0 * v * h, -(2.0 / 3.0) * r * h3, -(2.0 / 3.0) * v * h3
    x0 = -v / r
    a = -h
    x02 = x0 * x0
    a2 = h * h
    x03 = x02 * x0
    a3 = -h3
    f0 = v * (x0 - a) + r * (x02 - a2) * 0.5
    f1 = v * (x02 - a2) * 0.5 + r * (x03 - a3) / 3.0
    f2 = v * (x03 - a3) / 3.0 + r * (x02 * x02 - a2 * a2) * 0.25
    g0 = 2.0 * v * h - 2.0 * f0
    g1 = (2.0 / 3.0) * r * h3 - 2.0 * f1
    g2 = (2.0 / 3.0) * v * h3 - 2.0 * f2
    if r > 0.0:
        return g0, g1, g2
    return -g0, -g1, -g2


_S3, _S5, _S7, _S9, _S11, _S13 = (-1.0 / 6.0, 1.0 / 120.0, -1.0 / 5040.0, 1.0 / 362880.0,
                                  -1.0 / 39916800.0, 1.0 / 6227020800.0)
_C2, _C4, _C6, _C8, _C10, _C12 = (-0.5, 1.0 / 24.0, -1.0 / 720.0, 1.0 / 40320.0, -1.0 / 3628800.0,
                                  1.0 / 479001600.0)


@njit(cache=True, inline="always")
def _sincos(a):
    """(sin a, cos a); Taylor series to degree 13/12 for |a| < 0.6 (error < 1e-14), else libm.

    Rudder angles and heading increments per substep are small, and the series is much cheaper
    than two libm calls in the innermost loop (it raised the throughput by about half).
    """
    if -0.6 < a < 0.6:
        a2 = a * a
        s = a * (1.0 + a2 * (_S3 + a2 * (_S5 + a2 * (_S7 + a2 * (_S9 + a2 * (_S11 + a2 * _S13))))))
        c = 1.0 + a2 * (_C2 + a2 * (_C4 + a2 * (_C6 + a2 * (_C8 + a2 * (_C10 + a2 * _C12)))))
        return s, c
    return math.sin(a), math.cos(a)


_FASTMATH = {"nsz", "arcp", "contract", "afn"}  # no nnan/ninf: finiteness checks stay exact


@njit(cache=True, inline="always", fastmath=_FASTMATH)
def _advance_one(i, eta, nu, rud, integ, thrust, rcmd, scmd, tau, has_tau, p, n_sub, h):
    """Advance vessel ``i`` by ``n_sub`` substeps of ``h`` seconds."""
    m = p[_P_M]
    m11 = p[_P_M11]
    m22 = p[_P_M22]
    m23 = p[_P_M23]
    m32 = p[_P_M32]
    m33 = p[_P_M33]
    m23s = 0.5 * (m23 + m32)
    dv = p[_P_DV]
    dvr = p[_P_DVR]
    drv = p[_P_DRV]
    dr = p[_P_DR]
    ufloor = p[_P_UFLOOR]
    cf = p[_P_CF]
    hl = p[_P_HALFL]
    xu = p[_P_XU]
    xuu = p[_P_XUU]
    peff = p[_P_PEFF]
    umin = p[_P_UMIN]
    trev = p[_P_TREV]
    ufade = p[_P_UFADE]
    kq = p[_P_KR]
    xr = p[_P_XR]
    dmax = p[_P_DMAX]
    dstep = p[_P_DRATE] * h
    dtau = p[_P_DTAU]
    kp = p[_P_KP]
    ki = p[_P_KI]
    ilim = p[_P_ILIM] / ki if ki > 0.0 else 0.0
    decay = math.exp(-h / dtau) if dtau > 0.0 else 0.0
    inv_fade = 1.0 / ufade
    two_pi = 2.0 * math.pi
    x = eta[i, 0]
    y = eta[i, 1]
    psi = eta[i, 2]
    u = nu[i, 0]
    v = nu[i, 1]
    r = nu[i, 2]
    d = rud[i]
    ie = integ[i]
    dc = rcmd[i]
    uc = scmd[i]
    t0 = 0.0
    t1 = 0.0
    t2 = 0.0
    if has_tau:
        t0 = tau[i, 0]
        t1 = tau[i, 1]
        t2 = tau[i, 2]
    tc = 0.0
    cp = math.cos(psi)
    sp = math.sin(psi)
    for _ in range(n_sub):
        # --- rudder servo: exact first-order lag, then rate and mechanical limits
        target = dc + (d - dc) * decay
        dd = target - d
        if dd > dstep:
            dd = dstep
        elif dd < -dstep:
            dd = -dstep
        d += dd
        if d > dmax:
            d = dmax
        elif d < -dmax:
            d = -dmax
        # --- speed loop: feed-forward + PI, saturated by the propulsion limits
        e = uc - u
        traw = xu * uc + xuu * uc * uc + kp * e + ki * ie
        thi = peff / (u if u > umin else umin)
        fade = u * inv_fade
        if fade > 1.0:
            fade = 1.0
        elif fade < 0.0:
            fade = 0.0
        tlo = -trev * fade
        if traw > thi:
            tc = thi
            sat = e > 0.0
        elif traw < tlo:
            tc = tlo
            sat = e < 0.0
        else:
            tc = traw
            sat = False
        if not sat:
            ie += e * h
            if ie > ilim:
                ie = ilim
            elif ie < -ilim:
                ie = -ilim
        # --- forces at the start of the substep
        U = math.sqrt(u * u + v * v)
        uh = U if U > ufloor else ufloor
        vr = v + xr * r
        kr = kq * math.sqrt(u * u + vr * vr)
        sd, cd = _sincos(d)
        c0, c1, c2 = _abs_moments(v, r, hl)
        # surge: implicit resistance and rudder drag in u; Coriolis, thrust explicit
        a11 = xu + xuu * abs(u) + kr * sd * sd
        fx = tc + m22 * v * r + m23s * r * r - kr * sd * cd * vr + t0
        u_new = (m11 * u + h * fx) / (m11 + h * a11)
        # sway-yaw: (M + h A) [v, r]' = M [v, r] + h b
        krc = kr * cd * cd
        a_vv = uh * dv + krc + cf * c0
        a_vr = uh * dvr + krc * xr + cf * c1 + m * u
        a_rv = uh * drv + krc * xr + cf * c1
        a_rr = uh * dr + krc * xr * xr + cf * c2
        fy = -kr * cd * sd * u
        b1 = m22 * v + m23 * r + h * (fy + t1)
        b2 = m32 * v + m33 * r + h * (xr * fy + t2)
        k11 = m22 + h * a_vv
        k12 = m23 + h * a_vr
        k21 = m32 + h * a_rv
        k22 = m33 + h * a_rr
        idet = 1.0 / (k11 * k22 - k12 * k21)
        v_new = (k22 * b1 - k12 * b2) * idet
        r_new = (k11 * b2 - k21 * b1) * idet
        u = u_new
        v = v_new
        r = r_new
        # kinematics with the midpoint heading psi + a, a = h r / 2; (cp, sp) = (cos, sin)
        # of the heading are rotated by a twice instead of calling cos/sin every substep
        a = 0.5 * h * r
        sa, ca = _sincos(a)
        cm = cp * ca - sp * sa
        sm = sp * ca + cp * sa
        x += h * (u * cm - v * sm)
        y += h * (u * sm + v * cm)
        cp = cm * ca - sm * sa
        sp = sm * ca + cm * sa
        psi += 2.0 * a
    if psi >= math.pi or psi < -math.pi:
        psi = (psi + math.pi) % two_pi - math.pi
    eta[i, 0] = x
    eta[i, 1] = y
    eta[i, 2] = psi
    nu[i, 0] = u
    nu[i, 1] = v
    nu[i, 2] = r
    rud[i] = d
    integ[i] = ie
    thrust[i] = tc


@njit(cache=True, fastmath=_FASTMATH)
def _advance(eta, nu, rud, integ, thrust, rcmd, scmd, tau, has_tau, active, p, n_sub, h):
    """Advance every active vessel ``n_sub`` substeps of ``h`` seconds (arrays flattened to N)."""
    for i in range(eta.shape[0]):
        if active[i]:
            _advance_one(i, eta, nu, rud, integ, thrust, rcmd, scmd, tau, has_tau, p, n_sub, h)


@njit(cache=True, fastmath=_FASTMATH, parallel=True)
def _advance_parallel(eta, nu, rud, integ, thrust, rcmd, scmd, tau, has_tau, active, p, n_sub, h):
    """As :func:`_advance`, vessels spread over numba's threads (each vessel is independent)."""
    for i in prange(eta.shape[0]):
        if active[i]:
            _advance_one(i, eta, nu, rud, integ, thrust, rcmd, scmd, tau, has_tau, p, n_sub, h)


# --------------------------------------------------------------------------------------------
# Batched vessels
# --------------------------------------------------------------------------------------------


class VesselBatch:
    """``n_envs x n_vessels`` vessels advanced together; all arrays float64, mutated in place.

    State (views safe to read; write only through :meth:`reset`):
      ``eta`` (E, V, 3) world pose [x, y, psi]; ``nu`` (E, V, 3) body velocity [u, v, r];
      ``rudder`` (E, V) actual rudder angle (rad); ``surge_integral`` (E, V) speed-loop integral of
      the speed error (m); ``thrust`` (E, V) propeller thrust of the last substep (N);
      ``time`` (s) simulated since the last full reset.

    ``parallel=True`` spreads the vessels over numba's threads (``numba.set_num_threads``); off by
    default so that it does not compete with torch's or a vectorised trainer's own threads.
    Results are identical either way (vessels are independent).
    """

    def __init__(self, params: VesselParams, n_envs: int, n_vessels: int, *, parallel: bool = False):
        if not isinstance(params, VesselParams):
            raise TypeError(f"params must be a VesselParams, got {type(params).__name__}")
        if int(n_envs) < 1 or int(n_vessels) < 1:
            raise ValueError(f"n_envs and n_vessels must be >= 1, got {n_envs}, {n_vessels}")
        self.params = params
        self.n_envs = int(n_envs)
        self.n_vessels = int(n_vessels)
        E, V = self.n_envs, self.n_vessels
        self.eta = np.zeros((E, V, 3))
        self.nu = np.zeros((E, V, 3))
        self.rudder = np.zeros((E, V))
        self.surge_integral = np.zeros((E, V))
        self.thrust = np.zeros((E, V))
        self.time = 0.0
        self._p = params.as_array()
        self._all_active = np.ones(E * V, dtype=np.bool_)
        self._zero_tau = np.zeros((1, 3))
        self._rmax = params.action_rudder_max
        self._smin = params.action_speed_min
        self._smax = params.action_speed_max
        self._kernel = _advance_parallel if parallel else _advance

    @property
    def shape(self) -> tuple[int, int]:
        return (self.n_envs, self.n_vessels)

    # ---- reset ------------------------------------------------------------------------
    def reset(self, eta, nu=None, env_mask=None) -> None:
        """Set poses (and velocities, default zero); actuators and speed loop restart at rest.

        ``env_mask`` (E,) bool resets only those environments; ``eta``/``nu`` are then either full
        (E, V, 3) arrays (the masked rows are used) or hold just the masked rows.
        """
        E, V = self.shape
        if env_mask is None:
            idx = np.arange(E)
        else:
            mask = np.asarray(env_mask, dtype=bool)
            if mask.shape != (E,):
                raise ValueError(f"env_mask must have shape ({E},), got {mask.shape}")
            idx = np.flatnonzero(mask)
        k = idx.size
        eta = self._rows(np.asarray(eta, dtype=float), "eta", idx)
        check_finite_array("eta", eta)
        if nu is None:
            nu = np.zeros((k, V, 3))
        else:
            nu = self._rows(np.asarray(nu, dtype=float), "nu", idx)
            check_finite_array("nu", nu)
        self.eta[idx] = eta
        self.eta[idx, :, 2] = wrap_angle(eta[..., 2])
        self.nu[idx] = nu
        self.rudder[idx] = 0.0
        self.surge_integral[idx] = 0.0
        self.thrust[idx] = 0.0
        if env_mask is None:
            self.time = 0.0

    def _rows(self, a: np.ndarray, name: str, idx: np.ndarray) -> np.ndarray:
        E, V = self.shape
        if a.shape == (E, V, 3):
            return a[idx]
        if a.shape == (idx.size, V, 3):
            return a
        raise ValueError(f"{name} must have shape ({E}, {V}, 3) or ({idx.size}, {V}, 3), got {a.shape}")

    # ---- commands ---------------------------------------------------------------------
    def _command(self, value, name: str, low: float, high: float, unit: str) -> np.ndarray:
        E, V = self.shape
        a = np.asarray(value, dtype=float)
        try:
            a = np.broadcast_to(a, (E, V))
        except ValueError:
            raise ValueError(f"{name} must have shape ({E}, {V}), got {a.shape}") from None
        check_finite_array(name, a)
        out = (a < low - _CMD_TOL) | (a > high + _CMD_TOL)
        if out.any():
            first = tuple(int(i) for i in np.argwhere(out)[0])
            raise ValueError(
                f"{name} = {a[first]!r} {unit} at index {first} is outside the allowed range "
                f"[{low!r}, {high!r}] {unit} ({int(out.sum())} entries out of range); "
                "clamp commands before calling step()"
            )
        return np.ascontiguousarray(np.clip(a, low, high)).reshape(-1)

    # ---- step -------------------------------------------------------------------------
    def step(self, rudder_cmd, speed_cmd, dt: float, tau_w=None, active=None) -> None:
        """Advance ``dt`` seconds in ``ceil(dt / physics_dt)`` equal substeps.

        ``rudder_cmd`` (E, V) rad within +-20 deg; ``speed_cmd`` (E, V) m/s within [0, 5];
        ``tau_w`` body-frame disturbance (E, V, 3), constant over ``dt``, or a callable
        ``tau_w(t, eta, nu) -> (E, V, 3)`` evaluated every substep; ``active`` (E, V) bool, False
        freezes a vessel (its whole state is left unchanged).
        """
        dt = float(dt)
        if not math.isfinite(dt) or dt <= 0.0:
            raise ValueError(f"dt must be a positive finite number of seconds, got {dt!r}")
        E, V = self.shape
        rc = self._command(rudder_cmd, "rudder_cmd", -self._rmax, self._rmax, "rad")
        sc = self._command(speed_cmd, "speed_cmd", self._smin, self._smax, "m/s")
        if active is None:
            act = self._all_active
        else:
            act = np.asarray(active, dtype=np.bool_)
            if act.shape != (E, V):
                raise ValueError(f"active must have shape ({E}, {V}), got {act.shape}")
            act = np.ascontiguousarray(act).reshape(-1)
        n_sub = max(1, int(math.ceil(dt / self.params.physics_dt - 1e-9)))
        h = dt / n_sub
        eta = self.eta.reshape(-1, 3)
        nu = self.nu.reshape(-1, 3)
        rud = self.rudder.reshape(-1)
        integ = self.surge_integral.reshape(-1)
        thr = self.thrust.reshape(-1)
        if callable(tau_w):
            for k in range(n_sub):
                tau = self._tau(tau_w(self.time + k * h, self.eta, self.nu))
                self._kernel(eta, nu, rud, integ, thr, rc, sc, tau, True, act, self._p, 1, h)
        else:
            if tau_w is None:
                tau, has = self._zero_tau, False
            else:
                tau, has = self._tau(tau_w), True
            self._kernel(eta, nu, rud, integ, thr, rc, sc, tau, has, act, self._p, n_sub, h)
        self.time += dt

    def _tau(self, tau) -> np.ndarray:
        E, V = self.shape
        a = np.asarray(tau, dtype=float)
        if a.shape != (E, V, 3):
            raise ValueError(f"tau_w must have shape ({E}, {V}, 3), got {a.shape}")
        check_finite_array("tau_w", a)
        return np.ascontiguousarray(a).reshape(-1, 3)

    # ---- conveniences -----------------------------------------------------------------
    def world_velocity(self) -> np.ndarray:
        """(E, V, 3) [x_dot, y_dot, psi_dot] in the world frame."""
        return body_to_world(self.eta[..., 2], self.nu)


def body_to_world(psi, vec) -> np.ndarray:
    """Rotate body-frame vectors (..., 2) or (..., 3) (the third entry, a rate, unchanged) to ENU."""
    psi = np.asarray(psi, dtype=float)
    vec = np.asarray(vec, dtype=float)
    c = np.cos(psi)
    s = np.sin(psi)
    out = np.array(vec, copy=True)
    out[..., 0] = c * vec[..., 0] - s * vec[..., 1]
    out[..., 1] = s * vec[..., 0] + c * vec[..., 1]
    return out


def speed_over_ground(nu) -> np.ndarray:
    """Speed over ground sqrt(u^2 + v^2) (no current in this model)."""
    nu = np.asarray(nu, dtype=float)
    return np.hypot(nu[..., 0], nu[..., 1])


def course_over_ground(eta, nu) -> np.ndarray:
    """Course over ground, ENU (CCW from +x), rad in [-pi, pi): psi + atan2(v, u).

    At zero speed the course is the heading.
    """
    eta = np.asarray(eta, dtype=float)
    nu = np.asarray(nu, dtype=float)
    return wrap_angle(eta[..., 2] + np.arctan2(nu[..., 1], nu[..., 0]))
