#!/usr/bin/env python3
"""Baseline for `pickcell bench-unet`: the same U-Net localization of one
frame (preprocessing, inference, decoding) from Python's onnxruntime with the
circle locator written in numpy, timed the same way (median over N frames).

The decoding follows src/vision/circles.rs step by step (colour decoding by
least residual, 3x3 local maxima above the threshold, non-maximum
suppression, mean-shift sub-pixel centres, radius by a line fit, big-small
pairing at the expected distance), so both sides do the same work.

With --refine it times the cell's path instead: the full camera frames (a
dataset made with --keep-frames), and each detection refined by aligning its
class snapshot (src/vision/refine.rs, step by step: an undistorted patch as
big as the part turned to the coarse angle and a margin, OpenCV's affine ECC
from the coarse pose or its half turn, whichever the snapshot matches better
at the start (from both when the two are within 0.1), the chord to the
canonical end mapped back through the distortion).

Usage: scripts/bench_unet.py --dataset DIR [--model models/unet.onnx] [--frames 200] [--threads 2] [--refine] [--json]
"""

import argparse
import json
import os
import statistics
import sys
import time
import tomllib

import cv2
import numpy as np
import onnxruntime as ort


def load_meta(path):
    with open(path, "rb") as f:
        return tomllib.load(f)


def preprocess(rgb, meta):
    """Area resampling to the model size (as resample_to_chw), normalize, NCHW."""
    w, h = meta["model"]["input_width"], meta["model"]["input_height"]
    if rgb.shape[1] != w or rgb.shape[0] != h:
        rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
    x = rgb.astype(np.float32) * (1.0 / 255.0)
    mean = np.asarray(meta["normalization"]["mean"], np.float32)
    std = np.asarray(meta["normalization"]["std"], np.float32)
    x = (x - mean) / std
    return np.ascontiguousarray(x.transpose(2, 0, 1)[None])


