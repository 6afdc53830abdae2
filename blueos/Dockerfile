# The DINO-Explorer companion daemon as a BlueOS extension (docs/blueos.md).
#
# Build (multi-arch; from the repository root, the build context):
#   docker buildx build --platform linux/arm64,linux/amd64 -f blueos/Dockerfile \
#     --build-arg PROJECT_URL=https://github.com/OWNER/REPO \
#     --build-arg MAINTAINER_NAME="..." --build-arg MAINTAINER_EMAIL=... \
#     -t OWNER/blueos-dino-explorer:0.1.0 --push .
# The three build arguments name the published project (the readme and links labels point into
# it, BlueOS shows the maintainer); the build stops when one is missing.
# Base: Debian 12 (bookworm) slim with Python 3.11, an official multi-arch image (amd64, arm64).
# The vehicle install has no torch (numpy, OpenCV, onnxruntime, PyAV, pymavlink: PyPI wheels for
# both architectures) and fetches nothing at run time: the default encoder and motion need no
# weights; ONNX files go into the bind mount and [models] names them.
# BASE: the official image; blueos/build-local.sh passes one made here (no registry reachable)
ARG BASE=python:3.11-slim-bookworm
FROM ${BASE}

ARG VERSION=0.1.0
ARG PROJECT_URL
ARG MAINTAINER_NAME
ARG MAINTAINER_EMAIL
RUN test -n "$PROJECT_URL" && test -n "$MAINTAINER_NAME" && test -n "$MAINTAINER_EMAIL" \
    || { echo "build args PROJECT_URL, MAINTAINER_NAME and MAINTAINER_EMAIL are required" >&2; exit 1; }

# PIP_OPTIONS: extra pip arguments, e.g. "--no-index --find-links /wheels" for an offline build
# from a folder of wheels mounted there (blueos/build-local.sh)
ARG PIP_OPTIONS=""
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
COPY . /src
# The check: no torch in the image at all. Not an import of the daemon here: under QEMU user
# emulation (an arm64 build on an x86_64 machine, as buildx does it) onnxruntime's cpuinfo reads
# the build host's /sys next to an emulated CPU and segfaults (reproduced with podman/buildah; a
# real arm64 machine is consistent); the daemon's imports are checked by running the image
# (blueos/run-local.sh) and in the test suite (tests/test_gru_numpy.py, no torch imported).
RUN python3 -m pip install ${PIP_OPTIONS} /src \
    && mkdir -p /app && cp -r /src/blueos /app/blueos && rm -rf /src \
    && python3 -c "import importlib.util, sys; sys.exit(importlib.util.find_spec('torch') is not None)"

# The bind mount (permissions below): the user's config.toml (optional) and the state directory
# (event log, clips, SDP), kept across updates of the extension.
VOLUME /data
ENTRYPOINT ["/app/blueos/entrypoint.sh"]

# ---------------------------------------------------------------- what BlueOS reads
# Kraken (core/services/kraken/extension/extension.py, _metadata_from_labels) and the extensions
# repository's consolidation (blueos_repository/extension/extension.py) read these labels; the
# JSON ones must be strict JSON (Kraken parses permissions with json.loads).
LABEL version="${VERSION}"
LABEL type="tool"
LABEL requirements="core >= 1.1"
# A Docker Engine ContainerCreate payload. Host networking: the daemon reaches BlueOS's router
# (127.0.0.1:5777) and MCM's RTSP (127.0.0.1:8554), the topside's UDP video port, and BlueOS's
# helper finds its web page (0.0.0.0:8090). 2 of a Raspberry Pi 4's 4 cores and 1 GiB: the
# autopilot (ArduSub on the Navigator runs on the Pi) and MCM keep the rest.
LABEL permissions='{\
  "HostConfig": {\
    "NetworkMode": "host",\
    "Binds": ["/usr/blueos/extensions/dino-explorer:/data"],\
    "CpuPeriod": 100000,\
    "CpuQuota": 200000,\
    "Memory": 1073741824,\
    "RestartPolicy": {"Name": "unless-stopped"}\
  }\
}'
# (double-quoted where a build argument goes in: Docker expands none inside single quotes)
LABEL authors="[{\"name\": \"${MAINTAINER_NAME}\", \"email\": \"${MAINTAINER_EMAIL}\"}]"
LABEL company="{\"name\": \"DINO-Explorer companion\", \"about\": \"Semantic surprise detection for underwater exploration: MAVLink event triggers and a throttled video uplink\", \"email\": \"${MAINTAINER_EMAIL}\"}"
LABEL readme="${PROJECT_URL}/raw/{tag}/blueos/README.md"
LABEL links="{\"website\": \"${PROJECT_URL}\", \"support\": \"${PROJECT_URL}/issues\", \"docs\": \"${PROJECT_URL}/blob/main/docs/blueos.md\"}"
LABEL tags='["rov", "camera", "video", "computer-vision", "machine-learning", "exploration", "mavlink", "science"]'
