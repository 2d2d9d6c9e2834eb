#!/usr/bin/env bash
# Serve the bundled policies on 127.0.0.1:8000 (arguments go to `hula serve`). The first start
# sets .venv up (scripts/setup.sh); later ones only start, unless pyproject.toml has changed.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/hula serve "$@"
