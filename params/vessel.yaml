# 3-DOF model of the USV of the paper's Table 2 (Cui, Guan, Zhang), used by
# usv_formation/core/vessel.py. SI units. Every coefficient that the paper does not give is derived
# from a published formula, written beside it. Sign convention: the values below are the entries of
# M and D (positive where the physics makes them positive); in Fossen's symbols they are
# -X_udot, -Y_vdot, ... . Frames: body x forward, y to port (left); positive rudder turns to port.
#
# Symbols: rho = 1025 kg/m^3, L = 4.85, B = 2.44, T = 0.065 m, m = 374 kg,
#   Vol = m / rho = 0.36488 m^3, C_B = Vol / (L B T) = 0.4744,
#   T/L = 0.013402, B/T = 37.538, B/L = 0.50309, S = pi (T/L)^2 = 5.6428e-4.
# Prime system (Fossen 2011, sec. 6.4; "prime system I"): mass rho/2 L^3, inertia rho/2 L^5,
#   added mass Y_vdot = Y'_vdot rho/2 L^3, Y_rdot, N_vdot: rho/2 L^4, N_rdot: rho/2 L^5;
#   damping Y_v = Y'_v rho/2 L^2 U, Y_r and N_v: rho/2 L^3 U, N_r: rho/2 L^4 U
#   (rho/2 L^2 = 12055.3, rho/2 L^3 = 58468.1, rho/2 L^4 = 283570.4, rho/2 L^5 = 1375316.).
# CAVEAT: this hull has B/T = 37.5, far beyond the range of ships in Clarke's regression (B/T about
# 2-5). The formulas are applied as published; the cross terms Y'_rdot and N'_vdot change sign
# because of the (B/T)^2 and B/T terms. Their effect is small next to the very large rudder
# (0.83 m^2 at 2.4 m behind midships), which dominates the sway/yaw dynamics.
/**:
  ros__parameters:
    vessel:
      hull:
        length: 4.85               # m, Table 2
        beam: 2.44                 # m, Table 2
        draft: 0.065               # m. Table 2 prints 6.5 m, impossible for 374 kg (a 6.5 m draft
                                   # would displace about 37 t); from the displacement,
                                   # T = m / (rho L B C_B) = 0.065 m with C_B about 0.47
                                   # (we take T = 0.065 m, so C_B = 0.4744).
        height: 1.27               # m, Table 2 (keel to top); windage height = height - draft
        mass: 374.0                # kg, Table 2 (full displacement)
        rho_water: 1025.0          # kg/m^3, sea water
        yaw_gyration_radius: 1.2125  # m, 0.25 L (Fossen 2011 / clarke83: R66 = 0.25 L for small
                                     # craft) -> I_z = m R66^2 = 549.84 kg m^2
        max_speed: 5.0             # m/s, Table 2: 9.72 kn = 5.000 m/s
      added_mass:
        surge: 21.92               # kg, -X_udot, Soding (1982) as in Fossen 2011 sec. 6.4:
                                   # -X_udot = 2.7 rho Vol^(5/3) / L^2 = 21.92 kg (= 0.059 m,
                                   # close to the 0.05 m rule of thumb)
        sway: 84.40                # kg, -Y_vdot; Clarke: -Y'_vdot = S (1 + 0.16 C_B B/T - 5.1 (B/L)^2)
                                   # = 1.44355e-3; times rho/2 L^3
        yaw: 170.75                # kg m^2, -N_rdot; Clarke: -N'_rdot = S (1/12 + 0.017 C_B B/T
                                   # - 0.33 B/L) = 1.24155e-4; times rho/2 L^5
        sway_yaw: -690.15          # kg m, -Y_rdot = M_A[sway, yaw]; Clarke: -Y'_rdot = S (0.67 B/L
                                   # - 0.0033 (B/T)^2) = -2.43377e-3; times rho/2 L^4
        yaw_sway: -157.72          # kg m, -N_vdot = M_A[yaw, sway]; Clarke: -N'_vdot = S (1.1 B/L
                                   # - 0.041 B/T) = -5.56195e-4; times rho/2 L^4
                                   # (M is used as published, not symmetrised; the surge Coriolis
                                   # term uses the mean of the two cross terms, as Fossen 2011
                                   # writes C_A with (Y_rdot + N_vdot) / 2)
      hull_damping:                # linear hull damping, per m/s of speed U (prime system, D = U d)
        sway_v: 55.254             # N s/m per m/s, -Y_v/U; Clarke: -Y'_v = S (1 + 0.40 C_B B/T)
                                   # = 4.58341e-3; times rho/2 L^2
        sway_r: -79.058            # N s per m/s, -Y_r/U; Clarke: -Y'_r = S (-1/2 + 2.2 B/L
                                   # - 0.080 B/T) = -1.35216e-3; times rho/2 L^3
        yaw_v: 17.557              # N s per m/s, -N_v/U; Clarke: -N'_v = S (1/2 + 2.4 T/L)
                                   # = 3.00289e-4; times rho/2 L^3 (holds the Munk moment)
        yaw_r: 229.18              # N m s per m/s, -N_r/U; Clarke: -N'_r = S (1/4 + 0.039 B/T
                                   # - 0.56 B/L) = 8.08197e-4; times rho/2 L^4
        speed_floor: 0.3           # m/s, ours: U in the linear hull damping is at least this, so a
                                   # drifting boat keeps some (skin-friction-like) linear damping
      cross_flow:
        drag_coefficient: 0.56     # 2-D cross-flow drag coefficient of the hull sections: Hoerner's
                                   # curve as digitised in Fossen's Hoerner(B, T) (MSS; Fossen 2011
                                   # sec. 6.4.3), whose last point is C_D = 0.559 at B/(2T) = 4.0,
                                   # held beyond it (here B/(2T) = 18.8). Strips of draft T along
                                   # the length: Y = -rho/2 T C_d int |v + x r| (v + x r) dx,
                                   # N = -rho/2 T C_d int x |v + x r| (v + x r) dx (exact integrals)
      surge:
        linear_resistance: 20.0    # N s/m, -X_u, ours: small low-speed damping (time constant
                                   # (m - X_udot) / X_u = 19.8 s at rest)
        quadratic_resistance: 16.64  # N s^2/m^2, -X_|u|u: calibrated so that the available thrust
                                     # eta_P P / u_max = 0.6 * 4300 / 5.0 = 516 N equals the
                                     # resistance 20 u + X_uu u^2 at u_max = 5.0 m/s
      propulsion:
        power: 4300.0              # W, Table 2 (4.3 kW)
        efficiency: 0.6            # eta_P, ours: quasi-propulsive efficiency of a small propeller
        thrust_speed_floor: 3.0    # m/s, u_min in T_max(u) = eta_P P / max(u, u_min): caps the
                                   # static thrust at 860 N (about 20 kgf per kW, ours)
        reverse_thrust: 430.0      # N, ours: braking (astern) thrust limit, half the static thrust
        braking_fade_speed: 0.2    # m/s, ours: the braking limit fades linearly to 0 as u -> 0, so
                                   # the speed loop stops the boat but never drives it astern
      rudder:
        area: 0.83                 # m^2, Table 2
        aspect_ratio: 1.8452       # Table 2
        lift_slope: 2.76203        # 1/rad, Fujii: f_a = 6.13 A / (A + 2.25) with A = 1.8452.
                                   # Normal force F_N = rho/2 A_R f_a U_R (u sin d + v_R cos d),
                                   # v_R = v + x_R r (MMG form, no propeller slipstream, no flow
                                   # straightening); X = -F_N sin d (rudder drag: the paper's
                                   # X_delta term), Y = -F_N cos d, N = x_R Y. At 5 m/s:
                                   # Y_delta = -29.4 kN/rad, N_delta = 71.2 kN m/rad.
        x_position: -2.425         # m, x_R = -L/2 (rudder at the stern)
        max_angle_deg: 25.0        # deg, Table 2 (mechanical limit)
        rate_limit_deg_s: 30.0     # deg/s, ours (assumption): typical small electric rudder servo
        time_constant: 0.1         # s, ours (assumption): first-order servo lag
      speed_loop:                  # T = R(u_cmd) + kp (u_cmd - u) + ki int (u_cmd - u) dt
        kp: 800.0                  # N per m/s, ours: closed-loop time constant about
                                   # (m - X_udot) / (kp + dR/du) = 0.44 s at 3 m/s
        ki: 50.0                   # N per m, ours: removes the steady error in turns and waves
        integral_force_limit: 500.0  # N, ours: |ki * integral| <= this (anti-windup bound)
      action:                      # the RL action space (paper sec. 3.3)
        rudder_max_deg: 20.0       # deg, rudder command in [-20, 20]
        speed_min: 0.0             # m/s
        speed_max: 5.0             # m/s
      integration:
        physics_dt: 0.05           # s, fixed physics substep of the linearly implicit Euler scheme
