#!/usr/bin/env bash
# The operator's real commands, rehearsed end to end in separate processes
# (issue 16): the simulated device serves the twin on a pty and its camera
# over HTTP like a cell's IP camera; `calibrate motors` and `pick` talk to
# them as to a real cell. The arm is put at home once: the twin starts
# there, and after the calibration a fresh twin of the same seed (a fresh
# battery) stands in for the operator putting the arm back at home.
#   SEED=1 CYCLES=50 SPEED=20 FRAME=frame.jpg scripts/rehearse-pick.sh
set -euo pipefail
cd "$(dirname "$0")/.."
SEED=${SEED:-1}
CYCLES=${CYCLES:-50}
SPEED=${SPEED:-20}
FRAME=${FRAME:-frame.jpg}
ADDR=${ADDR:-127.0.0.1:8090}
PICKCELL=${PICKCELL:-target/release/pickcell}
[ -x "$PICKCELL" ] || cargo build --release --quiet
out=$(mktemp -d)
dev=""
start_device() {
    "$PICKCELL" sim-device --seed "$SEED" --speed "$SPEED" --link "$out/arm" --camera-stream "$ADDR" >"$out/device.log" 2>&1 &
    dev=$!
    for _ in $(seq 50); do [ -e "$out/arm" ] && grep -q frame "$out/device.log" && return; sleep 0.1; done
    echo "sim-device did not start: $(cat "$out/device.log")" >&2
    exit 1
}
stop_device() { kill "$dev" 2>/dev/null || true; wait "$dev" 2>/dev/null || true; }
trap 'stop_device; rm -rf "$out"' EXIT
start_device
"$PICKCELL" calibrate motors --port "$out/arm" --camera "http://$ADDR/$FRAME" --home-confirmed --out "$out/motors.toml" --json >/dev/null
stop_device
start_device
"$PICKCELL" pick --port "$out/arm" --camera "http://$ADDR/$FRAME" --motors "$out/motors.toml" --cycles "$CYCLES" --home-confirmed | tee "$out/pick.log"
n=$(grep -c ': success' "$out/pick.log" || true)
echo "rehearsal, seed $SEED, $FRAME: $n of $CYCLES cycles succeeded"
