#!/usr/bin/env bash
# A U-Net model on labelled sets, the network alone and with the refinement,
# one line each (scripts/eval_summary.py).
# Usage: scripts/judge-unet.sh MODEL.onnx META.toml DATASET_DIR...
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -ge 3 ] || { echo "usage: scripts/judge-unet.sh MODEL.onnx META.toml DATASET_DIR..." >&2; exit 2; }
MODEL="$1" META="$2"
shift 2
for ds in "$@"; do
  echo "== ${ds}"
  for mode in network refined; do
    flag=()
    [ "${mode}" = refined ] && flag=(--refine)
    # eval's own one-line error, not a JSON traceback, when it fails
    out="$(target/release/pickcell eval --dataset "${ds}" --localizer unet --model "${MODEL}" --meta "${META}" "${flag[@]}" --json)"
    printf '  %-8s %s\n' "${mode}:" "$(python3 scripts/eval_summary.py <<< "${out}")"
  done
done
