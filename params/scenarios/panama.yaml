# Fig. 13 / Table 3 / Table 4 of the paper: a triangle of 3 USVs behind the virtual leader
# through the Pacific entrance of the Panama Canal, among the five target ships of Table 3,
# 2 March 2024, 19:16-19:36 local time (t = 0 s is 19:16).
#
# FROM THE PAPER (section 4.4, Tables 3 and 4):
#   - the five ships: length, beam, speed over ground and initial course of Table 3
#     (courses converted once, here, from degrees clockwise from north to ENU);
#   - their time windows: TS-01..TS-03 19:16-19:24 (t = 0-480 s), TS-04 and TS-05
#     19:29-19:36 (t = 780-1200 s);
#   - a 3-USV triangular formation, maximum speed 5 m/s (9.72 kn), that breaks formation
#     at the canal entrance and re-forms after the narrow waters (Fig. 13e-h).
# RECONSTRUCTED HERE (the raw AIS data and the chart of Fig. 13 are not public):
#   - the geometry: a channel whose axis runs at 300 deg (true), in three reaches: an approach
#     bay 900 m wide, a funnel to a 45 m wide entrance (s = 1900-2500 m along the axis), and an
#     inner reach 500 m wide. It is schematic, not the real chart: the real entrance is far
#     wider; these narrows are scaled to the formation: with the leader on the centreline the
#     two rear followers' places (34.6 m apart) lie 5 m from the shores, well inside the
#     followers' danger distance S_2 = 20.7 m, so that they must leave their places to pass,
#     as in Fig. 13. (At 70 m wide, tried first, the learned followers held formation through.)
#   - where the ships are: each sails a straight track at its Table 3 speed and initial
#     course over its time window (Table 3 gives no later courses) and holds its first /
#     last position outside it. The positions were placed by us, after Table 4's encounter
#     angles, in the channel's waters: TS-01 on the formation's port side, TS-02 crossing
#     ahead from port to starboard, TS-03 crossing astern, TS-04 and TS-05 ahead on nearly
#     the same heading at the end. Table 4's distances and angles were not fitted; the report
#     prints ours beside the paper's.
#   - the anchor of the local frame: ENU metres around geo_origin (WGS-84 latitude and
#     longitude, degrees), placed so that the entrance lies at about the Bridge of the
#     Americas (8.94 N, 79.56 W).
#   - the leader follows the channel's centreline as a waypoint path (pure pursuit 150 m
#     ahead, usv_formation/core/route.py): the trained leader saw goals about 250 m away.
# Frame: x east, y north (m); poses [x, y, yaw_deg], yaw counter-clockwise from east.
/**:
  ros__parameters:
    scenario:
      name: panama
      kind: scripted
      description: "Fig. 13: 3-USV triangle through the Panama Canal's Pacific entrance among the ships of Table 3"
      duration: 1500.0
      control_period: 0.5
      disturbance: calm
      geo_origin: [8.9287, -79.5419]      # lat, lon (deg) of x = y = 0
      start_clock: "2024-03-02T19:16:00"  # local time at t = 0 (Table 3's windows)
      leader:
        start: [259.8, -150.0, 150.0]     # on the axis, 300 m before the frame origin, heading 300 deg true
        waypoints: [-259.8, 150.0, -779.4, 450.0, -1299.0, 750.0, -1645.4, 950.0, -1905.3, 1100.0,
                    -2165.1, 1250.0, -2424.9, 1400.0, -2771.3, 1600.0]
        goal: [-3117.7, 1800.0]            # 3600 m along the axis, in the inner reach
        goal_radius: 10.0
        cruise_speed: 4.0
      formation:
        layout: triangle
        n_followers: 3
        spacing: 20.0
      obstacles:
        coastlines:                        # open polylines, seen by the lidar, collisions count
          port_shore: [294.6, -689.7, -1524.0, 360.3, -1656.7, 930.5, -2176.3, 1230.5, -2549.9, 1183.5, -4281.9, 2183.5]
          starboard_shore: [744.6, 89.7, -1074.0, 1139.7, -1634.2, 969.5, -2153.8, 1269.5, -2299.9, 1616.5, -4031.9, 2616.5]
      target_ships:                        # Table 3; times in s from 19:16, positions reconstructed
        ts_01: {length: 15.4, beam: 5.08, times: [0.0, 480.0], waypoints: [-323.2, -159.8, -1545.2, 492.7]}   # LAUTAU, pilot vessel, 5.61 kn, 298.1 deg
        ts_02: {length: 26.4, beam: 13.0, times: [0.0, 440.0], waypoints: [-1491.7, 376.3, -83.8, 536.7]}     # TUGCS, tug, 6.26 kn, 83.5 deg
        ts_03: {length: 27.1, beam: 14.0, times: [0.0, 480.0], waypoints: [478.1, 128.1, -1334.3, 341.0]}     # TUGPD, harbor tender, 7.39 kn, 276.7 deg
        ts_04: {length: 300.4, beam: 48.3, times: [780.0, 1200.0], waypoints: [-3174.4, 1601.8, -3854.1, 2335.8]}  # 9HA3462, container ship, 4.63 kn, 317.2 deg
        ts_05: {length: 28.8, beam: 14.6, times: [780.0, 1200.0], waypoints: [-2673.0, 1670.3, -2860.9, 1881.9]}   # TUGCP, tug, 1.31 kn, 318.4 deg
