#!/usr/bin/env python3
"""Baseline for `pickcell bench-sift`: the same SIFT localization pipeline in
Python on Debian's python3-opencv (the same OpenCV 4.6 the Rust code links).

Same steps and settings as src/vision/sift.rs: SIFT (0, 3, 0.04, 10, 1.6),
model descriptors computed once into one brute-force L2 matcher database,
2-NN + Lowe's ratio 0.8, the 0.25 px keypoint offset taken off, per class
RANSAC homography (3 px, 2000 iterations, 0.995) then least squares on the
inliers, the same plausibility check, up to 4 instances per class, at least
10 inliers. Times each frame's localization (after warm-up frames) and scores
the centres against the truth written by `pickcell bench-sift`.

usage: bench_sift.py FRAMES_DIR MODELS_DIR [--json]
"""
import json
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

RATIO = 0.8
MIN_INLIERS = 10
RANSAC_PX = 3.0
MAX_INSTANCES = 4
OFFSET = 0.25


def plausible(h, w, hh):
    c = np.float64([[0, 0], [w, 0], [w, hh], [0, hh]]).reshape(-1, 1, 2)
    q = cv2.perspectiveTransform(c, h).reshape(-1, 2)
    if not np.all(np.isfinite(q)):
        return False
    for i in range(4):
        a, b, cc = q[i], q[(i + 1) % 4], q[(i + 2) % 4]
        if (b[0] - a[0]) * (cc[1] - b[1]) - (b[1] - a[1]) * (cc[0] - b[0]) <= 0:
            return False
    area = sum(q[i][0] * q[(i + 1) % 4][1] - q[(i + 1) % 4][0] * q[i][1] for i in range(4)) / 2
    s2 = area / (w * hh)
    if not (1 / 16 <= s2 <= 16):
        return False
    ln = lambda a, b: math.hypot(a[0] - b[0], a[1] - b[1])
    top, bottom = ln(q[0], q[1]) / w, ln(q[3], q[2]) / w
    left, right = ln(q[0], q[3]) / hh, ln(q[1], q[2]) / hh
    return all(0.5 <= r <= 2.0 for r in (top / bottom, left / right, top / left, bottom / right))


class Localizer:
    def __init__(self, models_dir, classes):
        self.sift = cv2.SIFT_create(0, 3, 0.04, 10, 1.6)
        self.models = []
        descs, self.owner = [], []
        for mi, c in enumerate(classes):
            img = cv2.imread(str(Path(models_dir) / f"{c}.png"), cv2.IMREAD_GRAYSCALE)
            kps, d = self.sift.detectAndCompute(img, None)
            pts = np.float64([k.pt for k in kps]) - OFFSET
            self.models.append((c, img.shape[1], img.shape[0], pts))
            descs.append(d)
            self.owner += [(mi, k) for k in range(len(kps))]
        self.matcher = cv2.BFMatcher(cv2.NORM_L2)
        self.matcher.add([np.vstack(descs)])
        self.matcher.train()

    def locate(self, image):
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        kps, desc = self.sift.detectAndCompute(grey, None)
        out = []
        if desc is None or len(kps) < 4:
            return out
        per = [[] for _ in self.models]
        for m in self.matcher.knnMatch(desc, k=2):
            if len(m) < 2 or m[0].distance >= RATIO * m[1].distance:
                continue
            mi, ki = self.owner[m[0].trainIdx]
            p = kps[m[0].queryIdx].pt
            per[mi].append(((p[0] - OFFSET, p[1] - OFFSET), tuple(self.models[mi][3][ki])))
        for mi, pairs in enumerate(per):
            name, w, hh, _ = self.models[mi]
            for _ in range(MAX_INSTANCES):
                if len(pairs) < MIN_INLIERS:
                    break
                src = np.float64([p[1] for p in pairs])
                dst = np.float64([p[0] for p in pairs])
                h, mask = cv2.findHomography(src, dst, cv2.RANSAC, RANSAC_PX, maxIters=2000, confidence=0.995)
                if h is None:
                    break
                inl = mask.ravel().astype(bool)
                if inl.sum() < MIN_INLIERS:
                    break
                h2, _ = cv2.findHomography(src[inl], dst[inl], 0)
                if h2 is not None:
                    h = h2
                if not plausible(h, w, hh):
                    break
                c = np.float64([[[(w - 1) / 2, (hh - 1) / 2]]])
                cx, cy = cv2.perspectiveTransform(c, h)[0, 0]
                d = dst[inl]
                mm = ((d[:, 0].max() + d[:, 0].min()) / 2, (d[:, 1].max() + d[:, 1].min()) / 2)
                out.append((name, (cx, cy), mm))
                pairs = [p for p, i in zip(pairs, inl) if not i]
        return out


def score(dets, truth):
    used = [False] * len(truth)
    h, mm, fp = [], [], 0
    for name, c, m in dets:
        best = None
        for i, t in enumerate(truth):
            if used[i] or t["class"] != name:
                continue
            e = math.hypot(t["center_px"][0] - c[0], t["center_px"][1] - c[1])
            if best is None or e < best[1]:
                best = (i, e)
        if best is not None and best[1] < 15.0:
            used[best[0]] = True
            h.append(best[1])
            t = truth[best[0]]["center_px"]
            mm.append(math.hypot(t[0] - m[0], t[1] - m[1]))
        else:
            fp += 1
    return h, mm, fp


def main():
    if len(sys.argv) < 3:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    frames_dir, models_dir = Path(sys.argv[1]), Path(sys.argv[2])
    truth = json.loads((frames_dir / "truth.json").read_text())
    classes = sorted(p.stem for p in models_dir.glob("*.png"))
    t0 = time.perf_counter()
    loc = Localizer(models_dir, classes)
    load_ms = (time.perf_counter() - t0) * 1e3
    warm = truth["warmup"]
    times, cpu, herr, mmerr, fp, n = [], [], [], [], 0, 0
    for k, f in enumerate(truth["frames"]):
        img = cv2.imread(str(frames_dir / f["image"]), cv2.IMREAD_COLOR)
        t = time.perf_counter()
        c = time.process_time()
        dets = loc.locate(img)
        ms = (time.perf_counter() - t) * 1e3
        cms = (time.process_time() - c) * 1e3
        if k < warm:
            continue
        times.append(ms)
        cpu.append(cms)
        h, mm, f_ = score(dets, f["objects"])
        herr += h
        mmerr += mm
        fp += f_
        n += len(f["objects"])
    res = {
        "impl": "python",
        "frames": len(times),
        "median_ms": float(np.median(times)),
        "p90_ms": float(np.percentile(times, 90)),
        "cpu_ms_per_frame": float(np.mean(cpu)),
        "model_load_ms": load_ms,
        "objects": n,
        "found": len(herr),
        "false_positives": fp,
        "centre_err_mean_px": float(np.mean(herr)) if herr else float("nan"),
        "centre_err_max_px": float(np.max(herr)) if herr else float("nan"),
        "minmax_err_mean_px": float(np.mean(mmerr)) if mmerr else float("nan"),
        "minmax_err_max_px": float(np.max(mmerr)) if mmerr else float("nan"),
    }
    print(json.dumps(res) if "--json" in sys.argv else json.dumps(res, indent=2, sort_keys=True))


if __name__ == "__main__":
    main()
