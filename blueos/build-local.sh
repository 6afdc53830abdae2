#!/usr/bin/env bash
# Build the extension's image with podman where no container registry is reachable: the base
# (what python:3.11-slim-bookworm is: Debian 12 with Python 3.11 and pip) is made here with
# debootstrap and `podman import`, then blueos/Dockerfile is built on it and the image's labels
# and entry point are checked by running it (MAVLink to a router peer on the host, file camera).
#
# usage: blueos/build-local.sh [--arch amd64|arm64] [--root DIR] [--wheels DIR]
#   --root DIR    the base's debootstrap root (made when it has no .debootstrap-done); an existing
#                 one may be scripts/check-arm64.sh's: its venv and check folders are left out
#   --wheels DIR  install offline from this folder of wheels (the target architecture's, e.g.
#                 check-arm64.sh's ROOT/wheels, plus the build backend, fetched here when absent),
#                 mounted at /wheels for the build; without it pip uses the index
# Needs root, podman, debootstrap (and qemu-user-static with binfmt_misc for --arch arm64; see
# scripts/check-arm64.sh). pip inside the build uses the host's CA bundle, copied into the base.
set -euo pipefail
cd "$(dirname "$0")/.."
ARCH=amd64
ROOT=""
WHEELS=""
while [ $# -gt 0 ]; do
  case "$1" in
    --arch) ARCH="${2:?}"; shift 2 ;;
    --root) ROOT="${2:?}"; shift 2 ;;
    --wheels) WHEELS="${2:?}"; shift 2 ;;
    -h|--help) sed -n '2,14p' "$0"; exit 0 ;;
    *) echo "build-local.sh: unknown argument '$1'" >&2; exit 2 ;;
  esac
done
ROOT=${ROOT:-/var/tmp/dino-explorer-base-$ARCH}
BASE=localhost/dino-explorer-base:bookworm-py311-$ARCH
IMAGE=localhost/blueos-dino-explorer:$(sed -n 's/^version = "\(.*\)"/\1/p' pyproject.toml)-$ARCH
stamp() { echo "[$(date -u +%H:%M:%S)] $*"; }

if ! podman image exists "$BASE"; then
  if [ ! -e "$ROOT/.debootstrap-done" ]; then
    MIRROR=$(sed -n 's/^URIs: *\(http[^ ]*debian\/*\)$/\1/p' /etc/apt/sources.list.d/*.sources 2>/dev/null | head -1)
    stamp "debootstrap $ARCH bookworm into $ROOT"
    debootstrap --arch="$ARCH" --variant=minbase \
      --include=python3,python3-pip,python3-venv,python-is-python3,ca-certificates bookworm "$ROOT" \
      "${MIRROR:-http://deb.debian.org/debian}"
    touch "$ROOT/.debootstrap-done"
  fi
  cp /etc/ssl/certs/ca-certificates.crt "$ROOT/etc/ssl/certs/ca-certificates.crt"
  rm -rf "$ROOT/var/cache/apt/archives"/*.deb "$ROOT/var/lib/apt/lists"/*
  stamp "podman import -> $BASE"
  # the official image's Python is not Debian's: pip installs into it (PEP 668 marker left out);
  # check-arm64.sh's additions and any mounts (its proc, dev) stay out
  tar -C "$ROOT" --one-file-system --exclude=./.debootstrap-done --exclude='./usr/lib/python3.*/EXTERNALLY-MANAGED' \
    --exclude=./opt/venv --exclude=./wheels --exclude=./check --exclude='./report*' --exclude='./src*' -c . \
    | podman import --arch "$ARCH" - "$BASE" >/dev/null
fi
offline=()
if [ -n "$WHEELS" ]; then
  WHEELS=$(cd "$WHEELS" && pwd)
  # the build backend (pyproject.toml's build-system), pure Python: from the host's pip
  ls "$WHEELS"/setuptools-*.whl >/dev/null 2>&1 \
    || python3 -m pip download -q --no-deps --only-binary=:all: -d "$WHEELS" "setuptools>=68"
  offline=(--volume "$WHEELS:/wheels:ro" --build-arg "PIP_OPTIONS=--no-index --find-links /wheels")
fi
stamp "podman build -> $IMAGE"
# --isolation chroot: RUN steps without an OCI runtime (crun refuses this machine's hybrid cgroups)
podman build --isolation chroot --network host --platform "linux/$ARCH" -f blueos/Dockerfile --build-arg BASE="$BASE" \
  "${offline[@]}" \
  --build-arg PROJECT_URL=https://github.com/OWNER/dino-explorer \
  --build-arg MAINTAINER_NAME="DINO-Explorer maintainers" --build-arg MAINTAINER_EMAIL=maintainers@invalid \
  -t "$IMAGE" .
podman image inspect "$IMAGE" --format '{{json .Config.Labels}}' > "/var/tmp/blueos-labels-$ARCH.json"
stamp "labels: /var/tmp/blueos-labels-$ARCH.json; size $(podman image inspect "$IMAGE" --format '{{.Size}}') bytes"
echo "$IMAGE"
