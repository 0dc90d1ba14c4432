# Classical baselines of the paper's Fig. 9: APF and DWA for the virtual leader, F-APF for the
# followers (F-ORCA's settings are formation.yaml's orca and guidance sections). The laws are in
# usv_formation/policies/apf.py, dwa.py, fapf.py; docs/baselines.md explains them.
#
# Tuning (marked "tuned" below): a grid search on TRAINING seeds only, 100 random arenas (episode k
# on seed k, k = 0..99; evaluation uses 100000+ / 200000+) with 5 dynamic obstacles; leaders alone,
# F-APF with 6 followers behind the shipped G-PPO leader. Best = highest success rate, then fewest
# collisions, then the shortest navigation time. Command and date:
#   NUMBA_NUM_THREADS=1 .venv/bin/python bench/tune_baselines.py --json docs/baselines_tuning.json
#   (2026-12-13 19:45 UTC, 156 grid points, 4 min on one core; the full table is in that JSON file)
# Everything not marked "tuned" is fixed by the method, the vessel, or measured (DWA's limits).
/**:
  ros__parameters:
    apf:
      attraction_gain: 1.0          # pull toward the goal (conic well: constant magnitude); the unit of the force
      repulsion_gain: 8000.0        # tuned (grid 2000..128000): eta_rep (m^2) of the push eta_rep (1/rho - 1/rho_0) / rho^2
                                    # of each lidar return at range rho
      influence_distance: 60.0      # tuned (grid 30, 45, 60): rho_0 (m), returns beyond it do not push; 60 m = the lidar's
                                    # range. 45 m scored the same success (0.82) with one more collision
      min_range: 0.5                # m; floor of rho in the gradient (rho = 0 only inside a hull, a collision)
      turn_speed_fraction: 1.0      # tuned (grid 0.4, 0.7, 1.0): speed while turning is at least this x the force's
                                    # speed; 1.0 = no slowing down for the heading error (it lost to stopping-prone lower values)
      slow_down_distance: 30.0      # m; the speed falls off linearly within it of the goal (as the LOS leader)
    dwa:
      # dynamic-window limits, measured on params/vessel.yaml (bench/tune_baselines.py --measure): the
      # one-period (0.5 s) change under extreme commands from steady states at 0..4 m/s
      max_surge_accel: 1.0          # m/s^2; measured 1.07..2.11 for 0..3 m/s (0.3..0.9 only near 4 m/s, the window's
                                    # top there is the 4 m/s cruise speed anyway)
      max_surge_decel: 1.0          # m/s^2; measured 1.08..1.98 (stop command)
      max_yaw_accel: 0.4            # rad/s^2; measured 0.38..0.76 at 2..4 m/s (rudder swung across; less at rest,
                                    # where |r| <= u / R_min binds instead)
      min_turn_radius: 20.2         # m; steady turn at the 20 deg action limit: u / r = 20.21 m at 1..4 m/s
      turn_rudder_length: 7.5       # m, L in the steady turn r = u delta / L: measured 8.27 (5 deg), 7.86 (10),
                                    # 7.46 (15), 7.05 m (20 deg), the same at 1..4 m/s
      yaw_rate_feedback: 1.0        # rudder rad per rad/s of yaw-rate error, on top of the steady-turn rudder
      n_speeds: 7                   # samples of the window
      n_yaw_rates: 11
      n_horizon_points: 10          # points per arc checked for clearance
      horizon_s: 4.0                # tuned (grid 3, 4, 6; an extra run also tried 2: 0.75): s, the arcs' length in time
      heading_weight: 1.0           # weight of the goal-heading term (the reference weight)
      clearance_weight: 2.0         # tuned (grid 1, 2, 4)
      speed_weight: 6.0             # tuned (grid 1, 3, 6; 3 scored the same to 0.01 s of navigation time)
      clearance_cap: 20.0           # m; clearance beyond safety_distance + this scores no more
      safety_distance: 14.0         # tuned (grid 10, 14, 18): m, arcs passing a lidar return closer than this
                                    # are inadmissible (the vessel's 2.4 m radius plus room for obstacles that move)
      slow_down_distance: 30.0      # m; the window's top speed falls off linearly within it of the goal
    fapf:
      consensus_gain: 1.0           # tuned (grid 0.25, 0.5, 1.0; an extra run: 2.0 scored 0.04-0.08): epsilon (1/s), eq. 25
      repulsion_gain: 5.0           # tuned (grid 5, 10, 20, 40, 160; an extra run: 0 and 2.5 scored 0.11, 0.12):
                                    # beta (m^2/s) of eq. 25. Success is flat (0.11-0.14) for 5..20 with eps >= 0.5
      influence_distance: 24.0      # tuned (grid 12, 24): rho_0 (m) of eq. 24's weight
      leader_velocity_feedforward: 0.0  # 0: eq. 25 as printed; 1: plus the leader's velocity (as F-ORCA's v_pref).
                                        # A first tuning run (same seeds, turn_speed_fraction 0.4) with it as a grid axis
                                        # found 0 as good or better at 17 of 18 points (best 0.14 vs 0.13): fixed at 0
      min_range: 0.5                # m; floor of the distance in eq. 24's weight (0 only inside a hull)
      stop_speed: 0.15              # m/s; below it the follower holds the formation's direction (as F-ORCA)
      turn_speed_fraction: 0.4      # F-ORCA's floor of the cosine speed law (forca_command), not tuned: with 0 a
                                    # follower whose place lies abeam or astern stops, and a hull at rest cannot turn,
                                    # so it stays there (ros-run triangle_static: 4-6 m off for good); in an earlier
                                    # tuning run 0 and 0.4 scored the same best success (0.14)
