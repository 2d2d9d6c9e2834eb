#!/usr/bin/env bash
# Set up the project's virtual environment in .venv, once: a later run with the same
# pyproject.toml, extras and constraints does nothing (a stamp in the venv holds their hash).
#
#   bash scripts/setup.sh [EXTRAS]     e.g. bash scripts/setup.sh dev,ray (default: none)
#
# Environment: VENV (default .venv); CONSTRAINTS, a pip constraints file such as
# constraints/lowest.txt (then VENV is removed and made afresh whenever it is set up, so that
# nothing outside the pinned set lingers in it); PYTHON (default python3); HULA_SETUP_FORCE=1
# (set up again anyway). Extras accumulate: a venv set up with dev,ray keeps them when serve.sh
# asks for none, and is not set up again for it. One setup at a time (build/setup.lock).
set -euo pipefail
EXTRAS="${1:-}"
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3}"
VENV="${VENV:-.venv}"
CONSTRAINTS="${CONSTRAINTS:-}"
TORCH="torch==2.13.0"
STAMP="$VENV/.hula-setup"

# What the stamp covers: this script, the constraints file, the build's setup.py and backend,
# and what pip installs from the three pyproject.toml files (the root's [build-system],
# [project], [tool.setuptools] and [tool.hula-service]; not the tools' settings).
digest() {
  {
    cat scripts/setup.sh setup.py build_backend/*.py envs/pyproject.toml clients/pyproject.toml
    "$PYTHON" -c 'import json, sys, tomllib
t = tomllib.load(open("pyproject.toml", "rb"))
tool = t.get("tool", {})
print(json.dumps([t.get("build-system"), t.get("project"), tool.get("setuptools"), tool.get("hula-service")], sort_keys=True))'
    if [ -n "$CONSTRAINTS" ]; then cat "$CONSTRAINTS"; fi
  } | sha256sum | cut -d' ' -f1
}
# the extras the stamp records (line 2), as a sorted comma-separated list
extras_of() { tr ',' '\n' <<<"$1" | sed '/^$/d' | sort -u | paste -sd, -; }

mkdir -p build
exec 8>build/setup.lock
flock 8 # a setup running elsewhere finishes first; then this one finds its stamp
want_extras="$(extras_of "$EXTRAS")"
if [ -x "$VENV/bin/python" ] && [ -f "$STAMP" ] && [ "${HULA_SETUP_FORCE:-0}" != 1 ] &&
  [ "$(sed -n 1p "$STAMP")" = "$(digest)" ]; then
  have_extras="$(sed -n 2p "$STAMP")"
  missing="$(comm -23 <(tr ',' '\n' <<<"$want_extras" | sed '/^$/d') <(tr ',' '\n' <<<"$have_extras" | sed '/^$/d'))"
  if [ -z "$missing" ]; then
    exit 0 # set up already, for these extras and more
  fi
  want_extras="$(extras_of "$have_extras,$want_extras")"
fi

start=$(date +%s)
echo "[setup] setting up $VENV${want_extras:+ with [$want_extras]}${CONSTRAINTS:+ afresh, under $CONSTRAINTS}"
if [ -n "$CONSTRAINTS" ] && [ -d "$VENV" ]; then
  rm -rf "$VENV"
fi
if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -m venv "$VENV"
fi
rm -f "$STAMP"
PIP=("$VENV/bin/python" -m pip install --quiet)
if [ -n "$CONSTRAINTS" ]; then PIP+=(--constraint "$CONSTRAINTS"); fi
"$VENV/bin/python" -m pip install --quiet --upgrade pip
# The CPU build of torch first: anything else that asks for torch must find it installed.
"${PIP[@]}" "$TORCH"
# The service with its extras; its editable build names hula-envs and hula-client by their
# folders here (setup.py), so pip takes them from this checkout, never from an index ...
if [ -n "$want_extras" ]; then
  "${PIP[@]}" -e ".[$want_extras]"
else
  "${PIP[@]}" -e .
fi
# ... and then those two again as editable installs, so that an edit there needs no reinstall.
"${PIP[@]}" --no-deps -e ./envs -e ./clients
printf '%s\n%s\n' "$(digest)" "$want_extras" >"$STAMP"
echo "[setup] $VENV ready in $(($(date +%s) - start))s."
if [ "$VENV" = .venv ] && [ -z "${VIRTUAL_ENV:-}" ]; then
  echo "[setup] To use \`hula\` directly: source .venv/bin/activate (or run scripts/hula ...)."
fi