class Decoder:
    def __init__(self, meta):
        self.cols = np.asarray([c["colour"] for c in meta["classes"]], np.float32) / 255.0
        self.norms = (self.cols**2).sum(1)
        self.pairs = [c["pair_distance_px"] for c in meta["classes"]]
        t = meta["target"]
        self.case = t["case"]
        self.rb, self.rs = t["big_radius_px"], t["small_radius_px"]
        self.thr = meta["locator"]["peak_threshold"]
        self.background = 0.05

    def decode_classes(self, out):
        o = out  # 3 x H x W
        proj = np.einsum("kc,chw->khw", self.cols, o) / self.norms[:, None, None]
        t = np.maximum(proj, 0.0)
        o2 = (o**2).sum(0)
        # residual |o - t k|^2 = |o|^2 - 2 t (k.o) + t^2 |k|^2
        res = o2[None] - 2 * t * proj * self.norms[:, None, None] + t**2 * self.norms[:, None, None]
        cls = res.argmin(0)
        val = np.take_along_axis(t, cls[None], 0)[0]
        bg = o.max(0) < self.background
        cls = np.where(bg, -1, cls)
        val = np.where(bg, 0.0, val)
        return cls, val

    def peaks(self, cls, val):
        h, w = val.shape
        found = []
        for k in range(len(self.cols)):
            m = np.where(cls == k, val, 0.0)
            p = np.pad(m, 1)
            nb = np.stack([p[1 + dv : 1 + dv + h, 1 + du : 1 + du + w]
                           for dv in (-1, 0, 1) for du in (-1, 0, 1) if (du, dv) != (0, 0)])
            # strict against earlier neighbours (raster order), >= against later ones
            earlier = nb[:4]
            later = nb[4:]
            ismax = (m >= self.thr) & (m > earlier.max(0)) & (m >= later.max(0))
            vs, us = np.nonzero(ismax)
            order = np.argsort(-m[vs, us], kind="stable")
            kept = []
            for i in order:
                u, v = us[i], vs[i]
                if all((u - a) ** 2 + (v - b) ** 2 >= max(self.rs, 1.0) ** 2 for a, b, _ in kept):
                    kept.append((u, v, m[v, u]))
            for u, v, pk in kept:
                c = self.mean_shift(m, (float(u), float(v)), 0.8 * self.rs)
                r = self.fit_radius(m, c, 0.8 * self.rs)
                big = r > (self.rs * self.rb) ** 0.5
                if big:
                    c = self.mean_shift(m, c, 0.8 * self.rb)
                found.append((k, c, pk, big))
        return found

    @staticmethod
    def window(m, c, rho):
        h, w = m.shape
        u0, u1 = int(np.floor(c[0] - rho)), int(np.ceil(c[0] + rho))
        v0, v1 = int(np.floor(c[1] - rho)), int(np.ceil(c[1] + rho))
        uu, vv = np.meshgrid(np.arange(u0, u1 + 1), np.arange(v0, v1 + 1))
        inside = (uu >= 0) & (vv >= 0) & (uu < w) & (vv < h)
        vals = np.zeros(uu.shape, np.float64)
        vals[inside] = m[vv[inside], uu[inside]]
        return uu, vv, vals

    def mean_shift(self, m, start, rho):
        rho = max(rho, 1.0)
        c = start
        for _ in range(30):
            uu, vv, vals = self.window(m, c, rho)
            s2 = ((uu - c[0]) ** 2 + (vv - c[1]) ** 2) / (rho * rho)
            wgt = np.where((vals > 0) & (s2 < 1.0), vals * (1.0 - s2) ** 2, 0.0)
            sw = wgt.sum()
            if sw <= 0:
                return c
            nxt = ((wgt * uu).sum() / sw, (wgt * vv).sum() / sw)
            if np.hypot(nxt[0] - start[0], nxt[1] - start[1]) > rho:
                return c
            moved = np.hypot(nxt[0] - c[0], nxt[1] - c[1])
            c = nxt
            if moved < 1e-5:
                break
        return c

    def fit_radius(self, m, c, rho):
        rho = max(rho, 1.5)
        uu, vv, vals = self.window(m, c, rho)
        r = np.hypot(uu - c[0], vv - c[1])
        sel = r <= rho
        r, i = r[sel], vals[sel]
        n = len(r)
        den = n * (r * r).sum() - r.sum() ** 2
        if n < 3 or abs(den) < 1e-12:
            return 0.0
        b = -(n * (r * i).sum() - r.sum() * i.sum()) / den
        a = (i.sum() + b * r.sum()) / n
        return a / b if b > 1e-9 else float("inf")

    def pair(self, peaks):
        cands = []
        for bi, (kb, cb, pb, big) in enumerate(peaks):
            if not big:
                continue
            lo, hi = self.pairs[kb]
            mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
            for si, (ks, cs, ps, bs) in enumerate(peaks):
                if bs or ks != kb:
                    continue
                d = np.hypot(cs[0] - cb[0], cs[1] - cb[1])
                if lo <= d <= hi:
                    cands.append((abs(d - mid) / max(half, 1e-9), bi, si))
        cands.sort()
        used = set()
        out = []
        for _, bi, si in cands:
            if bi in used or si in used:
                continue
            used.update((bi, si))
            kb, cb, pb, _ = peaks[bi]
            _, cs, ps, _ = peaks[si]
            centre = cb if self.case == 2 else ((cb[0] + cs[0]) / 2, (cb[1] + cs[1]) / 2)
            angle = np.degrees(np.arctan2(-(cs[1] - cb[1]), cs[0] - cb[0]))
            out.append((kb, centre, angle, min(pb, ps)))
        return out

    def __call__(self, out):
        cls, val = self.decode_classes(out)
        return self.pair(self.peaks(cls, val))


