#!/usr/bin/env bash
# Run the extension's image (blueos/build-local.sh) as BlueOS would, with podman on this machine:
# host networking, the data folder bound at /data, MAV_SYSTEM_ID=7, MAVLink to a router peer on
# the host's loopback (scripts/router_peer.py) and a file camera (a 12 s simulated dive, in real
# time). Passes when the daemon exits 0 at the end of the file, the peer heard 7/192, 7/105 and
# NAMED_VALUE_FLOATs, and the event log (events.jsonl) is in the data folder.
#
# usage: blueos/run-local.sh IMAGE [--out DIR]
# On this machine: runc, not crun (crun refuses its hybrid cgroups: a cgroup2 mount with the
# hugetlb controller beside the v1 hierarchies), and explicit ulimits: podman 4.3's rootful
# defaults, RLIMIT_NOFILE 1048576 and RLIMIT_NPROC 32768 (`--ulimit host` gives the same, `podman
# container inspect`), cannot be set here -- "setrlimit `RLIMIT_NOFILE`: Operation not permitted"
# (nofile above this machine's hard limit of 20000, which only CAP_SYS_RESOURCE may exceed, and
# this sandbox's capability set lacks it), then the same for RLIMIT_NPROC; 16384 for both passes.
set -euo pipefail
cd "$(dirname "$0")/.."
IMAGE=${1:?usage: blueos/run-local.sh IMAGE [--out DIR]}
OUT=/var/tmp/blueos-run-$(echo "$IMAGE" | sed 's/.*://')
[ "${2:-}" = --out ] && OUT=${3:?--out needs a directory}
PY=.venv/bin/python
stamp() { echo "[$(date -u +%H:%M:%S)] $*"; }
rm -rf "$OUT" && mkdir -p "$OUT/data" "$OUT/clip"
.venv/bin/dino-explorer sim world --minutes 0.2 --seed 3 --width 320 --height 180 --fps 10 \
  --out "$OUT/clip" --no-progress >/dev/null
PORT=$("$PY" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
"$PY" scripts/router_peer.py "$PORT" 7 900 > "$OUT/peer.txt" 2>&1 &
peer_pid=$!
stamp "podman run $IMAGE (router peer on 127.0.0.1:$PORT)"
# an image of another architecture runs under QEMU user emulation: there onnxruntime's cpuinfo
# segfaults on import when it sees this host's CPUs in /sys (blueos/Dockerfile); an empty
# /sys/devices/system/cpu makes it fall back, as it does in a chroot without /sys
emulated=()
arch=$(podman image inspect "$IMAGE" --format '{{.Architecture}}')
host=$(uname -m | sed 's/x86_64/amd64/; s/aarch64/arm64/')
if [ "$arch" != "$host" ]; then
  mkdir -p "$OUT/no-cpus"
  emulated=(-v "$OUT/no-cpus:/sys/devices/system/cpu:ro")
  stamp "image for $arch on $host: emulated (QEMU user mode, binfmt_misc)"
fi
rc=0
podman --runtime runc run --rm --network host --ulimit nofile=16384:16384 --ulimit nproc=16384:16384 \
  "${emulated[@]}" -v "$OUT/data:/data" -v "$OUT/clip:/clip:ro" -e MAV_SYSTEM_ID=7 \
  -e DINO_EXPLORER_MAVLINK_CONNECTION="tcp:127.0.0.1:$PORT" -e DINO_EXPLORER_CAMERA_SOURCE=/clip/dive.mp4 \
  -e DINO_EXPLORER_CAMERA_REALTIME=true -e DINO_EXPLORER_UPLINK_HOST=127.0.0.1 \
  -e DINO_EXPLORER_CLIPS_HTTP_PORT=0 "$IMAGE" > "$OUT/daemon.log" 2>&1 || rc=$?
[ "$rc" -eq 0 ] || kill "$peer_pid" 2>/dev/null || true  # no daemon came: do not wait for it
peer_rc=0
wait "$peer_pid" || peer_rc=$?
grep -v cpuinfo "$OUT/daemon.log" | tail -n 4 || true
cat "$OUT/peer.txt"
ls "$OUT/data/state" || true
stamp "container exit status $rc, router peer check $([ $peer_rc -eq 0 ] && echo passed || echo FAILED)"
[ "$rc" -eq 0 ] && [ "$peer_rc" -eq 0 ] && [ -e "$OUT/data/state/events.jsonl" ]
