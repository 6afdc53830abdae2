#!/usr/bin/env bash
# The vehicle install on arm64 (Raspberry Pi 4/5 with the 64-bit BlueOS image, Jetson), checked
# on an x86_64 Debian 12 machine under QEMU user-mode emulation:
#   1. an arm64 Debian 12 root file system (debootstrap from the mirror apt uses here; qemu-aarch64
#      registered with binfmt_misc), the host's CA bundle and resolver copied in so pip works;
#   2. a python3.11 venv in it with the vehicle install: this checkout's wheel and its base
#      dependencies' aarch64 wheels from PyPI (no torch), size and versions printed;
#   3. the same replays on arm64 and on this host: a short simulated dive (rendered here) and the
#      NOAA clip; their triggers must be the same and their signals within the tolerance below;
#   4. the daemon itself on arm64 (`dino-explorer run`, file camera) against a MAVLink peer on the
#      host's loopback (the chroot shares the host's network): it must connect, announce and
#      exit cleanly at the end of the file.
# Emulated timings say nothing about a Pi's speed; this checks "installs, imports, same triggers".
# Takes ~30-40 min (the 90 s dive ~20 min emulated; debootstrap ~4 min the first time, kept in ROOT
# with the venv and the wheels).
#
# usage: scripts/check-arm64.sh [--root DIR] [--prepare-only] [--out DIR]
#   --root DIR       the root file system (default /var/tmp/dino-explorer-arm64; reused when there)
#   --prepare-only   steps 1-2 only
#   --out DIR        where the replays and the report go (default ROOT/report)
#   --reuse-venv     keep the arm64 venv: only what it lacks is installed, and this checkout's own
#                    wheel (rebuilt), so both machines run the same code; without it the venv is
#                    made anew
# Needs root (debootstrap, chroot, mounts), qemu-user-static and debootstrap (apt), this checkout's
# .venv (scripts/setup.sh) for the host run, ../shared/data/noaa-rov-clips next to the checkout.
# Environment: DIVE_SECONDS (default 90), DIVE_WIDTH x DIVE_HEIGHT at DIVE_FPS (320 x 180 at 10:
# every frame an analysis frame, so the emulated decode stays small), NOAA_CLIP.
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$(pwd)

ROOT=/var/tmp/dino-explorer-arm64
OUT=""
PREPARE_ONLY=0
REUSE_VENV=0
while [ $# -gt 0 ]; do
  case "$1" in
    --root) ROOT="${2:?--root needs a directory}"; shift 2 ;;
    --out) OUT="${2:?--out needs a directory}"; shift 2 ;;
    --prepare-only) PREPARE_ONLY=1; shift ;;
    --reuse-venv) REUSE_VENV=1; shift ;;
    -h|--help) sed -n '2,27p' "$0"; exit 0 ;;
    *) echo "check-arm64.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done
OUT=${OUT:-$ROOT/report}  # not ROOT/check: that is emptied at each run
# the signal tolerances are per column, each with its argument: scripts/compare_replays.py
NOAA_CLIP=${NOAA_CLIP:-$REPO/../shared/data/noaa-rov-clips/coral_trimmed.mp4}
DIVE_SECONDS=${DIVE_SECONDS:-90}
DIVE_WIDTH=${DIVE_WIDTH:-320}
DIVE_HEIGHT=${DIVE_HEIGHT:-180}
DIVE_FPS=${DIVE_FPS:-10}
PY_HOST=$REPO/.venv/bin/python
DINO_HOST=$REPO/.venv/bin/dino-explorer

[ "$(id -u)" -eq 0 ] || { echo "check-arm64.sh: needs root (debootstrap, chroot, mounts)" >&2; exit 1; }
for tool in debootstrap qemu-aarch64-static chroot; do
  command -v "$tool" >/dev/null || { echo "check-arm64.sh: $tool missing (apt-get install -y qemu-user-static debootstrap)" >&2; exit 1; }
done
stamp() { echo "[$(date -u +%H:%M:%S)] $*"; }

# ---------------------------------------------------------------- binfmt_misc
BINFMT=/proc/sys/fs/binfmt_misc
[ -e "$BINFMT/register" ] || mount -t binfmt_misc binfmt_misc "$BINFMT"
if [ ! -e "$BINFMT/qemu-aarch64" ]; then
  conf=/usr/lib/binfmt.d/qemu-aarch64.conf
  [ -f "$conf" ] || { echo "check-arm64.sh: $conf missing (qemu-user-static)" >&2; exit 1; }
  cat "$conf" > "$BINFMT/register"
fi

