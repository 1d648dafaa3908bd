#!/usr/bin/env python3
"""Is the U-Net's centre error the locator's or the network's? Compares
sub-pixel centre estimators on saved network outputs against the labels.

For every labelled object the big and the small circle are refined from the
integer peak nearest their true centre by each estimator; the script prints,
per estimator, the mean and spread of the error along and across the
object's axis (the across part is what turns into angle error) and the mean
angle error. Estimators: the locator's mean shift (`circles.rs`, window
0.8 R), a wider mean shift, a flat-kernel centroid over the whole disc, and a
Gauss-Newton least-squares fit of the cone model `a max(0, 1 - |x - c| / R)`
over the disc (with the radius free or fixed, with a background offset).
When all estimators agree, the error is in the network's output.

Usage (the outputs from `pickcell eval --save-outputs DIR`):
  target/release/pickcell eval --dataset DS --model models/unet.onnx --save-outputs /tmp/out
  python3 scripts/locator_study.py DS /tmp/out 2
Needs numpy and cv2 (Debian's python3-numpy, python3-opencv)."""

import glob
import json
import sys

import cv2
import numpy as np


def decode(o, cols):
    """Per pixel the class whose colour explains it best and its intensity (circles.rs)."""
    best = np.full(o.shape[:2], np.inf)
    cls = np.full(o.shape[:2], -1)
    val = np.zeros(o.shape[:2])
    for k, c in enumerate(cols):
        t = np.maximum(0, (o @ c) / (c @ c))
        r = ((o - t[..., None] * c) ** 2).sum(-1)
        m = r < best
        best[m], cls[m], val[m] = r[m], k, t[m]
    bg = o.max(-1) < 0.05
    cls[bg], val[bg] = -1, 0
    return cls, val


def window(img, c, rho):
    u0, v0 = max(int(np.floor(c[0] - rho)), 0), max(int(np.floor(c[1] - rho)), 0)
    u1 = min(int(np.ceil(c[0] + rho)), img.shape[1] - 1)
    v1 = min(int(np.ceil(c[1] + rho)), img.shape[0] - 1)
    vv, uu = np.mgrid[v0:v1 + 1, u0:u1 + 1]
    return uu.astype(float), vv.astype(float), img[v0:v1 + 1, u0:u1 + 1]


def mean_shift(img, c, rho, flat=False):
    c = np.array(c, float)
    for _ in range(30):
        uu, vv, w = window(img, c, rho)
        s2 = ((uu - c[0]) ** 2 + (vv - c[1]) ** 2) / rho ** 2
        k = (s2 < 1).astype(float) if flat else np.where(s2 < 1, (1 - s2) ** 2, 0)
        wt = w * k
        if wt.sum() <= 0:
            return c
        n = np.array([(wt * uu).sum(), (wt * vv).sum()]) / wt.sum()
        done = np.hypot(*(n - c)) < 1e-5
        c = n
        if done:
            break
    return c


def cone_fit(img, c, radius, rho, fit_radius=True, offset=False):
    p = np.array([c[0], c[1], max(img[int(round(c[1])), int(round(c[0]))], 0.3), radius, 0.0])
    use = [0, 1, 2] + ([3] if fit_radius else []) + ([4] if offset else [])
    for _ in range(15):
        uu, vv, y = window(img, p[:2], rho)
        du, dv = uu - p[0], vv - p[1]
        r = np.sqrt(du ** 2 + dv ** 2) + 1e-9
        inside = r < p[3]
        f = p[2] * np.maximum(0, 1 - r / p[3]) + p[4]
        jac = np.zeros(uu.shape + (5,))
        jac[..., 0] = np.where(inside, p[2] / p[3] * du / r, 0)
        jac[..., 1] = np.where(inside, p[2] / p[3] * dv / r, 0)
        jac[..., 2] = np.where(inside, 1 - r / p[3], 0)
        jac[..., 3] = np.where(inside, p[2] * r / p[3] ** 2, 0)
        jac[..., 4] = 1
        d = np.linalg.lstsq(jac[..., use].reshape(-1, len(use)), (y - f).reshape(-1), rcond=None)[0]
        p[use] += d
        if np.abs(d[:2]).max() < 1e-6:
            break
    return p[:2]


