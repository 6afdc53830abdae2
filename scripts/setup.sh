#!/usr/bin/env bash
# One command from a fresh Debian/Ubuntu machine with Python 3.11 to a running demo:
#   1. system packages (apt, with sudo when not root): ffmpeg, systemd, libsystemd-dev, pkg-config,
#      gcc (systemd-python builds from source), GStreamer's RTP/H.264 receive plugins (a test peer),
#      chromium (the operator page's headless browser tests)
#      and, when this Python lacks them, its venv/headers;
#   2. .venv (python3.11) and torch (--torch): the pinned pair torch 2.14.1 + torchvision 0.29.1
#      (the `raft` extra: RAFT export; ~5.5 GB, a CUDA build) or the CPU wheel torch 2.13.0 (~0.8 GB,
#      RAFT's export and its tests are then skipped, with the reason; the vehicle needs no torch);
#   3. this project with every extra in pyproject.toml but [tool.dino-explorer] setup-skips
#      (pip install -e), the [tool.dino-explorer] no-deps packages with --no-deps;
#   4. `python -m pip check` (fatal; only the dependencies a no-deps package declares may be absent);
#   5. the loopback demo (`dino-explorer demo`, a 90 s synthetic dive).
# Re-running it is safe: apt and pip skip what is there, the venv (and its torch) is reused.
#
# usage: scripts/setup.sh [--torch auto|pair|cpu] [--demo-seconds N] [--no-view] [--no-demo]
#   --torch auto      (default) the pair when the venv's disk has PAIR_FREE_GIB free, else the CPU
#                     wheel; an existing venv keeps the torch it has
#   --torch pair|cpu  that one (replacing what the venv has)
#   --demo-seconds N  length of the demo dive (default 90; CI uses a short one)
#   --no-view         no live ground-station view (for logs without a terminal)
#   --no-demo         install only
set -euo pipefail
cd "$(dirname "$0")/.."

DEMO_SECONDS=90
DEMO=1
TORCH=auto
PAIR_FREE_GIB=10  # the pair's ~5.5 GB, the rest of the venv (~2 GB), pip's unpacking room
VIEW=()
while [ $# -gt 0 ]; do
  case "$1" in
    --torch) TORCH="${2:?--torch needs auto, pair or cpu}"; shift 2
      case "$TORCH" in auto|pair|cpu) ;; *) echo "setup.sh: --torch $TORCH: use auto, pair or cpu" >&2; exit 2 ;; esac ;;
    --demo-seconds) DEMO_SECONDS="${2:?--demo-seconds needs a number}"; shift 2 ;;
    --no-view) VIEW=(--no-view); shift ;;
    --no-demo) DEMO=0; shift ;;
    -h|--help) sed -n '2,23p' "$0"; exit 0 ;;
    *) echo "setup.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done

PY=python3.11
SUDO=()
if [ "$(id -u)" -ne 0 ]; then
  command -v sudo >/dev/null || { echo "setup.sh: run as root or install sudo (apt packages are needed)" >&2; exit 1; }
  SUDO=(sudo)
fi

# ---------------------------------------------------------------- 1. system packages
if command -v apt-get >/dev/null 2>&1; then
  pkgs=(ffmpeg systemd libsystemd-dev pkg-config gcc)
  # QGroundControl's RTP/H.264 receive chain (rtph264depay ! h264parse ! avdec_h264): a test peer of the uplink
  pkgs+=(gstreamer1.0-tools gstreamer1.0-plugins-good gstreamer1.0-plugins-bad gstreamer1.0-libav)
  # headless Chromium: the real-browser test peer of the operator page (Playwright drives it, downloads no
  # browser) and of `dino-explorer archive`'s static review page
  pkgs+=(chromium)
  if ! command -v "$PY" >/dev/null 2>&1; then
    pkgs+=(python3.11 python3.11-venv python3.11-dev)
  else
    "$PY" -c 'import ensurepip' 2>/dev/null || pkgs+=(python3.11-venv)
    "$PY" -c 'import os, sys, sysconfig; sys.exit(not os.path.isfile(os.path.join(sysconfig.get_paths()["include"], "Python.h")))' \
      || pkgs+=(python3.11-dev)
  fi
  echo "setup.sh: apt-get install ${pkgs[*]}"
  "${SUDO[@]}" env DEBIAN_FRONTEND=noninteractive apt-get update -qq
  "${SUDO[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${pkgs[@]}" >/dev/null
else
  for tool in ffmpeg pkg-config gcc "$PY"; do
    command -v "$tool" >/dev/null || { echo "setup.sh: no apt-get here; install $tool (and libsystemd's headers) first" >&2; exit 1; }
  done
