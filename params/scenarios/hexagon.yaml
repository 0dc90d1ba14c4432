# Fig. 10: six USVs start from diverse positions and headings and build a hexagon around the
# (stationary) virtual leader, passing static obstacles on the way. Reconstructed from the
# figure's description; exact coordinates are not given in the paper.
/**:
  ros__parameters:
    scenario:
      name: hexagon
      kind: scripted
      description: "Fig. 10: hexagonal formation of six USVs around a stationary virtual leader"
      duration: 120.0
      control_period: 0.5
      disturbance: calm
      leader:
        start: [0.0, 0.0, 90.0]
        goal: [0.0, 0.0]
        goal_radius: 5.0
        cruise_speed: 0.0
      formation:
        layout: hexagon
        n_followers: 6
        spacing: 20.0
        # the end (ours; 0 is the paper's "every follower within d_e^2 = 2 m"): Fig. 10's
        # followers slow to 0 m/s with the error going to 0, so the hexagon is formed only once
        # every follower is within park_error m of its place and below park_speed m/s
        park_error: 1.0
        park_speed: 0.2
        followers_start: [75.0, 10.0, 180.0,
                          40.0, 90.0, 230.0,
                          -45.0, 85.0, 300.0,
                          -85.0, -5.0, 0.0,
                          -40.0, -85.0, 60.0,
                          45.0, -80.0, 120.0]
      obstacles:
        circles: [45.0, 40.0, 5.0,
                  -50.0, -40.0, 6.0]
