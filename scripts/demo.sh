#!/usr/bin/env bash
# README main job: set up, then run the triangle-past-an-obstacle scenario (paper Fig. 11) as
# separate ROS 2 processes (sim_node, leader_node, 3 follower_nodes) over Fast DDS in lockstep,
# record it to an MCAP bag, print a run summary and write out/demo/triangle_static.png
# (trajectories, speeds, rudder angles, formation error) and out/demo/summary.json.
# DDS stays on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless you set it).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/bootstrap.sh"
cd "$ROOT"
usv-formation ros-run --scenario "${SCENARIO:-triangle_static}" --out "${OUT:-out/demo}" "$@"
