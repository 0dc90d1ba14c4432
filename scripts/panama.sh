#!/usr/bin/env bash
# README main job: set up, then run the Panama Canal scenario (paper section 4.4, Fig. 13,
# Tables 3-4) as separate ROS 2 processes (sim_node, leader_node, 3 follower_nodes) with the
# shipped trained models, over Fast DDS in lockstep; record it to an MCAP bag (out/panama/bag),
# and write the Table 4 report (Markdown + CSV), Fig. 13-style snapshots and the four panels,
# all recomputed from the bag (out/panama/report/).
# DDS stays on this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless you set it).
# Extra arguments go to `usv-formation panama` (e.g. --disturbance verification --out out/panama_wind).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/bootstrap.sh"
cd "$ROOT"
usv-formation panama --out "${OUT:-out/panama}" "$@"
