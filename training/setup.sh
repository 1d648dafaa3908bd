#!/usr/bin/env bash
# Python environment for training the U-Net and for the Python bench baseline.
# PyTorch comes from Debian (python3-torch 1.13, CPU-only; installed by
# scripts/setup.sh); the venv sees it through --system-site-packages and adds
# the ONNX tools from PyPI. Idempotent. Usage: training/setup.sh [VENV_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
VENV="${1:-training/.venv}"
SYS_PY="/usr/bin/python3"   # Debian's Python: the one python3-torch is built for

if [ ! -x "${VENV}/bin/python" ]; then
  echo "training/setup: creating ${VENV} (with Debian's site packages for torch)"
  "${SYS_PY}" -m venv --system-site-packages "${VENV}"
fi
if "${VENV}/bin/python" -c "import torch, numpy, cv2, onnx, onnxruntime; assert onnxruntime.__version__ == '1.31.1'" 2>/dev/null; then
  echo "training/setup: torch, numpy, onnx, onnxruntime present"
else
  # --no-deps: newer onnx pulls ml_dtypes and numpy 2, which break Debian's
  # torch and cv2 (built against numpy 1.24); onnx 1.16 works with numpy 1.24.
  "${VENV}/bin/pip" install --quiet --no-deps "onnx==1.16.2" "onnxruntime==1.31.1" \
    "protobuf>=4.25,<8" "flatbuffers>=23" "packaging>=23" "typing_extensions>=4.7" \
    "ml_dtypes==0.4.1"
fi
"${VENV}/bin/python" -c "import torch, numpy, onnx, onnxruntime; print('training/setup: torch', torch.__version__, 'numpy', numpy.__version__, 'onnx', onnx.__version__, 'onnxruntime', onnxruntime.__version__)"
