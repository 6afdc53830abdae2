#!/bin/sh
# The BlueOS extension's entry point: the daemon with the BlueOS profile.
#   config: $DINO_BLUEOS_DATA/config.toml when it exists (the user's copy, on the bind mount
#           /usr/blueos/extensions/dino-explorer), else the profile blueos/blueos.toml;
#   state:  $DINO_BLUEOS_DATA/state (event log, clips, SDP);
#   system id: MAV_SYSTEM_ID (Kraken passes it into every extension container) when set.
# Extra arguments go to `dino-explorer run`. Runs outside a container too (tests/test_blueos.py).
set -eu
DATA=${DINO_BLUEOS_DATA:-/data}
PROFILE=${DINO_BLUEOS_PROFILE:-/app/blueos/blueos.toml}
CONFIG=$PROFILE
if [ -f "$DATA/config.toml" ]; then
  CONFIG=$DATA/config.toml
fi
mkdir -p "$DATA/state"
export DINO_EXPLORER_STATE_DIR="${DINO_EXPLORER_STATE_DIR:-$DATA/state}"
# the config loader checks it (an integer in [0, 255]) and names the variable when it is not
if [ -n "${MAV_SYSTEM_ID:-}" ] && [ -z "${DINO_EXPLORER_MAVLINK_SYSTEM_ID:-}" ]; then
  export DINO_EXPLORER_MAVLINK_SYSTEM_ID="$MAV_SYSTEM_ID"
fi
echo "dino-explorer extension: config $CONFIG, state $DINO_EXPLORER_STATE_DIR, system id ${DINO_EXPLORER_MAVLINK_SYSTEM_ID:-from the autopilot}"
exec dino-explorer run --config "$CONFIG" "$@"