fi
command -v "$PY" >/dev/null || { echo "setup.sh: $PY is still missing (Debian 12 has it; Ubuntu 22.04: deadsnakes)" >&2; exit 1; }

# ---------------------------------------------------------------- 2. venv and packages
[ -x .venv/bin/python ] || "$PY" -m venv .venv
. .venv/bin/activate
# from pyproject.toml: the extras to install, the no-deps packages, the `raft` extra's torch pair
{ read -r EXTRAS; read -r NODEPS; read -r PAIR; } < <(python - <<'EOF'
import tomllib
with open("pyproject.toml", "rb") as f:
    data = tomllib.load(f)
own = data.get("tool", {}).get("dino-explorer", {})
skips = set(own.get("setup-skips", []))
optional = data["project"].get("optional-dependencies", {})
print(",".join(e for e in optional if e not in skips) or "-")
print(" ".join(own.get("no-deps", [])) or "-")
print(" ".join(optional["raft"]))
EOF
)
# torch first: the `raft` extra's pair, or the CPU wheel (no torch at all would make pip pick a CUDA build)
have_torch=$(python -c 'import importlib.metadata as m; print(m.version("torch"))' 2>/dev/null || true)
if [ "$TORCH" = auto ]; then
  if [ -n "$have_torch" ]; then
    TORCH=keep
  else
    free_gib=$(df -Pk . | awk 'NR == 2 {print int($4 / 1048576)}')
    if [ "$free_gib" -ge "$PAIR_FREE_GIB" ]; then
      TORCH=pair
    else
      TORCH=cpu
      echo "setup.sh: ${free_gib} GiB free here, the torch + torchvision pair needs ${PAIR_FREE_GIB}: installing the CPU" \
        "wheel torch 2.13.0 without torchvision (RAFT's export and its tests are skipped; --torch pair forces it)"
    fi
  fi
fi
case "$TORCH" in
  pair) echo "setup.sh: pip install $PAIR (the raft extra)"
        # shellcheck disable=SC2086  # a list of requirement specifiers
        python -m pip install -q $PAIR ;;
  cpu)  echo "setup.sh: pip install torch==2.13.0 (CPU wheel)"
        python -m pip uninstall -q -y torchvision 2>/dev/null || true
        python -m pip install -q torch==2.13.0 ;;
  keep) echo "setup.sh: keeping the venv's torch $have_torch (--torch pair|cpu changes it)" ;;
esac
if python -c 'import torchvision' 2>/dev/null; then EXTRAS="$EXTRAS,raft"; fi  # pip check then covers the pair
echo "setup.sh: pip install -e '.[$EXTRAS]'"
python -m pip install -q -e ".[$EXTRAS]"
if [ "$NODEPS" != "-" ]; then
  echo "setup.sh: pip install --no-deps $NODEPS"
  # shellcheck disable=SC2086  # a list of requirement specifiers
  python -m pip install -q --no-deps $NODEPS
fi

# ---------------------------------------------------------------- 3. consistency (fatal)
python - "$NODEPS" <<'EOF'
"""`pip check`, fatal; a --no-deps package may only lack the dependencies it declares."""
import re
import subprocess
import sys

nodeps = {re.split(r"[<>=!~ \[]", s, maxsplit=1)[0].lower().replace("_", "-")
          for s in sys.argv[1].split() if s != "-"}
out = subprocess.run([sys.executable, "-m", "pip", "check"], capture_output=True, text=True)
bad = []
for line in out.stdout.splitlines() + out.stderr.splitlines():
    m = re.match(r"(\S+) \S+ requires (\S+), which is not installed\.", line)
    if m and m.group(1).lower().replace("_", "-") in nodeps:
        continue
    if line.strip() and line.strip() != "No broken requirements found.":
        bad.append(line)
if bad or (out.returncode and not nodeps):
    print("setup.sh: pip check failed:\n  " + "\n  ".join(bad or [out.stdout]), file=sys.stderr)
    sys.exit(1)
print("setup.sh: pip check ok")
EOF
dino-explorer --help >/dev/null

# ---------------------------------------------------------------- 4. the demo
if [ "$DEMO" -eq 1 ]; then
  echo "setup.sh: dino-explorer demo --seconds $DEMO_SECONDS ${VIEW[*]}  (synthetic dive on loopback)"
  dino-explorer demo --seconds "$DEMO_SECONDS" --out demo_out "${VIEW[@]}"
fi
echo "setup.sh: done. Tests: .venv/bin/python -m pytest -q"