# ---------------------------------------------------------------- 1. root file system
if [ ! -e "$ROOT/.debootstrap-done" ]; then
  # the mirror apt already uses on this machine (deb822 or one-line sources)
  MIRROR=$(sed -n 's/^URIs: *\(http[^ ]*debian\/*\)$/\1/p' /etc/apt/sources.list.d/*.sources 2>/dev/null | head -1)
  MIRROR=${MIRROR:-$(awk '$1 == "deb" && $2 ~ /debian\/?$/ {print $2; exit}' /etc/apt/sources.list 2>/dev/null)}
  MIRROR=${MIRROR:-http://deb.debian.org/debian}
  stamp "debootstrap arm64 bookworm from $MIRROR into $ROOT"
  mkdir -p "$ROOT"
  debootstrap --arch=arm64 --variant=minbase \
    --include=python3,python3-venv,python3-pip,ca-certificates bookworm "$ROOT" "$MIRROR"
  touch "$ROOT/.debootstrap-done"
fi
cp /etc/ssl/certs/ca-certificates.crt "$ROOT/etc/ssl/certs/ca-certificates.crt"
cp /etc/resolv.conf "$ROOT/etc/resolv.conf"

mounted=()
cleanup() {
  for ((i = ${#mounted[@]} - 1; i >= 0; i--)); do umount -l "${mounted[$i]}" 2>/dev/null || true; done
}
trap cleanup EXIT
mountpoint -q "$ROOT/proc" || { mount -t proc proc "$ROOT/proc"; mounted+=("$ROOT/proc"); }
mountpoint -q "$ROOT/dev" || { mount --bind /dev "$ROOT/dev"; mounted+=("$ROOT/dev"); }
in_root() { chroot "$ROOT" /usr/bin/env -i HOME=/root PATH=/opt/venv/bin:/usr/bin:/bin \
  PIP_CERT=/etc/ssl/certs/ca-certificates.crt PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_RETRIES=10 \
  PIP_DEFAULT_TIMEOUT=180 LANG=C.UTF-8 "$@"; }
echo "arm64 root: $(in_root uname -m), $(in_root python3 --version)"

# ---------------------------------------------------------------- 2. the vehicle install
# The wheels come from PyPI, fetched by the host's pip for manylinux aarch64 / CPython 3.11 (native
# speed; the same files an arm64 pip picks), with this checkout's own wheel built on the host;
# the arm64 pip installs them offline (--no-index): under emulation it only unpacks.
WHEELS=$ROOT/wheels
mkdir -p "$WHEELS" && rm -f "$WHEELS"/dino_explorer-*.whl
stamp "host: this checkout's wheel"
"$PY_HOST" -m pip wheel -q --no-deps --no-build-isolation -w "$WHEELS" "$REPO"
whl=$(basename "$(ls "$WHEELS"/dino_explorer-*.whl)")  # expanded here: the chroot's /wheels is $WHEELS
stamp "host: the aarch64 wheels of its base dependencies from PyPI (those not in $WHEELS yet)"
plat=()
for tag in manylinux2014 manylinux_2_17 manylinux_2_26 manylinux_2_27 manylinux_2_28 manylinux_2_31 manylinux_2_34; do
  plat+=(--platform "${tag}_aarch64")
done
"$PY_HOST" -m pip download -q --only-binary=:all: --python-version 3.11 --implementation cp --abi cp311 \
  --abi abi3 --abi none "${plat[@]}" --platform any -d "$WHEELS" "$WHEELS/$whl"
if [ "$REUSE_VENV" -eq 0 ]; then
  rm -rf "$ROOT/opt/venv"  # measured from scratch: its size and the emulated install time
fi
[ -x "$ROOT/opt/venv/bin/python" ] || in_root python3 -m venv /opt/venv
stamp "arm64: pip install dino-explorer (the vehicle install: base dependencies) under emulation"
t0=$(date +%s)
# this checkout's wheel first (the code under test, and its requirements' list), then what the
# venv lacks of those (a reused venv: only what was added since)
in_root pip install --quiet --no-index --force-reinstall --no-deps "/wheels/$whl"
in_root pip install --quiet --no-index --find-links /wheels dino-explorer
stamp "installed in $(( $(date +%s) - t0 )) s"
in_root pip check
rm -rf "$ROOT/src" && mkdir -p "$ROOT/src/blueos"  # the extension's entry point and profile, for step 4
cp "$REPO"/blueos/entrypoint.sh "$REPO"/blueos/blueos.toml "$ROOT/src/blueos/"
in_root python - <<'EOF'
import importlib.metadata as md, sys
names = ["numpy", "opencv-python-headless", "onnxruntime", "av", "pymavlink", "pyserial", "tqdm", "dino-explorer"]
print("arm64 vehicle venv:", ", ".join(f"{n} {md.version(n)}" for n in names))
try:
    import torch  # noqa: F401
except ImportError:
    print("torch: not installed (as intended)")
else:
    sys.exit("torch is installed in the vehicle venv: the base install must not pull it")
EOF
echo "arm64 venv size: $(du -sm "$ROOT/opt/venv" | cut -f1) MB"
[ "$PREPARE_ONLY" -eq 1 ] && exit 0

# ---------------------------------------------------------------- 3. the same replays on both
mkdir -p "$OUT"
rm -rf "$ROOT/check" && mkdir -p "$ROOT/check"
# the defaults but a warm-up of 50 samples (5 s instead of 20 s), so that a short dive has triggers
printf '[extractor]\nwarmup = 50\n' > "$ROOT/check/check.toml"
stamp "rendering a ${DIVE_SECONDS} s simulated dive (${DIVE_WIDTH}x${DIVE_HEIGHT}, ${DIVE_FPS} FPS) and a 12 s one on the host"
"$DINO_HOST" sim world --minutes "$(awk "BEGIN {print $DIVE_SECONDS / 60}")" --seed 3 --width "$DIVE_WIDTH" \
  --height "$DIVE_HEIGHT" --fps "$DIVE_FPS" --out "$ROOT/check/dive" --no-progress >/dev/null
# the daemon step's file camera runs in real time: a short dive of its own
"$DINO_HOST" sim world --minutes 0.2 --seed 3 --width "$DIVE_WIDTH" --height "$DIVE_HEIGHT" \
  --fps "$DIVE_FPS" --out "$ROOT/check/short" --no-progress >/dev/null
cp "$NOAA_CLIP" "$ROOT/check/noaa.mp4"
pairs=()
for name in dive noaa; do
  video=/check/noaa.mp4
  [ "$name" = dive ] && video=/check/dive/dive.mp4
  stamp "replay $name on x86_64"
  "$DINO_HOST" replay "$ROOT$video" --config "$ROOT/check/check.toml" --out "$OUT/x86_64-$name" --no-progress
  stamp "replay $name on arm64 (emulated)"
  t0=$(date +%s)
  in_root dino-explorer replay "$video" --config /check/check.toml --out "/check/arm64-$name" --no-progress
  stamp "arm64 replay of $name took $(( $(date +%s) - t0 )) s (emulated)"
  rm -rf "$OUT/arm64-$name" && cp -r "$ROOT/check/arm64-$name" "$OUT/arm64-$name"
  pairs+=("$OUT/x86_64-$name" "$OUT/arm64-$name")
done
compare_rc=0
"$PY_HOST" "$REPO/scripts/compare_replays.py" "${pairs[@]}" | tee "$OUT/compare.txt" \
  || compare_rc=1  # pipefail: the comparison's status

# ---------------------------------------------------------------- 4. the daemon on arm64
# blueos/entrypoint.sh inside the arm64 root (MAV_SYSTEM_ID=3, the BlueOS profile with a file
# camera) against a router peer on the host's loopback (tcpin, what BlueOS's 127.0.0.1:5777 is)
stamp "daemon on arm64 (the extension's entry point) against a MAVLink router peer on the host"
PORT=$("$PY_HOST" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
"$PY_HOST" "$REPO/scripts/router_peer.py" "$PORT" 3 600 > "$OUT/daemon-peer.txt" 2>&1 &
peer_pid=$!
daemon_rc=0
in_root /usr/bin/env MAV_SYSTEM_ID=3 DINO_BLUEOS_DATA=/check/data DINO_BLUEOS_PROFILE=/src/blueos/blueos.toml \
  DINO_EXPLORER_MAVLINK_CONNECTION="tcp:127.0.0.1:$PORT" DINO_EXPLORER_CAMERA_SOURCE=/check/short/dive.mp4 \
  DINO_EXPLORER_CAMERA_REALTIME=true DINO_EXPLORER_UPLINK_HOST=127.0.0.1 DINO_EXPLORER_CLIPS_HTTP_PORT=0 \
  DINO_EXPLORER_LOGGING_STATUS_INTERVAL_S=10 \
  sh /src/blueos/entrypoint.sh > "$OUT/daemon-arm64.log" 2>&1 || daemon_rc=$?
peer_rc=0
wait "$peer_pid" || peer_rc=$?
tail -n 5 "$OUT/daemon-arm64.log"
cat "$OUT/daemon-peer.txt"
echo "arm64 daemon: exit status $daemon_rc, router peer check $([ $peer_rc -eq 0 ] && echo passed || echo FAILED)" \
  | tee -a "$OUT/compare.txt"
stamp "done; report in $OUT/compare.txt"
[ "$compare_rc" -eq 0 ] && [ "$daemon_rc" -eq 0 ] && [ "$peer_rc" -eq 0 ]
