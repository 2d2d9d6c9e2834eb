#!/usr/bin/env bash
# The lowest versions that pyproject.toml allows: constraints/lowest.txt (made from it by
# scripts/lock.sh with uv --resolution lowest-direct; tests/test_constraints.py checks that it
# pins every floor exactly) is installed into a venv of its own, build/venv-lowest, and the fast
# tier of tests runs there, plus the Ray backend's test (the slow tier leaves Ray out). CI runs it.
#
#   bash scripts/lowest.sh [PYTEST ARGS]     e.g. bash scripts/lowest.sh -x
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=build/venv-lowest
VENV="$VENV" CONSTRAINTS=constraints/lowest.txt bash scripts/setup.sh dev,ray
"$VENV/bin/python" -m pip check
run() {
  local status=0
  "$VENV/bin/python" -m pytest "$@" || status=$?
  if [ "$status" = 5 ]; then echo "scripts/lowest.sh: pytest collected no tests (exit 5)" >&2; fi
  return "$status"
}
run -m "not slow" "$@"
run -q tests/reproduce/test_reproduce.py::test_ray_backend_gives_the_same_results
