# Fig. 11: three USVs form a triangle around the virtual leader, meet a static obstacle
# ahead, break formation to pass it and re-form, then stop at the destination.
# Reconstructed from the figure's description (times: formed ~6.5 s, obstacle ~17.6 s,
# re-formed ~38 s, stop ~45 s at about 4 m/s).
/**:
  ros__parameters:
    scenario:
      name: triangle_static
      kind: scripted
      description: "Fig. 11: triangle of 3 past a static obstacle"
      duration: 120.0
      control_period: 0.5
      disturbance: calm
      leader:
        start: [0.0, 0.0, 0.0]
        goal: [200.0, 0.0]
        goal_radius: 5.0
        cruise_speed: 4.0
      formation:
        layout: triangle
        n_followers: 3
        spacing: 20.0
        followers_start: [10.0, 8.0, 0.0,
                          -15.0, 20.0, -20.0,
                          -12.0, -22.0, 20.0]
      obstacles:
        circles: [100.0, 14.0, 6.0]
