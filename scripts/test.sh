#!/usr/bin/env bash
# Lint, type-check and run the tests, setting .venv up first (once: see scripts/setup.sh).
#
#   bash scripts/test.sh            everything: what CI runs (about 15 minutes on 2 cores)
#   bash scripts/test.sh --fast     the same without the tests marked slow (pytest -m "not slow"):
#                                   the edit-test loop (about 2 minutes)
#
# Other arguments go to pytest: bash scripts/test.sh --fast tests/envs -x -k seed
# pytest's exit status is this script's; 5 (no tests collected) is a failure, said as such.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTEST_ARGS=()
for arg in "$@"; do
  if [ "$arg" = --fast ]; then PYTEST_ARGS+=(-m "not slow"); else PYTEST_ARGS+=("$arg"); fi
done
bash scripts/setup.sh dev,ray,docs
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/mypy
.venv/bin/lint-imports --no-cache  # the layers' contracts, [tool.importlinter] in pyproject.toml
NO_MKDOCS_2_WARNING=1 .venv/bin/mkdocs build --strict  # the docs site (mkdocs.yml): build/site
status=0
.venv/bin/python -m pytest "${PYTEST_ARGS[@]}" || status=$?
if [ "$status" = 5 ]; then
  echo "scripts/test.sh: pytest collected no tests (exit status 5): check the arguments" >&2
fi
exit "$status"
