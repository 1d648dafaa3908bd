#!/usr/bin/env python3
"""Int8 quantization of the U-Net with ONNX Runtime's static quantization
(QDQ format, per-channel weights, activations calibrated on dataset images).

Writes `<out>.onnx` and copies the model description to `<out>.toml`, so the
quantized model runs in `pickcell eval` / `bench-unet` unchanged; whether it
holds the accuracy is for `pickcell eval` to say (see training/README.md).

Usage: training/quantize.py --model models/unet.onnx --data DIR --out /tmp/unet-int8.onnx [--frames 64]
"""

import argparse
import json
import os
import shutil
import tempfile
import tomllib

import cv2
import numpy as np
from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
from onnxruntime.quantization.shape_inference import quant_pre_process


class Frames(CalibrationDataReader):
    def __init__(self, data, meta, n):
        with open(os.path.join(data, "dataset.json")) as f:
            index = json.load(f)
        mean = np.asarray(meta["normalization"]["mean"], np.float32)
        std = np.asarray(meta["normalization"]["std"], np.float32)
        self.items = []
        for e in index["frames"][:n]:
            rgb = cv2.cvtColor(cv2.imread(os.path.join(data, e["image"])), cv2.COLOR_BGR2RGB)
            x = (rgb.astype(np.float32) / 255.0 - mean) / std
            self.items.append({meta["model"]["input_name"]: x.transpose(2, 0, 1)[None].copy()})
        self.i = 0

    def get_next(self):
        if self.i >= len(self.items):
            return None
        self.i += 1
        return self.items[self.i - 1]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="models/unet.onnx")
    ap.add_argument("--data", required=True, help="calibration images (a training dataset)")
    ap.add_argument("--out", required=True)
    ap.add_argument("--frames", type=int, default=64)
    args = ap.parse_args()
    args.model, args.data, args.out = (os.path.abspath(p) for p in (args.model, args.data, args.out))
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    # ONNX Runtime's quantizer leaves temporary files in the working folder
    work = tempfile.mkdtemp(prefix="unet-quant-")
    os.chdir(work)
    meta_path = os.path.splitext(args.model)[0] + ".toml"
    with open(meta_path, "rb") as f:
        meta = tomllib.load(f)
    pre = args.out + ".pre.onnx"
    quant_pre_process(args.model, pre, skip_symbolic_shape=True)
    quantize_static(
        pre,
        args.out,
        Frames(args.data, meta, args.frames),
        quant_format=QuantFormat.QDQ,
        per_channel=True,
        activation_type=QuantType.QUInt8,
        weight_type=QuantType.QInt8,
    )
    os.remove(pre)
    shutil.copy(meta_path, os.path.splitext(args.out)[0] + ".toml")
    shutil.rmtree(work, ignore_errors=True)
    print(f"quantize: wrote {args.out} ({os.path.getsize(args.out)} bytes)")


if __name__ == "__main__":
    main()
