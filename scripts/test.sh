#!/usr/bin/env bash
# README test command: set up, colcon build, colcon test, and report every test result.
# Extra arguments go to pytest (e.g. `bash scripts/test.sh -k orca`).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/bootstrap.sh"
cd "$ROOT"
colcon build --base-paths "$ROOT" --build-base "$ROOT/build" --install-base "$ROOT/install"
# test the installed package (as a ROS user would run it); colcon's scripts expect unset variables
set +u
# shellcheck disable=SC1091
source "$ROOT/install/usv_formation/share/usv_formation/package.bash"
set -u
test_rc=0
colcon test --base-paths "$ROOT" --build-base "$ROOT/build" --install-base "$ROOT/install" \
  --event-handlers console_direct+ --pytest-args -p no:cacheprovider -q "$@" || test_rc=$?
result_rc=0
colcon test-result --test-result-base "$ROOT/build/usv_formation" --verbose || result_rc=$?
# fail on a failed test (test-result) and on a pytest run that broke before reporting (colcon test)
if [ "$test_rc" -ne 0 ] || [ "$result_rc" -ne 0 ]; then
  echo "tests FAILED (colcon test rc=$test_rc, colcon test-result rc=$result_rc)" >&2
  exit 1
fi
