#!/usr/bin/env bash
# The U-Net localization bench: the whole per-frame work (preprocessing,
# inference, decoding) of pickcell (Rust + ort) and of the Python baseline
# (onnxruntime + numpy decoding) on the same frames, the same model and the
# same thread count, in one run; prints both medians and the ratio.
# With a fifth argument `refine`, both sides time the cell's path instead:
# the full camera frames (a dataset made with --keep-frames) and the
# refinement of every detection (docs/unet.md, "Refinement").
# Usage: scripts/bench-unet.sh DATASET_DIR [MODEL] [FRAMES] [THREADS] [refine]
set -euo pipefail
cd "$(dirname "$0")/.."
DATASET="${1:?usage: scripts/bench-unet.sh DATASET_DIR [MODEL] [FRAMES] [THREADS]}"
MODEL="${2:-models/unet.onnx}"
FRAMES="${3:-200}"
THREADS="${4:-2}"
REFINE=()
PY_REFINE=()
case "${5:-}" in
  "") ;;
  refine)
    # the Python side takes the config's erosion (docs/unet.md, "Refinement")
    ERODE="$(sed -n 's/^refine_erode_px = \([0-9]*\).*/\1/p' config/cell.toml)"
    REFINE=(--refine) PY_REFINE=(--refine --erode "${ERODE:-1}") ;;
  *) echo "bench-unet: fifth argument must be \`refine\` or nothing, got \`$5\`" >&2; exit 2 ;;
esac
PY="${PYTHON:-training/.venv/bin/python}"
[ -x "${PY}" ] || { echo "bench-unet: ${PY} missing; run training/setup.sh" >&2; exit 1; }
cargo build --release --quiet
CFG="$(mktemp --suffix=.toml)"
trap 'rm -f "${CFG}"' EXIT
# the copy lives elsewhere: its relative paths are made absolute (they are
# taken from the config file's folder)
sed -e "s/^unet_threads = .*/unet_threads = ${THREADS}/" -e "s|= \"\\.\\./|= \"${PWD}/|" config/cell.toml > "${CFG}"
RUST_JSON="$(target/release/pickcell --config "${CFG}" bench-unet --dataset "${DATASET}" --model "${MODEL}" --frames "${FRAMES}" "${REFINE[@]}" --json)"
PY_JSON="$("${PY}" scripts/bench_unet.py --dataset "${DATASET}" --model "${MODEL}" --frames "${FRAMES}" --threads "${THREADS}" "${PY_REFINE[@]}" --json)"
"${PY}" - "${RUST_JSON}" "${PY_JSON}" <<'PYEOF'
import json, sys
r, p = json.loads(sys.argv[1]), json.loads(sys.argv[2])
for name, d in (("rust ort", r), ("python onnxruntime+numpy", p)):
    print(f"{name:26s} median {d['median_ms']:7.2f} ms/frame ({d['fps']:6.1f} fps)  "
          f"preprocess {d['median_preprocess_ms']:.2f}  inference {d['median_inference_ms']:.2f}  "
          f"decode {d['median_decode_ms']:.2f}  refine {d['median_refine_ms']:.2f} ms  ({d['frames']} frames, {d['threads']} threads)")
print(f"python / rust time ratio: {p['median_ms'] / r['median_ms']:.2f}")
PYEOF