def peak_start(img, c):
    """The brightest pixel within 2 px of the true centre (the locator's peak)."""
    u, v = int(round(c[0])), int(round(c[1]))
    best, bv = (u, v), -1.0
    for dv in range(-2, 3):
        for du in range(-2, 3):
            if 0 <= v + dv < img.shape[0] and 0 <= u + du < img.shape[1] and img[v + dv, u + du] > bv:
                bv, best = img[v + dv, u + du], (u + du, v + dv)
    return np.array(best, float)


ESTIMATORS = {
    "mean shift 0.8R (circles.rs)": lambda i, s, r: mean_shift(i, s, 0.8 * r),
    "mean shift 1.0R": lambda i, s, r: mean_shift(i, s, 1.0 * r),
    "flat centroid 1.0R": lambda i, s, r: mean_shift(i, s, 1.0 * r, flat=True),
    "flat centroid 1.2R": lambda i, s, r: mean_shift(i, s, 1.2 * r, flat=True),
    "cone fit over 1.0R": lambda i, s, r: cone_fit(i, mean_shift(i, s, 0.8 * r), r, 1.0 * r),
    "cone fit over 1.5R": lambda i, s, r: cone_fit(i, mean_shift(i, s, 0.8 * r), r, 1.5 * r),
    "cone fit 1.2R, offset": lambda i, s, r: cone_fit(i, mean_shift(i, s, 0.8 * r), r, 1.2 * r, offset=True),
    "cone fit 1.2R, R fixed": lambda i, s, r: cone_fit(i, mean_shift(i, s, 0.8 * r), r, 1.2 * r, False),
}


def main():
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    ds, outdir, case = sys.argv[1], sys.argv[2], int(sys.argv[3])
    with open(f"{ds}/dataset.json") as f:
        index = json.load(f)
    t = index["target"]
    rb, rs, ef = t["big_radius_px"], t["small_radius_px"], t["end_fraction"]
    names = [c["name"] for c in index["classes"]]
    cols = np.array([c["colour"] for c in index["classes"]], float) / 255.0
    files = sorted(glob.glob(f"{outdir}/*.png"))
    res = {k: ([], [], []) for k in ESTIMATORS}
    for i, fr in enumerate(index["frames"][:len(files)]):
        with open(f"{ds}/{fr['label']}") as f:
            label = json.load(f)
        o = cv2.imread(files[i])[..., ::-1].astype(float) / 255
        cls, val = decode(o, cols)
        for ob in label["objects"]:
            img = np.where(cls == names.index(ob["class"]), val, 0.0)
            c, e = np.array(ob["center_px"]), np.array(ob["end_px"])
            small = c + ef * (e - c)
            big = c if case == 2 else c - ef * (e - c)
            ax = (small - big) / np.linalg.norm(small - big)
            perp = np.array([-ax[1], ax[0]])
            true_angle = np.arctan2(*(small - big)[::-1])
            for name, est in ESTIMATORS.items():
                b, s = est(img, peak_start(img, big), rb), est(img, peak_start(img, small), rs)
                res[name][0].append([(b - big) @ ax, (b - big) @ perp])
                res[name][1].append([(s - small) @ ax, (s - small) @ perp])
                d = (np.arctan2(*(s - b)[::-1]) - true_angle + np.pi) % (2 * np.pi) - np.pi
                res[name][2].append(abs(np.degrees(d)))
    print(f"{len(res[next(iter(res))][2])} objects, case {case}; errors in px (along, across the axis)")
    print("| estimator | big mean | big std | small mean | small std | mean angle err deg |")
    print("|---|---|---|---|---|---|")
    for name, (bs, ss, angs) in res.items():
        b, s = np.array(bs), np.array(ss)
        print(f"| {name} | {b[:, 0].mean():+.3f}, {b[:, 1].mean():+.3f} | {b[:, 0].std():.3f}, {b[:, 1].std():.3f} "
              f"| {s[:, 0].mean():+.3f}, {s[:, 1].mean():+.3f} | {s[:, 0].std():.3f}, {s[:, 1].std():.3f} "
              f"| {np.mean(angs):.3f} |")


if __name__ == "__main__":
    main()
