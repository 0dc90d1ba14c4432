# World-wide settings of the formation engine (collision geometry, ORCA, follower guidance).
/**:
  ros__parameters:
    collision:
      vessel_radius: 2.425     # m; circle around the USV hull (half of its 4.85 m length), conservative
    orca:                      # eqs. 19-20; RVO2 parameter names
      time_horizon: 5.0        # s, agent-agent
      time_horizon_obst: 4.0   # s, static polygons
      neighbor_dist: 60.0      # m; a follower only knows what its 60 m lidar could see
      radius_margin: 3.0       # m added to the vessel radius in ORCA (covers the turning lag of an underactuated hull)
      ship_disc_spacing: 1.0   # a ship hull becomes discs of its beam, spaced this many beams apart
    guidance:
      pref_gain: 0.25          # 1/s; v_pref = v_leader + gain * (expected - actual), capped at max speed
      min_course_speed: 0.2    # m/s; below it the path direction chi is the heading (eqs. 2-3)
      heading_gain: 1.0        # rudder per rad of heading error (classical controllers)
      yaw_rate_gain: 0.3       # rudder per rad/s of yaw rate (damping)
