#!/usr/bin/env bash
# The U-Net's peak threshold swept from 0.4 to 0.8 on labelled sets (the
# network alone): writes MODEL_DIR/unet-tT.toml beside MODEL_DIR/unet.toml
# and prints one line per threshold and set (scripts/eval_summary.py).
# Usage: scripts/sweep-threshold.sh MODEL_DIR DATASET_DIR...
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -ge 2 ] || { echo "usage: scripts/sweep-threshold.sh MODEL_DIR DATASET_DIR..." >&2; exit 2; }
DIR="$1"
shift
[ -f "${DIR}/unet.toml" ] || { echo "sweep-threshold: ${DIR}/unet.toml: no such file" >&2; exit 1; }
for t in 0.4 0.5 0.6 0.7 0.8; do
  sed -e "s/^peak_threshold = .*/peak_threshold = ${t}/" -e 's/^onnx = .*/onnx = "unet.onnx"/' \
    "${DIR}/unet.toml" > "${DIR}/unet-t${t}.toml"
  for ds in "$@"; do
    # eval's own one-line error, not a JSON traceback, when it fails
    out="$(target/release/pickcell eval --dataset "${ds}" --localizer unet --model "${DIR}/unet.onnx" \
      --meta "${DIR}/unet-t${t}.toml" --json)"
    printf 'threshold %s %s: %s\n' "${t}" "${ds}" "$(python3 scripts/eval_summary.py <<< "${out}" | cut -c1-110)"
  done
done
