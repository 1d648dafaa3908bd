#!/usr/bin/env python3
"""The paper's evaluation side by side: U-Net case 1 and case 2, each alone
and refined (`--refine`), and SIFT on each test set, one markdown table row
per (set, localizer), from `pickcell eval --json`.
Usage: scripts/eval_table.py CASE1_MODEL CASE2_MODEL TESTSET...
(SIFT and the refinement use the full-resolution frames: generate test sets
with --keep-frames.)"""

import json
import os
import subprocess
import sys

P = os.environ.get("PICKCELL", "target/release/pickcell")


def fmt(x, d):
    return "-" if x is None else f"{x:.{d}f}"


def row(ds, name, args):
    out = subprocess.run([P, "eval", "--dataset", ds, "--json", *args], capture_output=True, text=True)
    if out.returncode != 0:
        print(f"| {os.path.basename(ds)} | {name} | error: {out.stderr.strip()} |")
        return
    r = json.loads(out.stdout)
    per = []
    for k, v in r["per_class"].items():
        if v["objects"]:
            per.append(f"{k} {100 * v['precision']:.1f}/{100 * v['recall']:.1f}/{fmt(v['mean_angle_err_deg'], 3)}")
    print(f"| {os.path.basename(ds)} | {name} | {r['frames']} | {r['objects']} | {100 * r['precision']:.2f} | "
          f"{100 * r['recall']:.2f} | {fmt(r['mean_angle_err_deg'], 3)} | {fmt(r['mean_center_err_px'], 3)} | "
          f"{fmt(r['max_center_err_px'], 2)} | {'; '.join(per)} |", flush=True)


def main():
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    m1, m2, sets = sys.argv[1], sys.argv[2], sys.argv[3:]
    print("| test set | localizer | frames | objects | precision % | recall % | mean angle err deg | "
          "mean centre err px | max centre err px | per class precision/recall/angle |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for ds in sets:
        row(ds, "U-Net case 1", ["--localizer", "unet", "--model", m1])
        row(ds, "U-Net case 1, refined", ["--localizer", "unet", "--model", m1, "--refine"])
        row(ds, "U-Net case 2", ["--localizer", "unet", "--model", m2])
        row(ds, "U-Net case 2, refined", ["--localizer", "unet", "--model", m2, "--refine"])
        row(ds, "SIFT", ["--localizer", "sift"])


if __name__ == "__main__":
    main()
