#!/usr/bin/env bash
# Set up (or refresh) the project's virtual environment in .venv. Safe to run again.
# Usage: scripts/setup.sh [EXTRAS]   e.g. scripts/setup.sh dev,ray (default: none)
set -euo pipefail
EXTRAS="${1:-}"
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
# The CPU build of torch first: anything else that asks for torch must find it installed.
.venv/bin/python -m pip install --quiet "torch==2.13.0"
if [ -n "$EXTRAS" ]; then
  .venv/bin/python -m pip install --quiet -e ".[$EXTRAS]"
else
  .venv/bin/python -m pip install --quiet -e .
fi
