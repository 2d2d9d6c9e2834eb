#!/usr/bin/env bash
# Set everything up, then serve the bundled policies on 127.0.0.1:8000 (arguments go to `hula serve`).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/hula serve "$@"