class Refiner:
    """src/vision/refine.rs with its default settings."""

    ERODE, ITERS, EPS, MARGIN, FLIP_MARGIN = 1, 30, 1e-3, 2, 0.1
    MIN_CC, MAX_SHIFT, MAX_TURN = 0.8, 4.0, 5.0

    def __init__(self, meta, camera_toml, sift_dir, erode=1, from_end=False):
        self.ERODE = erode
        self.from_end = from_end
        with open(camera_toml, "rb") as f:
            cal = tomllib.load(f)
        self.f = np.array([cal["fx"], cal["fy"]])
        self.c = np.array([cal["cx"], cal["cy"]])
        self.k = (list(cal["dist"]) + [0.0] * 5)[:5]
        self.size = (cal["width_px"], cal["height_px"])
        self.K = np.array([[cal["fx"], 0, cal["cx"]], [0, cal["fy"], cal["cy"]], [0, 0, 1.0]])
        self.templates = []
        for c in meta["classes"]:
            g = cv2.imread(os.path.join(sift_dir, c["name"] + ".png"), cv2.IMREAD_GRAYSCALE)
            if g is None:
                sys.exit(f"bench_unet: no snapshot {c['name']}.png in {sift_dir}")
            _, m = cv2.threshold(g, 8, 255, cv2.THRESH_BINARY)
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
            # the part is the largest blob (as refine.rs)
            n, lab, st, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
            m = np.where(lab == 1 + int(np.argmax(st[1:, cv2.CC_STAT_AREA])), 255, 0).astype(np.uint8)
            cols, rows = np.nonzero(m.any(0))[0], np.nonzero(m.any(1))[0]
            # the long axis from the outline's second moments, its half length along it
            mo = cv2.moments(m, True)
            phi = 0.5 * np.arctan2(2 * mo["mu11"], mo["mu20"] - mo["mu02"])
            side = os.path.join(sift_dir, c["name"] + ".toml")  # the snapshot's axis file, if any
            if os.path.isfile(side):
                with open(side, "rb") as f:
                    phi = -np.radians(tomllib.load(f)["axis_deg"])
            axis = np.array([np.cos(phi), np.sin(phi)])
            vs, us = np.nonzero(m)
            proj = (us - mo["m10"] / mo["m00"]) * axis[0] + (vs - mo["m01"] / mo["m00"]) * axis[1]
            # how far the part reaches from the snapshot's centre, along and across its axis
            du, dv = us - (g.shape[1] - 1) / 2, vs - (g.shape[0] - 1) / 2
            reach = (np.abs(du * axis[0] + dv * axis[1]).max() + 0.5,
                     np.abs(dv * axis[0] - du * axis[1]).max() + 0.5)
            e = 2 * self.ERODE + 1
            mask = cv2.erode(m, np.ones((e, e), np.uint8))
            centre = np.array([(g.shape[1] - 1) / 2, (g.shape[0] - 1) / 2])
            # only the object and a 4 px margin, as refine.rs
            u0, v0 = max(cols.min() - 4, 0), max(rows.min() - 4, 0)
            u1, v1 = min(cols.max() + 5, g.shape[1]), min(rows.max() + 5, g.shape[0])
            mask = mask[v0:v1, u0:u1].copy()
            # the mask's two end halves, cut across the axis at the centroid (refine.rs)
            gv, gu = np.mgrid[0:mask.shape[0], 0:mask.shape[1]]
            plus = (gu - (mo["m10"] / mo["m00"] - u0)) * axis[0] + (gv - (mo["m01"] / mo["m00"] - v0)) * axis[1] >= 0
            ends = (np.where(plus, mask, 0).astype(np.uint8), np.where(plus, 0, mask).astype(np.uint8))
            self.templates.append((g[v0:v1, u0:u1].astype(np.float32), mask,
                                   centre - np.array([u0, v0]),
                                   (proj.max() - proj.min() + 1) / 2, axis, c.get("symmetry_deg", 360.0),
                                   reach, ends))

    def distort(self, x, y):
        """undistorted px -> distorted px (arrays)"""
        k1, k2, p1, p2, k3 = self.k
        xn, yn = (x - self.c[0]) / self.f[0], (y - self.c[1]) / self.f[1]
        r2 = xn * xn + yn * yn
        rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = xn * rad + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
        yd = yn * rad + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
        return xd * self.f[0] + self.c[0], yd * self.f[1] + self.c[1]

    def undistort(self, p):
        q = cv2.undistortPoints(np.array([[p]], np.float64), self.K, np.array(self.k), P=self.K)
        return q[0, 0]

    @staticmethod
    def angle(du, dv):
        return float(np.degrees(np.arctan2(-dv, du)))

    def start_cc(self, tg, mask, patch, w):
        """the snapshot's correlation with the patch at warp w, before any alignment"""
        size = (patch.shape[1], patch.shape[0])
        g = cv2.warpAffine(tg, w, size, flags=cv2.INTER_LINEAR + cv2.WARP_INVERSE_MAP)
        m = cv2.warpAffine(mask, w, size, flags=cv2.INTER_NEAREST + cv2.WARP_INVERSE_MAP)
        if cv2.countNonZero(m) < 16:
            return -np.inf
        try:
            c = cv2.computeECC(g, patch, m)
        except cv2.error:
            return -np.inf
        return -np.inf if np.isnan(c) else c

    def refine(self, bgr, cls, centre, angle):
        tg, mask, cs, hl, axis, sym, reach, ends = self.templates[cls]
        phi = np.degrees(np.arctan2(axis[1], axis[0]))
        cu = self.undistort(centre)
        a = np.radians(angle)
        q = self.undistort(np.asarray(centre) + 10 * np.array([np.cos(a), -np.sin(a)]))
        th = self.angle(*(q - cu))
        # the patch: as big as the part turned to the coarse angle and a margin
        # for the farthest move a refinement may make (refine.rs)
        mg = np.ceil(min(self.MAX_SHIFT + hl * np.sin(np.radians(min(self.MAX_TURN, 90.0))), 64.0)) + self.MARGIN
        sb, cb = abs(np.sin(np.radians(th))), abs(np.cos(np.radians(th)))
        hx = int(np.ceil(cb * reach[0] + sb * reach[1] + mg))
        hy = int(np.ceil(sb * reach[0] + cb * reach[1] + mg))
        x0, y0 = round(cu[0]) - hx, round(cu[1]) - hy
        gr, gc = np.mgrid[0:2 * hy + 1, 0:2 * hx + 1].astype(np.float64)
        mx, my = self.distort(gc + x0, gr + y0)
        mx, my = mx.astype(np.float32), my.astype(np.float32)
        # only the frame's part that the maps read, made grey (refine.rs)
        h, w = bgr.shape[:2]
        u0 = int(np.clip(np.floor(mx.min()) - 1, 0, w - 1))
        u1 = int(np.clip(np.ceil(mx.max()) + 2, u0 + 1, w))
        v0 = int(np.clip(np.floor(my.min()) - 1, 0, h - 1))
        v1 = int(np.clip(np.ceil(my.max()) + 2, v0 + 1, h))
        grey = cv2.cvtColor(bgr[v0:v1, u0:u1], cv2.COLOR_BGR2GRAY).astype(np.float32)
        patch = cv2.remap(grey, mx - u0, my - v0, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        pc = cu - np.array([x0, y0])
        flips = (0.0, 180.0) if sym <= 180.0 else (0.0,)
        tries = []
        for flip in flips:
            t = np.radians(th + flip + phi)
            r = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
            w = np.zeros((2, 3), np.float32)
            w[:, :2] = r
            w[:, 2] = cs - r @ pc
            tries.append((self.start_cc(tg, mask, patch, w) if len(flips) > 1 else 0.0, w))
        # the better start only, unless the two are close (refine.rs)
        tries.sort(key=lambda x: -x[0])
        close = len(tries) > 1 and (tries[0][0] - tries[1][0] < self.FLIP_MARGIN or not np.isfinite(tries[0][0]))
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, self.ITERS, self.EPS)

        def align(w, m):
            try:
                cc, w = cv2.findTransformECC(patch, tg, w.copy(), cv2.MOTION_AFFINE, crit, m, 1)
            except cv2.error:
                return None
            return (cc, w.astype(np.float64)) if np.isfinite(cc) else None

        best = None
        for k, (_, w) in enumerate(tries):
            if k > 0 and best is not None and not close:
                break
            r = align(w, mask)
            if r is not None and (best is None or r[0] > best[0]):
                best = r
        if self.from_end and (best is None or best[0] < self.MIN_CC):
            # each end half alone, from the same starts (refine.rs, from_end)
            best = None
            for _, w in tries:
                for m in ends:
                    r = align(w, m)
                    if r is not None and (best is None or r[0] > best[0]):
                        best = r
        if best is None or best[0] < self.MIN_CC:
            return None
        m = best[1]
        ai = np.linalg.inv(m[:, :2])

        def to_frame(ps):
            u = ai @ (ps - m[:, 2])
            return np.array(self.distort(u[0] + x0, u[1] + y0))

        cf = to_frame(cs)
        e1, e2 = to_frame(cs + hl * axis), to_frame(cs - hl * axis)
        end = e1
        if sym <= 180.0 and not (-90.0 < self.angle(*(e1 - cf)) <= 90.0):
            end = e2
        ang = self.angle(*(end - cf))
        d = (ang - angle) % (sym if sym > 0 else 360.0)
        turn = min(d, (sym if sym > 0 else 360.0) - d)
        if np.hypot(*(cf - centre)) > self.MAX_SHIFT or turn > self.MAX_TURN:
            return None
        return cf, ang


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--model", default="models/unet.onnx")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--refine", action="store_true")
    ap.add_argument("--camera", default="calibration/camera.toml")
    ap.add_argument("--snapshots", default="models/sift")
    ap.add_argument("--erode", type=int, default=1, help="localizer.refine_erode_px")
    ap.add_argument("--from-end", action="store_true", help="localizer.refine_from_end")
    args = ap.parse_args()
    meta = load_meta(os.path.splitext(args.model)[0] + ".toml")
    with open(os.path.join(args.dataset, "dataset.json")) as f:
        index = json.load(f)
    images = []
    for e in index["frames"][: args.frames]:
        name = e["image"]
        if args.refine:
            if not e.get("frame"):
                sys.exit(f"bench_unet: {name} has no camera frame; --refine needs --keep-frames")
            name = e["frame"]
        bgr = cv2.imread(os.path.join(args.dataset, name), cv2.IMREAD_COLOR)
        if bgr is None:
            sys.exit(f"bench_unet: cannot read {name}")
        images.append((cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), bgr))
    refiner = Refiner(meta, args.camera, args.snapshots, args.erode, args.from_end) if args.refine else None
    mw, mh = meta["model"]["input_width"], meta["model"]["input_height"]
    so = ort.SessionOptions()
    so.intra_op_num_threads = args.threads
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    sess = ort.InferenceSession(args.model, so, providers=["CPUExecutionProvider"])
    iname, oname = meta["model"]["input_name"], meta["model"]["output_name"]
    dec = Decoder(meta)
    for img, _ in images[:5]:
        dec(sess.run([oname], {iname: preprocess(img, meta)})[0][0])
    tot, pre, inf, de, ref = [], [], [], [], []
    refined = 0
    for i in range(args.frames):
        img, bgr = images[i % len(images)]
        t0 = time.perf_counter()
        x = preprocess(img, meta)
        t1 = time.perf_counter()
        y = sess.run([oname], {iname: x})[0][0]
        t2 = time.perf_counter()
        found = dec(y)
        # to frame pixels, the angle computed there (as unet.rs does)
        sx, sy = img.shape[1] / mw, img.shape[0] / mh
        objs = []
        for k, c, a, _ in found:
            cf = np.array([(c[0] + 0.5) * sx - 0.5, (c[1] + 0.5) * sy - 0.5])
            ar = np.radians(a)
            objs.append((k, cf, float(np.degrees(np.arctan2(np.sin(ar) * sy, np.cos(ar) * sx)))))
        t3 = time.perf_counter()
        if refiner is not None and objs:
            for k, cf, a in objs:
                refined += refiner.refine(bgr, k, cf, a) is not None
        t4 = time.perf_counter()
        pre.append((t1 - t0) * 1e3)
        inf.append((t2 - t1) * 1e3)
        de.append((t3 - t2) * 1e3)
        ref.append((t4 - t3) * 1e3)
        tot.append((t4 - t0) * 1e3)
    med = statistics.median(tot)
    res = {
        "frames": args.frames,
        "threads": args.threads,
        "median_ms": med,
        "fps": 1000.0 / med,
        "median_preprocess_ms": statistics.median(pre),
        "median_inference_ms": statistics.median(inf),
        "median_decode_ms": statistics.median(de),
        "refine": args.refine,
        "median_refine_ms": statistics.median(ref),
        "refined": refined,
        "onnxruntime": ort.__version__,
    }
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(f"python onnxruntime+numpy: median {med:.2f} ms/frame ({1000 / med:.1f} fps): "
              f"preprocess {res['median_preprocess_ms']:.2f}, inference {res['median_inference_ms']:.2f}, "
              f"decode {res['median_decode_ms']:.2f}, refine {res['median_refine_ms']:.2f} ms ({args.threads} threads)")


if __name__ == "__main__":
    main()
