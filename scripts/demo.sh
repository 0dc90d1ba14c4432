#!/usr/bin/env bash
# README main job: set up, then simulate the triangle-past-an-obstacle scenario (paper Fig. 11)
# end to end with the classical controllers (LOS leader, F-ORCA followers); prints a summary
# and writes out/demo/triangle_static.png and out/demo/summary.json.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/bootstrap.sh"
cd "$ROOT"
usv-formation run --scenario "${SCENARIO:-triangle_static}" --out "${OUT:-out/demo}" "$@"
