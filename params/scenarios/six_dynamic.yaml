# Fig. 12: six USVs in formation among five non-autonomous ships that keep course and speed.
# Reconstructed from the figure's description; the ships' tracks are ours, chosen so that
# each crosses the formation's path.
/**:
  ros__parameters:
    scenario:
      name: six_dynamic
      kind: scripted
      description: "Fig. 12: six USVs among five non-autonomous target ships"
      duration: 150.0
      control_period: 0.5
      disturbance: calm
      leader:
        start: [0.0, 0.0, 0.0]
        goal: [320.0, 0.0]
        goal_radius: 5.0
        cruise_speed: 4.0
      formation:
        layout: hexagon
        n_followers: 6
        spacing: 20.0
      target_ships:
        ts_01: {length: 20.0, beam: 6.0, speed: 2.0, start_time: 0.0, waypoints: [90.0, 120.0, 90.0, -150.0]}
        ts_02: {length: 25.0, beam: 8.0, speed: 2.5, start_time: 0.0, waypoints: [170.0, -140.0, 150.0, 160.0]}
        ts_03: {length: 18.0, beam: 5.0, speed: 1.5, start_time: 0.0, waypoints: [300.0, 40.0, 0.0, 60.0]}
        ts_04: {length: 30.0, beam: 10.0, speed: 2.0, start_time: 0.0, waypoints: [260.0, 150.0, 240.0, -150.0]}
        ts_05: {length: 15.0, beam: 5.0, speed: 1.0, start_time: 0.0, waypoints: [200.0, -50.0, 120.0, -20.0]}
