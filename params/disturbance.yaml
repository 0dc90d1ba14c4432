# Wind and wave disturbance tau_w (usv_formation/core/disturbance.py), two named sets.
# Directions: the paper's "35 deg for wave and wind direction" (sec. 4.1) is read as the nautical
# direction the wind/waves come FROM, clockwise from north; the code converts it once to the ENU
# direction they go toward (pi/2 - (from + 180 deg)): 35 deg -> toward 235 deg ENU (south-west).
# Wind coefficients: Fossen 2011 sec. 8.1 (harmonic fit of Isherwood 1972 type data),
#   C_X = -c_x cos(gamma), C_Y = -c_y sin(gamma), C_N = -c_n sin(2 gamma) in our frame, with
#   ranges c_x 0.50-0.90, c_y 0.70-0.95, c_n 0.05-0.20; windage areas from the vessel's
#   length, beam and height above the waterline (params/vessel.yaml).
/**:
  ros__parameters:
    disturbance:
      default_set: calm            # training uses calm water (paper sec. 4.1)
      calm:                        # static water: tau_w is exactly zero
        wind:
          mean_speed: 0.0          # m/s
          from_deg: 0.0            # deg, nautical, coming from
          cx: 0.6
          cy: 0.8
          cn: 0.1
          rho_air: 1.225           # kg/m^3
        waves:
          significant_height: 0.0  # m
          peak_period: 0.0         # s (unused without waves)
          from_deg: 0.0            # deg, nautical, coming from
          spectrum: pierson_moskowitz
          jonswap_gamma: 3.3
          n_components: 20
          omega_min_ratio: 0.7
          omega_max_ratio: 3.0
          inertia_coefficient: 1.0
      verification:                # paper sec. 4.1 (the Gazebo/VRX settings of Bingham et al. 2019)
        wind:
          mean_speed: 0.33         # m/s, paper: mean wind speed (no gusts modelled)
          from_deg: 35.0           # deg, paper; coming from, clockwise from north
          cx: 0.6                  # Fossen 2011 sec. 8.1 range 0.50-0.90
          cy: 0.8                  # range 0.70-0.95
          cn: 0.1                  # range 0.05-0.20
          rho_air: 1.225           # kg/m^3
        waves:
          significant_height: 0.18 # m, paper
          peak_period: 8.0         # s, paper "wave period", taken as the spectral peak period
          from_deg: 35.0           # deg, paper; coming from, clockwise from north
          spectrum: pierson_moskowitz  # as in VRX (Bingham et al. 2019); or jonswap
          jonswap_gamma: 3.3       # peak enhancement, only for spectrum: jonswap
          n_components: 20         # sinusoids, one per equal frequency bin, random frequency in
                                   # the bin and random phase (seeded)
          omega_min_ratio: 0.7     # bins span [0.7, 3.0] omega_p (PM holds 98 % of its
          omega_max_ratio: 3.0     # energy there); amplitudes rescaled to the exact Hs
          inertia_coefficient: 1.0 # C_M: 1 = Froude-Krylov only (no diffraction part)
