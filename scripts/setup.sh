#!/usr/bin/env bash
# pickcell set-up for a fresh Debian 12 machine (run as root, or with sudo).
# Idempotent: a second run installs nothing new and exits quickly.
# Every system package and fetched library the project needs is named here;
# nothing is installed by hand.
set -euo pipefail
cd "$(dirname "$0")/.."

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi

# Debian packages, grouped by the part of pickcell that needs them.
PKGS=(
  # build of the opencv crate (bindings generated with libclang)
  clang libclang-dev pkg-config
  # fonts for the text in PNG plots
  fonts-dejavu-core
  # vision: OpenCV 4.6 and its sample data used by the tests (box.png, left*.jpg)
  libopencv-dev opencv-doc
  # vision bench baseline (the same OpenCV from Python)
  python3-opencv python3-numpy
  # firmware: AVR toolchain, simavr emulator for the in-the-loop tests
  gcc-avr avr-libc binutils-avr simavr libsimavr-dev libelf-dev
  # U-Net training (CPU-only PyTorch from Debian)
  python3-torch python3-pip python3-venv
  # the console's browser test (tests/console.rs): headless Chromium and
  # its WebDriver
  chromium chromium-driver
)

missing=()
for p in "${PKGS[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]}"
  $SUDO apt-get update -q
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
else
  echo "setup: Debian packages present"
fi

# ONNX Runtime shared library for the `ort` crate (load-dynamic), taken from
# the onnxruntime wheel on PyPI, into an ignored folder (third_party/).
if [ -x scripts/fetch-onnxruntime.sh ]; then
  scripts/fetch-onnxruntime.sh
fi

# Python's mcap package, the second reader of the recorder's test.
scripts/fetch-python-mcap.sh

# Table surfaces for training the U-Net: photographs and textures from
# Debian packages, into third_party/backgrounds (training/README.md). Only
# training needs them, so a failed fetch warns instead of stopping the rest.
scripts/fetch-backgrounds.sh || echo "setup: warning: scripts/fetch-backgrounds.sh failed; training/README.md needs its pictures"
echo "setup: done"
