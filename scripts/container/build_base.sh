#!/usr/bin/env bash
# Make a local stand-in for the Dockerfile's base image where no image registry can be reached.
#
#   bash scripts/container/build_base.sh          # build it unless an image of that name exists
#   HULA_REBUILD_BASE=1 bash scripts/container/build_base.sh   # build it again
#
# A Debian bookworm root made with `debootstrap --variant=minbase`, with bookworm's python3 (3.11),
# pip and venv, and this machine's CA bundle (so pip inside the build can reach PyPI through an
# intercepting proxy), imported under the base image's exact name. It is labelled
# org.hula.base.standin=debootstrap. A real image of that name, if one is there, is used as is.
set -euo pipefail

BASE_IMAGE="${BASE_IMAGE:-docker.io/library/python:3.11-slim-bookworm}"
MIRROR="${DEBIAN_MIRROR:-http://deb.debian.org/debian}"
SUITE=bookworm
STORAGE=(--storage-driver "${STORAGE_DRIVER:-vfs}")
CA_BUNDLE="${CA_BUNDLE:-/etc/ssl/certs/ca-certificates.crt}"

log() { printf 'build_base: %s\n' "$*" >&2; }

if podman "${STORAGE[@]}" image exists "$BASE_IMAGE" && [ "${HULA_REBUILD_BASE:-0}" != 1 ]; then
  standin=$(podman "${STORAGE[@]}" image inspect --format \
    '{{index .Config.Labels "org.hula.base.standin"}}' "$BASE_IMAGE" 2>/dev/null || true)
  log "using the existing $BASE_IMAGE${standin:+ (stand-in: $standin)}"
  exit 0
fi

command -v debootstrap >/dev/null || { log "debootstrap is missing"; exit 1; }

work=$(mktemp -d /var/tmp/hula-base.XXXXXX)
cleanup() {
  # debootstrap leaves /proc and /sys mounted if it dies half-way
  for m in proc sys dev/pts dev; do
    if mountpoint -q "$work/root/$m" 2>/dev/null; then umount -l "$work/root/$m" || true; fi
  done
  rm -rf --one-file-system "$work"
}
trap cleanup EXIT
root="$work/root"

log "debootstrap $SUITE from $MIRROR into $root (a minute or two)"
debootstrap --variant=minbase \
  --include=python3,python3-pip,python3-venv,ca-certificates \
  "$SUITE" "$root" "$MIRROR" >"$work/debootstrap.log" 2>&1 || {
  tail -30 "$work/debootstrap.log" >&2
  log "debootstrap failed"
  exit 1
}

# Apt sources as the real image has them (main, updates, security).
rm -f "$root/etc/apt/sources.list"
cat >"$root/etc/apt/sources.list.d/debian.sources" <<EOF
Types: deb
URIs: $MIRROR
Suites: $SUITE $SUITE-updates
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg

Types: deb
URIs: ${MIRROR%/debian}/debian-security
Suites: $SUITE-security
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
EOF

# This machine's CAs: the extra ones kept where update-ca-certificates finds them again, and the
# whole bundle in place. pip uses its own certifi bundle unless told, hence /etc/pip.conf.
if [ -d /usr/local/share/ca-certificates ]; then
  cp -a /usr/local/share/ca-certificates/. "$root/usr/local/share/ca-certificates/"
fi
cp "$CA_BUNDLE" "$root/etc/ssl/certs/ca-certificates.crt"
cat >"$root/etc/pip.conf" <<'EOF'
# Stand-in base only (scripts/container/build_base.sh): trust the build machine's CAs.
[global]
cert = /etc/ssl/certs/ca-certificates.crt
disable-pip-version-check = true
EOF

# Slim it like the real image: no apt lists, caches, docs or man pages.
rm -rf "$root"/var/lib/apt/lists/* "$root"/var/cache/apt/*.bin "$root"/var/cache/apt/archives/*.deb \
  "$root"/usr/share/doc/* "$root"/usr/share/man/* "$root"/usr/share/info/* "$root"/var/log/*.log \
  "$root"/tmp/* "$root"/root/.cache
find "$root/usr/lib/python3" "$root/usr/lib/python3.11" -name __pycache__ -prune -exec rm -rf {} + \
  2>/dev/null || true

old_id="$(podman "${STORAGE[@]}" image inspect --format '{{.Id}}' "$BASE_IMAGE" 2>/dev/null || true)"
log "importing as $BASE_IMAGE"
tar -C "$root" --numeric-owner -cf - . | podman "${STORAGE[@]}" import --quiet \
  --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
  --change 'ENV LANG=C.UTF-8' \
  --change 'LABEL org.hula.base.standin=debootstrap' \
  --change 'CMD ["python3"]' \
  --message "stand-in for $BASE_IMAGE: debootstrap --variant=minbase $SUITE + python3" \
  - "$BASE_IMAGE" >/dev/null
if [ -n "$old_id" ]; then
  podman "${STORAGE[@]}" rmi "$old_id" >/dev/null 2>&1 || true # the one this replaced, if unused
fi
log "done: $(podman "${STORAGE[@]}" image inspect --format '{{.Size}}' "$BASE_IMAGE") bytes"
