# Fig. 9 family: random arena with N (1..10) dynamic obstacles crossing the start-goal line.
# Poses are [x, y, yaw_deg] (m, ENU, yaw counter-clockwise from east); see usv_formation/core/scenario.py.
# For kind "random" the leader start/goal below are replaced per episode by the random draw.
/**:
  ros__parameters:
    scenario:
      name: random_arena
      kind: random
      description: "Fig. 9 family: dynamic obstacles cross the path to a goal 250 m away"
      duration: 150.0          # s; timeout
      control_period: 0.5      # s between actions
      disturbance: calm        # training is in calm water (paper 4.1)
      leader:
        start: [0.0, 0.0, 0.0]
        goal: [250.0, 0.0]
        goal_radius: 10.0
        cruise_speed: 4.0
      formation:
        layout: ring
        n_followers: 6
        spacing: 20.0
      random_arena:
        n_dynamic_obstacles: 10
        start_goal_distance: 250.0
        obstacle_radius: [3.0, 8.0]
        obstacle_speed: [0.5, 2.0]
        lateral_spread: 40.0
        nominal_speed: 4.0
        crossing_time_factor: [0.8, 1.2]  # each crosses the line at this factor (uniform) x the time a vessel at nominal_speed gets there
        spawn_clear_radius: 40.0
