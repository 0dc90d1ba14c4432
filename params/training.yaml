# Training and reward parameters. Values marked "Table 1" are the paper's (Cui, Guan, Zhang,
# Table 1); the others are ours, with the reason beside them.
/**:
  ros__parameters:
    algorithm:               # Table 1 (used by usv_formation.learn)
      critic_learning_rate: 0.0003
      actor_learning_rate: 0.0003
      discount: 0.95
      attention_heads: 4
      replay_memory_size: 50000
      batch_size: 2000
      gru_hidden: 128
    rewards:
      leader:
        lidar_range: 60.0        # R_radar, Table 1 (R_lidar)
        safe_distance: 50.4      # S_1, Table 1
        lambda_s1: 1.04          # Table 1
        lambda_s2: 1.62          # Table 1
        safety_form: paper       # eq. 17 as printed; "shaped" = penalty growing as obstacles close in
        safety_weight: 1.0       # compound weight of eq. 17 (the paper gives none)
        distance_weight: 2.0     # ours: reward per metre of progress toward the goal
        yaw_weight: 0.5          # ours: times cos(bearing to goal - heading)
        goal_reward: 200.0       # ours: paid once on arrival
        collision_reward: -1000.0  # as eq. 22
        berth_distance: 0.0      # ours: m; with berth_weight, a penalty for obstacles closer than the formation's width (0 = off)
        berth_weight: 0.0        # ours
      follower:
        emergency_distance: 20.7 # S_2, Table 1
        lambda_e: 1.88           # Table 1
        tolerance_error: 0.5     # d_e^1, Table 1
        max_error: 2.0           # d_e^2, Table 1
        in_tolerance_reward: 3.0 # eq. 18
        beyond_max_error_reward: -10.0  # eq. 18
        speed_band: 0.5          # v_v^1,2 = v -+ 0.5 m/s (text after eq. 21)
        in_band_reward: 1.0      # eq. 21
        lambda_v1: 0.77          # Table 1
        lambda_v2: 1.25          # Table 1
        lambda_c: 1.04           # Table 1
        proximity_form: paper    # eq. 22 as printed; "shaped" = -lambda_c (S_2 - d_m)
        collision_reward: -1000.0  # eq. 22
        success_reward: 0.0      # ours, not the paper's: paid to every follower when the formation succeeds
