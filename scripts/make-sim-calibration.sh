#!/usr/bin/env bash
# Make the shipped calibration files and SIFT snapshots of the simulated cell,
# with the same commands a user runs on a real cell (docs/vision.md):
#   calibration/camera.toml  from 15 rendered chessboard views (9x6, 25 mm)
#   calibration/table.toml   from a 9x6 board (20 mm) lying on the table at (7, 15) cm
#   models/sift/<class>.png  one top-view snapshot per class of config/cell.toml
# The simulated camera is the default one (--camera-seed 1).
set -euo pipefail
cd "$(dirname "$0")/.."
PICKCELL=${PICKCELL:-target/release/pickcell}
[ -x "$PICKCELL" ] || cargo build --release --quiet
work=target/sim-calibration
rm -rf "$work"
mkdir -p "$work"
"$PICKCELL" sim-camera boards --board 9x6 --square-mm 25 --count 15 --seed 1 --out "$work/boards"
"$PICKCELL" calibrate camera --images "$work/boards/*.png" --board 9x6 --square-mm 25 --out calibration/camera.toml --force
"$PICKCELL" sim-camera table-board --board 9x6 --square-mm 20 --origin-cm 7,15 --seed 1 --out "$work/table.png"
"$PICKCELL" calibrate table --image "$work/table.png" --board 9x6 --square-mm 20 --origin-cm 7,15 \
  --camera calibration/camera.toml --out calibration/table.toml --force
"$PICKCELL" sift-model --all --out models/sift
